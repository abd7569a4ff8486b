"""derive.compose reports the order the composition is proved to have (docs/design.md §1.8):
symmetric compositions raise the order only of a symmetric step. ``compose(left, triple_jump(4),
order=4)`` was accepted although it converges at order 1; it is refused now, and without
``order=`` the composition reports 1."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from dmech import derive, solvers
from dmech.derive import ModelError
from reference import fit_order

Q0, T = 1.0, 1.0


@pytest.fixture(scope="module")
def pendulum():
    return derive.models.pendulum()


def _reference(ex):
    """DOP853 on m l^2 theta'' = -m g l sin(theta) at rtol 1e-12, theta(0) = Q0, theta'(0) = 0."""
    P = {str(k): v for k, v in ex.params.items()}
    sol = solve_ivp(lambda t, y: [y[1], -P["g"] / P["l"] * np.sin(y[0])], (0, T), [Q0, 0.0], method="DOP853",
                    rtol=1e-12, atol=1e-12)
    return sol.y[0, -1]


def _measured_order(ex, eqs, hs):
    sim = solvers.compile(eqs, backend="vm", tol=1e-14)
    qT = _reference(ex)
    errs = [abs(sim.run(q0=[Q0], v0=[0.0], h=h, steps=round(T / h), params=ex.params)["q"][-1, 0] - qT) for h in hs]
    return fit_order(hs, errs), errs


def test_triple_jump_of_a_first_order_step_is_refused(pendulum):
    left = derive.euler_lagrange(pendulum.model, "left")
    with pytest.raises(ModelError, match=r"order=4 is more than .*euler_lagrange/left is not symmetric.*order 1"):
        derive.compose(left, derive.triple_jump(4), order=4)
    assert derive.compose(left, derive.triple_jump(4)).order == 1
    assert derive.compose(left, derive.triple_jump(4), order=1).order == 1


def test_triple_jump_of_a_first_order_step_measures_order_1(pendulum):
    """The order reported is the order measured: 1.00 (h = 0.02, 0.01, 0.005)."""
    eqs = derive.compose(derive.euler_lagrange(pendulum.model, "left"), derive.triple_jump(4))
    p, errs = _measured_order(pendulum, eqs, [0.02, 0.01, 0.005])
    assert eqs.order == 1 and abs(p - 1) <= 0.1, (p, errs)


@pytest.mark.parametrize("rule, gammas, order", [("midpoint", 4, 4), ("midpoint", 6, 6), ("gauss2", 6, 6)])
def test_triple_jump_of_a_symmetric_step_measures_the_proved_order(pendulum, rule, gammas, order):
    """midpoint o triple_jump(4): 4; (6): 6; gauss2 o triple_jump(6): 6, as reported."""
    eqs = derive.compose(derive.euler_lagrange(pendulum.model, rule), derive.triple_jump(gammas))
    hs = {("midpoint", 4): [0.2, 0.1, 0.05], ("midpoint", 6): [0.5, 0.25, 0.125]}.get((rule, gammas),
                                                                                    [0.125, 0.0625, 0.03125])
    p, errs = _measured_order(pendulum, eqs, hs)
    assert eqs.order == order and abs(p - order) <= 0.3, (p, errs)


def test_proved_orders(pendulum):
    """What is proved, without running: a symmetric order-4 step keeps 4 under triple_jump(4)
    (sum gamma^5 != 0) and gets 6 from triple_jump(6); floats given for the triple jump count;
    order= above the proof is refused, below it is reported as given."""
    mid = derive.euler_lagrange(pendulum.model, "midpoint")
    g2 = derive.euler_lagrange(pendulum.model, "gauss2")
    assert mid.symmetric and g2.symmetric and not derive.euler_lagrange(pendulum.model, "left").symmetric
    assert derive.compose(g2, derive.triple_jump(4)).order == 4
    assert derive.compose(g2, derive.triple_jump(6)).order == 6
    assert derive.compose(mid, [float(g) for g in derive.triple_jump(4)]).order == 4
    assert derive.compose(mid, [sp.Rational(1, 2)] * 2).order == 2
    assert derive.compose(mid, [sp.Rational(1, 4), sp.Rational(3, 4)]).order == 2   # not a palindrome
    assert derive.compose(mid, derive.triple_jump(4), order=2).order == 2
    with pytest.raises(ModelError, match="order=6 is more"):
        derive.compose(g2, derive.triple_jump(4), order=6)
    with pytest.raises(ModelError, match="order must be a positive int"):
        derive.compose(mid, derive.triple_jump(4), order=0)
    assert derive.compose(mid, derive.triple_jump(4)).symmetric    # composable again: order 6 next
    assert derive.compose(derive.compose(mid, derive.triple_jump(4)), [sp.Integer(1)]).order == 4


def test_plus_then_minus_dirac_is_symmetric():
    """Delta^{d+} then Delta^{d-} (each order 1 on the rolling disk) on half steps: the composition
    of a step and its adjoint, order 2 (measured 2.00 in tests/test_dirac.py); each alone keeps 1."""
    ex = derive.models.rolling_disk()
    plus, minus = (derive.lagrange_dirac(ex.model, "midpoint", v) for v in ("+", "-"))
    assert plus.order == minus.order == 1
    assert plus.adjoint == minus.key and minus.adjoint == plus.key
    assert derive.compose([plus, minus], [sp.Rational(1, 2)] * 2).order == 2
    assert derive.compose([plus, plus], [sp.Rational(1, 2)] * 2).order == 1
    with pytest.raises(ModelError, match="order=2 is more"):
        derive.compose([plus, plus], [sp.Rational(1, 2)] * 2, order=2)
