"""Figures of results: :func:`plot_trajectory`, :func:`plot_batch` and :func:`plot_solution`.

A foot module of the numeric layer (beside ``_trajectory``): it imports nothing of the project and
reads its arguments by duck typing (``t``, ``states``, ``invariants``, ...), so ``Trajectory.plot``
and ``OptimalControlSolution.plot`` call it without an import circle. Matplotlib is an optional
extra, imported when a figure is asked for: without it every function raises an ``ImportError``
naming ``pip install 'dmech[plot]'``.

Every axis shows all of its data: the energy error E - E_0 has an axis of its own (never shared
with E, whose scale would flatten it), and residuals, positive by nature, are drawn on log axes
with exact zeros left out (the panel's title says how many).
"""
from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["PLOT_EXTRA", "require_matplotlib", "plot_trajectory", "plot_batch", "plot_solution",
           "constraint_invariants"]

#: How to install the plotting extra, named by every error of a missing matplotlib.
PLOT_EXTRA = "pip install 'dmech[plot]'"


def require_matplotlib(what: str = "plotting"):
    """``matplotlib.pyplot``, or an ImportError saying which extra installs it."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError(f"{what} needs matplotlib, which is not installed: {PLOT_EXTRA}") from err
    return plt


def _subplots(plt, n: int, fig=None, axes=None, width: float = 7.0, height: float = 2.0, sharex: bool = True):
    """n stacked axes: the given ones, new axes in ``fig``, or a new figure."""
    if axes is not None:
        axes = list(np.ravel(axes))
        if len(axes) < n:
            raise ValueError(f"this figure needs {n} axes, got {len(axes)}")
        return axes[0].figure, axes[:n]
    if fig is None:
        fig = plt.figure(figsize=(width, height * n + 0.6), layout="constrained")
    ax = fig.subplots(n, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(ax)


def _labels(traj, name: str, size: int, labels: Mapping | None) -> list[str]:
    given = (labels or {}).get(name) or (getattr(traj, "labels", None) or {}).get(name)
    if given is not None and len(given) == size:
        return [str(s) for s in given]
    return [f"{name}[{i}]" for i in range(size)]


def default_blocks(states: Mapping) -> list[str]:
    """The state blocks a trajectory's figure shows: q and p, else every block but the clock."""
    if "q" in states:
        return [b for b in ("q", "p") if b in states]
    return [b for b in states if b != "clock"][:4]


def constraint_invariants(invariants: Mapping) -> list[str]:
    """The invariants that measure a constraint's violation (holonomic, nonholonomic, Dirac, group)."""
    keys = ("violation", "constraint", "defect")
    return [k for k in invariants if any(s in k for s in keys)]


def _positive(y: np.ndarray) -> tuple[np.ndarray, int]:
    """y with exact zeros (and non-finite values) as NaN for a log axis, and how many zeros."""
    y = np.array(y, dtype=float)
    zeros = int(np.sum(y == 0))
    y[~(y > 0) | ~np.isfinite(y)] = np.nan
    return y, zeros


def _log_panel(ax, t, series: Sequence[tuple[str, np.ndarray]], ylabel: str, title: str) -> None:
    zeros = 0
    for label, y in series:
        y, z = _positive(y)
        zeros += z
        if np.isfinite(y).any():
            ax.semilogy(t[:len(y)], y, lw=1, label=label)
    ax.set_ylabel(ylabel)
    ax.set_title(title + (f" ({zeros} exact zeros not drawn)" if zeros else ""), fontsize="medium", loc="left")
    if series:
        ax.legend(fontsize="small", loc="best")


def _step_times(t: np.ndarray, n: int) -> np.ndarray:
    """The time at the end of each of n steps (invariants and residuals are per step)."""
    t = np.asarray(t, dtype=float)
    return t[1:n + 1] if len(t) > n else t[:n]


def plot_trajectory(traj, *, blocks: Sequence[str] | None = None, labels: Mapping | None = None,
                    energy: str | None = "energy", residuals: bool = True, fig=None, axes=None) -> Figure:
    """Draw a trajectory: its coordinates, momenta, energy error and residuals over time.

    Parameters
    ----------
    traj : Trajectory
        A run (``Simulator.run``), or a member of a batch.
    blocks : sequence of str, optional
        State blocks to draw, one panel each; default ``q`` and ``p`` (every state block but the
        clock when there is no ``q``, at most four).
    labels : mapping, optional
        Component names per block, e.g. ``{"q": ["theta1", "theta2"]}``.
    energy : str or None
        The invariant drawn as E - E_0 on its own axis (default ``"energy"``; skipped when absent).
    residuals : bool
        Draw a log panel of the constraint violations (invariants named ``*violation*``,
        ``*constraint*``, ``*defect*``; largest component) and the Newton residual of each step.
    fig : matplotlib Figure, optional
        Draw into this figure (new axes); ``axes`` instead draws into given axes, one per panel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = require_matplotlib("Trajectory.plot")
    blocks = list(default_blocks(traj.states) if blocks is None else blocks)
    for b in blocks:
        if b not in traj.states:
            raise KeyError(f"no state block {b!r}; states {list(traj.states)}")
    inv = traj.invariants
    have_energy = energy is not None and energy in inv
    cons = constraint_invariants(inv) if residuals else []
    n = len(blocks) + have_energy + bool(residuals)
    fig, ax = _subplots(plt, n, fig, axes)
    t = np.asarray(traj.t, dtype=float)
    for a, b in zip(ax, blocks):
        X = np.asarray(traj.states[b], dtype=float)
        for i, lab in enumerate(_labels(traj, b, X.shape[1], labels)):
            a.plot(t[:len(X)], X[:, i], lw=1.2, label=lab)
        a.set_ylabel(b)
        a.legend(fontsize="small", loc="best", ncol=min(X.shape[1], 4))
    k = len(blocks)
    if have_energy:
        E = np.asarray(inv[energy], dtype=float).reshape(len(inv[energy]), -1)[:, 0]
        a = ax[k]
        k += 1
        if E.size:
            a.plot(_step_times(t, len(E)), E - E[0], lw=1, color="C3")
            a.axhline(0.0, color="0.6", lw=0.6)
            a.set_title(f"energy error, E_0 = {E[0]:.10g}; max |E - E_0| = {np.nanmax(np.abs(E - E[0])):.2e}",
                        fontsize="medium", loc="left")
        a.set_ylabel(f"{energy} - {energy}$_0$")
        a.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3), useOffset=False)
    if residuals:
        series = [(c, np.nanmax(np.abs(np.asarray(inv[c], dtype=float).reshape(len(inv[c]), -1)), axis=1)
                   if len(inv[c]) else np.zeros(0)) for c in cons]
        series.append(("Newton residual", np.asarray(traj.residual, dtype=float)))
        _log_panel(ax[k], _step_times(t, len(traj.residual)) if np.ndim(t) == 1 else t, series,
                   "max |.|", "residuals per step")
    ax[-1].set_xlabel("t")
    for a in ax:
        a.grid(alpha=0.3)
    return fig


def plot_batch(batch, *, block: str | None = None, labels: Mapping | None = None, energy: str | None = "energy",
               percentiles: tuple[float, float] = (5.0, 95.0), fig=None, axes=None) -> Figure:
    """Draw the spread of a batch: per component, the median over members, the band between two
    percentiles and the min-max band.

    Parameters
    ----------
    batch : BatchTrajectory
    block : str, optional
        The state block drawn (default ``q``, else the first state block); one panel per component.
    labels : mapping, optional
        Component names per block (default: the batch's ``labels``).
    energy : str or None
        An invariant whose error E - E_0 (per member) gets a panel of the same bands.
    percentiles : (float, float)
        The inner band (default 5 % and 95 %).
    fig, axes : optional
        Draw into this figure, or into these axes (one per panel).

    Returns
    -------
    matplotlib.figure.Figure

    Notes
    -----
    Members that failed count up to their failed step (their later rows are NaN and ignored). The
    time axis is the time since each member's start (members may start at different times).
    """
    plt = require_matplotlib("BatchTrajectory.plot")
    block = block or ("q" if "q" in batch.states else next(iter(batch.states)))
    X = np.asarray(batch.states[block], dtype=float)          # (B, N+1, n)
    have_energy = energy is not None and energy in batch.invariants
    n = X.shape[2] + have_energy
    fig, ax = _subplots(plt, n, fig, axes, height=1.8)
    tt = batch.h * np.arange(X.shape[1]) if np.ndim(batch.t) == 2 else np.asarray(batch.t, dtype=float)
    panels = [(lab, X[:, :, i], tt) for i, lab in enumerate(_labels(batch, block, X.shape[2], labels))]
    if have_energy:
        E = np.asarray(batch.invariants[energy], dtype=float).reshape(len(X), -1)
        panels.append((f"{energy} - {energy}$_0$", E - E[:, :1], _step_times(tt, E.shape[1])))
    lo_p, hi_p = percentiles
    for a, (lab, Y, tk) in zip(ax, panels):
        ok = np.isfinite(Y).any(axis=0)
        Y, tk = Y[:, ok], tk[ok]
        with warnings.catch_warnings():   # columns where only some members are NaN are fine
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, p_lo, med, p_hi, hi = np.nanpercentile(Y, [0, lo_p, 50, hi_p, 100], axis=0)
        a.fill_between(tk, lo, hi, color="C0", alpha=0.15, lw=0, label="min-max")
        a.fill_between(tk, p_lo, p_hi, color="C0", alpha=0.35, lw=0, label=f"{lo_p:g}-{hi_p:g} %")
        a.plot(tk, med, color="C0", lw=1.4, label="median")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize="small", loc="best", ncol=3)
    ax[0].set_title(f"{len(X)} members ({int(np.sum(np.asarray(batch.failed_step) >= 0))} failed)",
                    fontsize="medium", loc="left")
    ax[-1].set_xlabel("t - t_0" if np.ndim(batch.t) == 2 else "t")
    return fig


def plot_solution(sol, *, bounds: Mapping[tuple[str, int], tuple[float, float]] | None = None,
                  margins: Sequence[tuple[str, np.ndarray, np.ndarray]] = (), blocks: Sequence[str] | None = None,
                  labels: Mapping | None = None, fig=None, axes=None) -> Figure:
    """Draw an optimal-control solution: states with the mesh points, inputs with their bounds,
    and the margins of its path constraints.

    Parameters
    ----------
    sol : OptimalControlSolution
        ``sol.trajectory`` gives the states (at the mesh points t_k) and inputs (on each step,
        or at the quadrature nodes ``sol.nodes`` of a Galerkin DMOC).
    bounds : mapping (block, component) -> (lo, hi), optional
        Bounds drawn as dashed lines on the panel of that block's component.
    margins : sequence of (label, t, margin)
        Path constraints: margin = min(value - lo, hi - value) at times t (>= 0: satisfied).
    blocks : sequence of str, optional
        State blocks to draw (default ``q``, else every state block but the clock).
    labels : mapping, optional
        Component names per block.
    fig, axes : optional
        Draw into this figure, or into these axes (one per panel).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = require_matplotlib("OptimalControlSolution.plot")
    tr = sol.trajectory
    bounds = dict(bounds or {})
    if blocks is None:
        blocks = ["q"] if "q" in tr.states else [b for b in tr.states if b != "clock"][:3]
    nodes = getattr(sol, "nodes", None) or {}
    U = None
    if "u" in nodes and np.size(nodes["u"]):
        tu, U = np.asarray(nodes["t"], dtype=float).ravel(), np.asarray(nodes["u"], dtype=float)
        U = U.reshape(-1, U.shape[-1])
        order = np.argsort(tu, kind="stable")
        tu, U = tu[order], U[order]
        input_names = [next(iter(tr.inputs))] if tr.inputs else []
    elif tr.inputs:
        input_names = list(tr.inputs)
    else:
        input_names = []
    panels = [("state", b, i) for b in blocks for i in range(np.shape(tr.states[b])[1])]
    for name in input_names:
        width = U.shape[1] if U is not None else np.shape(tr.inputs[name])[1]
        panels += [("input", name, i) for i in range(width)]
    n = len(panels) + bool(margins)
    fig, ax = _subplots(plt, n, fig, axes, height=1.6)
    t = np.asarray(tr.t, dtype=float)
    widths = {name: (U.shape[1] if kind == "input" and U is not None else
                     np.shape((tr.states if kind == "state" else tr.inputs)[name])[1]) for kind, name, _ in panels}
    for a, (kind, name, i) in zip(ax, panels):
        lab = _labels(tr, name, widths[name], labels)[i]
        if kind == "state":
            a.plot(t, np.asarray(tr.states[name])[:, i], "-", color="C0", lw=1.2, marker=".", ms=3,
                   label=f"{lab} at the {len(t)} mesh points")
        elif U is not None:
            a.plot(tu, U[:, i], ".-", color="C1", lw=1, ms=3, label=f"{lab} at the quadrature nodes")
        else:
            u = np.asarray(tr.inputs[name], dtype=float)[:, i]
            a.step(t[:len(u) + 1], np.append(u, u[-1]), where="post", color="C1", lw=1.2,
                   label=f"{lab} (held on each step)")
        lo, hi = bounds.get((name, i), (-np.inf, np.inf))
        for v, txt in ((lo, "lower bound"), (hi, "upper bound")):
            if np.isfinite(v):
                a.axhline(v, color="0.35", ls="--", lw=0.8, label=txt)
        a.set_ylabel(lab)
        a.legend(fontsize="x-small", loc="best")
        a.grid(alpha=0.3)
    if margins:
        a = ax[len(panels)]
        for lab, tm, m in margins:
            a.plot(np.asarray(tm, dtype=float), np.asarray(m, dtype=float), lw=1, label=lab)
        a.axhline(0.0, color="C3", lw=0.8, ls="--", label="margin 0 (active)")
        a.set_ylabel("margin")
        a.set_title("path constraints: min(value - lo, hi - value), >= 0 satisfied", fontsize="medium", loc="left")
        a.legend(fontsize="x-small", loc="best")
        a.grid(alpha=0.3)
    ax[0].set_title(f"{getattr(sol, 'transcription', '')}, N = {tr.steps}, cost {getattr(sol, 'cost', np.nan):.6g}, "
                    f"{getattr(sol, 'status', '')}", fontsize="medium", loc="left")
    ax[-1].set_xlabel("t")
    return fig

