"""The variation-of-constants formula for linear RFDEs, pointwise and in M^p.

Pointwise:  x(t) = x(t; phi, 0) + int_0^t X(t - s) f(s) ds  (X the fundamental matrix).
In M^p:     x_t = T(t) phi + int_0^t T(t - s) X_0 f(s) ds,  a Riemann integral in M^p, where
(T(tau) X_0 c)(theta) = X(tau + theta) c  (X = 0 before 0), so a Riemann sum is the M^p element
sum_q X(t - s_q + .) f(s_q) ds_q. Elements of M^p are stored on a composite Gauss grid of
[-r, 0) whose cells are the mesh steps (so the jumps of x_t fall on cell edges) and compared in
the M^p norm (|v(0)|^p + int_{-r}^0 |v(theta)|^p dtheta)^{1/p}.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
import sympy as sp

from dmech.derive._model import ModelError
from dmech.derive._rfde import History, LinearRFDE, breakpoints

from dmech.solvers._checks import finite_real, positive_int, positive_real, step_size
from dmech.solvers._params import real_array
from ._solver import FundamentalMatrix, RFDESolution, bind_values, compile_rfde

__all__ = ["MpElement", "MpGrid", "riemann_partition", "mp_grid", "segment", "forcing_function", "voc_pointwise", "voc_mp"]


class MpGrid(tuple):
    """Composite Gauss--Legendre grid of [-r, 0): unpacks as ``(theta, weights)``; also ``edges``, ``nodes``."""

    def __new__(cls, theta, weights, edges, nodes):
        obj = super().__new__(cls, (theta, weights))
        obj.edges, obj.nodes = np.asarray(edges, dtype=float), int(nodes)
        return obj

    def __getnewargs__(self):
        return (self[0], self[1], self.edges, self.nodes)


def _gauss_cells(edges: np.ndarray, nodes: int) -> MpGrid:
    z, w = np.polynomial.legendre.leggauss(nodes)
    lo, width = edges[:-1], np.diff(edges)
    theta = (lo[:, None] + width[:, None] * (z[None, :] + 1) / 2).reshape(-1)
    return MpGrid(theta, (width[:, None] * w[None, :] / 2).reshape(-1), edges, nodes)


def _merge_edges(*edge_sets, tol: float = 1e-13) -> np.ndarray:
    e = np.unique(np.concatenate(edge_sets))
    keep = np.concatenate([[True], np.diff(e) > tol * max(1.0, abs(e[0]))])
    keep[-1] = True
    e = e[keep]
    if len(e) > 2 and e[-1] - e[-2] <= tol * max(1.0, abs(e[0])):
        e = np.delete(e, -2)
    return e


@dataclass(frozen=True)
class MpElement:
    """An element (v(0), v on [-r, 0)) of M^p; the L^p part on a composite Gauss grid.

    The grid's cells are split at the element's known jumps (``edges``), so ``norm`` integrates a
    piecewise smooth v (e.g. the staircase of a Riemann sum) with Gauss accuracy on every piece,
    however fine the jumps are compared with the grid. ``function`` (theta -> values), when
    known, lets elements on different grids be subtracted: the difference is sampled on the
    union of both cell partitions.

    Attributes
    ----------
    value0 : ndarray (n,)
    theta, weights : ndarray (G,)
        Quadrature nodes and weights on [-r, 0).
    values : ndarray (G, n)
    edges : ndarray, optional
        Cell edges of the grid (v is smooth inside each cell).
    function : callable, optional
        theta (array) -> v(theta), shape (len(theta), n).
    """

    value0: np.ndarray
    theta: np.ndarray
    weights: np.ndarray
    values: np.ndarray
    edges: np.ndarray | None = None
    function: object = None
    nodes: int = 4

    def norm(self, p: float = 2.0) -> float:
        """The M^p norm (|v(0)|^p + int |v(theta)|^p dtheta)^(1/p), |.| Euclidean, p in [1, inf)."""
        if not (1 <= p < np.inf):
            raise ValueError(f"M^p needs p in [1, inf), got {p!r}")
        return float((np.linalg.norm(self.value0) ** p
                      + self.weights @ np.linalg.norm(self.values, axis=1) ** p) ** (1 / p))

    def _combine(self, other: "MpElement", sign: float) -> "MpElement":
        if self.theta.shape == other.theta.shape and np.allclose(self.theta, other.theta, rtol=0, atol=1e-14):
            f = (None if self.function is None or other.function is None
                 else _lincomb(self.function, other.function, sign))
            return MpElement(self.value0 + sign * other.value0, self.theta, self.weights,
                             self.values + sign * other.values, self.edges, f, self.nodes)
        if self.function is None or other.function is None or self.edges is None or other.edges is None:
            raise ValueError("M^p elements live on different grids; build both on the same mp_grid")
        grid = _gauss_cells(_merge_edges(self.edges, other.edges), max(self.nodes, other.nodes))
        f = _lincomb(self.function, other.function, sign)
        return MpElement(self.value0 + sign * other.value0, grid[0], grid[1], f(grid[0]), grid.edges, f, grid.nodes)

    def __sub__(self, other: "MpElement") -> "MpElement":
        return self._combine(other, -1.0)

    def __reduce__(self):  # pickles without ``function`` (a closure over a solution): the samples stay
        return (MpElement, (self.value0, self.theta, self.weights, self.values, self.edges, None, self.nodes))

    def __add__(self, other: "MpElement") -> "MpElement":
        return self._combine(other, 1.0)


def _lincomb(f, g, sign):
    return lambda th: f(th) + sign * g(th)


def mp_grid(r: float, h: float, nodes: int = 4) -> MpGrid:
    """Composite Gauss--Legendre nodes and weights on [-r, 0) with cells of width h (h | r)."""
    r = positive_real(float(r) if isinstance(r, sp.Basic) else r, "r")
    h, nodes = step_size(h), positive_int(nodes, "nodes")
    cells = int(round(r / h))
    if cells < 1 or abs(cells * h - r) > 1e-9 * r:
        raise ValueError(f"h = {h} must divide r = {r}")
    return _gauss_cells(-r + h * np.arange(cells + 1), nodes)


def segment(sol: RFDESolution, t: float, grid: tuple[np.ndarray, np.ndarray]) -> MpElement:
    """The solution's segment x_t as an element of M^p (value x(t), L^p part x(t + .))."""
    theta, w = grid
    f = lambda th: sol.segment(t, th)  # noqa: E731
    return MpElement(sol(np.array([t]))[0], theta, w, f(theta), getattr(grid, "edges", None), f,
                     getattr(grid, "nodes", 4))


def forcing_function(model: LinearRFDE, params: Mapping | None = None):
    """f(t) as a numpy function tt -> (len(tt), n)."""
    values, _ = bind_values(model, params)
    f = sp.lambdify(model.t, list(model.forcing.subs(values)), "numpy")

    def F(tt):
        tt = real_array(tt, "t")
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), tt.shape) for v in f(tt)], axis=-1)
    return F


def _check_mesh_time(t: float, h: float) -> int:
    try:
        t, h = finite_real(t, "t"), step_size(h)
    except ValueError as exc:
        raise ModelError("variation of constants", [str(exc)]) from None
    k = int(round(t / h))
    if k < 1 or abs(k * h - t) > 1e-9 * max(1.0, t):
        raise ModelError("variation of constants", [f"t = {t} must be a positive multiple of h = {h}, so that "
                                                   "the quadrature cells are mesh steps"])
    return k


def voc_pointwise(model: LinearRFDE, history: History, times, h: float, params: Mapping | None = None, *,
                  stages: int = 3, nodes: int = 6, X: FundamentalMatrix | None = None) -> np.ndarray:
    """x(t) = x(t; phi, 0) + int_0^t X(t - s) f(s) ds at mesh times, by composite Gauss quadrature.

    The integral is split at the mesh points (where X and f may have kinks or jumps) with
    ``nodes`` Gauss nodes per step; X and x(.; phi, 0) come from the compiled solver.

    Returns
    -------
    ndarray (len(times), n)
    """
    nodes = positive_int(nodes, "nodes")
    times = np.atleast_1d(real_array(times, "times"))
    T = float(times.max())
    solver = compile_rfde(model, stages)
    hom = solver.solve(history, T, h, params, forced=False)
    X = X or solver.fundamental_matrix(T, h, params)
    F = forcing_function(model, params)
    z, w = np.polynomial.legendre.leggauss(nodes)
    z, w = (z + 1) / 2, w / 2
    out = hom(times).copy()
    for i, t in enumerate(times):
        k = _check_mesh_time(t, h)
        s = ((np.arange(k)[:, None] + z[None, :]) * h).reshape(-1)  # nodes in (0, t)
        out[i] += h * np.einsum("q,qij,qj->i", np.tile(w, k), X(t - s), F(s))
    return out


def riemann_partition(model: LinearRFDE, t: float, partitions: int, params: Mapping | None = None,
                      align: bool = True) -> np.ndarray:
    """Edges of the Riemann partition of [0, t]: ``partitions`` cells, equal, or aligned with the forcing's jumps.

    With ``align`` the jumps of f in (0, t) (from its Piecewise/Heaviside conditions) are cell edges
    and each smooth piece gets cells in proportion to its length (at least one): the midpoint sum
    is then O(ds^2) in the value at 0; with a jump inside a cell it is only O(ds).
    """
    values, _ = bind_values(model, params)
    cuts = [0.0, float(t)]
    if align:
        cuts += [float(c) for e in model.forcing.subs(values) for c in breakpoints(e, model.t)
                 if c.is_number and 0 < float(c) < t]
    cuts = np.unique(cuts)
    lengths = np.diff(cuts)
    share = np.maximum(1, np.round(partitions * lengths / t).astype(int))
    while share.sum() > partitions and share.max() > 1:
        share[np.argmax(share)] -= 1
    while share.sum() < partitions:
        share[np.argmax(lengths / share)] += 1
    return np.concatenate([np.linspace(a, b, k + 1)[:-1] for a, b, k in zip(cuts[:-1], cuts[1:], share)] + [[t]])


def voc_mp(model: LinearRFDE, history: History, t: float, h: float, partitions: int,
           params: Mapping | None = None, *, grid: tuple[np.ndarray, np.ndarray] | None = None,
           stages: int = 3, X: FundamentalMatrix | None = None, hom: RFDESolution | None = None,
           align: bool = True) -> MpElement:
    """x_t = T(t) phi + int_0^t T(t - s) X_0 f(s) ds, the integral as a midpoint Riemann sum in M^p.

    The Riemann sum sum_q X(t - s_q + theta) f(s_q) ds_q jumps at every theta = s_q - t (X jumps
    at 0): a staircase. The returned element's cells are split there, so its norm is exact up to
    the Gauss accuracy on smooth pieces even when the Riemann cells are finer than ``grid``.

    Parameters
    ----------
    t : float
        A mesh time (multiple of h).
    partitions : int
        Number of Riemann cells on [0, t]; tags at the midpoints.
    grid : MpGrid, optional
        Quadrature grid of [-r, 0) for the L^p part (default :func:`mp_grid` (r, h)).
    align : bool
        Put the forcing's jumps on cell edges (:func:`riemann_partition`); False: equal cells.

    Returns
    -------
    MpElement
    """
    partitions = positive_int(partitions, "partitions")
    _check_mesh_time(t, h)
    solver = compile_rfde(model, stages)
    values, _ = bind_values(model, params)
    r = float(model.r(values))
    grid = grid or mp_grid(r, h)
    edges0 = getattr(grid, "edges", None)
    if edges0 is None:
        raise ValueError("grid must come from solvers.mp_grid (its cell edges are needed to split the cells "
                         "at the Riemann sum's jumps)")
    hom = hom or solver.solve(history, t, h, params, forced=False)
    X = X or solver.fundamental_matrix(t, h, params)
    F = forcing_function(model, params)
    cuts = riemann_partition(model, t, int(partitions), params, align)
    s = (cuts[:-1] + cuts[1:]) / 2
    fs = F(s) * np.diff(cuts)[:, None]  # (Q, n)
    jumps = s - t
    edges = _merge_edges(edges0, jumps[(jumps > -r) & (jumps < 0)])
    base = segment(hom, t, grid)

    def riemann(args):
        acc = np.zeros((args.size, model.n))
        for lo in range(0, s.size, 256):  # chunks bound the memory of X(t - s + theta)
            sl = slice(lo, lo + 256)
            acc += np.einsum("gqij,qj->gi", X(t - s[None, sl] + args[:, None]), fs[sl])
        return acc

    def v(theta):
        return hom.segment(t, theta) + riemann(np.asarray(theta, dtype=float))

    fine = _gauss_cells(edges, grid.nodes)
    return MpElement(base.value0 + riemann(np.zeros(1))[0], fine[0], fine[1], v(fine[0]), fine.edges, v, fine.nodes)
