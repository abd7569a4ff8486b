"""The Melnikov analysis says what it found: errors name the problem, verdicts do not overstate.

- a NaN (or infinite) parameter value is refused up front, naming the parameter (it used to pass
  and surface later as "orbits ... are not star-shaped", with an empty list of orbits);
- g that is not finite on the orbits is named as such, not as orbits that are not star-shaped;
- an exponentially small first harmonic of the homoclinic M(tau) (Duffing at nu = 20, c_1 = 2.0e-13,
  computed correctly) is reported as below the resolution, not as "M(tau) is constant";
- the pendulum's separatrix joins two different saddles: its simple zeros are transverse
  heteroclinic points, not homoclinic ones;
- div g_0 = 0 identically is said to be so (Green gives M = 0, no conclusion), not "sympy cannot
  decide the sign of div g_0 = 0".
"""
import math

import pytest
import sympy as sp

from dmech import solvers
from dmech.derive import ModelError, PlanarHamiltonian, models


@pytest.mark.parametrize("which, value", [(0, float("nan")), (1, float("nan")), (2, float("nan")), (1, math.inf)])
def test_non_finite_parameter_is_named(which, value):
    ex = models.duffing_well()
    sym = ex.model.params[which]
    with pytest.raises(ModelError, match=rf"parameter {sym} = {value!r} is not a finite number.*finite real value"):
        solvers.melnikov(ex.model, {**ex.params, sym: value}, ex.centre, backend="vm")


def test_perturbation_not_finite_on_the_orbits_is_named():
    ex = models.duffing_well()
    m = ex.model
    x1 = m.x[0]
    gam = m.params[0]
    # log(x1 - 1.2) is NaN on the part of each orbit with x1 < 1.2: the orbits themselves are fine
    bad = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=(0, gam * sp.log(x1 - 1.2)), params=m.params,
                            frequency=m.frequency, name="duffing_log")
    A = solvers.melnikov(bad, ex.params, ex.centre, alpha_range=(-0.2, -0.1), backend="vm")
    with pytest.raises(solvers.MelnikovError, match=r"integrals of g along the orbits .* r = \[0\.\d+.*not finite"):
        A.period([-0.15])


def test_exponentially_small_harmonic_is_not_called_constant():
    ex = models.duffing_well()
    nu = ex.model.params[2]
    A = solvers.melnikov(ex.model, {**ex.params, nu: 20.0}, ex.centre)
    hm = A.homoclinic()
    # G&H 4.5: c_1 = -i sqrt2 gamma pi nu sech(pi nu / 2) / 2 = -2.018e-13 i, far below 1e-10 x scale
    c1 = -0.5j * math.sqrt(2) * 0.1 * math.pi * 20.0 / math.cosh(math.pi * 10.0)
    assert abs(hm.coefficients[1] - c1) < 1e-3 * abs(c1) and hm.is_constant
    v = A.homoclinic_verdict(hm)
    assert v.status == "inconclusive"
    assert "is constant" not in v.statement
    assert "below the resolution" in v.statement and "exponentially small" in v.statement
    assert "|c_1| = 2.02e-13" in v.statement


def test_constant_homoclinic_melnikov_function_is_still_called_constant():
    ex = models.hamiltonian_perturbation()      # autonomous g: M(tau) has no harmonics at all
    A = solvers.melnikov(ex.model, ex.params, ex.centre)
    v = A.homoclinic_verdict()
    assert v.status == "does not apply" and "M(tau) is constant" in v.statement


def test_pendulum_separatrix_gives_heteroclinic_points():
    ex = models.forced_pendulum()
    delta = ex.model.params[1]
    P = solvers.melnikov(ex.model, {**ex.params, delta: 0.005}, ex.centre, alpha_range=(-0.9, 0.9))
    hm = P.homoclinic(direction=(0, 1))
    assert hm.kind == "heteroclinic" and hm.simple.sum() == 2
    v = P.homoclinic_verdict(hm)
    assert "transverse heteroclinic points" in v.evidence[1] and "homoclinic" not in v.evidence[1]
    duffing = models.duffing_well()
    D = solvers.melnikov(duffing.model, duffing.params, duffing.centre)
    assert "transverse homoclinic points: Smale-Birkhoff" in D.homoclinic_verdict().evidence[1]


def test_identically_zero_divergence_is_said_to_be_so():
    ex = models.duffing_well()
    undamped = solvers.melnikov(ex.model, {**ex.params, ex.model.params[1]: 0.0}, ex.centre)
    f3 = undamped.first_integral_test().hypotheses["F3"]
    assert not f3.ok
    assert "cannot decide" not in f3.how
    assert "div g_0 = 0 identically" in f3.how and "Green" in f3.how and "no conclusion" in f3.how
    hp = models.hamiltonian_perturbation()      # g = J grad G: div g = 0
    B = solvers.melnikov(hp.model, hp.params, hp.centre)
    sign, how = B.divergence_test()
    assert sign == 0 and "div g = 0 identically" in how and "M(alpha)" in how and "+0" not in how
