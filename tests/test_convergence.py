"""Convergence order of each rule against a DOP853 reference (rtol 1e-12) on nonlinear problems."""
import numpy as np
import pytest

from dmech import derive
from dmech import solvers
from reference import fit_order, reference_solution

CASES = [  # rule, expected order, step sizes
    ("midpoint", 2, [0.1, 0.05, 0.025, 0.0125]),
    ("trapezoid", 2, [0.1, 0.05, 0.025, 0.0125]),
    ("left", 1, [0.02, 0.01, 0.005, 0.0025]),
    ("right", 1, [0.02, 0.01, 0.005, 0.0025]),
    ("gauss2", 4, [0.04, 0.02, 0.01, 0.005]),
    ("gauss3", 6, [0.05, 0.025, 0.0125]),
]


@pytest.mark.parametrize("rule, order, hs", CASES, ids=[c[0] for c in CASES])
def test_double_pendulum_order(rule, order, hs):
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule))
    q0, v0, T = np.array([1.0, 0.5]), np.array([0.0, 0.3]), 1.6  # every h below divides T
    ref = reference_solution(ex.model, ex.params, q0, v0, T).y[:2, -1]
    errs = []
    for h in hs:
        tr = sim.run(q0=q0, v0=v0, h=h, steps=int(round(T / h)), params=ex.params)
        errs.append(np.abs(tr["q"][-1] - ref).max())
    assert abs(fit_order(hs, errs) - order) <= 0.3, (errs, fit_order(hs, errs))


def test_forced_cart_pole_order():
    """Forcing from the discrete Lagrange–d'Alembert principle converges at order 2 (midpoint)."""
    ex = derive.models.cart_pole()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    q0, v0, T, u = np.array([0.0, 0.3]), np.array([0.1, 0.0]), 1.0, 2.5
    ref = reference_solution(ex.model, ex.params, q0, v0, T, u=[u]).y[:2, -1]
    hs = [0.05, 0.025, 0.0125, 0.00625]
    errs = [np.abs(sim.run(q0=q0, v0=v0, h=h, steps=int(round(T / h)), params=ex.params, u=[u])["q"][-1] - ref).max()
            for h in hs]
    assert abs(fit_order(hs, errs) - 2) <= 0.3, errs


def knife_exact(t, g, alpha, w):
    c = g * np.sin(alpha) / (2 * w**2)
    return np.array([c * np.sin(w * t) ** 2, c * (w * t - 0.5 * np.sin(2 * w * t)), w * t])


@pytest.mark.parametrize("constraint, order", [("midpoint", 2), ("+", 1), ("-", 1)])
def test_knife_edge_converges_to_closed_form(constraint, order):
    """Discrete Lagrange–d'Alembert (midpoint L_d) on the inclined knife edge from rest with
    phi_dot = omega. The symmetric discrete constraint keeps the rule's order 2; Delta^{d+-}
    (A evaluated at one end) are first order."""
    ex = derive.models.knife_edge()
    sim = solvers.compile(derive.lagrange_dalembert(ex.model, "midpoint", constraint))
    m, J, g, alpha = ex.model.params
    w, T = 1.3, 2.0
    hs = [0.1, 0.05, 0.025, 0.0125]
    errs = []
    for h in hs:
        tr = sim.run(q0=[0, 0, 0], v0=[0, 0, w], h=h, steps=int(round(T / h)), params=ex.params)
        errs.append(np.abs(tr["q"] - knife_exact(tr.t, ex.params[g], ex.params[alpha], w).T).max())
        assert np.abs(tr.invariants["nonholonomic_violation"]).max() < 1e-9 / h
    assert abs(fit_order(hs, errs) - order) <= 0.3, errs


def _double_pendulum_hamiltonian(params, q, p):
    """H(q, p) = p^T M(q)^{-1} p / 2 + V(q) of the double pendulum, by hand (numpy solve)."""
    m1, m2, l1, l2, g = params
    out = np.empty(len(q))
    for k, ((a, b), pk) in enumerate(zip(q, p)):
        c = m2 * l1 * l2 * np.cos(a - b)
        M = np.array([[(m1 + m2) * l1**2, c], [c, m2 * l2**2]])
        out[k] = 0.5 * pk @ np.linalg.solve(M, pk) - (m1 + m2) * g * l1 * np.cos(a) - m2 * g * l2 * np.cos(b)
    return out


@pytest.mark.parametrize("rule, order, hs", [("midpoint", 2, [0.04, 0.02, 0.01]), ("gauss2", 4, [0.04, 0.02, 0.01]),
                                             ("gauss3", 6, [0.04, 0.02, 0.01])], ids=["midpoint", "gauss2", "gauss3"])
def test_reported_energy_error_has_the_rule_order(rule, order, hs):
    """invariants["energy"] is the energy of the scheme's state (q_k, p_k): its error converges at
    the rule's order and it matches H(q_k, p_k) computed by hand to that order."""
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule))
    P = [ex.params[s] for s in ex.model.params]
    errs, gaps = [], []
    for h in hs:
        tr = sim.run(q0=[1.0, 0.5], v0=[0.0, 0.3], h=h, steps=int(round(2.0 / h)), params=ex.params)
        H = _double_pendulum_hamiltonian(P, tr["q"][:-1], tr["p"][:-1])
        E = tr.invariants["energy"]
        errs.append(np.abs(E - E[0]).max())
        gaps.append(np.abs(E - H).max())
    assert abs(fit_order(hs, errs) - order) <= 0.3, errs
    assert fit_order(hs, gaps) >= order - 0.3, gaps
