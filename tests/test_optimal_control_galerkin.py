"""High-order Galerkin DMOC (Gauss–Legendre, controls at the quadrature nodes): the cart-pole
swing-up cost and states converge at order 2s against an independent converged reference
(Gauss collocation of Kelly's closed-form ODE, degree 5, computed here); forces, bounds, free
final time and path constraints work as in the midpoint DMOC."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from benchmarks.bench_optimal_control import KELLY, gauss_collocation_reference

GRID = np.linspace(0.0, 2.0, 11)      # t = 0, 0.2, ..., 2: mesh nodes of every N used here


@pytest.fixture(scope="module")
def cart():
    return derive.models.cart_pole()


@pytest.fixture(scope="module")
def reference():
    """Degree-6 Gauss collocation of Kelly's ODE with collocated controls, N = 40 (order 12; its
    cost and states agree with N = 60 to 1.5e-10): the continuous optimum J* and q at GRID."""
    ref = gauss_collocation_reference(40, degree=6)
    assert ref["status"] == "Solve_Succeeded"
    return ref["cost"], ref["states"][:2, ::4].T          # every 4th node of N = 40: t = 0.2 j


def swing_up(ex, N, galerkin, **kw):
    m = ex.model
    (u,) = m.inputs
    x = m.q[0]
    args = dict(N=N, T=KELLY["T"], running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                final={"q": [KELLY["d"], np.pi], "v": [0, 0]},
                bounds={u: (-KELLY["umax"], KELLY["umax"]), x: (-KELLY["xmax"], KELLY["xmax"])}) | kw
    return solvers.TrajectoryProblem(galerkin.equations, transcription=galerkin, **args)


def fitted_order(Ns, errors):
    return -np.polyfit(np.log(Ns), np.log(errors), 1)[0]


@pytest.mark.slow
@pytest.mark.parametrize("rule, Ns, state_Ns", [("gauss2", (40, 60, 80), (60, 80)),
                                               ("gauss3", (40, 60, 80), (60, 80))])
def test_cost_and_states_converge_at_order_2s(cart, reference, rule, Ns, state_Ns):
    """Fitted over N: |J_N - J*| and max_k |q_k - q*(t_k)| on GRID fall like N^-2s. Below
    N = 60 the states are pre-asymptotic (the gauss3 error falls ~N^-13 from 40 to 60, the
    gauss2 error ~N^-2.4 from 40 to 50), so their order is taken from 60 to 80."""
    J_star, q_star = reference
    g = solvers.ocp.GalerkinDMOC(cart.model, rule)
    s = len(g.nodes)
    cost_err, state_err = [], []
    for N in Ns:
        sol = swing_up(cart, N, g).solve(cart.params)
        assert sol.success and sol.transcription == f"galerkin/{rule}"
        assert sol.trajectory.max_residual <= 1e-8
        assert sol["u"].shape == (N, s) and sol.nodes["u"].shape == (N, s, 1)
        cost_err.append(abs(sol.cost - J_star))
        if N in state_Ns:
            state_err.append(np.abs(sol["q"][:: N // 10] - q_star).max())
    p_cost, p_state = fitted_order(Ns, cost_err), fitted_order(state_Ns, state_err)
    assert abs(p_cost - 2 * s) <= 0.3, (rule, cost_err, p_cost)
    assert abs(p_state - 2 * s) <= 0.3, (rule, state_err, p_state)


def test_free_time_path_constraint_bounds_and_forces_at_the_nodes(cart):
    """min T + 0.02 int u^2 with a path constraint on u + 5 x at every node, a velocity bound at
    every node and |u| <= 12: all hold at the quadrature nodes, the dynamics residual vanishes, and
    a replay of the node inputs through the Newton stepper retraces the optimum."""
    m = cart.model
    (u,) = m.inputs
    x, xd = m.q[0], m.v[0]
    g = solvers.ocp.GalerkinDMOC(m, "gauss2")
    cost = 1 + sp.Rational(1, 50) * u**2
    ocp = swing_up(cart, 24, g, T=(0.5, 5.0), running_cost=cost, path_constraints=[(u + 5 * x, -10, 10)],
                   bounds={u: (-12, 12), x: (-2, 2), xd: (-1.6, 1.6)})
    sol = ocp.solve(cart.params)
    assert sol.success and 0.6 < sol.T < 4.9 and sol.trajectory.max_residual <= 1e-8
    nodes = sol.nodes
    assert np.all(np.abs(nodes["u"]) <= 12 + 1e-8)
    assert np.all(np.abs(nodes["v"][:, :, 0]) <= 1.6 + 1e-8)
    pc = nodes["u"][:, :, 0] + 5 * nodes["q"][:, :, 0]
    assert np.all(np.abs(pc) <= 10 + 1e-8)
    assert np.abs(pc).max() >= 10 - 1e-6 or np.abs(nodes["v"][:, :, 0]).max() >= 1.6 - 1e-6
    # the cost is the Gauss quadrature at the nodes
    h = sol.trajectory.h
    assert sol.cost == pytest.approx(sol.T + h * np.sum(nodes["weights"] * nodes["u"][:, :, 0] ** 2 / 50),
                                     rel=1e-12)
    assert np.abs(sol["q"][-1] - [1, np.pi]).max() <= 1e-8
    replay = solvers.compile(g.equations, backend="vm").run(q0=[0, 0], v0=[0, 0], h=h, steps=24,
                                                            params=cart.params, u=sol["u"])
    assert np.abs(replay["q"] - sol["q"]).max() <= 1e-7


def test_galerkin_from_a_model_and_bad_input(cart):
    m = cart.model
    (u,) = m.inputs
    ocp = solvers.TrajectoryProblem(m, rule="gauss2", N=8, T=2.0, running_cost=u**2,
                                    initial={"q": [0, 0], "v": [0, 0]}, final={"q": [0.2, 0.3], "v": [0, 0]})
    assert ocp.transcription == "galerkin/gauss2"
    sol = ocp.solve(cart.params, u=np.zeros((8, 1)))
    assert sol.success
    finer = sol.refine(16)         # node inputs resampled at the new nodes, warm start
    assert finer.success and finer.nodes["u"].shape == (16, 2, 1) and finer.iterations <= 8
    with pytest.raises(ValueError, match="rule must be one of"):
        solvers.TrajectoryProblem(m, rule="trapezoid", N=8, T=2.0)
    with pytest.raises(ValueError, match="Galerkin DMOC"):
        solvers.TrajectoryProblem(m, N=8, T=2.0, transcription="generic")
    with pytest.raises(ValueError, match="is for a Model"):
        solvers.TrajectoryProblem(derive.euler_lagrange(m), rule="gauss2", N=8, T=2.0)
    with pytest.raises(derive.ModelError, match="holonomic"):
        solvers.ocp.GalerkinDMOC(derive.models.steered_knife_edge().model if hasattr(derive.models, "steered_knife_edge")
                                 else __import__("derive.models.optimal_control", fromlist=["x"]).steered_knife_edge().model)


def test_gauss3_seeded_from_a_cheaper_gauss2_solve(cart):
    """A gauss2 solution at N/3 seeds gauss3 at N (resampled as curves in time, whatever the rule):
    the same optimum as the cold gauss3 solve, in fewer Ipopt iterations (the workflow
    docs/optimal_control.md recommends for 1e-7)."""
    g2, g3 = solvers.ocp.GalerkinDMOC(cart.model, "gauss2"), solvers.ocp.GalerkinDMOC(cart.model, "gauss3")
    params = {s: KELLY[str(s)] for s in cart.model.params}
    coarse = swing_up(cart, 15, g2).solve(params)
    fine = swing_up(cart, 45, g3)
    seeded, cold = fine.solve(params, guess=coarse), fine.solve(params)
    assert seeded.success and cold.success
    assert seeded.cost == pytest.approx(cold.cost, rel=1e-10)
    assert np.abs(seeded.nodes["u"] - cold.nodes["u"]).max() <= 1e-6
    assert seeded.iterations <= cold.iterations // 2
    # the same from a Model-built problem, in one call
    m, (u,), x = cart.model, cart.model.inputs, cart.model.q[0]
    kw = dict(T=KELLY["T"], running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
              final={"q": [KELLY["d"], np.pi], "v": [0, 0]}, bounds={u: (-KELLY["umax"], KELLY["umax"]), x: (-2, 2)})
    refined = solvers.TrajectoryProblem(m, rule="gauss2", N=15, **kw).solve(params).refine(45, rule="gauss3")
    assert refined.transcription == "galerkin/gauss3" and refined.cost == pytest.approx(cold.cost, rel=1e-10)
    with pytest.raises(ValueError, match="is for a Model"):
        swing_up(cart, 15, g2).solve(params).refine(45, rule="gauss3")
