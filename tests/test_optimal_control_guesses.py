"""Guesses and continuation: a 'simulate' guess with Simulator.run's stepping
rules, warm starts from a previous solution, mesh refinement with the observed order reported."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.solvers.ocp._problem import WARM_START_OPTIONS


@pytest.fixture(scope="module")
def cart():
    ex = derive.models.cart_pole()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


def swing_up(eqs, ex, N, **kw):
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    args = dict(N=N, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                final={"q": [1, np.pi], "v": [0, 0]}, bounds={u: (-20, 20), x: (-2, 2)}) | kw
    return solvers.TrajectoryProblem(eqs, **args)


@pytest.mark.slow
def test_refinement_reports_cost_sequence_and_observed_order_two(cart):
    ex, eqs = cart
    rep = swing_up(eqs, ex, 25).solve_refined(ex.params, [25, 50, 100, 200])
    assert rep.Ns == [25, 50, 100, 200] and all(s.success for s in rep.solutions)
    assert [s.trajectory.steps for s in rep.solutions] == rep.Ns
    assert rep.expected == 2 and rep.orders.shape == (2,)
    assert np.all(np.abs(rep.orders - 2) < 0.1), rep.orders
    assert not rep.warnings
    # Richardson: J_200 - J* ~ (J_200 - J_100) / 3; the midpoint DMOC's limit is J* = 58.807667
    assert rep.error_estimate == pytest.approx(rep.costs[-1] - 58.807667, rel=0.02)
    # seeded from the previous level, the finer solves need few iterations
    assert max(s.iterations for s in rep.solutions[1:]) <= 8
    assert "order" in str(rep) and "200" in str(rep)
    # solution.refine: the same at any N, from the previous solution
    finer = rep.solutions[0].refine(40)
    assert finer.success and finer.trajectory.steps == 40 and finer.iterations <= 8


def test_free_final_time_warm_start_from_a_finer_solution_of_itself(cart):
    """The optimum at N = 100 seeds N = 50 (resampled): the warm start (mu_init = 1e-6) converges
    in a few iterations to the same stationary point a cold start reaches far more slowly."""
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    cost = 1 + sp.Rational(1, 50) * u**2
    fine = swing_up(eqs, ex, 100, T=(0.5, 5.0), running_cost=cost).solve(ex.params)
    coarse = swing_up(eqs, ex, 50, T=(0.5, 5.0), running_cost=cost)
    warm = coarse.solve(ex.params, guess=fine)
    assert warm.success and warm.stats["attempts"][0][0].startswith("warm start")
    cold = coarse.solve(ex.params, guess=fine, warm_start=False)
    assert warm.cost == pytest.approx(cold.cost, rel=1e-9) and warm.T == pytest.approx(cold.T, rel=1e-7)
    assert warm.iterations <= 10 and 2 * warm.iterations < cold.iterations
    # a solution of the same NLP brings its multipliers (warm_start_init_point)
    again = coarse.solve(ex.params, guess=warm)
    assert again.stats["attempts"][0][0].startswith("warm start with the guess's multipliers")
    assert again.iterations <= 3 and again.cost == pytest.approx(warm.cost, rel=1e-12)
    # the warm-start solvers (other Ipopt options) share the cold one's derivative functions:
    # building them again was most of the first warm solve's time
    nlp = coarse.nlp
    warm = dict(WARM_START_OPTIONS)
    resampled = {k: v for k, v in warm.items() if not k.startswith("warm_start")}
    assert nlp.solver_count == 3       # cold; warm start; warm start with the guess's multipliers
    cold_solver = nlp.solver()
    warm_solvers = [nlp.solver(resampled), nlp.solver(warm)]
    assert nlp.solver_count == 3 and nlp.solver(warm) is warm_solvers[1]   # the ones the solves built
    for fn in ("nlp_grad_f", "nlp_jac_g", "nlp_hess_l"):
        assert all(hash(s.get_function(fn)) == hash(cold_solver.get_function(fn)) for s in warm_solvers), fn


def test_failure_message_says_what_was_tried(cart):
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    ok = swing_up(eqs, ex, 20).solve(ex.params)
    with pytest.raises(solvers.OptimizationError) as info:
        swing_up(eqs, ex, 20, bounds={u: (-0.1, 0.1)}).solve(ex.params, guess=ok)
    msg = str(info.value)
    assert "warm start" in msg and "cold start from the same guess" in msg and "mu_init=1e-06" in msg


def test_simulate_guess_uses_the_simulators_stepping_rules(cart):
    """Started 1000 m down the track at 30 m/s, Newton stagnates above 1e-12 at round-off: with the
    absolute convergence test (rtol=0) the VM refuses the step. The guess takes the tolerance a user gives (guess_tol) or the user's own
    simulator, and it is exactly Simulator.run's trajectory."""
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    N, T = 40, 2.0
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=u**2,
                                    initial={"q": [1000, 0.5], "v": [30, 1]}, final={"v": [30, 0]})
    vm = solvers.compile(eqs, backend="vm", rtol=0)
    with pytest.raises(solvers.SolverError):
        vm.run(q0=[1000, 0.5], v0=[30, 1], h=T / N, steps=N, params=ex.params, u=np.full((N, 1), 0.5))
    loose = solvers.compile(eqs, backend="vm", tol=1e-9)
    run = loose.run(q0=[1000, 0.5], v0=[30, 1], h=T / N, steps=N, params=ex.params, u=np.full((N, 1), 0.5))
    G = ocp._initial_guess(ocp._param_vector(ex.params), ocp.spec.initial, ocp.spec.final, ex.params,
                           "simulate", np.full(N, 0.5), simulator=loose)
    assert np.array_equal(G["X"][:2].T, run["q"])
    sol = ocp.solve(ex.params, guess="simulate", u=np.full(N, 0.5), guess_tol=1e-9)
    assert sol.success and sol.trajectory.max_residual <= 1e-8
    assert np.abs(sol["q"][0] - [1000, 0.5]).max() <= 1e-9
    with pytest.raises(ValueError, match="guess_tol"):
        ocp.solve(ex.params, guess="simulate", u=np.full(N, 0.5), simulator=vm)


@pytest.mark.slow
def test_refining_on_a_lie_group_keeps_the_group_and_saves_iterations():
    """Satellite on SO(3): the resampled guess re-derives R_k by the Cayley update from the
    interpolated algebra velocities, so it stays on SO(3); seeded, N = 32 converges in fewer
    iterations than from the straight-line guess, to the same optimum."""
    from dmech.derive.models.optimal_control import satellite

    ex = satellite()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    tau = eqs.inputs["u"]
    c, s = np.cos(1.0), np.sin(1.0)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ocp = solvers.TrajectoryProblem(eqs, N=16, T=5.0, running_cost=sum(t**2 for t in tau),
                                    initial={"g": np.eye(3).ravel(), "omega": [0, 0, 0]},
                                    final={"g": R.ravel(), "omega": [0, 0, 0]}, bounds={t: (-1, 1) for t in tau})
    coarse = ocp.solve(ex.params)
    fine = ocp.with_N(32)
    G = fine._initial_guess(fine._param_vector(ex.params), fine.spec.initial, fine.spec.final, ex.params,
                            coarse, None)
    Rs = G["X"][:9].T.reshape(-1, 3, 3)
    assert np.abs(np.einsum("kji,kjl->kil", Rs, Rs) - np.eye(3)).max() <= 1e-12
    seeded, cold = fine.solve(ex.params, guess=coarse), fine.solve(ex.params)
    assert seeded.success and seeded.cost == pytest.approx(cold.cost, rel=1e-9)
    assert seeded.iterations < cold.iterations


@pytest.mark.skipif(solvers.find_compiler() is None, reason="needs a C compiler")
def test_default_simulate_guess_runs_where_a_users_run_does(cart):
    """Without guess_tol the guess is solvers.compile(eqs)'s run (C, default tolerances, which scale
    with the residual's terms): it succeeds where a user's run does, where the VM-only guess of
    before refused the steps that stagnate at round-off."""
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    N = 40
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=2.0, running_cost=u**2,
                                    initial={"q": [1000, 0.5], "v": [30, 1]}, final={"v": [30, 0]})
    users = solvers.compile(eqs).run(q0=[1000, 0.5], v0=[30, 1], h=2.0 / N, steps=N, params=ex.params,
                                     u=np.full((N, 1), 0.5))
    G = ocp._initial_guess(ocp._param_vector(ex.params), ocp.spec.initial, ocp.spec.final, ex.params,
                           "simulate", np.full(N, 0.5))
    assert np.array_equal(G["X"][:2].T, users["q"])
    sol = ocp.solve(ex.params, guess="simulate", u=np.full(N, 0.5))
    assert sol.success
