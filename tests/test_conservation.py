"""Geometric properties: bounded energy error, symplectic one-step map, exact momentum maps."""
import numpy as np
import pytest

from dmech import derive
from dmech import solvers


def test_pendulum_energy_bounded_without_drift_1e6_steps():
    ex = derive.models.pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    h, steps = 0.05, 1_000_000
    tr = sim.run(q0=[2.0], v0=[0.0], h=h, steps=steps, params=ex.params)
    E = tr.invariants["energy"]
    err = E - E[0]
    t = tr.t[:-1]
    slope = np.polyfit(t, err, 1)[0]
    oscillation = err.max() - err.min()
    assert oscillation < 0.05 * abs(E[0])            # O(h^2) bounded error
    assert abs(slope) * t[-1] < 1e-3 * oscillation   # no drift over 50 000 time units
    first, last = err[: steps // 10], err[-steps // 10:]
    assert abs(last.max() - first.max()) < 0.01 * oscillation
    assert tr.max_residual <= sim.tol


@pytest.mark.parametrize("rule", ["midpoint", "trapezoid", "left", "gauss2"])
def test_one_step_map_is_symplectic(rule):
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule))
    rng = np.random.default_rng(0)
    Omega = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.eye(2), np.zeros((2, 2))]])
    for _ in range(3):
        x = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-2, 2, 2)])
        M, _ = sim.linearize(x, None, ex.params, 0.05)
        assert np.abs(M.T @ Omega @ M - Omega).max() < 1e-10
        assert np.abs(M - np.eye(4)).max() > 1e-3  # not trivially the identity


def test_spherical_pendulum_constraint_and_vertical_angular_momentum():
    ex = derive.models.spherical_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), tol=1e-13)
    m, l, g = ex.model.params
    th = 0.9
    q0 = [np.sin(th), 0.0, -np.cos(th)]
    v0 = [0.0, 1.7, 0.0]  # tangent: q0 . v0 = 0
    tr = sim.run(q0=q0, v0=v0, h=0.01, steps=20_000, params=ex.params)
    q, p = tr["q"], tr["p"]
    # the documented bound of the constraint row: tol + rtol s, s = sum_j |d phi / d q_j| max(1, |q_j|)
    bound = sim.tol + sim.functions.rtol * (2 * np.abs(q) * np.maximum(1, np.abs(q))).sum(axis=1).max()
    assert np.abs(tr.invariants["holonomic_violation"]).max() <= bound
    assert np.abs((q**2).sum(axis=1) - ex.params[l] ** 2).max() <= 2 * sim.tol
    Lz = q[:, 0] * p[:, 1] - q[:, 1] * p[:, 0]
    assert np.abs(Lz - Lz[0]).max() <= 1e-10 * abs(Lz[0])
    E = tr.invariants["energy"]
    assert np.ptp(E) < 1e-3 * abs(E[0])


def test_spherical_pendulum_rejects_inconsistent_initial_data():
    ex = derive.models.spherical_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    with pytest.raises(ValueError, match="holonomic constraint"):
        sim.run(q0=[0.5, 0, -0.5], v0=[0, 1, 0], h=0.01, steps=10, params=ex.params)
    with pytest.raises(ValueError, match="velocity constraint"):
        sim.run(q0=[0, 0, -1.0], v0=[0, 0, 1.0], h=0.01, steps=10, params=ex.params)
