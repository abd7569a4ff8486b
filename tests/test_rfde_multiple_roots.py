"""Multiple characteristic roots: found, placed and counted (docs/delay_equations.md).

The models realise closed forms. For m >= 2, f(mu) = mu + sum_k c_k e^{-k mu h} (h = 1/(m - 1)) with
f(0) = f'(0) = ... = f^(m-1)(0) = 0 (a Vandermonde system for c_k); shifted by lambda = mu + s it is the
scalar RFDE x' = (s - c_0) x - sum_k c_k e^{k s h} x(t - k h), whose characteristic function
lambda - (s - c_0) + sum_k c_k e^{k s h} e^{-k h lambda} = f(lambda - s) has an m-fold root at lambda = s
(m = 4 is x' = (11/2 + s) x - 9 e^{s/3} x(t - 1/3) + (9/2) e^{2s/3} x(t - 2/3) - e^s x(t - 1)).
For m = 1, x' = (s - 1) x + e^s x(t - 1): lambda = s - 1 + W_0(e) = s, the rightmost root (Lambert W).
Products: a coupled, similarity-transformed 2 x 2 system with det Delta = f_2 f_3 (5-fold at s), and
complex pairs from a 2 x 2 real form of a complex scalar equation (det Delta = F(lambda) conj(F(conj lambda))).
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import sympy as sp

from dmech import derive, solvers
from dmech.derive import NonlinearRFDE

s = sp.Symbol("s", real=True)


def _coefficients(m: int):
    h = sp.Rational(1, m - 1)
    c = sp.symbols(f"c0:{m}")
    sol = sp.solve([sum(c[k] * k**j for k in range(m)) - (1 / h if j == 1 else 0) for j in range(m)], c)
    return h, [sol[ck] for ck in c]


def fold(m: int) -> derive.LinearRFDE:
    """A scalar RFDE with an m-fold characteristic root at lambda = s (see the module docstring)."""
    if m == 1:
        return derive.LinearRFDE(A0=[[s - 1]], delays=[(1, [[sp.exp(s)]])], params=[s], name="fold1")
    h, c = _coefficients(m)
    return derive.LinearRFDE(A0=[[s - c[0]]], delays=[(k * h, [[-c[k] * sp.exp(k * s * h)]]) for k in range(1, m)],
                             params=[s], name=f"fold{m}")


def product_five() -> derive.LinearRFDE:
    """det Delta = f_2(lambda - s) f_3(lambda - s): a 5-fold root at s, in a coupled non-triangular system."""
    _, c2 = _coefficients(2)
    _, c3 = _coefficients(3)
    P = sp.Matrix([[1, 1], [1, 2]])
    A0 = sp.Matrix([[s - c2[0], 1], [0, s - c3[0]]])
    half = sp.Matrix([[0, 0], [0, -c3[1] * sp.exp(s / 2)]])
    one = sp.Matrix([[-c2[1] * sp.exp(s), 0], [0, -c3[2] * sp.exp(s)]])
    return derive.LinearRFDE(A0=P * A0 * P.inv(), delays=[(sp.Rational(1, 2), P * half * P.inv()),
                                                          (1, P * one * P.inv())], params=[s], name="product_five")


def complex_fold(m: int, omega) -> derive.LinearRFDE:
    """m-fold roots at s +- i omega: the complex equation of :func:`fold` shifted by s + i omega, as a real
    2 x 2 system (a + i b acts as a I + b J, J^2 = -I)."""
    h, c = _coefficients(m)
    lam0 = s + sp.I * omega
    J = sp.Matrix([[0, -1], [1, 0]])

    def real_form(z):
        z = sp.expand_complex(z)
        return sp.re(z) * sp.eye(2) + sp.im(z) * J
    return derive.LinearRFDE(A0=real_form(lam0 - c[0]), params=[s], name=f"complex_fold{m}",
                             delays=[(k * h, real_form(-c[k] * sp.exp(k * lam0 * h))) for k in range(1, m)])


def _roots(model, value, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # no candidate is dropped with a warning either
        return solvers.characteristic_roots(model, {s: value}, **kw)


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("value", [-0.05, 0.0, 0.1, 0.7])
def test_an_m_fold_real_root_is_found_real_and_counted(m, value):
    spec = _roots(fold(m), value, count=3)
    root = spec.roots[0]
    assert spec.multiplicities[0] == m, (spec.roots, spec.multiplicities)
    assert root.imag == 0.0                                     # a real multiple root is real
    assert abs(root.real - value) < {1: 1e-14, 2: 1e-13, 3: 1e-12, 4: 1e-11, 5: 1e-10}[m], root - value
    assert np.all(spec.multiplicities[1:] == 1) and np.all(spec.roots[1:].real < value - 0.2)


@pytest.mark.parametrize("m", [3, 4, 5])
def test_verdicts_on_both_sides_of_the_boundary(m):
    assert _roots(fold(m), -0.01, count=1).verdict == "asymptotically stable"
    at = _roots(fold(m), 0.0, count=1)
    assert not at.stable and at.verdict == "marginal" and at.multiplicities[0] == m
    assert _roots(fold(m), 0.01, count=1).verdict == "unstable"


@pytest.mark.parametrize("N", [20, 40, 80, 160])
def test_the_fourfold_root_is_not_dropped_at_any_discretisation(N):
    """Newton lands in the rounding noise around a 4-fold root; the old circle (radius ~5e-5, inside the
    noise) saw no zero and dropped it silently, reporting 'asymptotically stable' (abscissa -1.755)."""
    for value in (0.0, 0.1):
        spec = _roots(fold(4), value, N=N, count=2)
        assert abs(spec.abscissa - value) < 1e-11 and spec.multiplicities[0] == 4
        assert spec.verdict == ("marginal" if value == 0 else "unstable")
    assert solvers.stability(fold(4), {s: -0.1}, N=N).abscissa == pytest.approx(-0.1, abs=1e-11)


def test_beyond_four_a_sixfold_root_among_others():
    """For m = 6 the construction has a simple pair to the right (Re 0.188 at s = 0); the 6-fold root is
    still found at s, with its multiplicity."""
    spec = _roots(fold(6), 0.0, count=5)
    six = [(z, k) for z, k in zip(spec.roots, spec.multiplicities) if k > 1]
    assert len(six) == 1 and six[0][1] == 6 and abs(six[0][0]) < 1e-8 and six[0][0].imag == 0
    assert spec.verdict == "unstable" and abs(spec.abscissa - 0.18791689363216) < 1e-12


@pytest.mark.parametrize("value", [-0.05, 0.0, 0.1])
def test_a_fivefold_root_of_a_coupled_product(value):
    spec = _roots(product_five(), value, count=4)
    assert spec.multiplicities[0] == 5 and spec.roots[0].imag == 0 and abs(spec.roots[0] - value) < 1e-10
    assert spec.verdict == {-0.05: "asymptotically stable", 0.0: "marginal", 0.1: "unstable"}[value]


@pytest.mark.parametrize("m, omega", [(2, 1.5), (3, 2), (4, 3)])
def test_multiple_complex_pairs(m, omega):
    for value in (-0.05, 0.0, 0.1):
        spec = _roots(complex_fold(m, omega), value, count=4)
        assert list(spec.multiplicities[:2]) == [m, m]
        pair = sorted(spec.roots[:2], key=lambda z: z.imag)
        assert abs(pair[0] - (value - 1j * omega)) < 1e-11 and abs(pair[1] - (value + 1j * omega)) < 1e-11
        assert spec.verdict == {-0.05: "asymptotically stable", 0.0: "marginal", 0.1: "unstable"}[value]


def test_linearised_stability_of_a_nonlinear_version():
    """x' = (11/2 + s) x - 9 e^{s/3} x_1 + (9/2) e^{2s/3} x_2 - e^s x_3 - x^3: the linearisation at 0 is the
    4-fold example; before, it inherited the dropped root and called s = 0.1 asymptotically stable."""
    x, x1, x2, x3 = sp.symbols("x x_1 x_2 x_3", real=True)
    R = sp.Rational
    rhs = (R(11, 2) + s) * x - 9 * sp.exp(s / 3) * x1 + R(9, 2) * sp.exp(2 * s / 3) * x2 - sp.exp(s) * x3 - x**3
    model = NonlinearRFDE(x=[x], delays=[(R(1, 3), [x1]), (R(2, 3), [x2]), (1, [x3])], rhs=[rhs], params=[s],
                          name="fourfold_nl")
    for value, verdict in ((R(-1, 20), "asymptotically stable"), (0, "marginal"), (R(1, 10), "unstable")):
        eqs = solvers.linearised_stability(model, {s: value}, box=[(-0.5, 0.5)])
        assert len(eqs) == 1 and eqs[0].equilibrium[0] == 0
        assert eqs[0].verdict == verdict
        spec = eqs[0].spectrum
        assert spec.multiplicities[0] == 4 and abs(spec.roots[0] - float(value)) < 1e-11


def test_a_spurious_candidate_right_of_the_abscissa_is_reported():
    """A candidate that no root explains is never dropped silently. A too-coarse discretisation (N = 12) of
    x' = -800 x + x(t - 1) has eigenvalues near -3.95 +- 17.86i, right of the true abscissa -6.676 (Lambert
    W); circles around them certify that no root is there, and the drop is reported."""
    m = derive.LinearRFDE(A0=[[-800]], delays=[(1, [[1]])], name="stiff_multiple")
    with pytest.warns(solvers.AccuracyWarning, match=r"right of the reported abscissa -6\.67623.*has no root within"):
        spec = solvers.characteristic_roots(m, N=12, count=2)
    assert abs(spec.abscissa - solvers.lambert_roots(-800, 1, 1, [0])[0].real) < 1e-12
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # resolved: nothing to report
        assert solvers.characteristic_roots(m, N=40, count=2).abscissa == spec.abscissa
