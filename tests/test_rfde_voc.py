"""Variation of constants: direct solution = pointwise formula = M^p Riemann integral."""
import numpy as np
import pytest

import solvers
from derive import method_of_steps
from derive.models import delayed_oscillator, hayes, negative_feedback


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
        exact = method_of_steps(ex.model, ex.history, 3, values=ex.params).numeric()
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
    with pytest.raises(ValueError, match="different grids"):
        x0 - solvers.segment(sol, 0.0, solvers.mp_grid(1.0, 1 / 4))
