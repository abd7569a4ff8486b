"""Variation of constants: direct solution = pointwise formula = M^p Riemann integral."""
import numpy as np
import pytest

from dmech import solvers
from dmech.derive import method_of_steps
from dmech.derive.models import delayed_oscillator, hayes, negative_feedback


@pytest.mark.parametrize("make", [hayes, negative_feedback, delayed_oscillator])
def test_direct_equals_pointwise_formula(make):
    ex = make(forced=True)
    h, times = 1 / 16, np.array([0.5, 1.0, 2.0, 3.0])
    direct = solvers.solve_rfde(ex.model, ex.history, 3, h, ex.params)
    pw = solvers.voc_pointwise(ex.model, ex.history, times, h, ex.params)
    assert np.abs(pw - direct(times)).max() < 1e-11
    hom = solvers.solve_rfde(ex.model, ex.history, 3, h, ex.params, forced=False)
    assert np.abs(direct(times) - hom(times)).max() > 0.05  # the forcing matters: the identity is not trivial
    if not ex.model.distributed:  # and both are the exact solution
        exact = method_of_steps(ex.model, ex.history, 3, params=ex.params).numeric()
        assert np.abs(pw - exact(times)).max() < 1e-11


@pytest.mark.parametrize("make, value_order", [(negative_feedback, 2), (delayed_oscillator, 2)])
def test_mp_riemann_sums_converge_to_the_segment(make, value_order):
    """x_t = T(t) phi + int_0^t T(t-s) X_0 f(s) ds: midpoint Riemann sums converge in M^p (p = 1, 2).

    The integrand s -> X(t - s + theta) f(s) jumps at s = t + theta (X jumps from 0 to I at 0), so
    the L^p part converges at order 1; the value at 0 sees a smooth integrand: order 2.
    """
    ex = make(forced=True)
    h, t = 1 / 16, 2.0
    sol = solvers.solve_rfde(ex.model, ex.history, t, h, ex.params)
    r = float(ex.model.r())
    grid = solvers.mp_grid(r, h / 8)  # fine enough to resolve the Riemann sums' staircases
    target = solvers.segment(sol, t, grid)
    solver = solvers.compile_rfde(ex.model)
    X = solver.fundamental_matrix(t, h, ex.params)
    hom = solver.solve(ex.history, t, h, ex.params, forced=False)
    Qs = [32, 64, 128, 256, 512]
    e2, e1, e0 = [], [], []
    for Q in Qs:
        d = solvers.voc_mp(ex.model, ex.history, t, h, Q, ex.params, grid=grid, X=X, hom=hom) - target
        e2.append(d.norm(2))
        e1.append(d.norm(1))
        e0.append(np.abs(d.value0).max())
    for e, order in ((e2, 1), (e1, 1), (e0, value_order)):
        obs = np.log2(np.array(e[:-1]) / e[1:])
        assert np.all(np.diff(e) < 0), e
        assert np.all(np.abs(obs - order) < 0.35), (order, obs)
    assert e2[-1] < 2e-3 and e0[-1] < 1e-5
    assert target.norm(2) > 0.1  # a non-trivial segment


def test_mp_norm_and_grid_checks():
    ex = hayes()
    sol = solvers.solve_rfde(ex.model, ex.history, 1, 1 / 8, ex.params)
    grid = solvers.mp_grid(1.0, 1 / 8, nodes=6)
    x0 = solvers.segment(sol, 0.0, grid)  # the initial data: (1, -1 on [-1,-1/2), 1/2 on [-1/2, 0))
    assert abs(x0.norm(2) - np.sqrt(1 + 0.5 * 1 + 0.5 * 0.25)) < 1e-14
    assert abs(x0.norm(1) - (1 + 0.5 + 0.25)) < 1e-14
    with pytest.raises(ValueError, match="p in"):
        x0.norm(np.inf)
    with pytest.raises(ValueError, match="must divide"):
        solvers.mp_grid(1.0, 0.3)
    # segments know their function: on different grids they are compared on the union of the cells
    coarse = solvers.segment(sol, 0.0, solvers.mp_grid(1.0, 1 / 4))
    assert (x0 - coarse).norm(2) == 0.0
    plain = solvers.MpElement(coarse.value0, coarse.theta, coarse.weights, coarse.values)
    with pytest.raises(ValueError, match="different grids"):
        x0 - plain


def test_mp_norm_of_a_fine_riemann_sum_does_not_depend_on_the_grid():
    """With Riemann cells (1/128) finer than the grid cells (1/16) the staircase used to be
    sampled at Gauss nodes only (norm 18 % low at Q = 512); now its jumps are cell edges."""
    ex = negative_feedback(forced=True)
    h, t = 1 / 16, 2.0
    solver = solvers.compile_rfde(ex.model)
    sol = solver.solve(ex.history, t, h, ex.params)
    X = solver.fundamental_matrix(t, h, ex.params)
    hom = solver.solve(ex.history, t, h, ex.params, forced=False)
    norms = []
    for grid in (solvers.mp_grid(1.0, h), solvers.mp_grid(1.0, h / 32)):
        d = solvers.voc_mp(ex.model, ex.history, t, h, 256, ex.params, grid=grid, X=X, hom=hom) - solvers.segment(sol, t, grid)
        norms.append(d.norm(2))
    assert abs(norms[0] / norms[1] - 1) < 1e-10, norms


def test_mp_value_at_zero_is_second_order_with_a_forcing_jump_inside_a_cell():
    """Hayes' forcing jumps at t = 3/2; for Q = 2^k + 1 equal cells the jump is inside a cell (order 1).
    The partition puts the jump on a cell edge: order 2."""
    ex = hayes(forced=True)
    h, t = 1 / 16, 2.0
    solver = solvers.compile_rfde(ex.model)
    target = solvers.segment(solver.solve(ex.history, t, h, ex.params), t, solvers.mp_grid(1.0, h))
    X = solver.fundamental_matrix(t, h, ex.params)
    hom = solver.solve(ex.history, t, h, ex.params, forced=False)
    cuts = solvers.riemann_partition(ex.model, t, 33, ex.params)
    assert np.isclose(cuts, 1.5, atol=1e-15).any() and len(cuts) == 34
    e0 = [abs((solvers.voc_mp(ex.model, ex.history, t, h, Q, ex.params, X=X, hom=hom) - target).value0).max()
          for Q in (33, 65, 129, 257)]
    orders = np.log2(np.array(e0[:-1]) / e0[1:])
    assert np.all(np.abs(orders - 2) < 0.1), orders
