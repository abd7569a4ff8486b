"""Characteristic roots (Lambert W, pseudospectral + Newton), stability verdicts and charts."""
import warnings

import numpy as np
import pytest
import sympy as sp
from scipy.optimize import brentq

from dmech import derive
from dmech import solvers
from dmech.derive import ModelError, NonlinearRFDE
from dmech.derive.models import delayed_oscillator, hayes, hutchinson, negative_feedback

a, b, c, k = sp.symbols("a b c k", real=True)


@pytest.mark.parametrize("pa, pb", [(0.0, -1.3), (0.5, -2.0), (-1.0, 0.3), (0.7, 0.2), (-2.0, -5.0)])
def test_pseudospectral_newton_equals_lambert(pa, pb):
    ex = hayes()
    spec = solvers.characteristic_roots(ex.model, {a: pa, b: pb}, count=8)
    lw = solvers.lambert_roots(pa, pb, 1.0, range(-6, 7))
    for z in spec.roots:
        assert np.min(np.abs(lw - z)) < 1e-12 * max(1, abs(z))
        assert abs(z - pa - pb * np.exp(-z)) < 1e-12 * max(1, abs(z))  # the characteristic equation itself
    # the principal branch is the rightmost root, and it is the first one found
    assert abs(spec.roots[0].real - lw[6].real) < 1e-12 and lw[6].real >= lw.real.max() - 1e-14
    assert spec.stable == (lw[6].real < 0)


def test_lambert_branch_point_double_root():
    """x' = -a x(t-1) at a = 1/e: lambda + a e^{-lambda} has the double root -1 (W_0 = W_-1 = -1)."""
    a0 = np.exp(-1)
    l0, lm1 = solvers.lambert_roots(0.0, -a0, 1.0, [0, -1])
    for z in (l0, lm1):
        assert abs(z + 1) < 1e-7  # branch point: the roots are sqrt-sensitive to the rounding of 1/e
    g, dg = (lambda z: z + a0 * np.exp(-z)), (lambda z: 1 - a0 * np.exp(-z))
    assert abs(g(-1.0)) < 1e-15 and abs(dg(-1.0)) < 1e-15  # g(-1) = g'(-1) = 0: a double root
    # just off the branch point: two real roots for a < 1/e, a complex pair for a > 1/e
    lo = solvers.lambert_roots(0.0, -(a0 - 1e-4), 1.0, [0, -1])
    hi = solvers.lambert_roots(0.0, -(a0 + 1e-4), 1.0, [0, -1])
    assert np.all(np.abs(lo.imag) < 1e-15) and lo[0].real > -1 > lo[1].real
    assert abs(hi[0] - np.conj(hi[1])) < 1e-14 and abs(hi[0].imag) > 1e-3
    # the pseudospectral generator has two eigenvalues at -1 (error ~ sqrt of its accuracy)
    F = solvers.CharacteristicFunction(negative_feedback().model, {a: a0})
    ev = np.linalg.eigvals(F.generator_matrix(40))
    assert np.sum(np.abs(ev + 1) < 1e-5) == 2


def test_stability_boundary_pi_over_two():
    m = negative_feedback().model
    for method in ("lambert", "pseudospectral"):
        a_star = solvers.stability_boundary(m, a, (1.0, 2.0), method=method)
        assert abs(a_star - np.pi / 2) < 1e-8, (method, a_star - np.pi / 2)
    # at the boundary the rightmost pair is +- i pi/2
    z = solvers.characteristic_roots(m, {a: np.pi / 2}, count=2).roots
    assert np.allclose(sorted(z.imag), [-np.pi / 2, np.pi / 2], atol=1e-12) and np.abs(z.real).max() < 1e-12
    assert solvers.stability(m, {a: np.pi / 2}).verdict == "marginal"


def test_verdict_agrees_with_simulation_across_the_boundary():
    ex = negative_feedback()
    for av, verdict in ((np.pi / 2 - 0.05, "asymptotically stable"), (np.pi / 2 + 0.05, "unstable")):
        spec = solvers.stability(ex.model, {a: av})
        assert spec.verdict == verdict
        sol = solvers.solve_rfde(ex.model, ex.history, 60, 1 / 16, {a: av})
        early = np.abs(sol.x[(sol.t > 10) & (sol.t <= 20)]).max()
        late = np.abs(sol.x[sol.t > 50]).max()
        # the envelope follows e^{alpha t}: |x| over a window 40 later scales by about e^{40 alpha}
        assert (late < early) == (verdict == "asymptotically stable")
        assert abs(np.log(late / early) / 40 - spec.abscissa) < 0.01


def test_hayes_chart_matches_the_analytic_boundary():
    """Boundary: b = -a (a < 1) and the curve a = w cot w, b = -w / sin w, w in (0, pi)."""
    m = hayes().model
    for w in (0.6, 1.2, np.pi / 2, 2.2, 2.8):
        aw, bw = w / np.tan(w), -w / np.sin(w)
        inside = min(0.2, (-bw - aw) / 2)  # stable for -b in (a, -bw): step inside that interval
        b_star = solvers.stability_boundary(m, b, (bw - 0.3, bw + inside), {a: aw}, method="pseudospectral")
        assert abs(b_star - bw) < 1e-9
    xs, ys = np.linspace(-3, 0.9, 14), np.linspace(-4, 2, 13)
    chart = solvers.stability_chart(m, (a, xs), (b, ys))
    for i, yv in enumerate(ys):
        for j, xv in enumerate(xs):
            if -yv > xv + 0.05:  # b < -a: stable iff -b below the curve; find the curve's -b at this a
                w = brentq(lambda w: w / np.tan(w) - xv, 1e-9, np.pi - 1e-9)
                expected = -yv < w / np.sin(w)
                if abs(-yv - w / np.sin(w)) > 0.05:
                    assert chart.stable[i, j] == expected, (xv, yv)
            elif -yv < xv - 0.05:
                assert not chart.stable[i, j]


def test_general_spectrum_two_dimensional_distributed():
    ex = delayed_oscillator()
    spec = solvers.characteristic_roots(ex.model, ex.params, count=6)
    lam = sp.Symbol("lam")
    det = sp.lambdify(lam, ex.model.subs(ex.params).characteristic_equation(lam), "numpy")
    for z in spec.roots:
        assert abs(det(z)) < 1e-11  # sympy's closed-form characteristic equation (independent of the quadrature)
    # the pseudospectral eigenvalues converge spectrally to the refined root
    F = solvers.CharacteristicFunction(ex.model, ex.params)
    errs = [np.min(np.abs(np.linalg.eigvals(F.generator_matrix(N)) - spec.roots[0])) for N in (4, 8, 16)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-9


def test_chart_for_the_distributed_example_and_bad_bracket():
    ex = delayed_oscillator()
    chart = solvers.stability_chart(ex.model, (c, np.array([0.05, 1.0])), (k, np.array([-0.5, 0.2, 3.0])))
    for i, kv in enumerate(chart.y):
        for j, cv in enumerate(chart.x):
            direct = solvers.stability(ex.model, {c: cv, k: kv})
            assert chart.stable[i, j] == direct.stable
            assert abs(chart.abscissa[i, j] - direct.abscissa) < 1e-12
    with pytest.raises(ModelError, match="same sign at both ends"):
        solvers.stability_boundary(negative_feedback().model, a, (0.1, 0.2))
    with pytest.raises(ValueError, match="delay r must be positive"):
        solvers.lambert_roots(0, 1, 0)


# -- multiple roots -----------------------------------------------------------------------------
def test_double_real_root_is_found_with_its_multiplicity():
    """x' = a x + b x(t-1), a = -2, b = -e^{-3}: f = lam + 2 + e^{-3} e^{-lam}, f(-3) = f'(-3) = 0 (double).

    Newton on f converges only linearly there and stalls in rounding noise ~1e-8 away; the fix
    refines with Newton on f/f' and certifies the cluster by the argument principle.
    """
    m = hayes().model
    for count in (1, 3, 10):
        spec = solvers.characteristic_roots(m, {a: -2.0, b: -np.exp(-3.0)}, count=count)
        assert abs(spec.roots[0] + 3) < 1e-12 and spec.multiplicities[0] == 2, (spec.roots[0], spec.multiplicities)
        assert abs(spec.abscissa + 3) < 1e-12 and len(spec.roots) == count
        assert np.all(spec.multiplicities[1:] == 1)
    # a decoupled 2 x 2 copy: det Delta = f^2, so -3 is a root of multiplicity 4
    two = derive.LinearRFDE(A0=[[a, 0], [0, a]], delays=[(1, [[b, 0], [0, b]])], params=[a, b], name="diag_double")
    spec = solvers.characteristic_roots(two, {a: -2.0, b: -np.exp(-3.0)}, count=3)
    assert abs(spec.roots[0] + 3) < 1e-10 and list(spec.multiplicities) == [4, 2, 2]


def test_bogdanov_takens_point_of_hayes():
    """At a = 1, b = -1, lambda = 0 is a double root (f(0) = -a - b, f'(0) = 1 + b). Near it the boundary
    b = -a is found by the pseudospectral route to the Lambert-W accuracy, and the chart is 'marginal' there."""
    m = hayes().model
    spec = solvers.characteristic_roots(m, {a: 1.0, b: -1.0}, count=2)
    assert abs(spec.roots[0]) < 1e-12 and spec.multiplicities[0] == 2 and spec.verdict == "marginal"
    for eps in (1e-3, 1e-7):  # stable for -b in (1 - eps, 1 + eps/2 + ...): the region closes at the BT point
        b_star = solvers.stability_boundary(m, b, (-1 + 2 * eps, -1 + eps / 4), {a: 1 - eps}, method="pseudospectral")
        assert abs(b_star + (1 - eps)) < 1e-12, (eps, b_star + 1 - eps)
    chart = solvers.stability_chart(m, (a, np.array([1.0])), (b, np.array([-1.0])), method="pseudospectral")
    assert abs(chart.abscissa[0, 0]) < 1e-12


# -- nonlinear equations: linearised stability --------------------------------------------------
def test_hutchinson_linearised_stability_loses_stability_at_r_tau_pi_over_2():
    ex = hutchinson()
    r, tau, K = ex.model.params
    lin = ex.model.linearisation([K])          # derived symbolically: y' = -r y(t - tau)
    assert lin.A0 == sp.Matrix([[0]]) and lin.delays[0][1] == sp.Matrix([[-r]]) and lin.delays[0][0] == tau
    eqs = solvers.linearised_stability(ex.model, {r: 1.0, tau: 1.5, K: 2.0})
    by = {float(e.equilibrium[0]): e for e in eqs}
    assert set(by) == {0.0, 2.0}
    assert by[0.0].verdict == "unstable" and abs(by[0.0].spectrum.roots[0] - 1.0) < 1e-12   # lambda = r
    assert by[2.0].verdict == "asymptotically stable"
    assert solvers.linearised_stability(ex.model, {r: 1.0, tau: 1.65, K: 2.0}, box=[(1, 3)])[0].verdict == "unstable"
    tau_star = solvers.stability_boundary(lin, tau, (1.2, 2.0), {r: 1.0})
    assert abs(tau_star - np.pi / 2) < 1e-12               # r tau = pi / 2
    tau_star = solvers.stability_boundary(lin, tau, (0.6, 1.0), {r: 2.0}, method="pseudospectral")
    assert abs(tau_star - np.pi / 4) < 1e-10


def test_nonlinear_rfde_bad_input():
    ex = hutchinson()
    with pytest.raises(ModelError, match=r"no real isolated solution in the box \[\(3, 5\)\]"):
        solvers.linearised_stability(ex.model, ex.params, box=[(3, 5)])
    u, ud = sp.symbols("u u_d", real=True)
    none = NonlinearRFDE(x=[u], delays=[(1, [ud])], rhs=[1 + ud**2], name="no_equilibrium")
    with pytest.raises(ModelError, match="no real isolated solution"):
        solvers.linearised_stability(none)
    with pytest.raises(ModelError, match="undeclared symbols"):
        NonlinearRFDE(x=[u], delays=[(1, [ud])], rhs=[a * u], name="bad")
    with pytest.raises(ModelError, match="not an equilibrium"):
        ex.model.linearisation([1])
    with pytest.raises(TypeError, match="does not evaluate strings"):
        NonlinearRFDE(x=[u], delays=[(1, [ud])], rhs=["u"], name="s")


def test_params_keyword_and_deprecated_values_alias():
    """params= everywhere; values= still works for one release with a DeprecationWarning."""
    ex = hutchinson()
    r, tau, K = ex.model.params
    vals = {r: 1.0, tau: 1.5, K: 2.0}
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # the new spelling warns about nothing
        eq = ex.model.equilibria(params=vals, box=[(1, 3)])
        lin = ex.model.linearisation(eq[0], params=vals)
        assert lin.r(params={}) == sp.Rational(3, 2)
    for call in (lambda: ex.model.equilibria(values=vals, box=[(1, 3)]),
                 lambda: ex.model.linearisation(eq[0], values=vals)):
        with pytest.warns(DeprecationWarning, match="use params="):
            old = call()
    assert old.delays == lin.delays and old.A0 == lin.A0
    nf = negative_feedback()
    sol = derive.method_of_steps(nf.model, nf.history, 1, params=nf.params)
    with pytest.warns(DeprecationWarning, match=r"StepsSolution.numeric\(values=...\) is deprecated"):
        f_old = sol.numeric(values={})
    assert np.array_equal(f_old([0.5]), sol.numeric(params={})([0.5]))
    with pytest.raises(TypeError, match="give params= only"), pytest.warns(DeprecationWarning):
        ex.model.linearisation(eq[0], params=vals, values=vals)


def test_stability_chart_progress_is_opt_in(capsys):
    """verbose=True shows a tqdm bar over the chart's rows; the default is silent."""
    pytest.importorskip("tqdm")
    ex = hayes()
    a, b = ex.model.params
    grid = (a, np.array([-1.0, 0.5])), (b, np.array([-2.0, -0.5, 0.5]))
    quiet = solvers.stability_chart(ex.model, *grid)
    assert capsys.readouterr().err == ""
    loud = solvers.stability_chart(ex.model, *grid, verbose=True)
    err = capsys.readouterr().err
    assert "stability chart" in err and "3/3" in err
    assert np.array_equal(quiet.abscissa, loud.abscissa)
