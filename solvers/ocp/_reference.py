"""An independent continuous-time reference: Gauss–Legendre direct collocation of an ODE you write.

A DMOC cost converges to the continuous optimum, which is not known in closed form for most
problems. :func:`collocation_reference` computes it from a *different* discretisation of the
*continuous* problem: the user writes the ODE x' = f(x, u) by hand (not derived by dmech), and
it is collocated at the Gauss–Legendre points of degree d with the controls free at every
collocation point and the cost by the same Gauss quadrature (a collocation method of order 2d
for the states at the mesh nodes and for the cost). Comparing a DMOC cost with it checks the
derivation and the transcription at the same time.

The NLP is built directly in CasADi SX from one interval's Function mapped over the mesh (seconds
to build even at degree 6), and solved with Ipopt.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from dmech.solvers._checks import positive_int, positive_real, step_count
from ._result import OptimizationError

__all__ = ["collocation_reference", "CollocationReference", "collocation_matrices"]


def collocation_matrices(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss–Legendre collocation on [0, 1] with tau_0 = 0 added.

    Returns
    -------
    tau : (degree + 1,) array
        0 and the ``degree`` Gauss–Legendre points.
    C : (degree + 1, degree + 1) array
        ``C[j, r] = l_j'(tau_r)``, the derivative of the j-th Lagrange polynomial at tau_r.
    D : (degree + 1,) array
        ``l_j(1)``: the state at the end of the interval is ``sum_j D[j] x_j``.
    B : (degree + 1,) array
        Quadrature weights ``int_0^1 l_j`` (``B[0] = 0``).
    """
    degree = positive_int(degree, "degree")
    tau = np.append(0.0, ca.collocation_points(int(degree), "legendre"))
    C = np.zeros((degree + 1, degree + 1))
    D = np.zeros(degree + 1)
    B = np.zeros(degree + 1)
    for j in range(degree + 1):
        poly = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                poly *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        D[j] = poly(1.0)
        C[j] = np.polyder(poly)(tau)
        B[j] = np.polyint(poly)(1.0)
    return tau, C, D, B


@dataclass
class CollocationReference:
    """The result of :func:`collocation_reference`.

    Attributes
    ----------
    cost : float
        The discrete optimum (order 2 ``degree`` in 1/N for smooth problems).
    t : (N + 1,) array
        Mesh times k T / N.
    states : (N + 1, n_x) array
        States at the mesh times.
    node_times : (N, degree) array
        Times of the collocation points.
    controls : (N, degree, n_u) array
        Controls at the collocation points.
    status : str
        Ipopt's return status.
    success : bool
    iterations : int
    solve_time : float
        Wall time of the Ipopt call [s].
    """

    cost: float
    t: np.ndarray
    states: np.ndarray
    node_times: np.ndarray
    controls: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_time: float
    stats: dict = field(default_factory=dict, repr=False)


def _vector(value, n: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != n:
        raise ValueError(f"{what} has {arr.size} entries, expected {n}")
    return arr


def _bounds(bounds, n: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo, hi = bounds
    lo = np.full(n, -np.inf) if lo is None else _vector(lo, n, f"{what} lower bound")
    hi = np.full(n, np.inf) if hi is None else _vector(hi, n, f"{what} upper bound")
    lo, hi = np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)
    if np.any(lo > hi):
        raise ValueError(f"{what}: a lower bound exceeds its upper bound ({lo} > {hi})")
    return lo, hi


def collocation_reference(ode: Callable, *, N: int, T: float, initial: Sequence[float],
                          final: Sequence[float], n_u: int, running_cost: Callable | None = None,
                          degree: int = 6, state_bounds=None, input_bounds=None,
                          ipopt_options: Mapping | None = None) -> CollocationReference:
    """Solve min ∫ l(x, u) dt subject to x' = f(x, u) on [0, T] by Gauss–Legendre collocation.

    Parameters
    ----------
    ode : callable
        ``ode(x, u)`` -> dx/dt for CasADi SX column vectors x (n_x) and u (n_u); a list, tuple or
        SX column. Write it by hand (e.g. from a textbook), so that it is independent of the
        model being checked.
    N : int
        Number of mesh intervals.
    T : float
        Final time (fixed).
    initial, final : sequence of float
        x(0) and x(T) (n_x entries); a NaN entry is free.
    n_u : int
        Number of controls.
    running_cost : callable, optional
        ``l(x, u)`` -> scalar; default ``u^T u``.
    degree : int
        Collocation points per interval (order 2 ``degree``); controls are free at each.
    state_bounds, input_bounds : (lo, hi), optional
        Bounds on x at the mesh and collocation points and on u at the collocation points:
        arrays (or ``None``; NaN or inf entries are unbounded).
    ipopt_options : mapping, optional
        Ipopt options without the ``ipopt.`` prefix (default: ``tol = constr_viol_tol = 1e-10``,
        quiet).

    Returns
    -------
    CollocationReference

    Raises
    ------
    OptimizationError
        If Ipopt does not report success (``.solution`` holds the point it returned).

    Examples
    --------
    Minimum-energy transfer of a double integrator from rest at 0 to rest at 1 in T = 1: the
    optimum is u(t) = 6 - 12 t with cost 12 (Pontryagin).

    >>> from dmech import solvers
    >>> ref = solvers.ocp.collocation_reference(lambda x, u: [x[1], u[0]], N=4, T=1.0,
    ...     initial=[0, 0], final=[1, 0], n_u=1, degree=3)
    >>> ref.success, round(ref.cost, 10)
    (True, 12.0)
    """
    if not callable(ode):
        raise TypeError(f"ode must be a callable ode(x, u) -> dx/dt, got {type(ode).__name__}")
    if running_cost is not None and not callable(running_cost):
        raise TypeError(f"running_cost must be a callable l(x, u) -> scalar, got {type(running_cost).__name__}")
    N = step_count(N, "N")
    if isinstance(n_u, bool) or not isinstance(n_u, (int, np.integer)) or n_u < 0:
        raise ValueError(f"n_u must be a non-negative integer, got {n_u!r}")
    T = positive_real(T, "T")
    x0 = np.asarray(initial, dtype=float).reshape(-1)
    nx = x0.size
    xN = _vector(final, nx, "final")
    xlo, xhi = _bounds(state_bounds, nx, "state_bounds")
    ulo, uhi = _bounds(input_bounds, n_u, "input_bounds")
    tau, C, D, B = collocation_matrices(degree)
    h = T / N
    cost_fn = running_cost if running_cost is not None else (lambda x, u: ca.sumsqr(u))

    # one interval: collocation defects, end state and cost
    xk, xc, uc = ca.SX.sym("x", nx), ca.SX.sym("xc", nx, degree), ca.SX.sym("u", n_u, degree)
    pts = [xk] + [xc[:, j] for j in range(degree)]
    res, cost = [], 0
    for j in range(1, degree + 1):
        f = ode(pts[j], uc[:, j - 1])
        f = ca.vertcat(*f) if isinstance(f, (list, tuple)) else ca.SX(f)
        if f.shape != (nx, 1):
            raise ValueError(f"ode(x, u) returned shape {f.shape}, expected ({nx}, 1) for the {nx} states "
                             "of initial")
        res.append(h * f - sum(C[r, j] * pts[r] for r in range(degree + 1)))
        cost += h * B[j] * cost_fn(pts[j], uc[:, j - 1])
    end = sum(D[r] * pts[r] for r in range(degree + 1))
    F = ca.Function("interval", [xk, xc, uc], [ca.vertcat(*res), end, cost])

    X, Xc, U = ca.SX.sym("X", nx, N + 1), ca.SX.sym("Xc", nx, degree * N), ca.SX.sym("U", n_u, degree * N)
    R, E, Jk = F.map(N)(X[:, :N], Xc, U)
    g = ca.vertcat(ca.vec(R), ca.vec(E - X[:, 1:]))
    w = ca.vertcat(ca.vec(X), ca.vec(Xc), ca.vec(U))
    opts = {"tol": 1e-10, "constr_viol_tol": 1e-10, "max_iter": 3000, "print_level": 0, "sb": "yes"}
    opts |= dict(ipopt_options or {})
    solver = ca.nlpsol("collocation_reference", "ipopt", {"x": w, "f": ca.sum2(Jk), "g": g},
                       {"print_time": False} | {"ipopt." + k: v for k, v in opts.items()})

    lbX, ubX = np.tile(xlo[:, None], (1, N + 1)), np.tile(xhi[:, None], (1, N + 1))
    for col, data in ((0, x0), (N, xN)):
        given = ~np.isnan(data)
        lbX[given, col] = ubX[given, col] = data[given]
    lbx = np.concatenate([lbX.T.ravel(), np.tile(xlo, degree * N), np.tile(ulo, degree * N)])
    ubx = np.concatenate([ubX.T.ravel(), np.tile(xhi, degree * N), np.tile(uhi, degree * N)])
    # guess: straight line between the ends (a free end takes the other end's value, or 0)
    a = np.where(np.isnan(x0), np.nan_to_num(xN), x0)
    b = np.where(np.isnan(xN), a, xN)
    s = np.linspace(0.0, 1.0, N + 1)
    sc = (np.arange(N)[:, None] + tau[None, 1:]).ravel() / N
    w0 = np.concatenate([(a[None, :] + s[:, None] * (b - a)[None, :]).ravel(),
                         (a[None, :] + sc[:, None] * (b - a)[None, :]).ravel(), np.zeros(n_u * degree * N)])
    w0 = np.clip(w0, lbx, ubx)
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    solve_time = time.perf_counter() - t0
    stats = dict(solver.stats())
    wopt = np.asarray(sol["x"]).ravel()
    nX, nC = nx * (N + 1), nx * degree * N
    result = CollocationReference(
        cost=float(sol["f"]), t=h * np.arange(N + 1), states=wopt[:nX].reshape(N + 1, nx),
        node_times=h * (np.arange(N)[:, None] + tau[None, 1:]),
        controls=wopt[nX + nC:].reshape(N, degree, n_u), status=stats.get("return_status", "unknown"),
        success=bool(stats.get("success", False)), iterations=int(stats.get("iter_count", -1)),
        solve_time=solve_time, stats=stats)
    if not result.success:
        viol = max(float(np.abs(np.asarray(sol["g"])).max(initial=0.0)),
                   float(np.maximum(lbx - wopt, wopt - ubx).max(initial=0.0)))
        raise OptimizationError(
            f"collocation_reference: Ipopt failed with status {result.status!r} after {result.iterations} "
            f"iterations (largest constraint violation {viol:.3e}); check that the boundary conditions can be "
            "joined within the bounds in time T, or raise ipopt_options={'max_iter': ...}",
            status=result.status, max_violation=viol, solution=result)
    return result
