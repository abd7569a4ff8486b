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

from derive._model import ModelError
from derive._rfde import History, LinearRFDE

from ._rfde import FundamentalMatrix, RFDESolution, _bind, compile_rfde

__all__ = ["MpElement", "mp_grid", "segment", "forcing_function", "voc_pointwise", "voc_mp"]


@dataclass(frozen=True)
class MpElement:
    """An element (v(0), v on [-r, 0)) of M^p, the L^p part sampled on a quadrature grid.

    Attributes
    ----------
    value0 : ndarray (n,)
    theta, weights : ndarray (G,)
        Quadrature nodes and weights on [-r, 0).
    values : ndarray (G, n)
    """

    value0: np.ndarray
    theta: np.ndarray
    weights: np.ndarray
    values: np.ndarray

    def norm(self, p: float = 2.0) -> float:
        """The M^p norm (|v(0)|^p + int |v(theta)|^p dtheta)^(1/p), |.| Euclidean, p in [1, inf)."""
        if not (1 <= p < np.inf):
            raise ValueError(f"M^p needs p in [1, inf), got {p!r}")
        return float((np.linalg.norm(self.value0) ** p
                      + self.weights @ np.linalg.norm(self.values, axis=1) ** p) ** (1 / p))

    def __sub__(self, other: "MpElement") -> "MpElement":
        if self.theta.shape != other.theta.shape or not np.allclose(self.theta, other.theta, rtol=0, atol=1e-14):
            raise ValueError("M^p elements live on different grids; build both on the same mp_grid")
        return MpElement(self.value0 - other.value0, self.theta, self.weights, self.values - other.values)

    def __add__(self, other: "MpElement") -> "MpElement":
        return MpElement(self.value0 + other.value0, self.theta, self.weights, self.values + other.values)


def mp_grid(r: float, h: float, nodes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss--Legendre nodes and weights on [-r, 0) with cells of width h (h | r)."""
    cells = int(round(r / h))
    if cells < 1 or abs(cells * h - r) > 1e-9 * r:
        raise ValueError(f"h = {h} must divide r = {r}")
    z, w = np.polynomial.legendre.leggauss(nodes)
    left = -r + h * np.arange(cells)
    theta = (left[:, None] + h * (z[None, :] + 1) / 2).reshape(-1)
    return theta, np.tile(w * h / 2, cells)


def segment(sol: RFDESolution, t: float, grid: tuple[np.ndarray, np.ndarray]) -> MpElement:
    """The solution's segment x_t as an element of M^p (value x(t), L^p part x(t + .))."""
    theta, w = grid
    return MpElement(sol(np.array([t]))[0], theta, w, sol.segment(t, theta))


def forcing_function(model: LinearRFDE, params: Mapping | None = None):
    """f(t) as a numpy function tt -> (len(tt), n)."""
    values, _ = _bind(model, params)
    f = sp.lambdify(model.t, list(model.forcing.subs(values)), "numpy")

    def F(tt):
        tt = np.asarray(tt, dtype=float)
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), tt.shape) for v in f(tt)], axis=-1)
    return F


def _check_mesh_time(t: float, h: float) -> int:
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
    times = np.atleast_1d(np.asarray(times, dtype=float))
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


def voc_mp(model: LinearRFDE, history: History, t: float, h: float, partitions: int,
           params: Mapping | None = None, *, grid: tuple[np.ndarray, np.ndarray] | None = None,
           stages: int = 3, X: FundamentalMatrix | None = None, hom: RFDESolution | None = None) -> MpElement:
    """x_t = T(t) phi + int_0^t T(t - s) X_0 f(s) ds, the integral as a midpoint Riemann sum in M^p.

    Parameters
    ----------
    t : float
        A mesh time (multiple of h).
    partitions : int
        Number of equal Riemann cells on [0, t]; tags at the midpoints.
    grid : (theta, weights), optional
        Quadrature grid of [-r, 0) for the L^p part (default :func:`mp_grid` (r, h)).

    Returns
    -------
    MpElement
    """
    if not (isinstance(partitions, (int, np.integer)) and partitions >= 1):
        raise ValueError(f"partitions must be a positive integer, got {partitions!r}")
    _check_mesh_time(t, h)
    solver = compile_rfde(model, stages)
    values, _ = _bind(model, params)
    r = float(model.r(values))
    grid = grid or mp_grid(r, h)
    theta, wts = grid
    hom = hom or solver.solve(history, t, h, params, forced=False)
    X = X or solver.fundamental_matrix(t, h, params)
    F = forcing_function(model, params)
    ds = t / partitions
    s = (np.arange(partitions) + 0.5) * ds
    fs = F(s) * ds  # (Q, n)
    args = np.concatenate([[0.0], theta])  # theta = 0 first, then the L^p grid
    acc = np.zeros((args.size, model.n))
    for lo in range(0, partitions, 256):  # chunks bound the memory of X(t - s + theta)
        sl = slice(lo, min(lo + 256, partitions))
        acc += np.einsum("gqij,qj->gi", X(t - s[None, sl] + args[:, None]), fs[sl])
    base = segment(hom, t, grid)
    return MpElement(base.value0 + acc[0], theta, wts, base.values + acc[1:])
