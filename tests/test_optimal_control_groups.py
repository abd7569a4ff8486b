"""Trajectory optimisation on SO(3) (discrete Euler–Poincaré, Cayley map) through the generic
state-and-unknowns transcription: satellite reorientation and the underwater vehicle."""
from __future__ import annotations

import numpy as np
import pytest

from dmech import derive
from dmech import solvers
from dmech.derive.models.optimal_control import satellite, thrusted_underwater_vehicle


def rot(axis, angle):
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) / np.linalg.norm(axis)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


R_TARGET = rot([1.0, 2.0, 0.5], 1.2)


def reorientation(N):
    ex = satellite()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    tau = eqs.inputs["u"]
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=5.0, running_cost=sum(t**2 for t in tau),
                                    initial={"g": np.eye(3).ravel(), "omega": [0, 0, 0]},
                                    final={"g": R_TARGET.ravel(), "omega": [0, 0, 0]},
                                    bounds={t: (-1, 1) for t in tau})
    return ocp, ocp.solve(ex.params), ex


def test_satellite_rest_to_rest_reorientation():
    ocp, sol, ex = reorientation(50)
    assert ocp.transcription == "generic" and sol.success
    R = sol["g"].reshape(-1, 3, 3)
    assert np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max() <= 1e-10   # orthogonal at every k
    assert np.abs(R[0] - np.eye(3)).max() <= 1e-10 and np.abs(R[-1] - R_TARGET).max() <= 1e-8
    assert np.abs(sol["mu"][[0, -1]]).max() <= 1e-8          # rest: mu = J omega = 0 at both ends
    assert sol.trajectory.max_residual <= 1e-8
    # independent replay with the Newton stepper
    sim = solvers.compile(ocp.eqs, backend="vm")
    replay = sim.run(g0=np.eye(3).ravel(), omega0=[0, 0, 0], h=sol.trajectory.h, steps=50,
                     params=ex.params, u=sol["u"])
    assert np.abs(replay["g"] - sol["g"]).max() <= 1e-7


def test_satellite_cost_converges_at_order_two():
    costs = [reorientation(N)[1].cost for N in (25, 50, 100, 200)]
    d = np.abs(np.diff(costs))
    orders = np.log2(d[:-1] / d[1:])
    assert np.all((orders > 1.8) & (orders < 2.2)), (costs, orders)


def test_underwater_vehicle_between_two_poses():
    ex = thrusted_underwater_vehicle()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    u = eqs.inputs["u"]
    R1, q1 = rot([0, 0, 1], np.pi / 2), np.array([2.0, 1.0, -0.5])
    ocp = solvers.TrajectoryProblem(
        eqs, N=60, T=6.0, running_cost=sum(ui**2 for ui in u),
        initial={"g": np.eye(3).ravel(), "omega": [0, 0, 0], "eta": [0, 0, 0], "nu": [0, 0, 0]},
        final={"g": R1.ravel(), "omega": [0, 0, 0], "eta": R1.T @ q1, "nu": [0, 0, 0]},
        bounds={ui: (-3, 3) for ui in u})
    sol = ocp.solve(ex.params)
    assert sol.success and sol.trajectory.max_residual <= 1e-8
    R, eta = sol["g"].reshape(-1, 3, 3), sol["eta"]
    assert np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max() <= 1e-10
    assert np.abs(R[-1] @ eta[-1] - q1).max() <= 1e-8 and np.abs(R[-1] - R1).max() <= 1e-8
    assert np.abs(sol["a"] - R.transpose(0, 2, 1)[:, :, 2]).max() <= 1e-10   # a_k = R_k^T e_3
    assert np.abs(sol["u"]).max() <= 3 + 1e-8


def test_large_reorientation_reaches_the_target_not_a_half_turn_from_it():
    """The final orientation is imposed up to the normal space of R^T R = I, which also holds at
    R_N = R_target times a half-turn (much cheaper here: 2.6 - pi = -0.54 rad); that point must not
    be returned as a success."""
    ex = satellite()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    tau = eqs.inputs["u"]
    target = rot([0.0, 0.0, 1.0], 2.6)
    sol = solvers.TrajectoryProblem(eqs, N=50, T=10.0, running_cost=sum(t**2 for t in tau),
                                    initial={"g": np.eye(3).ravel(), "omega": [0, 0, 0]},
                                    final={"g": target.ravel(), "omega": [0, 0, 0]},
                                    bounds={t: (-1, 1) for t in tau}).solve(ex.params)
    assert sol.success
    assert np.abs(sol["g"][-1].reshape(3, 3) - target).max() <= 1e-8


@pytest.mark.slow
def test_boundary_group_elements_must_be_in_the_group():
    """A final g off SO(3) (a reflection, 2 R, R + 0.2) or an initial one (2 I) was accepted: the
    final element is imposed only tangentially, so it was projected silently (a reflection target
    'succeeded' at cost 0 ending at the identity). Refused like Simulator.run's initial data, at
    construction's first solve and for solve(initial=, final=)."""
    import pytest

    ex = satellite()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    tau = eqs.inputs["u"]
    rest = {"omega": [0, 0, 0]}

    def problem(g0, gN):
        return solvers.TrajectoryProblem(eqs, N=8, T=5.0, running_cost=sum(t**2 for t in tau),
                                         initial={"g": g0.ravel()} | rest, final={"g": gN.ravel()} | rest)

    cases = [(np.eye(3), np.diag([1.0, 1.0, -1.0]), r"final condition violates the orientation"),
             (np.eye(3), 2 * R_TARGET, "final condition violates the group constraint"),
             (np.eye(3), R_TARGET + 0.2, "final condition violates the group constraint"),
             (2 * np.eye(3), R_TARGET, "initial condition violates the group constraint")]
    for g0, gN, match in cases:
        with pytest.raises(ValueError, match=match):
            problem(g0, gN).solve(ex.params)
    ok = problem(np.eye(3), R_TARGET)
    with pytest.raises(ValueError, match="final condition violates the group constraint"):
        ok.solve(ex.params, final={"g": (2 * R_TARGET).ravel()} | rest)
    assert ok.solve(ex.params).success
