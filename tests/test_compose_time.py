"""derive.compose on non-autonomous equations (Model(..., time=t)) and its check of the step
fractions: sub-step j runs at the times t_k + (gamma_1 + ... + gamma_{j-1} + c gamma_j) h, the
clock advances once per composed step, and gammas that do not sum to 1 are refused."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from dmech import derive
from dmech import solvers
from dmech.derive import ModelError
from reference import fit_order

T0 = 0.7   # a start time != 0: the sub-steps' times are offsets from t_k, not from 0


@pytest.fixture(scope="module")
def pendulum():
    ex = derive.models.driven_pendulum()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


def _reference(ex, y0, t0, T):
    """DOP853 on m l^2 theta'' = -m g l sin(theta) + A cos(omega t), written from the docstring."""
    P = {str(k): v for k, v in ex.params.items()}

    def f(t, y):
        return [y[1], (-P["m"] * P["g"] * P["l"] * np.sin(y[0]) + P["A"] * np.cos(P["omega"] * t))
                / (P["m"] * P["l"]**2)]
    return solve_ivp(f, (t0, t0 + T), y0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def test_triple_jump_order_4_on_the_driven_pendulum(pendulum):
    """triple_jump(4) of midpoint converges at order 4 in q(T0 + 1) against DOP853 (measured 3.91,
    3.98 for N = 10, 20, 40, fit 3.94; before the fix the error stayed at 0.126-0.129 for every N)."""
    ex, base = pendulum
    sim = solvers.compile(derive.compose(base, derive.triple_jump(4), order=4))
    qT = _reference(ex, [0.1, 0.0], T0, 1.0)[0]
    hs = [0.1, 0.05, 0.025]
    errs = [abs(sim.run(q0=[0.1], v0=[0.0], h=h, steps=round(1 / h), params=ex.params, t0=T0)["q"][-1, 0] - qT)
            for h in hs]
    assert errs[-1] < 1e-6, errs
    assert abs(fit_order(hs, errs) - 4) <= 0.15, errs


@pytest.mark.parametrize("gammas", [derive.triple_jump(4), [sp.Rational(1, 2)] * 2])
def test_composed_time_axis_is_t0_plus_k_h(pendulum, gammas):
    """traj.t and the carried clock are those of the base scheme: (t_0, k), t_0 + k h (they were
    t_0 + 3 k h for the triple jump and t_0 + 2 k h for two half steps)."""
    ex, base = pendulum
    h, n = 0.1, 10
    tr = solvers.compile(derive.compose(base, gammas)).run(q0=[0.1], v0=[0.0], h=h, steps=n, params=ex.params, t0=T0)
    np.testing.assert_allclose(tr.t, T0 + h * np.arange(n + 1), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(tr["clock"], np.column_stack([np.full(n + 1, T0), np.arange(n + 1)]))


def test_two_half_steps_equal_the_base_scheme_at_half_h(pendulum):
    """[1/2, 1/2] is midpoint at h/2: every other node of the base run, in q, p and t (q and p
    were right before the fix, by coincidence of t_0 + 2k (h/2); t was t_0 + 2 k h)."""
    ex, base = pendulum
    h, n = 0.1, 10
    two = solvers.compile(derive.compose(base, [0.5, 0.5])).run(q0=[0.1], v0=[0.0], h=h, steps=n,
                                                                params=ex.params, t0=T0)
    one = solvers.compile(base).run(q0=[0.1], v0=[0.0], h=h / 2, steps=2 * n, params=ex.params, t0=T0)
    for block in ("q", "p"):
        np.testing.assert_allclose(two[block], one[block][::2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(two.t, one.t[::2], rtol=0, atol=1e-14)


def test_unequal_sub_steps_run_at_their_own_times(pendulum):
    """[1/4, 3/4] equals the base scheme run sub-step by sub-step, each started with its own clock
    (t_k + offset, 0) and its own step gamma_j h: the sub-steps see t_k and t_k + h/4 (before the
    fix: t_0 + 2k (h/4) and t_0 + (2k + 1)(3h/4))."""
    ex, base = pendulum
    h, n, gammas = 0.2, 5, (0.25, 0.75)
    tr = solvers.compile(derive.compose(base, gammas)).run(q0=[0.3], v0=[0.5], h=h, steps=n, params=ex.params, t0=T0)
    sim = solvers.compile(base)
    state = {"q": tr["q"][0], "p": tr["p"][0]}
    for k in range(n):
        t = T0 + k * h
        for g in gammas:
            sub = sim.run(state0=state | {"clock": [t, 0.0]}, h=g * h, steps=1, params=ex.params)
            state, t = {"q": sub["q"][-1], "p": sub["p"][-1]}, t + g * h
        np.testing.assert_allclose(tr["q"][k + 1], state["q"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(tr["p"][k + 1], state["p"], rtol=0, atol=1e-10)


def test_gammas_must_sum_to_one(pendulum):
    """A method whose gammas do not sum to 1 covers sum(gamma) h while traj.t advances by h (it
    ran: q(1) = 1.1 or 2.0 on a free particle at t = 1). Exact sums, also irrational as in the
    triple jump, and float sums within rounding pass."""
    base = pendulum[1]
    for gammas, shown in [([0.5, 0.6], "1.1"), ([2.0], "2.0"), ([sp.Rational(1, 2), sp.Rational(1, 3)], "5/6"),
                          ([1.000000001], "1.000000001")]:
        with pytest.raises(ModelError, match=rf"sum to {shown}, not 1.*pass step fractions that sum to 1"):
            derive.compose(base, gammas)
    for gammas in [derive.triple_jump(4), derive.triple_jump(6), [0.1] * 10, [float(g) for g in derive.triple_jump(4)],
                   [sp.sqrt(2), 1 - sp.sqrt(2)]]:
        derive.compose(base, gammas)
