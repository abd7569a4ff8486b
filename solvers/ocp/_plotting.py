"""What :meth:`OptimalControlSolution.plot` draws besides the trajectory: the problem's bounds by
block and component, and the margins of its path constraints evaluated as the transcription
evaluates them (a waist transcription on each step at the midpoint states with velocities as
finite differences; the Galerkin DMOC at its quadrature nodes, ``sol.nodes``).

Everything is read from the solution's ``recipe`` (the problem's class, system and arguments).
The figure itself is :func:`dmech.solvers._plots.plot_solution`.
"""
from __future__ import annotations

import warnings
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from dmech.solvers._plots import plot_solution, require_matplotlib

from ._spec import bounds_pair, velocity_pairs, waist_structure

__all__ = ["solution_bounds", "path_margins", "plot_optimal_control"]


def _symbol_places(system) -> dict:
    """sympy symbol -> (trajectory block, component) for what the solution stores."""
    places = {}
    if hasattr(system, "state") and hasattr(system, "unknowns"):        # DiscreteEquations
        for blocks in (system.state, system.unknowns, system.inputs):
            for name, syms in blocks:
                places |= {s: (name, i) for i, s in enumerate(syms)}
    else:                                                              # a Model (Galerkin DMOC)
        places |= {s: ("q", i) for i, s in enumerate(system.q)}
        places |= {s: ("u", i) for i, s in enumerate(getattr(system, "inputs", ()) or ())}
    return places


def _recipe(sol):
    if sol.recipe is None:
        return None, {}
    _, system, args = sol.recipe
    return system, args


def solution_bounds(sol) -> tuple[dict, list]:
    """The bounds of ``sol``'s problem on stored components, {(block, i): (lo, hi)}, and the
    others (e.g. on velocities) as path constraints [(expr, lo, hi)]."""
    system, args = _recipe(sol)
    if system is None:
        return {}, []
    places = _symbol_places(system)
    on_blocks, other = {}, []
    for sym, pair in dict(args.get("bounds") or {}).items():
        lo, hi = bounds_pair(sym, pair)
        if sym in places:
            on_blocks[places[sym]] = (lo, hi)
        else:
            other.append((sp.sympify(sym), lo, hi))
    return on_blocks, other


def _margin(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.minimum(values - lo, hi - values)


def path_margins(sol) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, t, min(value - lo, hi - value)) of every path constraint of ``sol``'s problem
    (velocity bounds included), where the transcription imposes it."""
    system, args = _recipe(sol)
    if system is None:
        return []
    path = [(sp.sympify(c[0]), *bounds_pair(f"path_constraints[{i}]", (c[1], c[2])))
            for i, c in enumerate(args.get("path_constraints") or ())]
    path += solution_bounds(sol)[1]
    if not path:
        return []
    tr = sol.trajectory
    pv = {str(k): float(v) for k, v in tr.params.items()}
    if hasattr(system, "state") and hasattr(system, "unknowns") and not sol.nodes:
        env, t = _waist_env(system, tr)
    else:
        env, t = _node_env(system, sol)
    by_name = {str(s): s for s in env}
    out = []
    for expr, lo, hi in path:
        e = expr.xreplace({f: pv[str(f)] for f in expr.free_symbols if str(f) in pv and str(f) not in by_name})
        free = sorted(e.free_symbols, key=str)
        if any(str(f) not in by_name for f in free):
            warnings.warn(f"path constraint {expr} not drawn: its symbols {free} are not all known at the steps",
                          stacklevel=3)
            continue
        f = sp.lambdify(free, e, modules="numpy")
        val = np.broadcast_to(np.asarray(f(*(env[by_name[str(s)]] for s in free)), dtype=float), t.shape)
        out.append((f"{lo:g} <= {expr} <= {hi:g}", t, _margin(val, lo, hi)))
    return out


def _waist_env(eqs, tr) -> tuple[dict, np.ndarray]:
    """The bindings of a waist transcription's step (its ``step_env``), evaluated on the solution."""
    X = np.concatenate([np.asarray(tr.states[n], dtype=float) for n, _ in eqs.state], axis=1)
    mid = (X[:-1] + X[1:]) / 2
    env = {s: mid[:, i] for i, s in enumerate(eqs.state.flat())}
    for blocks, stored in ((eqs.unknowns, tr.unknowns), (eqs.inputs, tr.inputs)):
        for name, syms in blocks:
            env |= {s: np.asarray(stored[name], dtype=float)[:, i] for i, s in enumerate(syms)}
    env[eqs.h] = np.full(len(mid), float(tr.h))
    st = eqs.state.flat()
    for vsym, (qsym, _) in velocity_pairs(eqs, waist_structure(eqs)).items():
        i = st.index(qsym)
        env[vsym] = (X[1:, i] - X[:-1, i]) / tr.h
    t = np.asarray(tr.t, dtype=float)
    tm = (t[:-1] + t[1:]) / 2
    if eqs.time is not None:
        env[eqs.time] = tm
    return env, tm


def _node_env(model, sol) -> tuple[dict, np.ndarray]:
    """The Galerkin DMOC's bindings at its quadrature nodes (positions, velocities, inputs, time)."""
    nd = sol.nodes
    env = {s: np.asarray(nd["q"])[..., i].ravel() for i, s in enumerate(model.q)}
    env |= {s: np.asarray(nd["v"])[..., i].ravel() for i, s in enumerate(model.v)}
    env |= {s: np.asarray(nd["u"])[..., i].ravel() for i, s in enumerate(getattr(model, "inputs", ()) or ())}
    t = np.asarray(nd["t"], dtype=float).ravel()
    if getattr(model, "time", None) is not None:
        env[model.time] = t
    order = np.argsort(t, kind="stable")
    return {k: v[order] for k, v in env.items()}, t[order]


def plot_optimal_control(sol, *, blocks: Sequence[str] | None = None, labels: Mapping | None = None,
                         fig=None, axes=None):
    """The figure of :meth:`OptimalControlSolution.plot` (see there)."""
    require_matplotlib("OptimalControlSolution.plot")
    bounds, _ = solution_bounds(sol)
    names: dict = {}
    system, _ = _recipe(sol)
    if system is not None:   # component names from the problem's symbols
        for sym, (block, i) in _symbol_places(system).items():
            names.setdefault(block, {})[i] = str(sym)
    names = {b: [d[i] for i in range(len(d))] for b, d in names.items() if sorted(d) == list(range(len(d)))}
    return plot_solution(sol, bounds=bounds, margins=path_margins(sol), blocks=blocks, labels=names | dict(labels or {}),
                         fig=fig, axes=axes)
