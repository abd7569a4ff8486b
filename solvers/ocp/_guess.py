"""Initial guesses in the waist's own variables: interpolation between the boundary conditions, a
simulation, a trajectory, or a previous solution at any N (mesh refinement).

A previous solution is resampled as curves in time: configurations (the carried blocks, e.g. q)
by cubic splines through the nodes (and the quadrature nodes of a Galerkin solution), inputs and
per-step unknowns (multipliers, algebra velocities) through the times they belong to (the step
midpoint, or the quadrature nodes), interior control points from the configuration curve; every
other state block (momenta p, group elements g on a Lie group) is re-derived by the waist's own
update x_{k+1} = update(x_k, z_k, u_k) from x_0 = init(d_0), so group elements stay on the group.
"""
from __future__ import annotations

import re

import numpy as np

from dmech.derive import DiscreteEquations

from dmech.solvers._functions import StepFunctions
from dmech.solvers._simulate import Trajectory
from ._result import OptimalControlSolution
from ._spec import velocity_pairs, waist_structure
from ._transcription import block_offsets

__all__ = ["interpolated_guess", "trajectory_guess", "resampled_guess", "unknown_offsets"]

_INTERIOR = re.compile(r"^q_c(\d+)$")


def unknown_offsets(eqs: DiscreteEquations) -> dict[str, float]:
    """Where in the step each unknown block lives, as a fraction of h: the carried blocks at the
    end (q_next = q(t_k + h)), interior control points q_cj of a degree-d rule at j/d, the rest
    (multipliers, algebra velocities) at the midpoint."""
    st = waist_structure(eqs)
    interior = [b for b in eqs.unknowns.names if _INTERIOR.match(b)]
    d = len(interior) + 1
    out = {}
    for b in eqs.unknowns.names:
        if b in st.carried.values():
            out[b] = 1.0
        elif _INTERIOR.match(b):
            out[b] = int(_INTERIOR.match(b).group(1)) / d
        else:
            out[b] = 0.5
    return out


def interpolated_guess(eqs: DiscreteEquations, f: StepFunctions, p, h, N, d0, dN):
    """Initial data linear in time between the two ends; states by ``init``; carried unknowns are
    the next node."""
    nx, nz = f.sizes["x"], f.sizes["z"]
    s = np.linspace(0, 1, N + 1)
    D = d0[:, None] * (1 - s) + dN[:, None] * s
    # one call of init mapped over the N + 1 nodes (not N + 1 calls from Python)
    x, zg, _ = f.init.map(N + 1)(D, np.tile(np.reshape(p, (-1, 1)), (1, N + 1)), np.full((1, N + 1), h))
    X, ZG = np.asarray(x, dtype=float).reshape(nx, N + 1), np.asarray(zg, dtype=float).reshape(nz, N + 1)
    Z = ZG[:, :N].copy()
    un_off, st_off = block_offsets(eqs.unknowns), block_offsets(eqs.state)
    for s_, b in waist_structure(eqs).carried.items():
        n = len(eqs.state[s_])
        Z[un_off[b]:un_off[b] + n, :] = X[st_off[s_]:st_off[s_] + n, 1:]
    return X, Z


def trajectory_guess(eqs: DiscreteEquations, traj: Trajectory):
    """X, Z, U of a trajectory of the same equations and N."""
    N = traj.steps
    X = np.hstack([traj.states[n] for n in eqs.state.names]).T if eqs.state.size else np.zeros((0, N + 1))
    Z = np.hstack([traj.unknowns[n] for n in eqs.unknowns.names]).T if eqs.unknowns.size else np.zeros((0, N))
    U = np.hstack([traj.inputs[n] for n in eqs.inputs.names]).T if eqs.inputs.size else np.zeros((0, N))
    return X, Z, U


def _spline(t, y):
    """Cubic spline through (t, y) along axis 0 (linear for two points, constant for one)."""
    t = np.asarray(t, float)
    order = np.argsort(t)
    t, y = t[order], np.asarray(y, float)[order]
    keep = np.concatenate([[True], np.diff(t) > 1e-14 * max(1.0, abs(t[-1]))])
    t, y = t[keep], y[keep]
    if t.size >= 4:
        from scipy.interpolate import CubicSpline   # lazily: scipy.interpolate costs ~0.4 s of import

        return CubicSpline(t, y, axis=0, extrapolate=True)
    if t.size >= 2:
        return lambda s: np.stack([np.interp(s, t, y[:, j]) for j in range(y.shape[1])], axis=-1)
    return lambda s: np.broadcast_to(y[0], (np.size(s), y.shape[1])).copy()


def solution_inputs(sol: OptimalControlSolution):
    """The solution's inputs as samples (t, values (M, n_u)): at the quadrature nodes of a Galerkin
    solution, else at the step midpoints."""
    if sol.nodes and "u" in sol.nodes:
        t = sol.nodes["t"].ravel()
        return t, sol.nodes["u"].reshape(t.size, -1)
    traj = sol.trajectory
    if not traj.inputs:
        return np.zeros(0), np.zeros((0, 0))
    return traj.h * (np.arange(traj.steps) + 0.5), np.hstack(list(traj.inputs.values()))


def resampled_guess(eqs: DiscreteEquations, f: StepFunctions, sol: OptimalControlSolution, *, N: int, h: float,
                    p, d0, dN, input_layout):
    """Guess X, Z, U, d0, dN for N steps of size h from a solution at another N (module notes).

    ``input_layout = (times, index)``: the time of every waist input row at every step, shape
    (nu, N), and which of the solution's inputs each row samples, shape (nu,).
    """
    st = waist_structure(eqs)
    traj = sol.trajectory
    nx, nz, nu = f.sizes["x"], f.sizes["z"], f.sizes["u"]
    t_new = h * np.arange(N + 1)
    st_off, un_off = block_offsets(eqs.state), block_offsets(eqs.unknowns)
    offsets = unknown_offsets(eqs)
    curves = {}
    for s_ in st.carried:
        if s_ in traj.states:
            t_src, y_src = traj.t, traj.states[s_]
            if sol.nodes and s_ == "q" and "q" in sol.nodes:          # add the quadrature nodes
                t_src = np.concatenate([t_src, sol.nodes["t"].ravel()])
                y_src = np.concatenate([y_src, sol.nodes["q"].reshape(-1, y_src.shape[1])])
            curves[s_] = _spline(t_src, y_src)
    X = np.zeros((nx, N + 1))
    Z = np.zeros((nz, N))
    for s_, b in st.carried.items():
        if s_ in curves:
            n = len(eqs.state[s_])
            X[st_off[s_]:st_off[s_] + n, :] = curves[s_](t_new).T
    k = np.arange(N)
    carried_of = {b: s_ for s_, b in st.carried.items()}
    for b, syms in eqs.unknowns:
        n, o = len(syms), un_off[b]
        tb = h * (k + offsets[b])
        if b in carried_of and carried_of[b] in curves:
            Z[o:o + n, :] = curves[carried_of[b]](tb).T
        elif _INTERIOR.match(b) and "q" in curves and n == len(eqs.state["q"]):
            Z[o:o + n, :] = curves["q"](tb).T
        elif b in traj.unknowns and traj.unknowns[b].shape[1] == n:
            t_src = traj.h * (np.arange(traj.steps) + unknown_offsets_of(traj, b))
            Z[o:o + n, :] = _spline(t_src, traj.unknowns[b])(tb).T
    U = np.zeros((nu, N))
    if nu:
        times, index = input_layout
        t_src, u_src = solution_inputs(sol)
        if u_src.shape[1] != int(np.max(index)) + 1:
            raise ValueError(f"the guess solution has {u_src.shape[1]} inputs, the problem {int(np.max(index)) + 1}")
        curve = _spline(t_src, u_src)
        for r in range(nu):
            U[r, :] = curve(times[r])[:, index[r]]
    # initial and final data: given entries stay, free entries from the solution's curves
    d0, dN = d0.copy(), dN.copy()
    d_off = block_offsets(eqs.initial_data)
    rate_of = {}     # velocity data block -> the carried block it differentiates
    pairs = velocity_pairs(eqs, st)
    for name, syms in eqs.initial_data:
        qs = {pairs[s_][0] for s_ in syms if s_ in pairs}
        for s_ in curves:
            if qs and qs <= set(eqs.state[s_]):
                rate_of[name] = s_
    for name, syms in eqs.initial_data:
        o, n = d_off[name], len(syms)
        curve = curves.get(name)
        if curve is None and name in rate_of and hasattr(curves[rate_of[name]], "derivative"):
            curve = curves[rate_of[name]].derivative()
        if curve is not None:
            for d, t in ((d0, 0.0), (dN, h * N)):
                free = np.isnan(d[o:o + n])
                d[o:o + n][free] = np.asarray(curve(np.array([t])))[0][free]
    for d in (d0, dN):
        d[np.isnan(d)] = 0.0
    # every state block that is not carried: re-derived by the update from x_0 = init(d_0)
    X[:, 0] = np.asarray(f.init(d0, p, h)[0]).reshape(-1)
    carried_rows = [i for s_ in st.carried for i in range(st_off[s_], st_off[s_] + len(eqs.state[s_]))]
    rest = np.setdiff1d(np.arange(nx), carried_rows)
    if not st.self_dependent and st.clock is None:
        # the other blocks' updates read only carried blocks (and z, u): one mapped call
        Xn = np.asarray(f.update.map(N)(Z, X[:, :N], U, np.tile(np.reshape(p, (-1, 1)), (1, N)),
                                        np.full((1, N), h)), dtype=float).reshape(nx, N)
        X[rest, 1:] = Xn[rest, :]
    else:   # x_{k+1} depends on x_k (a group element, the clock): step by step
        for kk in range(N):
            xn = np.asarray(f.update(Z[:, kk], X[:, kk], U[:, kk], p, h)).reshape(-1)
            X[rest, kk + 1] = xn[rest]
    return X, Z, U, d0, dN


def unknown_offsets_of(traj: Trajectory, block: str) -> float:
    """Offset of an unknown block in a source trajectory (by the same naming conventions)."""
    m = _INTERIOR.match(block)
    if m:
        d = sum(1 for b in traj.unknowns if _INTERIOR.match(b)) + 1
        return int(m.group(1)) / d
    return 1.0 if block == "q_next" else 0.5
