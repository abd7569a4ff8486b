"""Linear RFDEs with arbitrary (incommensurate) point delays: Gauss collocation with tracked breaking points.

    x'(t) = A0 x(t) + sum_j A_j x(t - r_j) + f(t),   history in M^p,

for delays that are not multiples of one step (e.g. 1 and sqrt 2). The mesh is a uniform grid
of step h with every breaking point of order <= 6 inserted: the points xi + sum n_j r_j where
the solution or a derivative of order < 7 may jump (xi = 0, the history's jumps shifted to
t >= 0, the forcing's jumps; the order rises by one per delay). Inside each step the solution is
then smooth to order 7 and s-stage Gauss collocation has local error O(h^(2s+1)).

Delayed values x(t_k + c_i h_k - r_j) with argument t >= 0 come from a degree-5 Lagrange
interpolant of the mesh values x_m (order 2s = 6 each) on the 6 nearest mesh points of the same
smooth piece (between consecutive breaking points) that are already computed; arguments t < 0
read the history. With h <= min r_j / 2 every delayed argument lies before the current step, so
each step is one linear solve with a known right-hand side: order 6 at mesh points for s = 3
(the interpolation error O(h^6) enters the local error multiplied by h). Pieces with fewer than
6 mesh points use all they have (a lower degree there); give a smaller h to keep order 6.

The step loop runs in a model-independent C kernel (compiled once, cached); the per-step data
(matrices for each distinct step size, stencil indices and weights, history and forcing terms)
are prepared with numpy once per (model, history, h, T, parameter values) and memoised: a repeated
solve is the C loop and the wrapping of its output.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np
import sympy as sp

from dmech.derive._errors import no_strings
from dmech.derive._model import ModelError
from dmech.derive._rfde import History, LinearRFDE, breakpoints

from dmech.solvers._cache import BoundedCache
from dmech.solvers._checks import positive_int
from dmech.solvers._params import real_array
from dmech.solvers.native._codegen import build_library
from dmech.solvers.native._templates import render
from ._solver import RFDEError, bind_values, check_h_T, collocation, fill_history, numeric_history

__all__ = ["solve_rfde_general", "GeneralRFDESolution", "breaking_points"]

STENCIL = 6     # Lagrange nodes for delayed values (degree 5: order 6)
MAX_ORDER = 6   # breaking points tracked up to this derivative order

_KERNEL: BoundedCache = BoundedCache(1)   # the compiled kernel, by its C text


def _kernel():
    """The model-independent C step loop (template ``rfde_general_kernel.c``), compiled once."""
    source = render("rfde_general_kernel.c")
    return _KERNEL.get(source, lambda: _build_kernel(source))


def _build_kernel(source: str):
    xs = ca.SX.sym("x")
    lib = build_library([ca.Function("dmech_rfde_general_id", [xs], [xs])], "dmech_rfde_general",
                        extra_sources={"dmech_rfde_general_run.c": source},
                        manifest={"scheme": "Gauss collocation for linear RFDEs with arbitrary point delays",
                                  "reference": "docs/delay_equations.md"})
    f = lib.cdll.dmech_rfde_general_run
    f.restype = ctypes.c_longlong
    f.argtypes = [ctypes.c_longlong] * 5 + [ctypes.c_void_p] * 14
    f.library = lib   # keeps the library loaded as long as the function is cached
    return f


def breaking_points(model: LinearRFDE, history: History, T: float, values: Mapping) -> list[tuple[float, int]]:
    """(t, order) for t in [0, T): where x or its derivative of that order may jump (order <= 6).

    Sources: t = 0 (order 0 if the value at 0 differs from the history's limit, else 1), the history's
    jumps c < 0 reaching t = c + r_j (order 1), the forcing's jumps (order 1); each delay shifts a
    point by r_j and raises its order by one.
    """
    no_strings(list(dict(values).values()), "breaking_points values")   # .subs would run a string as code
    rs = [float(r.subs(values)) for r, _ in model.delays]
    th = history.theta
    rmax = max(rs)
    last = history.pieces(sp.nsimplify(rmax))[-1][2].subs(values)          # the L^p part's last smooth piece
    lim0 = np.array(last.subs(th, 0).evalf(), dtype=float).reshape(-1)     # its limit at 0-
    v0 = np.array(history.value0.subs(values).evalf(), dtype=float).reshape(-1)
    start = {0.0: 0 if np.any(np.abs(lim0 - v0) > 0) else 1}
    for c in history.breakpoints():
        if c.is_number and -rmax < float(c) < 0:
            for r in rs:
                if float(c) + r >= 0:
                    start[float(c) + r] = min(start.get(float(c) + r, 9), 1)
    for e in model.forcing.subs(values):
        for c in breakpoints(e, model.t):
            if c.is_number and 0 < float(c) < T:
                start[float(c)] = min(start.get(float(c), 9), 1)
    pts = dict(start)
    frontier = dict(start)
    while frontier:
        new = {}
        for p, o in frontier.items():
            if o >= MAX_ORDER:
                continue
            for r in rs:
                q = p + r
                if q < T and (q not in pts or pts[q] > o + 1):
                    new[round(q, 14)] = o + 1
        new = {q: o for q, o in new.items() if q not in pts or pts[q] > o}
        pts.update(new)
        frontier = new
    out: list[tuple[float, int]] = []
    for p, o in sorted(pts.items()):     # merge rounding duplicates (1 + sqrt 2 reached two ways)
        if p < T:
            if out and p - out[-1][0] <= 1e-12 * max(1.0, p):
                out[-1] = (out[-1][0], min(out[-1][1], o))
            else:
                out.append((p, o))
    return out


@dataclass
class GeneralRFDESolution:
    """Mild solution on a non-uniform mesh t (breaking points included), with the collocation polynomials.

    Attributes: ``t`` (N+1,), ``x`` (N+1, n) (order 6 at mesh points for s = 3), ``coef`` (N, s+1, n)
    with u(t_k + sigma h_k) = x_k + h_k sum_l beta_l(sigma) K_kl, ``breaks`` [(t, order)].
    """

    t: np.ndarray
    x: np.ndarray
    coef: np.ndarray
    breaks: list
    stages: int
    history: History | None = field(repr=False, default=None)
    values: dict = field(repr=False, default_factory=dict)
    r: float = 0.0
    history_functions: list | None = field(repr=False, default=None)

    def __post_init__(self):
        if self.history_functions is None and self.history is not None:
            self.history_functions = numeric_history(self.history, self.values, sp.nsimplify(self.r),
                                                        self.history.n)

    def __reduce__(self):  # the history's numpy functions are lambdified closures: rebuilt on load
        return (GeneralRFDESolution, (self.t, self.x, self.coef, self.breaks, self.stages, self.history,
                                      self.values, self.r, None))

    def __call__(self, tt) -> np.ndarray:
        """x at times tt (the history for t < 0; collocation polynomials inside the steps: order s + 1)."""
        tt = real_array(tt, "t")
        flat = tt.reshape(-1)
        n = self.x.shape[1]
        out = np.zeros((flat.size, n))
        if np.any(flat > self.t[-1] * (1 + 1e-12) + 1e-12):
            raise ValueError(f"t = {flat.max()} is beyond the computed range [0, {self.t[-1]}]")
        if np.any(~(flat >= -self.r)):   # before the history (returned 0), or NaN
            bad = flat[~(flat >= -self.r)][0]
            raise ValueError(f"t = {bad} is outside [-r, T] = [{-self.r}, {self.t[-1]}]: the history is defined "
                             "on [-r, 0] only")
        neg = fill_history(self.history_functions, flat, out)
        pos = ~neg
        if pos.any():
            k = np.clip(np.searchsorted(self.t, flat[pos], side="right") - 1, 0, len(self.coef) - 1)
            h = self.t[k + 1] - self.t[k]
            beta = collocation(self.stages).dense((flat[pos] - self.t[k]) / h)
            C = self.coef[k]
            out[pos] = C[:, 0] + h[:, None] * np.einsum("ml,mli->mi", beta, C[:, 1:])
        return out.reshape(tt.shape + (n,))


def _lagrange_weights(nodes: np.ndarray, valid: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Weights w_q with p(tau) = sum_q w_q y(nodes_q) for the interpolant on the valid nodes of each row."""
    M, Q = nodes.shape
    d = tau[:, None] - nodes                               # (M, Q)
    diff = nodes[:, :, None] - nodes[:, None, :]           # t_q - t_p
    eye = np.eye(Q, dtype=bool)[None]
    use = valid[:, None, :] & ~eye                         # factors p != q with p valid
    num = np.where(use, d[:, None, :], 1.0)
    den = np.where(use, diff, 1.0)
    w = np.prod(num / den, axis=2)
    return np.where(valid, w, 0.0)


def solve_rfde_general(model: LinearRFDE, history: History, T: float, h: float, params: Mapping | None = None, *,
                       stages: int = 3) -> GeneralRFDESolution:
    """Mild solution of a linear RFDE with arbitrary point delays (incommensurate allowed) on [0, T].

    Parameters
    ----------
    model : derive.LinearRFDE
        Point delays only (distributed kernels need :func:`solve_rfde` with an aligned mesh).
    history : derive.History
    T, h : float
        Final time and the base step; h <= min r_j / 2 (delayed arguments then lie in the past).
    params : dict
    stages : int
        Gauss stages s (order 2s at mesh points with exact delayed values; the degree-5 interpolation
        of delayed values caps the order at 6).

    Raises
    ------
    ModelError
        Distributed delays, h too large, bad parameters.
    """
    if not isinstance(model, LinearRFDE):
        raise TypeError(f"solve_rfde_general expects a derive.LinearRFDE, got {type(model).__name__}")
    stages = positive_int(stages, "stages")
    try:
        # parameter values with their types: True == 1 as a key, but a bool is refused as a value
        key = (model.content_key, history.content_key, h, T, type(h), type(T), stages,
               frozenset((getattr(k, "name", k), type(v), v) for k, v in (params or {}).items()))
        hash(key)
    except (TypeError, AttributeError):   # unhashable values, or not a History: no memo
        return _run(_prepare(model, history, T, h, params, stages))
    return _run(_PREP.get(key, lambda: _prepare(model, history, T, h, params, stages)))


_PREP: BoundedCache[dict] = BoundedCache(32)   # prepared solves, by content


def _prepare(model, history, T, h, params, stages) -> dict:
    """Everything but the step loop: mesh with breaking points, matrices, stencils, history/forcing terms."""
    model.check_history(history)
    values, _ = bind_values(model, params)
    problems = []
    if model.distributed:
        problems.append("distributed delays are not supported here; use solvers.solve_rfde with an aligned mesh")
    rs = [float(r.subs(values)) for r, _ in model.delays]
    try:
        h, _ = check_h_T(h, T, "solve_rfde_general")
    except ModelError as exc:
        problems += exc.problems
    else:
        T = float(T)
        if rs and h > min(rs) / 2:
            problems.append(f"h = {h} must be <= min r_j / 2 = {min(rs) / 2:.6g} so that every delayed value lies "
                            "in the computed past")
    if problems:
        raise ModelError("solve_rfde_general", problems)
    tab = collocation(stages)
    n, s, J = model.n, stages, len(model.delays)
    brk = breaking_points(model, history, float(T), values)
    grid = np.arange(0.0, T + h / 2, h)
    grid[-1] = max(grid[-1], T)
    t = np.unique(np.concatenate([grid, [p for p, _ in brk], [float(T)]]))
    t = t[t <= grid[-1]]
    keep = np.concatenate([[True], np.diff(t) > 1e-12 * max(1.0, T)])
    t = t[keep]
    N = t.size - 1
    hk = np.diff(t)
    # matrices per distinct step size
    A0 = np.array(model.A0.subs(values).evalf(), dtype=float)
    Aj = [np.array(A.subs(values).evalf(), dtype=float) for _, A in model.delays]
    hs, hidx = np.unique(np.round(hk, 15), return_inverse=True)
    G, B, Minv = [], [], []
    for hv in hs:
        Mi = np.linalg.inv(np.eye(s * n) - hv * np.kron(tab.A, A0))
        Minv.append(Mi)
        G.append(Mi @ np.kron(np.ones((s, 1)), A0))
        B.append([Mi @ np.kron(np.eye(s), A) for A in Aj])
    G, Minv = np.array(G), np.array(Minv)
    B = np.array(B).reshape(len(hs), J, s * n, s * n)
    # stage times, delayed arguments, stencils inside smooth pieces
    tau_stage = t[:-1, None] + tab.c[None, :] * hk[:, None]          # (N, s)
    segs = numeric_history(history, values, model.r(values), n)
    pieces = np.array(sorted({0.0} | {p for p, _ in brk}) + [np.inf])
    node_piece = np.searchsorted(pieces, t, side="right") - 1        # mesh node -> piece index
    first_node = np.searchsorted(node_piece, np.arange(pieces.size - 1), side="left")
    last_node = np.searchsorted(node_piece, np.arange(pieces.size - 1), side="right") - 1
    HF = np.zeros((N, s, n))
    fs = sp.lambdify(model.t, list(model.forcing.subs(values)), "numpy")
    ts = tau_stage.reshape(-1)
    HF += np.stack([np.broadcast_to(np.asarray(v, dtype=float), ts.shape) for v in fs(ts)], -1).reshape(N, s, n)
    base = np.full((N, J, s), -1, dtype=np.longlong)
    W = np.zeros((N, J, s, STENCIL))
    kk = np.repeat(np.arange(N), s)
    for j, r in enumerate(rs):
        arg = ts - r
        neg = arg < 0
        if neg.any():
            phi = np.zeros((neg.sum(), n))
            for a, b_, f in segs:
                sel = (arg[neg] >= a) & (arg[neg] < b_)
                if sel.any():
                    phi[sel] = f(arg[neg][sel])
            HF.reshape(-1, n)[neg] += phi @ Aj[j].T
        pos = ~neg
        if pos.any():
            a_ = arg[pos]
            pc = np.searchsorted(pieces, a_, side="right") - 1
            lo = first_node[pc]
            hi = np.minimum(last_node[pc], kk[pos])                    # only computed mesh values
            near = np.searchsorted(t, a_)
            start = np.clip(near - STENCIL // 2, lo, np.maximum(lo, hi - STENCIL + 1))
            q = np.arange(STENCIL)
            idx = start[:, None] + q[None, :]
            valid = idx <= hi[:, None]
            nodes = t[np.minimum(idx, t.size - 1)]
            w = _lagrange_weights(nodes, valid, a_)
            bj = base[:, j, :].reshape(-1)
            wj = W[:, j, :, :].reshape(-1, STENCIL)
            bj[pos], wj[pos] = start, w
            base[:, j, :] = bj.reshape(N, s)
            W[:, j, :, :] = wj.reshape(N, s, STENCIL)
    x0 = np.array(history.value0.subs(values).evalf(), dtype=float).reshape(-1)
    arrs = [np.ascontiguousarray(a) for a in (hk, hidx.astype(np.longlong), G, B, Minv, HF, base, W, tab.b, x0)]
    return {"model": model, "history": history, "values": values, "r": float(model.r(values)), "t": t, "N": N,
            "n": n, "s": s, "J": J, "arrays": arrs, "addr": [a.ctypes.data for a in arrs], "breaks": brk,
            "segs": segs, "stages": stages}


def _run(prep: dict) -> GeneralRFDESolution:
    """The C step loop on prepared data, and the wrapping of its output."""
    N, n, s, J = prep["N"], prep["n"], prep["s"], prep["J"]
    X = np.zeros((N + 1, n))
    K = np.zeros((N, s * n))
    work = np.zeros(s * n)
    fail = _kernel()(N, n, s, J, STENCIL, *prep["addr"], X.ctypes.data, K.ctypes.data, work.ctypes.data,
                     work.ctypes.data)
    if fail >= 0:
        raise RFDEError(f"{prep['model'].name}: non-finite values at step {fail} (t = {prep['t'][fail]:.6g})")
    coef = np.concatenate([X[:-1, None, :], K.reshape(N, s, n)], axis=1)
    return GeneralRFDESolution(prep["t"], X, coef, prep["breaks"], prep["stages"], prep["history"], prep["values"],
                               prep["r"], prep["segs"])
