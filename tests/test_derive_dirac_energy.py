"""The ``energy`` invariant of the (±) Lagrange–Dirac schemes is the energy of the state at t_k,
p_k . w_k - L(q_k, w_k) with w_k the discrete curve's velocity at t_k (the meaning euler_lagrange
and lagrange_dalembert give it, docs/lagrange_dirac.md), at the rule's order. It was the energy at
the step midpoint, E(q_{k+1/2}, (q_{k+1} - q_k)/h): second order for every rule and taken at
another time than lagrange_dalembert's value of the same name."""
import numpy as np
import pytest
import sympy as sp

from dmech import derive, solvers
from dmech.derive import models as M


def lc_ladder_three_loops() -> derive.models.Example:
    """Three LC loops in a ladder: loop i has an inductor l_i and a capacitor C_i in series, loops
    1-2 and 2-3 share the capacitors Ca, Cb. Branch charges (qL1, qC1, qL2, qC2, qL3, qC3, qCa, qCb);
    Kirchhoff's current law: qLi' = qCi' (series), qCa' = qL1' - qL2', qCb' = qL2' - qL3'."""
    q, v = derive.coordinates("qL1 qC1 qL2 qC2 qL3 qC3 qCa qCb")
    l = sp.symbols("l1:4", positive=True)
    C = sp.symbols("C1:4", positive=True)
    Ca, Cb = sp.symbols("Ca Cb", positive=True)
    L = sum(li / 2 * v[2 * i]**2 for i, li in enumerate(l)) \
        - sum(q[2 * i + 1]**2 / (2 * Ci) for i, Ci in enumerate(C)) - q[6]**2 / (2 * Ca) - q[7]**2 / (2 * Cb)
    kcl = [v[0] - v[1], v[2] - v[3], v[4] - v[5], v[6] - v[0] + v[2], v[7] - v[2] + v[4]]
    model = derive.Model(q, v, lagrangian=L, params=[*l, *C, Ca, Cb], nonholonomic=kcl, name="lc_ladder3",
                         allow_degenerate=True)
    values = dict(zip(l, (1.0, 0.5, 0.8))) | dict(zip(C, (1.0, 0.5, 0.7))) | {Ca: 2.0, Cb: 1.5}
    return derive.models.Example(model, values, "three LC loops in a ladder")


def _ladder_energy(ex, q, i):
    """The circuit's energy from branch charges and loop currents i (l_j i_j^2 / 2 + charges^2 / 2C)."""
    P = {str(k): val for k, val in ex.params.items()}
    return (sum(P[f"l{j + 1}"] * i[:, j]**2 / 2 for j in range(3))
            + sum(q[:, 2 * j + 1]**2 / (2 * P[f"C{j + 1}"]) for j in range(3))
            + q[:, 6]**2 / (2 * P["Ca"]) + q[:, 7]**2 / (2 * P["Cb"]))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["+", "-"])
def test_lc_ladder_gauss2_energy_is_the_states(variant):
    """gauss2 on the 3-loop ladder, 10^5 steps: the reported energy stays within O(h^4) of the
    circuit's energy (measured spread 6.4e-10 at h = 0.01, 4.0e-7 at h = 0.05, ratio 5^4), while the
    midpoint energy reported before spread O(h^2) (1.5e-4 over such a run; the state's own
    energy kept to 2e-12)."""
    ex = lc_ladder_three_loops()
    q0 = np.array([0.0, 1.0, 0.0, -0.5, 0.0, 0.3, 0.0, 0.0])
    v0 = np.array([0.2, 0.2, 0.0, 0.0, -0.1, -0.1, 0.2, 0.1])
    E0 = _ladder_energy(ex, q0[None], v0[None, [0, 2, 4]])[0]
    # (the VM: this test is about the scheme, tests/test_backends.py compares the backends)
    sim = solvers.compile(derive.lagrange_dirac(ex.model, "gauss2", variant), backend="vm")
    tr = sim.run(q0=q0, v0=v0, h=0.01, steps=100_000, params=ex.params)
    E = np.ravel(tr.invariants["energy"])
    assert np.ptp(E) <= 5e-9, np.ptp(E)
    assert np.max(np.abs(E - E0)) <= 5e-9, np.max(np.abs(E - E0))
    # the spread falls at the rule's order 4 (it fell at 2)
    spread = [np.ptp(np.ravel(sim.run(q0=q0, v0=v0, h=h, steps=round(20 / h), params=ex.params).invariants["energy"]))
              for h in (0.04, 0.02)]
    assert abs(np.log2(spread[0] / spread[1]) - 4) <= 0.3, spread


@pytest.mark.parametrize("rule, order", [("midpoint", 2), ("gauss2", 4)])
def test_lc_ladder_energy_at_t0_converges_at_the_rule_order(rule, order):
    """The reported E_0 against the circuit's energy at (q_0, v_0) falls at least at the rule's
    order (the midpoint value fell at order 2 for gauss2 as well)."""
    ex = lc_ladder_three_loops()
    q0 = np.array([0.0, 1.0, 0.0, -0.5, 0.0, 0.3, 0.0, 0.0])
    v0 = np.array([0.2, 0.2, 0.0, 0.0, -0.1, -0.1, 0.2, 0.1])
    E0 = _ladder_energy(ex, q0[None], v0[None, [0, 2, 4]])[0]
    sim = solvers.compile(derive.lagrange_dirac(ex.model, rule, "+"), backend="vm")
    hs = [0.1, 0.05]
    errs = [abs(sim.run(q0=q0, v0=v0, h=h, steps=2, params=ex.params).invariants["energy"][0] - E0) for h in hs]
    assert np.log2(errs[0] / errs[1]) >= order - 0.3, errs     # measured 2.0 (midpoint), 5.0 (gauss2)


@pytest.mark.parametrize("rule", ["midpoint", "trapezoid"])
def test_sled_energy_at_t_k_equals_lagrange_dalembert(rule):
    """The Chaplygin sled: lagrange_dirac (+) and lagrange_dalembert with Delta^{d+} step the same
    trajectory (Peng & Yoshimura; docs/design.md §1.3), so the same ``energy`` at t_k, up to the
    schemes' difference (round-off here). Before, the Dirac value was taken at the step midpoint:
    they differed by about 1e-3."""
    ex = M.chaplygin_sled()
    run = dict(q0=[0.0, 0.0, 0.3], v0=[1.0, np.tan(0.3), 0.8], h=0.02, steps=500, params=ex.params)
    ld = solvers.compile(derive.lagrange_dalembert(ex.model, rule, "+"), backend="vm").run(**run)
    di = solvers.compile(derive.lagrange_dirac(ex.model, rule, "+"), backend="vm").run(**run)
    np.testing.assert_allclose(di["q"], ld["q"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(di.invariants["energy"], ld.invariants["energy"], rtol=0, atol=1e-11)
    minus = solvers.compile(derive.lagrange_dirac(ex.model, rule, "-"), backend="vm").run(**run)
    # (-) steps Delta^{d-}: another first-order scheme, whose energy at t_k differs by O(h)
    assert np.max(np.abs(minus.invariants["energy"] - ld.invariants["energy"])) <= 0.05
