"""solvers.ocp.collocation_reference (the continuous-time reference the notebook and the benchmark
use) against closed forms, its input checks, and TrajectoryProblem.solve(verbose=...)."""
from __future__ import annotations

import pickle

import casadi as ca
import numpy as np
import pytest

from dmech import derive
from dmech import solvers
from dmech.solvers.ocp import collocation_matrices, collocation_reference


def test_double_integrator_minimum_energy_is_the_closed_form():
    """min ∫ u² with x'' = u, rest at 0 to rest at 1 in T: Pontryagin gives u = 6/T² - 12 t/T³,
    x = 3 (t/T)² - 2 (t/T)³, cost 12/T³. u is linear and x cubic, so Gauss collocation of degree
    >= 2 is exact at any N: checks the matrices, the cost quadrature and the layout of the result."""
    T = 2.0
    ref = collocation_reference(lambda x, u: [x[1], u[0]], N=3, T=T, initial=[0, 0], final=[1, 0], n_u=1,
                                degree=3)
    assert ref.success and ref.status == "Solve_Succeeded"
    assert ref.cost == pytest.approx(12 / T**3, rel=1e-10)
    s = ref.t / T
    assert np.abs(ref.states[:, 0] - (3 * s**2 - 2 * s**3)).max() <= 1e-9
    assert np.abs(ref.states[:, 1] - (6 * s - 6 * s**2) / T).max() <= 1e-9
    assert ref.node_times.shape == (3, 3) and ref.controls.shape == (3, 3, 1)
    u_exact = 6 / T**2 - 12 * ref.node_times / T**3
    assert np.abs(ref.controls[..., 0] - u_exact).max() <= 1e-8


def test_bounds_free_ends_and_running_cost():
    """An active input bound: min ∫ u² + x² (any l(x, u)) with |u| <= 0.5 and a free final
    velocity (NaN). The bound holds at every node and is active; the final position is met."""
    ref = collocation_reference(lambda x, u: ca.vertcat(x[1], u[0]), N=10, T=2.0, initial=[0, 0],
                                final=[1, np.nan], n_u=1, degree=3, input_bounds=([-0.5], [0.5]),
                                running_cost=lambda x, u: u[0] ** 2 + x[0] ** 2)
    assert ref.success
    assert ref.controls.max() == pytest.approx(0.5, abs=1e-7) and ref.controls.min() >= -0.5 - 1e-8
    assert ref.states[-1, 0] == pytest.approx(1.0, abs=1e-9)


def test_collocation_matrices_integrate_and_differentiate_polynomials_exactly():
    tau, C, D, B = collocation_matrices(3)
    assert tau[0] == 0 and np.all(np.diff(tau) > 0) and tau[-1] < 1
    f = tau**3 - 2 * tau                      # degree 3: represented exactly by the 4 Lagrange values
    assert C.T @ f == pytest.approx(3 * tau**2 - 2, abs=1e-12)
    assert D @ f == pytest.approx(-1.0, abs=1e-12)
    g = tau**5                                # Gauss quadrature of 3 points is exact to degree 5
    assert B @ g == pytest.approx(1 / 6, abs=1e-13)


@pytest.mark.parametrize("kw, match", [
    (dict(ode=1.0), "callable"),
    (dict(N=0), "N must be a positive integer"),
    (dict(T=-1.0), "T must be a positive"),
    (dict(final=[1, 0, 0]), "final has 3 entries"),
    (dict(ode=lambda x, u: [x[1]]), r"returned shape \(1, 1\), expected \(2, 1\)"),
    (dict(input_bounds=([1.0], [0.0])), "lower bound exceeds"),
    (dict(degree=0), "degree must be a positive integer"),
])
def test_bad_input_is_a_clear_error(kw, match):
    args = dict(ode=lambda x, u: [x[1], u[0]], N=4, T=1.0, initial=[0, 0], final=[1, 0], n_u=1) | kw
    with pytest.raises((ValueError, TypeError), match=match):
        collocation_reference(**args)


def test_infeasible_problem_raises_optimization_error_that_pickles():
    """|u| <= 0.1 cannot move the mass by 1 in T = 1 (at most 0.05): Ipopt fails; an error, not a result."""
    with pytest.raises(solvers.OptimizationError, match="collocation_reference: Ipopt failed") as info:
        collocation_reference(lambda x, u: [x[1], u[0]], N=4, T=1.0, initial=[0, 0], final=[1, 0], n_u=1,
                              degree=2, input_bounds=([-0.1], [0.1]), ipopt_options={"max_iter": 50})
    assert info.value.max_violation > 1e-3 and info.value.solution.success is False
    again = pickle.loads(pickle.dumps(info.value))
    assert str(again) == str(info.value)


def test_solve_verbose_shows_the_ipopt_log_for_that_solve_only(capfd):
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    ocp = solvers.TrajectoryProblem(eqs, N=20, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [1, np.pi], "v": [0, 0]}, bounds={u: (-20, 20)})
    quiet = ocp.solve(ex.params)
    assert "iter    objective" not in capfd.readouterr().out
    loud = ocp.solve(ex.params, verbose=True)
    out = capfd.readouterr().out
    assert "iter    objective" in out and "EXIT: Optimal Solution Found" in out
    assert loud.cost == pytest.approx(quiet.cost, rel=1e-12)
    ocp.solve(ex.params)                                   # the problem itself stays quiet
    assert "iter    objective" not in capfd.readouterr().out
    # a problem made verbose is silenced per solve
    vocp = solvers.TrajectoryProblem(eqs, N=20, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                     final={"q": [1, np.pi], "v": [0, 0]}, bounds={u: (-20, 20)}, verbose=True)
    vocp.solve(ex.params, verbose=False)
    assert "iter    objective" not in capfd.readouterr().out
    vocp.solve(ex.params)
    assert "iter    objective" in capfd.readouterr().out


def test_solves_do_no_sympy_work(monkeypatch):
    """The solve path (guess, resampling of another N's solution, results) is free of sympy: a
    second problem's solves run with sympy's free-symbol walk disabled (it used to be walked on
    every guess, milliseconds per solve)."""
    import sympy as sp

    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    kw = dict(T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]},
              bounds={u: (-20, 20)})
    coarse, fine = solvers.TrajectoryProblem(eqs, N=10, **kw), solvers.TrajectoryProblem(eqs, N=20, **kw)

    def walked(self):
        raise AssertionError("sympy free_symbols walked during a solve")

    monkeypatch.setattr(sp.Basic, "free_symbols", property(walked))
    sc = coarse.solve(ex.params)
    sf = fine.solve(ex.params, guess=sc)
    assert sc.success and sf.success and sf.stats["attempts"][0][0].startswith("warm start")
    assert sf.stats["t_proc_total"] > 0 and sf.stats["t_wall_total"] > 0   # CasADi's timers of the call
