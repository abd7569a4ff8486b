"""Animations of results: a planar mechanism drawn from points that are functions of q
(:func:`animate`) and a rigid body's frame in 3-D from its rotation matrices
(:func:`animate_rigid_body`), as ``matplotlib.animation.FuncAnimation``.

A foot module (beside ``_plots``): it reads trajectories by duck typing (``t``, ``states``,
``params``, ``invariants``) and imports nothing of the project but ``_plots``. Every point of every
frame is computed once, before the animation exists (a user's function of q called once per frame,
or sympy expressions translated once by ``sympy.lambdify`` to numpy and evaluated on all frames
at once); the per-frame function only hands arrays to the artists.

The animation plays inline in a notebook (``IPython.display.HTML(anim.to_jshtml())``) and saves
with any installed matplotlib writer (``anim.save("motion.gif", writer="pillow")``, mp4 with
ffmpeg). Its figure is a ``matplotlib.figure.Figure`` outside pyplot unless ``ax`` is given, so a
notebook shows the animation, not a stray still of its first frame. Each returned animation
carries ``anim.steps`` (the trajectory index of each frame), ``anim.positions`` (the drawn
points of each frame) and ``anim.update_frame(i)`` (draws frame i; what the animation calls).
"""
from __future__ import annotations

from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from ._plots import PLOT_EXTRA

__all__ = ["animate", "animate_rigid_body", "frame_steps", "mechanism_points", "rotations", "Animation"]


class Animation(Protocol):
    """What :func:`animate` and :func:`animate_rigid_body` return: a
    ``matplotlib.animation.FuncAnimation`` that also keeps what it draws."""

    #: the trajectory index of each frame
    steps: np.ndarray
    #: the drawn points per frame, (frames, points, 2) or (frames, points, 3)
    positions: np.ndarray
    #: the artists the frames update
    lines: list

    def update_frame(self, i: int) -> Any:
        """Draw frame ``i``."""

    def save(self, filename: str, *args: Any, **kwargs: Any) -> None:
        """``FuncAnimation.save`` (e.g. ``writer="pillow"`` for a gif)."""

    def to_jshtml(self, *args: Any, **kwargs: Any) -> str:
        """``FuncAnimation.to_jshtml``: HTML and JavaScript that play it in a notebook."""


def _animation_modules(what: str):
    try:
        from matplotlib.animation import FuncAnimation
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise ImportError(f"{what} needs matplotlib, which is not installed: {PLOT_EXTRA}") from err

    def new_figure(**kw):
        """A figure outside pyplot (no stray still in a notebook) that renders with Agg."""
        fig = Figure(**kw)
        FigureCanvasAgg(fig)
        return fig

    return FuncAnimation, new_figure


def frame_steps(n_states: int, frames: int | None) -> np.ndarray:
    """Indices of the stored states shown as frames: ``frames`` of them evenly spread from the
    first to the last (all when ``frames`` is None or larger)."""
    if frames is None or frames >= n_states:
        return np.arange(n_states)
    if int(frames) < 2:
        raise ValueError(f"frames must be at least 2, got {frames!r}")
    return np.unique(np.linspace(0, n_states - 1, int(frames)).round().astype(int))


def _param_values(traj, params: Mapping | None) -> dict[str, float]:
    """Parameter values by name: the trajectory's, overridden by ``params`` (keys symbols or names)."""
    out = {str(k): float(np.ravel(v)[0]) for k, v in (getattr(traj, "params", None) or {}).items()}
    out |= {str(k): float(v) for k, v in (params or {}).items()}
    return out


def _is_example(obj) -> bool:
    return hasattr(obj, "model") and hasattr(obj, "points")


def _lambdify_points(points, symbols: Sequence, values: Mapping[str, float], what: str) -> Callable:
    """A numpy function of the columns of symbols -> (len(points), dim, ...) from sympy points."""
    import sympy as sp

    exprs = [sp.sympify(c) for p in points for c in p]
    free = set().union(*(e.free_symbols for e in exprs)) if exprs else set()
    names = {str(s) for s in symbols}
    missing = sorted(str(s) for s in free if str(s) not in names and str(s) not in values)
    if missing:
        raise ValueError(f"{what} use symbols {missing} that are neither coordinates {sorted(names)} nor "
                         f"parameters with a value; pass params={{...}}")
    subs = {s: values[str(s)] for s in free if str(s) not in names}
    exprs = [e.xreplace(subs) for e in exprs]
    f = sp.lambdify(list(symbols), exprs, modules="numpy")
    dim = len(points[0])

    def evaluate(*cols):
        n = len(cols[0]) if cols else 1
        vals = [np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in f(*cols)]
        return np.stack(vals, axis=1).reshape(n, len(points), dim)

    return evaluate


def mechanism_points(traj, points, *, coordinates: Sequence | None = None, block: str = "q",
                     params: Mapping | None = None, steps: np.ndarray | None = None) -> np.ndarray:
    """The points to draw at the given steps, shape (len(steps), n_points, dim).

    Parameters
    ----------
    traj : Trajectory
    points : callable, sequence of sympy pairs, or an Example with ``points``
        A function ``points(q) -> [(x, y), ...]`` of one state of block ``block``; or (x, y)
        expressions of the ``coordinates`` symbols and the model's parameters (translated once to
        numpy, values from ``traj.params`` and ``params``); or a ``derive.models`` Example, whose
        ``points`` are expressions of ``example.model.q``.
    coordinates : sequence of sympy symbols, optional
        The symbols of the block's columns (default: the Example's ``model.q``).
    block : str
        The state block the points depend on (default ``q``).
    params : mapping, optional
        Parameter values (symbols or names as keys) over those stored in the trajectory.
    steps : ndarray of int, optional
        Indices of the stored states (default all).
    """
    Q = np.asarray(traj.states[block], dtype=float)
    steps = np.arange(len(Q)) if steps is None else np.asarray(steps, dtype=int)
    if _is_example(points):
        if points.points is None:
            raise ValueError(f"the example {getattr(points.model, 'name', '')!r} has no points to draw; pass "
                             "points=lambda q: [(x0, y0), (x1, y1), ...]")
        coordinates = points.model.q if coordinates is None else coordinates
        points = points.points
    if callable(points):
        out = np.array([np.asarray(points(Q[k]), dtype=float) for k in steps])
        if out.ndim != 3:
            raise ValueError(f"points(q) must return a sequence of points of equal length, got shape {out.shape[1:]}")
        return out
    points = tuple(tuple(p) for p in points)
    if not points or len({len(p) for p in points}) != 1:
        raise ValueError("points must be a non-empty sequence of (x, y) expressions")
    if coordinates is None:
        raise ValueError("sympy points need coordinates=(the symbols of the block's columns), e.g. model.q")
    if len(coordinates) != Q.shape[1]:
        raise ValueError(f"{len(coordinates)} coordinates for block {block!r} of {Q.shape[1]} columns")
    f = _lambdify_points(points, coordinates, _param_values(traj, params), "the points")
    return f(*Q[steps].T)


def _interval(traj, steps: np.ndarray, interval: float | None) -> float:
    if interval is not None:
        return float(interval)
    t = np.asarray(traj.t, dtype=float)
    t = t if t.ndim == 1 else t[0]
    if len(steps) < 2 or len(t) <= steps[-1]:
        return 50.0
    return float(np.clip(1000.0 * (t[steps[-1]] - t[steps[0]]) / (len(steps) - 1), 20.0, 200.0))   # real time, clipped


def _times(traj, steps: np.ndarray) -> np.ndarray:
    t = np.asarray(traj.t, dtype=float)
    t = t if t.ndim == 1 else t[0]
    return t[np.minimum(steps, len(t) - 1)]


def animate(traj, points=None, *, coordinates: Sequence | None = None, block: str = "q",
            params: Mapping | None = None, frames: int | None = 60, interval: float | None = None,
            trace: int | None = None, ax=None, figsize: tuple[float, float] | None = None, dpi: float = 72,
            limits: tuple[tuple[float, float], tuple[float, float]] | None = None, title: str | None = None) -> Animation:
    """Animate a planar mechanism: points that are functions of q, joined in order.

    Parameters
    ----------
    traj : Trajectory
        A run (or ``OptimalControlSolution``: its ``trajectory`` is used).
    points : callable, sequence of sympy pairs, or an Example
        ``lambda q: [(0, 0), (x1, y1), (x2, y2)]`` (numpy on one state of ``block``); or (x, y)
        pairs of sympy expressions in ``coordinates`` and the model's parameters; or a
        ``derive.models`` Example with ``points`` (pendulum chains, cart-pole, Chaplygin sled).
        An Example of a model on SO(3) animates its body frame (:func:`animate_rigid_body`).
    coordinates : sequence of sympy symbols, optional
        The symbols of the block's columns, for sympy points (default: the Example's ``model.q``).
    block : str
        The state block the points depend on.
    params : mapping, optional
        Parameter values over those of ``traj.params`` (for sympy points).
    frames : int or None
        How many stored states are shown, evenly spread (None: every one).
    interval : float, optional
        Milliseconds between frames (default: real time, clipped to 20-200 ms).
    trace : int, optional
        Index of a point whose path up to the current frame is drawn (e.g. a sled's contact point).
    ax : matplotlib Axes, optional
        Draw into these axes (and their figure); default a new figure of ``figsize`` (default 4
        inches wide, as high as the drawing's aspect asks) and ``dpi``.
    limits : ((xmin, xmax), (ymin, ymax)), optional
        Default: every point of every frame, with a margin, at equal aspect.
    title : str, optional

    Returns
    -------
    matplotlib.animation.FuncAnimation
        Show it with ``IPython.display.HTML(anim.to_jshtml())``; save with
        ``anim.save("motion.gif", writer="pillow")``.
    """
    FuncAnimation, Figure = _animation_modules("animate")
    traj = getattr(traj, "trajectory", traj)
    if points is None:
        raise TypeError("animate needs points: a function of q, sympy (x, y) expressions, or a derive.models Example")
    if _is_example(points) and points.points is not None and len(points.points[0]) == 3:
        return animate_rigid_body(traj, body_points=points.points, params=params, frames=frames, interval=interval,
                                  ax=ax, figsize=figsize or (4.5, 4.5), dpi=dpi, title=title)
    steps = frame_steps(len(traj.states[block]), frames)
    P = mechanism_points(traj, points, coordinates=coordinates, block=block, params=params, steps=steps)
    if P.shape[2] != 2:
        raise ValueError(f"animate draws planar points (x, y), got {P.shape[2]} coordinates per point; for a "
                         "rigid body on SO(3) use animate_rigid_body")
    if limits is None:
        lo, hi = np.nanmin(P, axis=(0, 1)), np.nanmax(P, axis=(0, 1))
        pad = 0.08 * max(float(np.max(hi - lo)), 1e-9)
        limits = ((lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad))
    if ax is None:
        if figsize is None:
            aspect = (limits[1][1] - limits[1][0]) / (limits[0][1] - limits[0][0])
            figsize = (4.0, float(np.clip(4.0 * aspect, 1.6, 5.0)) + 0.5)
        fig = Figure(figsize=figsize, dpi=dpi)
        fig.subplots_adjust(left=0.13, right=0.97, bottom=0.1, top=0.9 if title else 0.97)
        ax = fig.add_subplot()
    fig = ax.figure
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize="medium")
    (path,) = ax.plot([], [], "-", color="C1", lw=0.8, alpha=0.7) if trace is not None else (None,)
    (body,) = ax.plot([], [], "o-", color="C0", lw=2, ms=5, mfc="white")
    clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize="small")
    times = _times(traj, steps)

    def update(i: int):
        body.set_data(P[i, :, 0], P[i, :, 1])
        clock.set_text(f"t = {times[i]:.2f}")
        if path is not None:
            path.set_data(P[:i + 1, trace, 0], P[:i + 1, trace, 1])
            return body, path, clock
        return body, clock

    anim = FuncAnimation(fig, update, frames=len(steps), interval=_interval(traj, steps, interval), blit=False)
    anim.steps, anim.positions, anim.update_frame, anim.lines = steps, P, update, [body]
    return anim


def rotations(traj, block: str = "g") -> np.ndarray:
    """The rotation matrices R_k (n, 3, 3) stored row-major in a state block of 9 columns."""
    G = np.asarray(traj.states[block], dtype=float)
    if G.shape[1] == 9:
        return G.reshape(-1, 3, 3)
    if G.shape[1] == 16:   # SE(3): the rotation is the upper-left block
        return G.reshape(-1, 4, 4)[:, :3, :3]
    raise ValueError(f"state block {block!r} has {G.shape[1]} columns; a rotation on SO(3) has 9 (row-major)")


def animate_rigid_body(traj, *, block: str = "g", body_points=None, position=None, params: Mapping | None = None,
                       frames: int | None = 60, interval: float | None = None, axis_length: float = 1.0,
                       trace: bool = True, ax=None, figsize: tuple[float, float] = (4.5, 4.5), dpi: float = 72,
                       title: str | None = None) -> Animation:
    """Animate a rigid body's frame in 3-D: its body axes R_k e_1, R_k e_2, R_k e_3 (red, green,
    blue) and, optionally, points of the body rotated with it.

    Parameters
    ----------
    traj : Trajectory
        A run of a model on SO(3) (or SE(3)); ``block`` holds g_k row-major (body to space).
    block : str
        The state block of the group element (default ``g``).
    body_points : sequence of (x, y, z), optional
        Points of the body in its own frame, joined in order (numbers, or sympy expressions of the
        parameters, e.g. a heavy top's fixed point and centre of mass ``((0, 0, 0), (c1, c2, c3))``).
    position : str or array (n, 3), optional
        Where the body's origin is in space at each step: a state block or an invariant (e.g. an
        underwater vehicle's ``"position"``), or an array; default the origin.
    params : mapping, optional
        Parameter values for sympy body points, over those of ``traj.params``.
    frames, interval : see :func:`animate`
    axis_length : float
        Length of the drawn body axes.
    trace : bool
        Draw the path of the last body point (with ``body_points``).
    ax : a 3-D matplotlib Axes, optional
    figsize, dpi, title : optional

    Returns
    -------
    matplotlib.animation.FuncAnimation
    """
    FuncAnimation, Figure = _animation_modules("animate_rigid_body")
    traj = getattr(traj, "trajectory", traj)
    R_all = rotations(traj, block)
    steps = frame_steps(len(R_all), frames)
    R = R_all[steps]
    if position is None:
        origin = np.zeros((len(steps), 3))
    else:
        X = position if not isinstance(position, str) else (
            traj.states[position] if position in traj.states else traj.invariants[position])
        X = np.asarray(X, dtype=float)
        origin = X[np.minimum(steps, len(X) - 1)]
    axes_ends = origin[:, None, :] + axis_length * np.transpose(R, (0, 2, 1))   # (F, 3 axes, 3): column i of R
    B = None
    if body_points is not None:
        f = _lambdify_points(tuple(tuple(p) for p in body_points), (), _param_values(traj, params), "body_points")
        b = f()[0]                                              # (n_points, 3) in the body frame
        B = origin[:, None, :] + np.einsum("fij,pj->fpi", R, b)
    if ax is None:
        fig = Figure(figsize=figsize, dpi=dpi)
        fig.subplots_adjust(left=0.02, right=0.95, bottom=0.06, top=0.9 if title else 0.97)
        ax = fig.add_subplot(projection="3d")
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):   # white panes: a clean picture and small frames
            axis.set_pane_color((1.0, 1.0, 1.0, 0.0))
    fig = ax.figure
    every = [origin[:, None, :], axes_ends] + ([B] if B is not None else [])
    allp = np.concatenate(every, axis=1).reshape(-1, 3)
    centre = (np.nanmax(allp, axis=0) + np.nanmin(allp, axis=0)) / 2
    half = 0.55 * max(float(np.max(np.nanmax(allp, axis=0) - np.nanmin(allp, axis=0))), 1e-9)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    if title:
        ax.set_title(title, fontsize="medium")
    frame_lines = [ax.plot([], [], [], color=c, lw=2.5, label=f"body axis {i + 1}")[0]
                   for i, c in enumerate(("tab:red", "tab:green", "tab:blue"))]
    body = ax.plot([], [], [], "o-", color="0.2", lw=2, ms=4)[0] if B is not None else None
    path = ax.plot([], [], [], "-", color="C1", lw=0.8)[0] if B is not None and trace else None
    clock = ax.text2D(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize="small")
    ax.legend(loc="upper right", fontsize="x-small")
    times = _times(traj, steps)

    def update(i: int):
        for j, line in enumerate(frame_lines):
            seg = np.stack([origin[i], axes_ends[i, j]])
            line.set_data_3d(seg[:, 0], seg[:, 1], seg[:, 2])
        out = [*frame_lines, clock]
        if body is not None:
            body.set_data_3d(B[i, :, 0], B[i, :, 1], B[i, :, 2])
            out.append(body)
        if path is not None:
            path.set_data_3d(B[:i + 1, -1, 0], B[:i + 1, -1, 1], B[:i + 1, -1, 2])
            out.append(path)
        clock.set_text(f"t = {times[i]:.2f}")
        return out

    anim = FuncAnimation(fig, update, frames=len(steps), interval=_interval(traj, steps, interval), blit=False)
    anim.steps, anim.update_frame, anim.lines = steps, update, frame_lines + ([body] if body is not None else [])
    anim.positions = np.concatenate([origin[:, None, :], axes_ends] + ([B] if B is not None else []), axis=1)
    return anim
