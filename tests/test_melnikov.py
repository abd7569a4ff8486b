"""Melnikov analysis (docs/melnikov.md) against closed forms, identities and the dynamics.

Duffing normalisation (Guckenheimer & Holmes §4.6): H = y^2/2 - x^2/2 + x^4/4, right well,
x^k(t) = sqrt(2/(2-k^2)) dn(t/sqrt(2-k^2), k) (x^k(0) = the rightmost point, our section),
H_k = (k^2 - 1)/(2 - k^2)^2, T_k = 2 K(k) sqrt(2 - k^2) (scipy's ellipk takes m = k^2),
J1 = int_0^T y^2 dt = 4 [(2-k^2) E - 2 k'^2 K] / (3 (2-k^2)^{3/2}), and for g = (0, gamma cos(nu t + tau)
- delta y) at the resonance T = 2 pi l / nu (m = 1):
M^{1/l}(tau) = -delta J1 + gamma sqrt(2) pi nu sech(l pi K'/K) sin tau.
"""
import math

import numpy as np
import pytest
import sympy as sp
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk, iv

from dmech import solvers
from dmech.solvers.planar_hamiltonian._family import OrbitFamily
from dmech.solvers.planar_hamiltonian._integrability import hypotheses
from dmech.solvers.planar_hamiltonian._tail import accumulation_verdict
from dmech.derive import ModelError, PlanarHamiltonian, models

GAMMA, DELTA, NU = 0.1, 0.01, 2.0


def duffing_closed(k):
    k = np.asarray(k, dtype=float)
    K, E, Kp = ellipk(k**2), ellipe(k**2), ellipk(1 - k**2)
    s2 = 2 - k**2
    T = 2 * K * np.sqrt(s2)
    h = (k**2 - 1) / s2**2
    dK = (E - (1 - k**2) * K) / (k * (1 - k**2))
    dT_dk = 2 * dK * np.sqrt(s2) - 2 * K * k / np.sqrt(s2)
    dh_dk = 2 * k**3 / s2**3
    J1 = 4 * (s2 * E - 2 * (1 - k**2) * K) / (3 * s2**1.5)
    return dict(T=T, h=h, dT=dT_dk / dh_dk, J1=J1, K=K, Kp=Kp)


def k_of_h(h):
    return brentq(lambda k: duffing_closed(k)["h"] - h, 1e-9, 1 - 1e-15, xtol=1e-17, rtol=1e-15)


@pytest.fixture(scope="module")
def duffing():
    ex = models.duffing_well()
    return solvers.melnikov(ex.model, ex.params, ex.centre)


def test_duffing_period_function_closed_form(duffing):
    k = np.array([0.1, 0.5, 0.8, 0.95, 0.99])
    c = duffing_closed(k)
    T = duffing.period(c["h"])
    assert np.max(np.abs(T / c["T"] - 1)) < 1e-12
    dT = duffing.period_derivative(c["h"])
    # variational equations, not differences of T. Near the centre T' is a small difference of
    # O(1) oscillating terms (6e-9 relative at k = 0.1, r = 0.0025), so compare from k = 0.5 on.
    assert np.max(np.abs(dT[1:] / c["dT"][1:] - 1)) < 1e-11
    assert abs(dT[0] / c["dT"][0] - 1) < 1e-7
    assert duffing.end.kind == "separatrix" and np.allclose(duffing.end.saddle, 0, atol=1e-12)
    # T -> infinity at the separatrix: grows like log(1/|h|)
    hs = -np.array([1e-2, 1e-3, 1e-4])
    assert np.all(np.diff(duffing.period(hs)) > 2.0)


def test_duffing_resonances(duffing):
    res = duffing.resonances(l_max=20, m_max=20)
    assert len(res) > 30
    a1, a2 = duffing.alpha_range
    for z in res:
        assert math.gcd(z.l, z.m) == 1 and a1 <= z.alpha <= a2
        T_target = 2 * math.pi * z.l / (z.m * NU)
        assert z.residual < 1e-12
        assert abs(duffing_closed(k_of_h(z.alpha))["T"] / T_target - 1) < 1e-12
    # every admissible l/m whose period lies inside the range was found
    Tlo, Thi = duffing.period(np.array([a1, a2]))
    expect = {(l, m) for l in range(1, 21) for m in range(1, 21)
              if math.gcd(l, m) == 1 and Tlo < 2 * math.pi * l / (m * NU) < Thi}
    assert {(z.l, z.m) for z in res} == expect


@pytest.mark.parametrize("l", [2, 3])
def test_duffing_subharmonic_closed_form(duffing, l):
    sub = duffing.subharmonic((l, 1))
    k = k_of_h(sub.resonance.alpha)
    c = duffing_closed(k)
    amp = GAMMA * math.sqrt(2) * math.pi * NU / math.cosh(l * math.pi * c["Kp"] / c["K"])
    assert abs(sub.coefficients[0].real / (-DELTA * c["J1"]) - 1) < 1e-10
    # M = c0 + 2 Re(c1 e^{i tau}) = c0 + amp sin(tau)  <=>  c1 = -i amp / 2
    assert abs(sub.coefficients[1] - (-0.5j * amp)) < 1e-10 * amp
    assert not sub.is_constant
    ts = np.arcsin(DELTA * c["J1"] / amp)
    expect = np.sort(np.mod([ts, math.pi - ts], 2 * math.pi))
    assert np.allclose(sub.zeros, expect, atol=1e-10)
    assert np.allclose(sub.slopes, amp * np.cos(expect), rtol=1e-9) and sub.simple.all()
    tau = np.linspace(0, 2 * np.pi, 7)
    assert np.allclose(sub(tau), -DELTA * c["J1"] + amp * np.sin(tau), atol=1e-12)


def test_duffing_ultrasubharmonic_is_constant(duffing):
    # m = 2: only Fourier modes j divisible by 2 survive, and cos(theta) has none -> M = -2 delta J1
    sub = duffing.subharmonic((3, 2))
    c = duffing_closed(k_of_h(sub.resonance.alpha))
    assert sub.is_constant and not sub.is_zero and sub.zeros.size == 0
    assert abs(sub.coefficients[0].real / (-2 * DELTA * c["J1"]) - 1) < 1e-10


@pytest.mark.slow
def test_shooting_converges_to_predicted_orbit(duffing):
    sub = duffing.subharmonic((2, 1))
    for tau in sub.zeros:
        orbits = [duffing.shoot(sub, tau, eps) for eps in (4e-3, 2e-3, 1e-3)]
        d = np.array([o.distance for o in orbits])
        ph = np.array([abs(o.phase_shift) for o in orbits])
        assert all(o.residual < 1e-10 for o in orbits)
        assert d[-1] < 0.05 and np.all(np.abs(d[:-1] / d[1:] - 2) < 0.3)      # O(eps) -> 0
        assert np.all(ph[:-1] > ph[1:]) and ph[-1] < 0.05                        # tau_eps -> tau*


def test_duffing_verdict(duffing):
    # g has the single theta-mode j = 1: M^{m/l} is non-constant only for m = 1, and the resonances
    # l/1 accumulate only at the separatrix (T -> infinity). So no alpha* inside the family is an
    # accumulation point of resonances with non-constant M^{m/l} (docs/melnikov.md): the theorem
    # does not apply, although M^{1/2} is non-constant (subharmonics exist).
    v = duffing.verdict(l_max=5, m_max=5)
    assert v.status == "does not apply" and all(c.ok for c in v.hypotheses.values())
    assert "2/1" in v.statement and "accumulation point" in v.statement and "needs m in [1]" in v.statement
    assert not duffing.subharmonic((2, 1)).is_constant and duffing.subharmonic((3, 2)).is_constant


def test_green_identity_and_divergence():
    ex = models.damped_potential()
    A = solvers.melnikov(ex.model, ex.params, ex.centre, alpha_range=ex.alpha_range)
    al = np.linspace(*ex.alpha_range, 7)
    M, G = A.green(al)
    assert np.max(np.abs(M - G)) < 1e-10 * np.max(np.abs(M))
    # g = (0, -x2): M = -int x2^2 dt = -(enclosed area); harmonic limit near the centre: -2 pi h
    assert abs(A.autonomous(np.array([1e-6]))[0] / (-2 * math.pi * 1e-6) - 1) < 1e-5
    sign, how = A.divergence_test()
    assert sign == -1 and how.startswith("symbolic")
    v = A.verdict()
    assert v.status == "not integrable" and "every periodic orbit" in v.statement


def test_negative_cases():
    ex = models.harmonic_oscillator()
    A = solvers.melnikov(ex.model, ex.params, ex.centre, alpha_range=ex.alpha_range)
    assert np.allclose(A.period(np.linspace(0.1, 2, 5)), 2 * math.pi, rtol=1e-13)
    v = A.verdict(l_max=5, m_max=5)
    assert v.status == "does not apply" and not v.hypotheses["M3"].ok and "(M3) fails" in v.statement
    ex = models.hamiltonian_perturbation()
    B = solvers.melnikov(ex.model, ex.params, ex.centre)
    v = B.verdict()
    assert v.status == "does not apply" and "M(alpha) = 0" in v.statement and v.hypotheses["M3"].ok


@pytest.mark.slow
def test_numerical_fourier_modes_bessel():
    # g2 = gamma exp(cos theta): not a trigonometric polynomial; its cos(theta) coefficient is
    # 2 I_1(1), so c_1 = 2 I_1(1) * (the cos-forcing value), checked against the closed form.
    ex = models.duffing_well()
    m = ex.model
    th, gam = m.theta, m.params[0]
    mod = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=(0, gam * sp.exp(sp.cos(th))), frequency=m.frequency,
                            theta=th, params=m.params, name="duffing_exp")
    assert not mod.fourier_modes().exact
    A = solvers.melnikov(mod, ex.params, ex.centre)
    sub = A.subharmonic((2, 1))
    c = duffing_closed(k_of_h(sub.resonance.alpha))
    amp = 2 * iv(1, 1.0) * GAMMA * math.sqrt(2) * math.pi * NU / math.cosh(2 * math.pi * c["Kp"] / c["K"])
    assert abs(sub.coefficients[1] - (-0.5j * amp)) < 1e-10 * amp
    assert abs(sub.coefficients[0]) < 1e-10 * sub.scale      # int y dt = 0 over a period
    # The accumulation condition. g = a phi(theta), phi = e^{cos theta} (phi_m = I_m(1) != 0):
    # c_m = m phi_m P_l, and from the Fourier series of dn, at T = 2 pi l/(m nu):
    # c_m = -i m^2 I_m(1) gamma sqrt(2) pi nu sech(l pi K'/K) (for m = 1 the cos-forcing formula above).
    for z in A.resonances(pairs=[(11, 5), (15, 7), (19, 9)]):
        c, err = A.tail_coefficient(z)
        cc = duffing_closed(k_of_h(z.alpha))
        ref = -1j * z.m**2 * iv(z.m, 1.0) * GAMMA * math.sqrt(2) * math.pi * NU / math.cosh(z.l * math.pi * cc["Kp"] / cc["K"])
        assert abs(c - ref) <= err and err < 0.1 * abs(ref)     # down to |c_9| = 2.5e-19 (measured 9e-5 relative)
    v = A.verdict(l_max=3, m_max=3, accumulation_m=6)
    assert v.status == "not integrable" and "extrapolated beyond (not proved)" in v.statement
    assert all(v.hypotheses[k].ok for k in ("A1", "A2", "A3", "A4")) and "1..6" in v.hypotheses["A4"].how
    assert "exp(cos(theta))" in v.hypotheses["A1"].how


@pytest.mark.slow
def test_accumulation_pendulum_rational_forcing_against_direct_quadrature():
    """g = (0, gamma/(2 + cos theta)) on the pendulum (phi_j = (sqrt3 - 2)^|j| / sqrt3, all non-zero;
    the orbits have odd harmonics only, so only resonances with odd l carry c_m). The coefficients c_m of
    M^{m/l} for m = 5, 7 against a direct quadrature of M^{m/l}(tau) at 4m phases (scipy DOP853, one period)."""
    from scipy.integrate import solve_ivp
    ex = models.forced_pendulum()
    m = ex.model
    th, gam = m.theta, m.params[0]
    mod = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=(0, gam / (2 + sp.cos(th))), frequency=m.frequency,
                            theta=th, params=m.params, name="pendulum_rational")
    A = solvers.melnikov(mod, ex.params, ex.centre)
    g, _, w = (ex.params[s] for s in m.params)
    for z in A.resonances(pairs=[(11, 5), (17, 7)]):
        c, err = A.tail_coefficient(z)
        taus = 2 * math.pi * np.arange(4 * z.m) / (4 * z.m)
        rhs = lambda t, y: np.concatenate([[y[1], -math.sin(y[0])], y[1] * g / (2 + np.cos(w * t + taus))])  # noqa: E731
        sol = solve_ivp(rhs, (0, 2 * math.pi * z.l / w), np.concatenate([[math.acos(-z.alpha), 0], 0 * taus]),
                        method="DOP853", rtol=1e-13, atol=1e-16)
        ref = np.mean(sol.y[2:, -1] * np.exp(-1j * z.m * taus))          # the m-th Fourier coefficient of M(tau)
        assert abs(c - ref) < 1e-5 * abs(ref) and err < 1e-3 * abs(c)   # measured 3.5e-9 and 7.9e-7
    v = A.bogoyavlenskij_verdict(l_max=2, m_max=2, accumulation_m=6)
    assert v.status == "not integrable" and "1..6" in v.hypotheses["A4"].how


@pytest.mark.slow
def test_accumulation_fails_for_stated_reasons():
    """Tail modes tangent to the orbits (g = phi(theta) J grad H + gamma cos theta: grad H . a = 0) make M^(m/l)
    constant for m > 1: "does not apply" (was "inconclusive"). g that does not separate as a(x) phi(theta)
    (e^{x1 cos theta}, or two different non-polynomial theta-functions) cannot be decided: the reason is named."""
    ex = models.duffing_well()
    m = ex.model
    (x1, x2), th, gam = m.x, m.theta, m.params[0]
    phi = sp.exp(sp.cos(th))
    mod = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=(x2 * phi, (x1 - x1**3) * phi + gam * sp.cos(th)),
                            frequency=m.frequency, theta=th, params=m.params, name="duffing_tangent")
    family = OrbitFamily(mod, ex.params, ex.centre, backend="vm")
    # the part of the verdict this decides (reached once M^(1/l) is found non-constant; symbolic, no orbits)
    v = accumulation_verdict(family, hypotheses(family, samples=2), [], mod.infinite_modes()[1])
    assert v.status == "does not apply" and "grad H . a = 0" in v.statement and not v.hypotheses["A2"].ok
    for g, why in (((0, gam * sp.exp(x1 * sp.cos(th))), "mixes x and theta"),
                   ((gam * sp.exp(sp.cos(th)), gam * sp.exp(sp.sin(th))), "not one vector a(x) times one function")):
        other = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=g, frequency=m.frequency, theta=th,
                                  params=m.params, name="duffing_mixed")
        tail, how = other.theta_tail()
        assert other.infinite_modes()[0] is True and tail is None and why in how


def test_infinitely_many_modes_decided_symbolically():
    """z = e^{i theta}; a trigonometric polynomial is a Laurent polynomial in z. e^{cos theta} ->
    exp(z/2 + 1/(2z)) (not rational), 1/(2 + cos theta) -> 2z/(z^2 + 4z + 1) (poles off 0, infinity): infinitely
    many modes (their coefficients 2 I_j(1) and (-1)^j 2 (2 - sqrt3)^j / sqrt3 are indeed all non-zero)."""
    ex = models.duffing_well()
    m = ex.model
    th, gam = m.theta, m.params[0]
    for g, piece in ((gam * sp.exp(sp.cos(th)), "not a rational function"), (gam / (2 + sp.cos(th)), "pole off 0")):
        mod = PlanarHamiltonian(m.x, m.hamiltonian, perturbation=(0, g), frequency=m.frequency, theta=th,
                                params=m.params, name="duffing_nonpoly")
        inf, how = mod.infinite_modes()
        assert inf is True and piece in how
    assert m.infinite_modes()[0] is False and models.damped_potential().model.infinite_modes()[0] is False


def test_symbolic_fourier_modes():
    x1, x2, th, phi = sp.symbols("x1 x2 theta phi", real=True)
    g = (x1 * sp.sin(2 * th + phi)**2, sp.cos(th)**3 * x2)
    mod = PlanarHamiltonian((x1, x2), (x1**2 + x2**2) / 2, perturbation=g, frequency=1, theta=th, params=[phi])
    fm = mod.fourier_modes()
    assert fm.exact and fm.orders == (0, 1, 3, 4)
    rng = np.random.default_rng(0)
    for a, b, t, p in rng.uniform(-2, 2, (5, 4)):
        sub = {x1: a, x2: b, phi: p}
        recon = np.zeros(2)
        for j in fm.orders:
            cj = np.array([complex(fm.real[j][i].subs(sub)) + 1j * complex(fm.imag[j][i].subs(sub)) for i in range(2)])
            recon += (cj * np.exp(1j * j * t)).real * (1 if j == 0 else 2)
        exact = np.array([float(gi.subs(sub | {th: t})) for gi in g])
        assert np.allclose(recon, exact, atol=1e-13)


def test_bad_input():
    x1, x2, th = sp.symbols("x1 x2 theta", real=True)
    nu = sp.Symbol("nu", positive=True)
    with pytest.raises(ModelError, match="not 2\\*pi-periodic"):
        PlanarHamiltonian((x1, x2), x2**2 / 2 + x1**2 / 2, perturbation=(0, sp.sin(th / 3)), frequency=1, theta=th)
    with pytest.raises(ModelError, match="not 2\\*pi-periodic"):
        PlanarHamiltonian((x1, x2), x2**2 / 2 + x1**2 / 2, perturbation=(0, th * x1), frequency=1, theta=th)
    with pytest.raises(ModelError, match="must be a real number > 0"):
        PlanarHamiltonian((x1, x2), x2**2 / 2 + x1**2 / 2, perturbation=(0, sp.cos(th)), frequency=-1, theta=th)
    with pytest.raises(ModelError, match="(?s)4 problems.*exactly 2 symbols.*no frequency nu"):
        PlanarHamiltonian((x1,), x2**2 / 2, perturbation=(0, sp.cos(th)), theta=th)
    ok = PlanarHamiltonian((x1, x2), x2**2 / 2 + x1**2 / 2 - x1**3 / 3, perturbation=(0, sp.cos(th)), frequency=nu,
                           theta=th, params=[nu], name="cubic")
    with pytest.raises(ModelError, match="must be > 0"):
        solvers.melnikov(ok, {nu: 0.0}, (0, 0), backend="vm")
    with pytest.raises(ModelError, match="no value for parameter nu"):
        solvers.melnikov(ok, {}, (0, 0), backend="vm")
    with pytest.raises(solvers.MelnikovError, match="no centre.*saddle"):
        solvers.melnikov(ok, {nu: 1.0}, (1.0, 0.0), backend="vm")        # (1, 0) is the saddle
    with pytest.raises(solvers.MelnikovError, match="not inside the closed level sets"):
        solvers.melnikov(ok, {nu: 1.0}, (0.0, 0.0), alpha_range=(0.05, 0.3), backend="vm")   # saddle level 1/6
    with pytest.raises(TypeError, match="centre must be numbers, got booleans"):
        solvers.melnikov(ok, {nu: 1.0}, (False, 0.0), backend="vm")
    with pytest.raises(ModelError, match="not booleans"):
        solvers.melnikov(ok, {nu: True}, (0.0, 0.0), backend="vm")


def test_queries_outside_the_family_are_refused(duffing):
    """Above the separatrix (H > 0 for the Duffing well) there is no closed orbit of the family: the
    period there came back as -2.4e8, and T(NaN) as a number. Now an error says where alpha must lie."""
    lo, hi = duffing.family_interval()
    assert (lo, hi) == pytest.approx((-0.25, 0.0))
    for bad in (0.5, hi, lo - 0.1, np.nan):
        for q in (duffing.period, duffing.period_derivative, duffing.period_error):
            with pytest.raises(solvers.MelnikovError, match=r"is not the energy of a closed orbit.*must lie in"):
                q([bad])
    with pytest.raises(TypeError, match="alpha must be numbers, got strings"):
        duffing.period(["-0.2"])
    assert np.all(np.isfinite(duffing.period(np.linspace(*duffing.alpha_range, 3))))


@pytest.mark.slow
def test_queries_run_no_sympy_and_everything_pickles(duffing, tmp_path):
    """No sympy in the query paths; errors and compiled analyses pickle; strings are refused."""
    import pickle
    import sys

    from test_rfde import _sympy_frames
    z = duffing.resonance(2, 1)
    al = np.linspace(*duffing.alpha_range, 5)
    for q in (lambda: duffing.period(al), lambda: duffing.period_derivative(al), lambda: duffing.subharmonic(z),
              lambda: duffing.resonances(3, 2)):
        assert _sympy_frames(q) == []
    e = pickle.loads(pickle.dumps(solvers.MelnikovError("no centre")))
    assert type(e) is solvers.MelnikovError and str(e) == "no centre"
    B = pickle.loads(pickle.dumps(duffing))
    assert np.array_equal(B.period(al), duffing.period(al)) and B.alpha_range == duffing.alpha_range
    target = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(target)!r}).write_text('x')"
    x1, x2 = sp.symbols("x1 x2", real=True)
    with pytest.raises(TypeError, match="does not evaluate strings"):
        PlanarHamiltonian((x1, x2), payload)
    with pytest.raises(TypeError, match="does not evaluate strings"):
        PlanarHamiltonian((x1, x2), x2**2 / 2 + x1**2 / 2, perturbation=(0, payload))
    ex = models.duffing_well()
    with pytest.raises(TypeError, match="does not evaluate strings"):
        solvers.melnikov(ex.model, {k: payload for k in ex.params}, ex.centre, backend="vm")
    assert not target.exists() and "sympy" in sys.modules


def test_first_integral_obstruction_is_a_separate_statement(duffing):
    """With damping every M^{m/l} has the mean c0 = -m delta J1 != 0 and the resonances are dense
    (T' > 0): Motonaga & Yagasaki exclude first integrals analytic in eps tending to a function of H. The
    Bogoyavlenskij verdict is unchanged ("does not apply")."""
    v = duffing.verdict(l_max=5, m_max=5)
    assert v.status == "does not apply" and "needs m in [1]" in v.statement
    fi = v.first_integral
    assert fi.status == "no such first integral" and all(c.ok for c in fi.hypotheses.values())
    assert fi.hypotheses["F3"].how.startswith("proved") and "div g_0 = -0.01" in fi.hypotheses["F3"].how
    assert fi.interval == duffing.alpha_range and "arXiv:2108.08026" in str(v)
    # c0 / m from the test against the closed form: -delta J1
    z = duffing.resonance(2, 1)
    assert abs(duffing.subharmonic(z).coefficients[0].real + DELTA * duffing_closed(k_of_h(z.alpha))["J1"]) < 1e-10
    # no damping: c0 = 0, only the progressions l/1 have non-zero M: not dense, the result does not apply
    ex = models.duffing_well()
    undamped = solvers.melnikov(ex.model, {**ex.params, sp.Symbol("delta", positive=True): 0.0}, ex.centre)
    fi0 = undamped.first_integral_test()
    assert fi0.status == "does not apply" and not fi0.hypotheses["F3"].ok and fi0.hypotheses["F2"].ok


# -- the homoclinic Melnikov function ---------------------------------------------------------------
@pytest.mark.slow
def test_homoclinic_duffing_closed_form_and_manifold_splitting(duffing):
    """G&H 4.5 normalisation: q0(t) = (sqrt2 sech t, -sqrt2 sech t tanh t), q0(0) = (sqrt2, 0) on our section,
    M(tau) = int grad H(q0) . g(q0, nu t + tau) dt = -4 delta/3 + sqrt2 gamma pi nu sech(pi nu/2) sin tau
    (int y^2 = 4/3; int y cos(nu(t) + tau) = sqrt2 pi nu sech(pi nu/2) sin tau, by parts)."""
    hm = duffing.homoclinic()
    assert hm.kind == "homoclinic" and np.allclose(hm.saddles[0], 0, atol=1e-12) and np.allclose(hm.x0, [math.sqrt(2), 0])
    amp = math.sqrt(2) * GAMMA * math.pi * NU / math.cosh(math.pi * NU / 2)
    assert abs(hm.coefficients[0].real + 4 * DELTA / 3) < 1e-12
    assert abs(hm.coefficients[1] - (-0.5j * amp)) < 1e-12
    ts = math.asin(4 * DELTA / 3 / amp)
    assert np.allclose(hm.zeros, np.sort([ts, math.pi - ts]), atol=1e-10) and hm.simple.all()
    v = duffing.homoclinic_verdict(hm)
    assert v.status == "not integrable" and "2205.04803" in v.statement and "Smale-Birkhoff" in v.evidence[1]
    # transversality: the perturbed saddle cycle's manifolds (compiled flow) change order across the zero
    eps = 1e-3
    sp_ = duffing.manifold_splitting(hm, [hm.zeros[0] - 0.3, hm.zeros[0] + 0.3], eps)
    assert sp_.distance[0] < 0 < sp_.distance[1]
    assert np.all(np.abs(sp_.distance / sp_.predicted - 1) < 10 * eps)   # first order in eps: measured 3e-5, 1.2e-4


def test_homoclinic_pendulum_heteroclinic_closed_form():
    """Pendulum H = y^2/2 - cos x, upper separatrix q0 = (2 arctan sinh t, 2 sech t), q0(0) = (0, 2):
    M(tau) = -8 delta + 2 pi gamma sech(pi nu/2) cos tau (int y^2 = 8, int 2 sech t cos(nu t) = 2 pi sech(pi nu/2))."""
    ex = models.forced_pendulum()
    P = solvers.melnikov(ex.model, ex.params, ex.centre, alpha_range=(-0.9, 0.9), backend="vm")
    with pytest.raises(solvers.MelnikovError, match="touches the level at the saddle"):
        P.homoclinic()                       # the section ray (1, 0) runs into the saddle (pi, 0)
    hm = P.homoclinic(direction=(0, 1))
    g, d, w = (ex.params[s] for s in ex.model.params)
    assert hm.kind == "heteroclinic" and np.allclose(hm.saddles, [[-math.pi, 0], [math.pi, 0]], atol=1e-12)
    assert abs(hm.coefficients[0].real + 8 * d) < 1e-12
    assert abs(hm.coefficients[1] - g * math.pi / math.cosh(math.pi * w / 2)) < 1e-12
    assert P.homoclinic_verdict(hm).status == "not integrable"


def test_homoclinic_needs_a_saddle():
    ex = models.damped_potential()          # hardening potential: closed orbits for every energy, no separatrix
    A = solvers.melnikov(ex.model, ex.params, ex.centre, alpha_range=ex.alpha_range, backend="vm")
    with pytest.raises(solvers.MelnikovError, match="does not end at a saddle"):
        A.homoclinic()


def test_resonance_scan_progress_is_opt_in(duffing, capsys):
    """resonances(verbose=True) shows a tqdm bar (the Newton iterations of the scan); default silent."""
    pytest.importorskip("tqdm")
    quiet = duffing.resonances(l_max=3, m_max=3)
    assert capsys.readouterr().err == ""
    loud = duffing.resonances(l_max=3, m_max=3, verbose=True)
    assert "resonances (" in capsys.readouterr().err
    assert [z.alpha for z in quiet] == [z.alpha for z in loud]
