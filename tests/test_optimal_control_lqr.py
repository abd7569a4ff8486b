"""Discrete-time linearisation of the step map and time-varying LQR tracking."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from dmech import derive
from dmech import solvers
from benchmarks.bench_optimal_control import KELLY


@pytest.fixture(scope="module")
def setup():
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    sol = solvers.TrajectoryProblem(
        eqs, N=100, T=KELLY["T"], running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
        final={"q": [KELLY["d"], np.pi], "v": [0, 0]}, bounds={u: (-20, 20)}).solve(ex.params)
    sim = solvers.compile(eqs, backend="vm")
    return ex, eqs, sol, sim


@pytest.mark.parametrize("rule", ["midpoint", "gauss2"])
def test_linearization_matches_finite_differences(rule):
    """A = dx_{k+1}/dx_k, B = dx_{k+1}/du_k by implicit differentiation vs central differences."""
    ex = derive.models.cart_pole()
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule), backend="vm")
    x, u, h = np.array([0.3, 2.0, -0.4, 0.7]), np.array([3.0]), 0.02
    A, B = sim.linearize(x, u, ex.params, h)
    eps = 1e-6
    Afd = np.column_stack([(sim.step_map(x + eps * e, u, ex.params, h)[0]
                            - sim.step_map(x - eps * e, u, ex.params, h)[0]) / (2 * eps) for e in np.eye(4)])
    Bfd = ((sim.step_map(x, u + eps, ex.params, h)[0] - sim.step_map(x, u - eps, ex.params, h)[0]) / (2 * eps))
    assert np.abs(A - Afd).max() <= 1e-7 * np.abs(A).max()
    assert np.abs(B[:, 0] - Bfd).max() <= 1e-7 * np.abs(B).max()
    assert not np.allclose(A, np.eye(4), atol=1e-3)     # a real, non-trivial step


def test_riccati_tends_to_the_algebraic_riccati_solution():
    rng = np.random.default_rng(1)
    A = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B = rng.standard_normal((3, 2))
    Q, R = np.diag([1.0, 2.0, 3.0]), np.diag([0.5, 1.0])
    N = 400
    K, P = solvers.riccati(np.repeat(A[None], N, 0), np.repeat(B[None], N, 0), Q, R, Q)
    Pinf = scipy.linalg.solve_discrete_are(A, B, Q, R)
    Kinf = np.linalg.solve(R + B.T @ Pinf @ B, B.T @ Pinf @ A)
    assert np.abs(P[0] - Pinf).max() <= 1e-9 * np.abs(Pinf).max()
    assert np.abs(K[0] - Kinf).max() <= 1e-9 * np.abs(Kinf).max()


def test_lqr_tracks_swing_up_from_perturbed_state(setup):
    ex, eqs, sol, sim = setup
    lqr = solvers.tracking_lqr(sim, sol, Q=np.diag([10.0, 10.0, 1.0, 1.0]), R=[0.1])
    assert lqr.K.shape == (100, 1, 4) and lqr.A.shape == (100, 4, 4)
    # unperturbed: feedback is inactive and the reference is retraced
    same = lqr.simulate(sim, q0=[0, 0], v0=[0, 0])
    assert np.abs(same["q"] - sol["q"]).max() <= 1e-9
    # perturbed: closed loop ends near the upright target, open loop does not
    q0 = [0.05, 0.1]
    closed = lqr.simulate(sim, q0=q0, v0=[0, 0], u_bounds=(-20, 20))
    open_ = lqr.simulate(sim, q0=q0, v0=[0, 0], feedback=False)
    err_c = np.abs(closed["q"][-1] - sol["q"][-1]).max()
    err_o = np.abs(open_["q"][-1] - sol["q"][-1]).max()
    assert err_c < 0.02 and err_c < 0.05 * err_o, (err_c, err_o)
    assert closed.max_residual <= 1e-10


def test_closed_loop_deviation_is_predicted_by_the_linearisation(setup):
    """dx_N = prod_k (A_k - B_k K_k) dx_0 + O(|dx_0|^2): the remainder falls 4x as dx_0 halves."""
    ex, eqs, sol, sim = setup
    lqr = solvers.tracking_lqr(sim, sol, Q=np.ones(4), R=[1.0])
    Phi = np.eye(4)
    for k in range(lqr.steps):
        Phi = (lqr.A[k] - lqr.B[k] @ lqr.K[k]) @ Phi
    x_ref = np.concatenate([sol["q"][0], sol["p"][0]])
    remainders = []
    for scale in (1e-2, 5e-3):
        dx0 = scale * np.array([1.0, -1.0, 0.5, 0.3])
        tr = lqr.simulate(sim, state0={"q": x_ref[:2] + dx0[:2], "p": x_ref[2:] + dx0[2:]})
        dxN = np.concatenate([tr["q"][-1] - sol["q"][-1], tr["p"][-1] - sol["p"][-1]])
        remainders.append(np.linalg.norm(dxN - Phi @ dx0))
        assert remainders[-1] < 0.1 * np.linalg.norm(Phi @ dx0) + 1e-12
    ratio = remainders[0] / remainders[1]
    assert 3.5 < ratio < 4.5, remainders


def test_lqr_bad_weights(setup):
    ex, eqs, sol, sim = setup
    with pytest.raises(ValueError, match="Q has shape"):
        solvers.tracking_lqr(sim, sol, Q=np.ones(3), R=[1.0])
    with pytest.raises(ValueError, match="positive definite"):
        solvers.tracking_lqr(sim, sol, Q=np.ones(4), R=[0.0])
    with pytest.raises(TypeError, match="R must be numbers, got strings"):   # "0.1" was read as 0.1
        solvers.tracking_lqr(sim, sol, Q=np.ones(4), R=["0.1"])


def test_reference_and_initial_data_are_checked(setup):
    """Audit 3: a reference kept with store_every=2 gave a bare IndexError; a Galerkin solution with
    an ordinary simulator 'u has 2 entries'; LQRTracker.simulate started from data off the group
    (check_initial=False was hard-coded) and ran a trajectory off SO(3)."""
    ex, eqs, sol, sim = setup
    thin = sim.run(q0=[0, 0.1], v0=[0, 0], h=0.01, steps=20, params=ex.params, u=np.zeros((20, 1)), store_every=2)
    with pytest.raises(ValueError, match=r"one step in 2 \(store_every=2\)"):
        solvers.tracking_lqr(sim, thin, Q=np.ones(4), R=[0.1])
    (u,) = ex.model.inputs
    g2 = solvers.TrajectoryProblem(ex.model, rule="gauss2", N=8, T=2.0, running_cost=u**2,
                                   initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]}
                                   ).solve(ex.params)
    with pytest.raises(ValueError, match=r"inputs have sizes \{'u': 2\}.*GalerkinDMOC\(model, rule\)\.equations"):
        solvers.tracking_lqr(sim, g2, Q=np.ones(4), R=[0.1])
    from dmech.derive.models.optimal_control import satellite

    sx = satellite()
    geqs = derive.euler_poincare(sx.model, derive.cayley(sx.model.group), rule="trapezoid")
    tau = geqs.inputs["u"]
    c, s = np.cos(0.5), np.sin(0.5)
    target = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    ref = solvers.TrajectoryProblem(geqs, N=10, T=5.0, running_cost=sum(t**2 for t in tau),
                                    initial={"g": np.eye(3).ravel(), "omega": [0, 0, 0]},
                                    final={"g": target.ravel(), "omega": [0, 0, 0]}).solve(sx.params)
    gsim = solvers.compile(geqs, backend="vm")
    lqr = solvers.tracking_lqr(gsim, ref, Q=np.ones(12), R=np.ones(3))
    with pytest.raises(ValueError, match="group constraint"):
        lqr.simulate(gsim, g0=2 * np.eye(3), omega0=[0, 0, 0])
    assert lqr.simulate(gsim, g0=np.eye(3), omega0=[0.01, 0, 0]).steps == 10
