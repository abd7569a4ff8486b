"""Time-varying discrete LQR tracking of a reference trajectory (e.g. an optimised one).

Along the reference (x*_k, u*_k) the step map is linearised with
:meth:`Simulator.linearize` (implicit differentiation through the Newton solve),
A_k = dx_{k+1}/dx_k, B_k = dx_{k+1}/du_k, and the finite-horizon Riccati recursion

    P_N = Q_f,   K_k = (R + B_k^T P_{k+1} B_k)^{-1} B_k^T P_{k+1} A_k,
    P_k = Q + A_k^T P_{k+1} (A_k - B_k K_k)

gives the feedback u_k = u*_k - K_k (x_k - x*_k) minimising
sum_k (dx_k^T Q dx_k + du_k^T R du_k) + dx_N^T Q_f dx_N for the linearised deviations.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from dmech.solvers._params import real_array
from dmech.solvers._simulate import Simulator, Trajectory

__all__ = ["LQRTracker", "tracking_lqr", "riccati"]


def riccati(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray):
    """Backward Riccati recursion for time-varying (A_k, B_k), k = 0..N-1.

    Parameters
    ----------
    A : array (N, nx, nx)
    B : array (N, nx, nu)
    Q, R, Qf : arrays (nx, nx), (nu, nu), (nx, nx)

    Returns
    -------
    K : array (N, nu, nx)
        Feedback gains, u_k = u*_k - K_k dx_k.
    P : array (N + 1, nx, nx)
        Cost-to-go matrices.
    """
    N, nx, nu = B.shape
    P = np.empty((N + 1, nx, nx))
    K = np.empty((N, nu, nx))
    P[N] = Qf
    for k in range(N - 1, -1, -1):
        Pk1 = P[k + 1]
        BtP = B[k].T @ Pk1
        K[k] = np.linalg.solve(R + BtP @ B[k], BtP @ A[k])
        Pk = Q + A[k].T @ Pk1 @ (A[k] - B[k] @ K[k])
        P[k] = (Pk + Pk.T) / 2  # keep it symmetric against round-off
    return K, P


@dataclass(frozen=True)
class LQRTracker:
    """Feedback gains along a reference; build with :func:`tracking_lqr`.

    Attributes
    ----------
    reference : Trajectory
    K : ndarray (N, nu, nx)
    P : ndarray (N + 1, nx, nx)
    A, B : ndarray (N, nx, nx), (N, nx, nu)
        The step-map Jacobians along the reference.
    params : dict
    """

    reference: Trajectory
    K: np.ndarray
    P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    params: dict

    @property
    def steps(self) -> int:
        return self.K.shape[0]

    def control(self, k: int, x: np.ndarray) -> np.ndarray:
        """u_k = u*_k - K_k (x - x*_k)."""
        return _flat(self.reference.inputs, k) - self.K[k] @ (np.asarray(x, float) - _flat(self.reference.states, k))

    def simulate(self, sim: Simulator, *, state0: Mapping | None = None,
                 u_bounds: Sequence | None = None, feedback: bool = True, check_initial: bool = True,
                 **initial) -> Trajectory:
        """Closed-loop simulation with ``sim`` from a (perturbed) initial condition.

        Parameters
        ----------
        sim : Simulator
            Compiled from the same discrete equations as the reference.
        state0 : mapping of state block -> values, optional
            Start from this state; otherwise give initial data, e.g. ``q0=..., v0=...``.
        u_bounds : (lo, hi), optional
            Saturate the inputs (arrays of size nu or scalars).
        feedback : bool
            False applies the reference inputs open loop (for comparison).
        check_initial : bool
            Check the initial data against the constraints (a group element in the group, velocities
            on a nonholonomic constraint), as :meth:`Simulator.run` does; False starts from them anyway.

        Returns
        -------
        Trajectory
        """
        eqs = sim.eqs
        ref, N, h = self.reference, self.steps, self.reference.h
        p = sim.param_vector(self.params)
        # a non-autonomous system starts its clock where the reference does
        x, _ = sim.initial_state(p, h, state0=state0, check_initial=check_initial, t0=ref.t[0], **initial)
        lo, hi = (-np.inf, np.inf) if u_bounds is None else u_bounds
        X = np.empty((N + 1, x.size))
        Z = np.empty((N, eqs.unknowns.size))
        U = np.empty((N, eqs.inputs.size))
        X[0] = x
        t0 = time.perf_counter()
        for k in range(N):
            u = self.control(k, X[k]) if feedback else _flat(ref.inputs, k)
            U[k] = np.clip(u, lo, hi)
            # the reference's unknowns are a good Newton guess near the reference
            X[k + 1], Z[k] = sim.step_map(X[k], U[k], self.params, h, zg=_flat(ref.unknowns, k))
        wall = time.perf_counter() - t0
        f = sim.functions
        Pm, Hm = np.tile(p[:, None], (1, N)), np.full((1, N), h)
        R = np.asarray(f.residual.map(N)(Z.T, X[:N].T, U.T, Pm, Hm)).reshape(-1, N)
        INV = np.asarray(f.invariants.map(N)(Z.T, X[:N].T, U.T, Pm, Hm)).reshape(-1, N)
        inv, i = {}, 0
        for name, size in f.invariant_sizes.items():
            inv[name] = INV[i, :] if size == 1 else INV[i:i + size, :].T
            i += size
        return Trajectory(
            t=ref.t[0] + h * np.arange(N + 1), h=h, states=_split(X, eqs.state.sizes),
            unknowns=_split(Z, eqs.unknowns.sizes),
            inputs=_split(U, eqs.inputs.sizes), residual=np.abs(R).max(axis=0) if R.size else np.zeros(N),
            invariants=inv, params=dict(self.params), tol=sim.tol, backend=sim.backend, wall_time=wall,
            extra={"controller": "tracking LQR" if feedback else "open loop"})


def tracking_lqr(sim: Simulator, reference, Q, R, Qf=None, params: Mapping | None = None) -> LQRTracker:
    """Time-varying discrete LQR along ``reference``.

    Parameters
    ----------
    sim : Simulator
        Compiled from the discrete equations the reference satisfies.
    reference : Trajectory or OptimalControlSolution
    Q : array (nx, nx) or (nx,)
        State-deviation weight in the waist's state coordinates (e.g. (q, p)); a vector is a
        diagonal.
    R : array (nu, nu) or (nu,)
    Qf : array, optional
        Terminal weight (default ``Q``).
    params : mapping, optional
        Default: the reference's parameters.

    Returns
    -------
    LQRTracker

    Examples
    --------
    >>> import numpy as np
    >>> from dmech import derive, solvers
    >>> ex = derive.models.cart_pole(); eqs = derive.euler_lagrange(ex.model)
    >>> (u,) = eqs.inputs["u"]
    >>> sol = solvers.TrajectoryProblem(eqs, N=40, T=2.0, running_cost=u**2,
    ...     initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]}).solve(ex.params)
    >>> lqr = solvers.tracking_lqr(solvers.compile(eqs, backend="vm"), sol, Q=np.ones(4), R=[0.1])
    >>> lqr.K.shape
    (40, 1, 4)
    """
    ref = getattr(reference, "trajectory", reference)
    if not isinstance(ref, Trajectory):
        raise TypeError(f"reference must be a Trajectory or OptimalControlSolution, got {type(reference).__name__}")
    eqs = sim.eqs
    nx, nu, N = eqs.state.size, eqs.inputs.size, ref.steps
    if nu == 0:
        raise ValueError(f"{eqs.name} has no inputs: there is nothing to feed back")
    if getattr(ref, "store_every", 1) != 1:   # its rows are k h_stored apart, its h is the step's
        raise ValueError(f"the reference keeps one step in {ref.store_every} (store_every={ref.store_every}); "
                         "the LQR linearises every step: run the reference with store_every=1")
    if list(ref.states) != list(eqs.state.names) or list(ref.inputs) != list(eqs.inputs.names):
        raise ValueError(f"the reference's blocks (states {list(ref.states)}, inputs {list(ref.inputs)}) do not "
                         f"match the simulator's (states {list(eqs.state.names)}, inputs {list(eqs.inputs.names)})")
    sizes = {n: np.shape(a)[-1] for n, a in ref.inputs.items()}
    if sizes != dict(eqs.inputs.sizes):
        raise ValueError(f"the reference's inputs have sizes {sizes}, the simulator's {dict(eqs.inputs.sizes)}: "
                         "a Galerkin DMOC solution holds its inputs at every quadrature node; track it with a "
                         "simulator of its own equations, solvers.compile(GalerkinDMOC(model, rule).equations)")
    Q, R = _weight(Q, nx, "Q"), _weight(R, nu, "R")
    Qf = Q if Qf is None else _weight(Qf, nx, "Qf")
    if np.any(np.linalg.eigvalsh(R) <= 0):
        raise ValueError("R must be symmetric positive definite")
    for name, M in (("Q", Q), ("Qf", Qf)):
        if np.any(np.linalg.eigvalsh(M) < -1e-12 * max(1.0, np.abs(M).max())):
            raise ValueError(f"{name} must be symmetric positive semi-definite")
    params = dict(ref.params if params is None else params)
    A = np.empty((N, nx, nx))
    B = np.empty((N, nx, nu))
    for k in range(N):
        A[k], B[k] = sim.linearize(_flat(ref.states, k), _flat(ref.inputs, k), params, ref.h,
                                   zg=_flat(ref.unknowns, k))
    K, P = riccati(A, B, Q, R, Qf)
    return LQRTracker(reference=ref, K=K, P=P, A=A, B=B, params=params)


def _weight(M, n: int, name: str) -> np.ndarray:
    M = real_array(M, name)
    if M.shape == (n,):
        M = np.diag(M)
    if M.shape != (n, n):
        raise ValueError(f"{name} has shape {M.shape}; expected ({n}, {n}) or ({n},)")
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    return M


def _flat(blocks: dict, k: int) -> np.ndarray:
    return np.concatenate([a[k] for a in blocks.values()]) if blocks else np.zeros(0)


def _split(arr: np.ndarray, sizes: dict) -> dict:
    out, i = {}, 0
    for name, size in sizes.items():
        out[name] = arr[:, i:i + size].copy()
        i += size
    return out
