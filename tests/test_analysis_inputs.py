"""Unusual but legal inputs to the analysis tools: refused clearly, never a silent wrong answer.

Lambert-W roots of scalar delay equations, the Melnikov period function near a separatrix and its
input checks, and the RFDE solver's history and dense output.

Duffing well H = y^2/2 - x^2/2 + x^4/4 = alpha in (-1/4, 0): T = 2 K(k) sqrt(2 - k^2) with
alpha = (k^2 - 1)/(2 - k^2)^2 (Guckenheimer & Holmes 4.6). With p = 1 - k^2 (from the quadratic
alpha p^2 + (2 alpha + 1) p + alpha = 0, the root that tends to 0 with alpha) and scipy's
ellipkm1(p) = K(1 - p), T stays accurate up to the separatrix.
"""
import numpy as np
import pytest
import sympy as sp
from scipy.special import ellipkm1

from dmech import derive
from dmech import solvers
from dmech.solvers import RFDEError
from dmech.solvers.planar_hamiltonian._analysis import MelnikovError


def duffing_period(alpha):
    a = np.asarray(alpha, dtype=float)
    p = 2 * a / (-(2 * a + 1) - np.sqrt(1 + 4 * a))   # 1 - k^2, without cancellation
    return 2 * ellipkm1(p) * np.sqrt(1 + p)


@pytest.fixture(scope="module")
def duffing():
    ex = derive.models.duffing_well()
    return solvers.melnikov(ex.model, ex.params, centre=ex.centre)


# -- A3: lambert_roots --------------------------------------------------------------------------------
def test_lambert_roots_refuses_non_integer_branches():
    with pytest.raises(ValueError, match="branches must be integers"):
        solvers.lambert_roots(0.5, 1.0, 1.0, [0.9, -0.5, 1.5])   # was silently [0, 0, 1]
    assert np.array_equal(solvers.lambert_roots(0.5, 1.0, 1.0, [1.0, -1.0]), solvers.lambert_roots(0.5, 1.0, 1.0, [1, -1]))


@pytest.mark.parametrize("a, b, r", [(np.nan, 1.0, 1.0), (0.0, np.inf, 1.0), (0.0, 1.0, np.inf)])
def test_lambert_roots_refuses_non_finite_coefficients(a, b, r):
    with pytest.raises(ValueError, match="finite real number"):
        solvers.lambert_roots(a, b, r, [0])


def test_lambert_roots_without_overflow_matches_characteristic_roots():
    # b r e^{-a r} = e^800 overflowed: the roots were inf + nan i
    lam = solvers.lambert_roots(-800.0, 1.0, 1.0, [0, 1, -1])
    stiff = derive.LinearRFDE(A0=[[-800]], delays=[(1, [[1]])], name="stiff_lambert")
    ref = solvers.characteristic_roots(stiff).roots   # the 10 rightmost
    assert abs(lam[0] - (-6.67623142)) < 1e-8
    assert max(np.min(np.abs(ref - z)) for z in lam) < 1e-9
    # e^{-800} underflowed (a r = +800, b < 0): the roots still satisfy lambda = a + b e^{-lambda r}
    a, b = 800.0, -1.0
    lam = solvers.lambert_roots(a, b, 1.0, [0, -1, 1])
    assert np.all(np.isfinite(lam)) and lam[0] == 800.0 and lam[1].imag == 0.0
    assert np.max(np.abs(lam - a - b * np.exp(-lam)) / (abs(a) + np.abs(b * np.exp(-lam)))) < 1e-13


def test_lambert_roots_b_zero_has_only_the_root_a():
    # was [0.5, -inf + nan i]: lambda = a is the only root, on branch 0
    assert np.array_equal(solvers.lambert_roots(0.5, 0.0, 1.0, [0, 1]), [0.5])
    assert solvers.lambert_roots(0.5, 0.0, 1.0, [1, -1]).size == 0


# -- A4: the period near the separatrix -------------------------------------------------------------
def test_period_near_the_separatrix_is_refused_not_wrong(duffing):
    lo, hi = duffing.family_interval()
    assert lo < -1e-9 < hi
    # were 141.3 (exact 23.50) and 123482.8 (exact 30.40), with period_error ~2 and 3
    for al in (-1e-9, -1e-12):
        with pytest.raises(MelnikovError, match="too close to the end of the family.*raise steps"):
            duffing.period([al])
    with pytest.raises(MelnikovError, match="too close"):
        duffing.period_derivative([-1e-9])
    with pytest.raises(MelnikovError, match="too close"):
        duffing.orbit(-1e-9)


def test_period_is_accurate_on_the_whole_resolved_interval(duffing):
    lo, hi = duffing.resolved_interval()
    assert lo == -0.25 and -1e-4 < hi < -1e-5          # 800 steps: H <= -7.9e-5
    al = np.array([-0.2, -1e-2, -1e-3, -1e-4, hi])
    T = duffing.period(al)
    assert np.max(np.abs(T / duffing_period(al) - 1)) < 1e-8
    with pytest.raises(MelnikovError, match="resolved_interval"):
        duffing.period([hi / 2])


def test_user_alpha_range_beyond_the_resolution_is_refused():
    ex = derive.models.duffing_well()
    with pytest.raises(MelnikovError, match="alpha_range = .*too close"):
        solvers.melnikov(ex.model, ex.params, centre=ex.centre, alpha_range=(-0.2, -1e-9))


def test_too_few_steps_are_named():
    ex = derive.models.duffing_well()
    # the default range backed off to an inverted one and named an alpha the user never gave
    with pytest.raises(MelnikovError, match="steps=16 .*raise steps"):
        solvers.melnikov(ex.model, ex.params, centre=ex.centre, steps=16, backend="vm")
    A = solvers.melnikov(ex.model, ex.params, centre=ex.centre, steps=16, backend="vm", alpha_range=(-0.24, -0.2))
    lo, hi = A.resolved_interval()
    assert lo == -0.25 and -0.2 < hi < -0.05
    with pytest.raises(MelnikovError, match="steps=16"):
        A.period([-0.01])


# -- B6: Melnikov input shapes and arguments -----------------------------------------------------------
def test_melnikov_query_shapes(duffing):
    assert duffing.period([]).shape == (0,) and duffing.period_derivative([]).shape == (0,)
    with pytest.raises(MelnikovError, match="1-D sequence"):
        duffing.period([[-0.1]])


@pytest.mark.parametrize("kw, match", [
    (dict(centre=(1, 0, 0)), "centre must be a 2-vector"),
    (dict(steps=0), "steps must be an integer >= 16"),
    (dict(steps=8), "steps must be an integer >= 16"),
    (dict(steps=800.5), "steps must be an integer"),
    (dict(shoot_steps=0), "shoot_steps must be an integer >= 1"),
    (dict(radius=-1.0), "radius must be a positive finite number"),
])
def test_melnikov_arguments_checked_up_front(kw, match):
    ex = derive.models.duffing_well()
    with pytest.raises(MelnikovError, match=match):
        solvers.melnikov(ex.model, ex.params, **({"centre": ex.centre} | kw))


# -- A6: histories that are not bounded, and the dense output's range ------------------------------------
@pytest.mark.parametrize("power", [1, 2])
def test_unbounded_history_segment_is_refused(power):
    ex = derive.models.negative_feedback()
    th = sp.Symbol("theta", real=True)
    phi = derive.History(value0=[1], segment=[1 / th**power], theta=th)
    # were finite numbers that grew with 1/h: 4.75, 6.13, 7.52, 8.90 for 1/theta
    with pytest.raises(RFDEError, match=r"segment\[0\] = .* is inf at theta = 0"):
        solvers.solve_rfde(ex.model, phi, T=2, h=1 / 8, params=ex.params)


def test_non_finite_value0_is_named():
    ex = derive.models.negative_feedback()
    th = sp.Symbol("theta", real=True)
    with pytest.raises(RFDEError, match="value at 0, value0"):
        solvers.solve_rfde(ex.model, derive.History(value0=[sp.nan], segment=[1], theta=th), T=2, h=1 / 8,
                           params=ex.params)


def test_dense_output_refuses_times_before_the_history():
    ex = derive.models.negative_feedback()
    sol = solvers.solve_rfde(ex.model, ex.history, T=2, h=1 / 8, params=ex.params)
    assert sol([-1.0, -0.5])[:, 0].tolist() == [1.0, 1.0]
    for t in (-5.0, -1.0 - 1e-6, 2.5, np.nan):   # t < -r returned 0 while t > T raised
        with pytest.raises(ValueError, match=r"outside \[-r, T\] = \[-1.0, 2.0\]"):
            sol([t])
    X = solvers.fundamental_matrix(ex.model, 2, 1 / 8, ex.params)
    assert X([-0.5])[0, 0, 0] == 0.0
    with pytest.raises(ValueError, match="outside"):
        X([-3.0])


@pytest.mark.parametrize("count", [1, 2, 3])
def test_characteristic_roots_rightmost_on_a_vertical_chain(count):
    """x' = -800 x + x(t - 1): its roots lie on a nearly vertical chain (Re -6.6762 at Im 0 ...
    -6.68 at Im 69). With count <= 3 the few candidates taken from the discretisation were
    high-frequency ones and the rightmost root -6.67623 was missed (count=1 gave -6.68 +- 69j).
    The rightmost roots are the Lambert-W branches 0, -1, 1."""
    m = derive.LinearRFDE(A0=[[-800]], delays=[(1, [[1]])], name="stiff_chain")
    got = solvers.characteristic_roots(m, count=count).roots
    want = solvers.lambert_roots(-800.0, 1.0, 1.0, [0, -1, 1])   # the real root, then the pair
    assert len(got) == count
    assert abs(got[0] - want[0]) < 1e-9                        # the rightmost: the real root
    assert all(min(abs(z - w) for w in want) < 1e-9 for z in got)
