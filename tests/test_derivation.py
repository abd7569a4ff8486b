"""Derived discrete equations equal hand-derived ones (symbolically), and rule data are right."""
import pytest
import sympy as sp

from dmech import derive
from dmech.derive import get_rule


def hand_pendulum_residual(rule):
    """p + D1 L_d for the pendulum, L_d written out by hand for each rule and differentiated."""
    th0, th1, p, h = sp.symbols("theta theta_next p_theta h", real=True)
    m, l, g = sp.symbols("m l g", positive=True)
    w = (th1 - th0) / h
    L = lambda th, v: m * l**2 * v**2 / 2 + m * g * l * sp.cos(th)  # noqa: E731
    Ld = {"midpoint": h * L((th0 + th1) / 2, w),
          "trapezoid": h / 2 * (L(th0, w) + L(th1, w)),
          "left": h * L(th0, w),
          "right": h * L(th1, w)}[rule]
    return p + sp.diff(Ld, th0), sp.diff(Ld, th1)


@pytest.mark.parametrize("rule", ["midpoint", "trapezoid", "left", "right"])
def test_pendulum_matches_hand_derivation(rule):
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model, rule).explicit()
    res, p_next = hand_pendulum_residual(rule)
    syms = {str(s): s for s in eqs.residual.free_symbols | eqs.update["p"][0].free_symbols}
    res = res.xreplace({s: syms.get(str(s), s) for s in res.free_symbols})
    p_next = p_next.xreplace({s: syms.get(str(s), s) for s in p_next.free_symbols})
    assert sp.simplify(eqs.residual[0] - res) == 0
    assert sp.simplify(eqs.update["p"][0] - p_next) == 0


@pytest.mark.parametrize("rule", [pytest.param("midpoint", marks=pytest.mark.slow), "trapezoid"])
def test_double_pendulum_matches_hand_derivation(rule):
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, rule).explicit()
    m1, m2, l1, l2, g = ex.model.params
    (a0, b0), (a1, b1) = ex.model.q, eqs.unknowns["q_next"]
    h = eqs.h

    def L(a, b, da, db):  # written from the textbook form of the double pendulum
        T = (m1 + m2) / 2 * l1**2 * da**2 + m2 / 2 * l2**2 * db**2 + m2 * l1 * l2 * da * db * sp.cos(a - b)
        V = -(m1 + m2) * g * l1 * sp.cos(a) - m2 * g * l2 * sp.cos(b)
        return T - V

    wa, wb = (a1 - a0) / h, (b1 - b0) / h
    Ld = h * L((a0 + a1) / 2, (b0 + b1) / 2, wa, wb) if rule == "midpoint" else \
        h / 2 * (L(a0, b0, wa, wb) + L(a1, b1, wa, wb))
    p = eqs.state["p"]
    for i, qi in enumerate((a0, b0)):
        assert sp.simplify(sp.expand_trig(eqs.residual[i] - (p[i] + sp.diff(Ld, qi)))) == 0
    for i, qi in enumerate((a1, b1)):
        assert sp.simplify(sp.expand_trig(eqs.update["p"][i] - sp.diff(Ld, qi))) == 0


def test_gauss2_matches_direct_construction_at_random_points():
    """Galerkin L_d built independently (quadrature of the interpolant), compared numerically."""
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model, "gauss2").explicit()
    m, l, g = ex.model.params
    th0, th1, thc, h = (sp.Symbol(n, real=True) for n in ("theta", "theta_next", "theta_c1", "h"))
    tau = sp.Symbol("tau")
    # quadratic through (0, th0), (1/2, thc), (1, th1)
    qt = sp.interpolate([(0, th0), (sp.Rational(1, 2), thc), (1, th1)], tau)
    c = [sp.Rational(1, 2) - sp.sqrt(3) / 6, sp.Rational(1, 2) + sp.sqrt(3) / 6]
    Lc = lambda th, v: m * l**2 * v**2 / 2 + m * g * l * sp.cos(th)  # noqa: E731
    Ld = h * sum(Lc(qt.subs(tau, ci), sp.diff(qt, tau).subs(tau, ci) / h) / 2 for ci in c)
    p = eqs.state["p"][0]
    expected = [p + sp.diff(Ld, th0), sp.diff(Ld, thc)]
    rng = __import__("random").Random(3)
    for _ in range(3):
        pt = {s: sp.Rational(rng.randint(1, 50), 37) for s in (th0, th1, thc, h, m, l, g, p)}
        by_name = {str(k): v for k, v in pt.items()}
        for got, want in zip(eqs.residual, expected):
            got_n = got.xreplace({s: by_name[str(s)] for s in got.free_symbols})
            assert abs(sp.N(got_n - want.xreplace(pt), 30)) < 1e-25


@pytest.mark.parametrize("name", ["midpoint", "trapezoid", "left", "right", "gauss1", "gauss2", "gauss3"])
def test_rule_data(name):
    rule = get_rule(name)
    # quadrature exact for polynomials up to degree order-1 (Gauss: 2s-1); at least degree 0/1
    exact_to = {"left": 0, "right": 0, "midpoint": 1, "trapezoid": 1}.get(name, rule.order - 1)
    for k in range(exact_to + 1):
        quad = sum(b * c**k for b, c in zip(rule.weights, rule.nodes))
        assert sp.simplify(quad - sp.Rational(1, k + 1)) == 0
    # symmetric rules: nodes/weights symmetric under c -> 1 - c
    pairs = sorted(zip(map(float, rule.nodes), map(float, rule.weights)))
    mirrored = sorted((1 - c, b) for c, b in pairs)
    assert (max(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in zip(pairs, mirrored)) < 1e-15) == rule.symmetric
    assert rule.reference


def test_symmetric_rule_discrete_lagrangian_is_self_adjoint():
    """L_d(q0, q1; h) = -L_d(q1, q0; -h) for the midpoint and trapezoid rules (pendulum)."""
    ex = derive.models.pendulum()
    for name in ("midpoint", "trapezoid", "left"):
        rule = get_rule(name)
        q0, q1, h = sp.symbols("a b h")
        Ld = derive.discrete_lagrangian(ex.model, rule, [(q0,), (q1,)], h)
        F = {f.func.__name__ for f in Ld.value.atoms(sp.core.function.AppliedUndef)}
        val = Ld.value.replace(lambda e: isinstance(e, sp.core.function.AppliedUndef) and e.func.__name__ in F,
                               lambda e: Ld.functions[e.func.__name__].expand_at(e.args))
        adj = -val.xreplace({q0: q1, q1: q0, h: -h})
        assert (sp.simplify(val - adj) == 0) == rule.symmetric
