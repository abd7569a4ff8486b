"""What a trajectory solve reports is what it reached: an acceptable-level stop is success only
with the constraints within constr_viol_tol; bounds with inf/NaN and linearly dependent boundary
conditions are named before or instead of an Ipopt status; solve_refined keeps the levels it
solved; the library's option mappings cannot be edited by accident."""
from __future__ import annotations

import numpy as np
import pytest

from dmech import derive, solvers
from dmech.solvers.ocp import _problem
from tests.test_optimal_control import swing_up


@pytest.fixture(scope="module")
def cart():
    ex = derive.models.cart_pole()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


@pytest.mark.parametrize("options", [
    {"acceptable_tol": 1e-2, "acceptable_iter": 1},                     # a common recipe
    {"acceptable_tol": 1e3, "acceptable_iter": 1, "acceptable_constr_viol_tol": 1e3,
     "acceptable_dual_inf_tol": 1e10, "acceptable_compl_inf_tol": 1e3},  # loose everything
])
def test_acceptable_stop_with_violated_constraints_is_not_success(cart, options):
    """Ipopt returns 'Solved_To_Acceptable_Level' (its success flag set) with dynamics residuals of
    1e-7 .. 0.35; constr_viol_tol = 1e-10 is what success promises, so this is an error that says
    which level was reached and by how much the constraints miss (it was success=True)."""
    ex, eqs = cart
    with pytest.raises(solvers.OptimizationError, match="acceptable level") as info:
        swing_up(eqs, ex, 40, ipopt_options=options).solve(ex.params)
    err = info.value
    assert err.max_violation > 1e-10 and "constr_viol_tol" in str(err)
    assert err.solution is not None and err.solution.level == "acceptable" and not err.solution.success


def test_acceptable_stop_within_the_tolerance_is_success_and_says_so(cart):
    """With constr_viol_tol loosened to what the acceptable stop reaches, the result is a success
    whose level is 'acceptable' (not 'optimal'), with a warning."""
    ex, eqs = cart
    opts = {"acceptable_tol": 1e-2, "acceptable_iter": 1, "constr_viol_tol": 1e-3}
    with pytest.warns(solvers.AccuracyWarning, match="acceptable level"):
        sol = swing_up(eqs, ex, 40, ipopt_options=opts).solve(ex.params)
    assert sol.success and sol.level == "acceptable" and sol.max_violation <= 1e-3
    full = swing_up(eqs, ex, 40).solve(ex.params)
    assert full.level == "optimal" and full.max_violation <= 1e-8


@pytest.mark.parametrize("bound, match", [
    ((np.inf, np.inf), "admits no finite value"),
    ((-np.inf, -np.inf), "admits no finite value"),
    ((np.nan, 1.0), "has a NaN"),
    ((0.0, np.nan), "has a NaN"),
])
def test_bounds_with_inf_or_nan_are_named(cart, bound, match):
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    with pytest.raises(ValueError, match=match):
        swing_up(eqs, ex, 20, bounds={u: bound}).solve(ex.params)


@pytest.mark.parametrize("final, named", [
    ({"q": [1, 0], "v": [0, 0]}, ["final condition on y", "final condition on p_y"]),
    ({"q": [1, 0]}, ["final condition on y"]),
])
def test_dependent_boundary_conditions_are_named(final, named):
    """Two free particles, a force on x only: y(T) (and its momentum) follow from the initial data,
    so giving them again makes the equality constraints rank deficient (Ipopt: Restoration_Failed,
    read before as 'may be infeasible'). The error names the conditions involved."""
    q, v = derive.coordinates("x y")
    (w,) = derive.inputs("w")
    model = derive.Model(q, v, lagrangian=(v[0]**2 + v[1]**2) / 2, forces=[w, 0], inputs=[w], name="pair")
    eqs = derive.euler_lagrange(model, "midpoint")
    (u,) = eqs.inputs["u"]
    prob = solvers.TrajectoryProblem(eqs, N=20, T=1.0, running_cost=u**2,
                                     initial={"q": [0, 0], "v": [0, 0]}, final=final)
    with pytest.raises(solvers.OptimizationError, match="linearly dependent") as info:
        prob.solve({})
    assert all(n in str(info.value) for n in named), str(info.value)
    # leaving y free at the end solves
    free = solvers.TrajectoryProblem(eqs, N=20, T=1.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                     final={"q": [1, np.nan], "v": [0, np.nan]}).solve({})
    assert free.success and abs(free["q"][-1, 1]) <= 1e-10


def test_solve_refined_returns_the_levels_it_solved(cart, monkeypatch):
    """A level after the first that fails ends the refinement with the solved levels, the failure
    and an AccuracyWarning (it raised, discarding them). The failure is forced: the finer problems
    get max_iter = 1."""
    ex, eqs = cart
    prob = swing_up(eqs, ex, 20)
    with_N = _problem.TrajectoryProblem.with_N

    def starved(self, N):
        out = with_N(self, N)
        if N >= 80:
            out = swing_up(eqs, ex, N, ipopt_options={"max_iter": 1})
        return out

    monkeypatch.setattr(_problem.TrajectoryProblem, "with_N", starved)
    with pytest.warns(solvers.AccuracyWarning, match="stopped at N = 80"):
        rep = prob.solve_refined(ex.params, [20, 40, 80, 160])
    assert rep.Ns == [20, 40] and len(rep.solutions) == 2
    N, err = rep.failed
    assert N == 80 and isinstance(err, solvers.OptimizationError)
    assert rep.requested == [20, 40, 80, 160]


def test_library_defaults_are_read_only():
    for mapping in (solvers.DEFAULT_IPOPT_OPTIONS, _problem.WARM_START_OPTIONS, _problem.TRANSCRIPTIONS):
        with pytest.raises(TypeError):
            mapping["tol"] = 1.0
    assert solvers.DEFAULT_IPOPT_OPTIONS["tol"] == 1e-10
