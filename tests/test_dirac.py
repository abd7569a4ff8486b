"""(±) discrete Lagrange–Dirac systems (derive.lagrange_dirac), checked against independent routes:
hand-typed equations of DESIGN.md §1.3 in explicit sympy, a numpy Newton reference of the discrete
Lagrange–d'Alembert recursion, closed forms (rolling disk, LC circuits), hand-derived discrete
rate maps, exact discrete conservation laws and DOP853 references of the continuous equations.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import models as M

H = 0.01


# -- independent helpers (explicit sympy, numpy) --------------------------------------------------
def midpoint_Ld(model, q0, q1, h):
    """L_d = h L((q0+q1)/2, (q1-q0)/h), typed directly (not through derive's rules)."""
    sub = {**{a: (x + y) / 2 for a, x, y in zip(model.q, q0, q1)},
           **{va: (y - x) / h for va, x, y in zip(model.v, q0, q1)}}
    return h * model.lagrangian.xreplace(sub)


def dla_reference(model, params, q0, v0, h, steps, constraint_set):
    """Numpy Newton on D2 L_d(q_{k-1}, q_k) + D1 L_d(q_k, q_{k+1}) = A(q_k)^T lam (DESIGN §1.1)."""
    n = model.n
    qm, qk, qp = (sp.symbols(f"a0:{n}"), sp.symbols(f"b0:{n}"), sp.symbols(f"c0:{n}"))
    hs = sp.Symbol("h")
    A = model.constraint_matrix()
    lam = sp.symbols(f"l0:{A.rows}")
    at = lambda pt: A.xreplace(dict(zip(model.q, pt)))  # noqa: E731
    Ld0 = midpoint_Ld(model, qm, qk, hs)
    Ld1 = midpoint_Ld(model, qk, qp, hs)
    D2 = sp.Matrix([sp.diff(Ld0, x) for x in qk])
    D1 = sp.Matrix([sp.diff(Ld1, x) for x in qk])
    qc = {"+": qk, "-": qp, "midpoint": [(x + y) / 2 for x, y in zip(qk, qp)]}[constraint_set]
    p = sp.symbols(f"p0:{n}")
    first = sp.Matrix(p) + D1 - at(qk).T * sp.Matrix(lam)          # p_k supplied: D2 L_d or dL/dv
    r = sp.Matrix([*first, *(at(qc) * (sp.Matrix(qp) - sp.Matrix(qk)))]).xreplace(params)
    z = [*qp, *lam]
    args = [z, qk, p, hs]
    f = sp.lambdify(args, list(r), "numpy")
    J = sp.lambdify(args, r.jacobian(z), "numpy")
    d2 = sp.lambdify([qm, qk, hs], list(D2.xreplace(params)), "numpy")
    pv = sp.lambdify([model.q, model.v], [sp.diff(model.lagrangian, x).xreplace(params) for x in model.v], "numpy")
    Q = np.zeros((steps + 1, n))
    Q[0] = q0
    pk = np.array(pv(q0, v0), float)
    z = np.concatenate([np.asarray(q0) + h * np.asarray(v0), np.zeros(A.rows)])
    for k in range(steps):
        if k > 0:
            pk = np.array(d2(Q[k - 1], Q[k], h), float)
            z = np.concatenate([2 * Q[k] - Q[k - 1], z[n:]])
        for _ in range(30):
            res = np.array(f(z, Q[k], pk, h), float)
            if np.max(np.abs(res)) < 1e-14:
                break
            z = z - np.linalg.solve(np.array(J(z, Q[k], pk, h), float), res)
        Q[k + 1] = z[:n]
    return Q


def nonholonomic_ode(model, params):
    """Continuous nonholonomic equations M qdd = dL/dq - (d2L/dv dq) qd + A^T lam, A qdd + (d(A qd)/dq) qd = 0."""
    q, v, n = model.q, model.v, model.n
    L = model.lagrangian.xreplace(params)
    Mv = sp.hessian(L, v)
    b = sp.Matrix([sp.diff(L, x) for x in q]) - sp.Matrix([sp.diff(L, x) for x in v]).jacobian(q) * sp.Matrix(v)
    A = model.constraint_matrix().xreplace(params)
    c = -(A * sp.Matrix(v)).jacobian(q) * sp.Matrix(v)
    fM, fb, fA, fc = (sp.lambdify([q, v], e, "numpy") for e in (Mv, b, A, c))
    m = A.rows

    def rhs(t, y):
        qq, vv = y[:n], y[n:]
        Am = np.array(fA(qq, vv), float).reshape(m, n)
        K = np.block([[np.array(fM(qq, vv), float), -Am.T], [Am, np.zeros((m, m))]])
        rhs_ = np.concatenate([np.array(fb(qq, vv), float).ravel(), np.array(fc(qq, vv), float).ravel()])
        return np.concatenate([vv, np.linalg.solve(K, rhs_)[:n]])
    return rhs


def dop853(rhs, y0, T):
    sol = scipy.integrate.solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-13, atol=1e-13)
    assert sol.success
    return sol.y[:, -1]


CASES = {  # model, q0, v0 (v0 satisfies A(q0) v0 = 0)
    "knife_edge": (M.knife_edge, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
    "chaplygin_sled": (M.chaplygin_sled, [0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 1.0]),
    "rolling_disk": (M.rolling_disk, [0.0, 0.0, 0.0, 0.2], [1.0 * np.cos(0.2), 1.0 * np.sin(0.2), 2.0, 1.0]),
    "nonholonomic_particle": (M.nonholonomic_particle, [0.0, 0.5, 0.0], [1.0, 0.3, 0.5]),
}


# -- the derivation -------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["+", "-"])
def test_principle_matches_hand_derived_equations(variant):
    """Knife edge, midpoint: the derived step equals DESIGN §1.3 typed by hand (explicit sympy)."""
    ex = M.knife_edge()
    model = ex.model
    P = derive.dirac_principle(model, "midpoint", variant)
    assert isinstance(P.action_sum, sp.Sum)
    tex = P.latex()
    assert r"\delta" in tex and "L_{d}" in tex
    assert set(P.variation_constraints) == (
        {"delta q_k in Delta_Q(q_k)"} if variant == "+" else {"delta v_k in Delta_Q(v_k)", "delta v_{k-1} in Delta_Q(v_{k-1})"})
    eqs = derive.lagrange_dirac(model, "midpoint", variant).explicit()
    q = model.q
    v = eqs.unknowns["v"]
    lam = sp.Matrix(eqs.unknowns["lam"])
    h = eqs.h
    Ld = midpoint_Ld(model, q, v, h)
    D1 = sp.Matrix([sp.diff(Ld, x) for x in q])
    D2 = sp.Matrix([sp.diff(Ld, x) for x in v])
    A = model.constraint_matrix()
    pk = sp.Matrix(eqs.state.flat()[3:])
    qc = q if variant == "+" else v
    # (+): p_k + D1 = A(q_k)^T lam, p_{k+1} = D2.  (-): pbar_k - A(q_k)^T lam_{k-1} + D1 = 0, pbar_{k+1} = D2.
    hand = [*(pk + D1 - A.T * lam), *(A.xreplace(dict(zip(q, qc))) * (sp.Matrix(v) - sp.Matrix(q)))]
    assert all(sp.simplify(a - b) == 0 for a, b in zip(eqs.residual, hand))
    assert all(sp.simplify(a - b) == 0 for a, b in zip(eqs.update.flat()[3:], D2))
    assert tuple(eqs.update.flat()[:3]) == tuple(v)


# -- the equivalence theorem ----------------------------------------------------------------------
@pytest.mark.parametrize("constraint_set", ["+", "-"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_four_routes_same_trajectory(case, constraint_set):
    """(+) principle, (-) principle, the discrete Lagrange–d'Alembert equations (derive) and an
    independent numpy DLA recursion give the same q_k over 1000 steps; and the Lagrange–Dirac
    equations of DESIGN §1.3 for the matching variant hold on the trajectory."""
    make, q0, v0 = CASES[case]
    ex = make()
    run = dict(q0=q0, v0=v0, h=H, steps=1000, params=ex.params)
    tol = 1e-13  # Newton stalls at ~1e-14 (round-off of (q_{k+1} - q_k)/h)
    plus, minus, dla = (solvers.compile(e, backend="vm", tol=tol).run(**run) for e in (
        derive.lagrange_dirac(ex.model, "midpoint", "+", constraint_set),
        derive.lagrange_dirac(ex.model, "midpoint", "-", constraint_set),
        derive.lagrange_dalembert(ex.model, "midpoint", constraint_set)))
    for tr in (minus, dla):
        assert np.max(np.abs(tr["q"] - plus["q"])) <= 1e-12
    assert np.max(np.abs(plus["lam"] - dla["lam"])) <= 1e-12
    assert np.max(np.abs(minus.invariants["constraint"])) <= tol / H  # Delta^d holds (rows / h)
    # Independent stepping accumulates the per-step Newton error (<= tol in momentum) and
    # round-off: measured 1.6e-11 (sled, |q| ~ 10), <= 3.4e-12 for the others.
    ref = dla_reference(ex.model, ex.params, q0, v0, H, 1000, constraint_set)
    assert np.max(np.abs(plus["q"] - ref)) <= 3e-11

    # DESIGN §1.3 (matching variant) on the computed q_k and Dirac momenta p_k, explicit sympy.
    tr = plus if constraint_set == "+" else minus
    model, n = ex.model, ex.model.n
    a, b = sp.symbols(f"a0:{n}"), sp.symbols(f"b0:{n}")
    Ld = midpoint_Ld(model, a, b, sp.Float(H)).xreplace(ex.params)
    D1 = sp.lambdify([a, b], [sp.diff(Ld, x) for x in a])
    D2 = sp.lambdify([a, b], [sp.diff(Ld, x) for x in b])
    Af = sp.lambdify([model.q], model.constraint_matrix().xreplace(ex.params))
    Q, Pd = tr["q"], tr.invariants["p"]
    worst = 0.0
    for k in range(len(Pd) - 1):
        d1, d2 = np.array(D1(Q[k], Q[k + 1]), float), np.array(D2(Q[k], Q[k + 1]), float)
        if constraint_set == "+":   # p_{k+1} = D2 L_d, p_k + D1 L_d in Delta°(q_k)
            free, annihilated, y = Pd[k + 1] - d2, Pd[k] + d1, Q[k]
        else:                       # p_k = -D1 L_d, p_{k+1} - D2 L_d in Delta°(v_k = q_{k+1})
            free, annihilated, y = Pd[k] + d1, Pd[k + 1] - d2, Q[k + 1]
        At = np.array(Af(y), float).T
        coef = np.linalg.lstsq(At, annihilated, rcond=None)[0]
        worst = max(worst, np.max(np.abs(free)), np.max(np.abs(annihilated - At @ coef)))
    assert worst <= 1e-12, worst


# -- degenerate Lagrangians -----------------------------------------------------------------------
def test_degenerate_models_refused_by_position_momentum_routes():
    ex = M.lc_circuit()
    with pytest.raises(derive.ModelError, match="degenerate"):
        derive.lagrange_dalembert(ex.model)
    with pytest.raises(derive.ModelError, match="allow_degenerate=True"):
        derive.Model(ex.model.q, ex.model.v, lagrangian=ex.model.lagrangian, params=ex.model.params,
                     nonholonomic=ex.model.nonholonomic)
    two = M.lc_two_loops()
    assert two.model.degenerate
    with pytest.raises(derive.ModelError, match="degenerate"):
        derive.lagrange_dalembert(two.model)


def test_lagrangian_linear_in_velocities_is_flagged_degenerate():
    ex = M.lotka_volterra()
    assert ex.model.degenerate
    with pytest.raises(derive.ModelError, match="degenerate"):
        derive.euler_lagrange(ex.model)


@pytest.mark.parametrize("variant", ["+", "-"])
def test_lc_circuit_discrete_oscillation_exact(variant):
    """Series LC, midpoint: q_C(t_k) = Q0 cos(w~ t_k), w~ = (2/h) atan(h w/2), w = 1/sqrt(l C) (the
    midpoint rule's exact discrete harmonic oscillation); KCL exact over 10^5 steps. The energy of
    the state at t_k (docs/lagrange_dirac.md, "The reported energy") is second order: it oscillates
    within O(h^2) of E_0 = 1/(2C) and does not drift."""
    ex = M.lc_circuit()
    l, C = (ex.params[s] for s in ex.model.params)
    sim = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", variant))
    tr = sim.run(q0=[0.0, 1.0], v0=[0.0, 0.0], h=H, steps=100_000, params=ex.params)
    w = 1 / np.sqrt(l * C)
    wd = 2 / H * np.arctan(H * w / 2)
    assert np.max(np.abs(tr["q"][:, 1] - np.cos(wd * tr.t))) <= 1e-10
    assert np.max(np.abs(tr["q"][:, 0] - tr["q"][:, 1] + 1.0)) <= 1e-10     # q_L - q_C stays at -1
    E = np.ravel(tr.invariants["energy"])
    E0 = 1 / (2 * C)
    # E_k - H(q_k, p_k) = -(l/2)(w_k - p_k/l)^2, at most h^2 w^2 E0 / 4 (H itself is conserved)
    assert np.max(np.abs(E - E0)) <= H**2 * w**2 * E0 / 4 * (1 + 1e-6)
    first, last = E[:10_000], E[-10_000:]                    # bounded, no drift
    assert abs(np.ptp(first) - np.ptp(last)) <= 1e-3 * np.ptp(first)
    assert abs(first.mean() - last.mean()) <= 1e-2 * np.ptp(first)
    assert np.max(np.abs(tr.invariants["constraint"])) <= 1e-10


def test_lc_two_loops_against_analytic_solution():
    """Two coupled loops: q_k against the exact normal-mode solution, order 2; the energy of the
    state at t_k within O(h^2) of the circuit's energy, its deviation falling at order 2."""
    ex = M.lc_two_loops()
    l1, l2, C1, C2, Cc = (ex.params[s] for s in ex.model.params)
    Mm = np.diag([l1, l2])
    K = np.array([[1 / C1 + 1 / Cc, -1 / Cc], [-1 / Cc, 1 / C2 + 1 / Cc]])
    Q0, I0 = np.array([1.0, -0.5]), np.array([0.3, 0.0])
    # branches (qL1, qC1, qL2, qC2, qCc) = (Q1, Q1, Q2, Q2, Q1 - Q2); currents likewise
    B = np.array([[1, 0], [1, 0], [0, 1], [0, 1], [1, -1]], float)
    sim = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "+"), backend="vm")
    T = 5.0
    errs, energy_errs = [], []
    E_exact = (I0 @ Mm @ I0 + Q0 @ K @ Q0) / 2
    for h in (0.02, 0.01):
        tr = sim.run(q0=B @ Q0, v0=B @ I0, h=h, steps=int(round(T / h)), params=ex.params)
        G = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(Mm, K), np.zeros((2, 2))]])
        exact = scipy.linalg.expm(G * T) @ np.concatenate([Q0, I0])
        errs.append(np.max(np.abs(tr["q"][-1] - B @ exact[:2])))
        energy_errs.append(np.max(np.abs(np.ravel(tr.invariants["energy"]) - E_exact)))
        assert np.max(np.abs(tr.invariants["constraint"])) <= 1e-9
    assert 3.6 <= errs[0] / errs[1] <= 4.4, errs
    assert 3.6 <= energy_errs[0] / energy_errs[1] <= 4.4, energy_errs


def lv_reference(ex, y0, T):
    a, b, c, d = (ex.params[s] for s in ex.model.params)
    rhs = lambda t, z: [a - b * np.exp(z[1]), d * np.exp(z[0]) - c]  # noqa: E731  (log coordinates)
    return dop853(rhs, y0, T)


@pytest.mark.parametrize("rule,order", [("midpoint", 2), ("gauss2", 4)])
def test_lotka_volterra_convergence_order(rule, order):
    ex = M.lotka_volterra()
    eqs = derive.lagrange_dirac(ex.model, rule, "+")
    assert eqs.initial_data.names == ("q",) and eqs.order == order
    sim = solvers.compile(eqs, backend="vm")
    y0, T = np.array([0.0, 0.5]), 4.0
    ref = lv_reference(ex, y0, T)
    errs = [np.max(np.abs(sim.run(q0=y0, h=h, steps=int(round(T / h)), params=ex.params)["q"][-1] - ref))
            for h in (0.1, 0.05)]
    observed = np.log2(errs[0] / errs[1])
    assert abs(observed - order) <= 0.3, (errs, observed)


def test_lotka_volterra_hamiltonian_bounded_long_run():
    """10^5 midpoint steps: H(q_k) error bounded (no drift) and p_k = theta(q_k) to round-off."""
    ex = M.lotka_volterra()
    a, b, c, d = (ex.params[s] for s in ex.model.params)
    tr = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "+")).run(
        q0=[0.0, 0.5], h=H, steps=100_000, params=ex.params)
    u, w = tr["q"].T
    Hk = d * np.exp(u) - c * u + b * np.exp(w) - a * w
    dev = np.abs(Hk - Hk[0])
    first, last = dev[:10_000].max(), dev[-10_000:].max()
    assert first <= 5e-5 and last <= 1.05 * first, (first, last)
    assert np.max(np.abs(tr["p"] - np.column_stack([-w / 2, u / 2]))) <= 1e-9


# -- constraints, symmetry, convergence ------------------------------------------------------------
def test_rolling_disk_rates_hand_derived():
    """Rates: phi_dot exact for every Delta^d; theta_dot exact for the midpoint set and multiplied by
    r = (I + m R^2 cos(h Omega)) / (I + m R^2) per step for Delta^{d+} (1/r for Delta^{d-}), as
    derived by hand from the discrete Lagrange–d'Alembert equations."""
    ex = M.rolling_disk()
    m, I, J, R = (ex.params[s] for s in ex.model.params)
    make, q0, v0 = CASES["rolling_disk"]
    Om = v0[3]
    r = (I + m * R**2 * np.cos(H * Om)) / (I + m * R**2)
    for cs, variant, factor in (("+", "+", r), ("-", "-", 1 / r), ("midpoint", "+", 1.0), ("midpoint", "-", 1.0)):
        tr = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", variant, cs), backend="vm").run(
            q0=q0, v0=v0, h=H, steps=2000, params=ex.params)
        rates = np.diff(tr["q"], axis=0) / H
        assert np.max(np.abs(rates[:, 3] - rates[0, 3])) <= 1e-9
        k = np.arange(len(rates))
        assert np.max(np.abs(rates[:, 2] / rates[0, 2] - factor**k)) <= 1e-9, cs


def test_rolling_disk_converges_to_closed_form():
    """Midpoint constraint set: order 2 against the exact circle; Delta^{d+}: order 1."""
    ex = M.rolling_disk()
    R = ex.params[ex.model.params[3]]
    T, w, Om, phi0 = 2.0, 2.0, 1.0, 0.2
    exact = np.array([R * w / Om * (np.sin(phi0 + Om * T) - np.sin(phi0)),
                      -R * w / Om * (np.cos(phi0 + Om * T) - np.cos(phi0)), w * T, phi0 + Om * T])
    for cs, order in (("+", 1), ("midpoint", 2)):
        eqs = derive.lagrange_dirac(ex.model, "midpoint", "+", cs)
        assert eqs.order == order
        sim = solvers.compile(eqs, backend="vm")
        errs = [np.max(np.abs(sim.run(q0=[0, 0, 0, phi0], v0=[R * w * np.cos(phi0), R * w * np.sin(phi0), w, Om],
                                      h=h, steps=int(round(T / h)), params=ex.params)["q"][-1] - exact))
                for h in (0.02, 0.01)]
        assert abs(np.log2(errs[0] / errs[1]) - order) <= 0.3, (cs, errs)


@pytest.mark.parametrize("case", ["chaplygin_sled", "nonholonomic_particle"])
def test_convergence_against_continuous_nonholonomic_equations(case):
    make, q0, v0 = CASES[case]
    ex = make()
    T = 2.0
    ref = dop853(nonholonomic_ode(ex.model, ex.params), np.concatenate([q0, v0]), T)[:ex.model.n]
    for cs, order in (("+", 1), ("-", 1), ("midpoint", 2)):
        sim = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "-", cs), backend="vm")
        errs = [np.max(np.abs(sim.run(q0=q0, v0=v0, h=h, steps=int(round(T / h)), params=ex.params)["q"][-1] - ref))
                for h in (0.02, 0.01)]
        assert abs(np.log2(errs[0] / errs[1]) - order) <= 0.3, (cs, errs)


def test_chaplygin_sled_long_run():
    """10^5 steps, midpoint Delta^d: constraint to tolerance, energy error bounded, rotation dies out.
    The energy is that of the state at t_k (docs/lagrange_dirac.md), second order: measured
    |E - E_0| <= 1.09e-5 (the midpoint-time value reported before moved by 4.3e-6 and was held to
    1e-5; the new quantity differs from the state's H by O(h^2) itself)."""
    ex = M.chaplygin_sled()
    make, q0, v0 = CASES["chaplygin_sled"]
    sim = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "+", "midpoint"), tol=1e-10)
    tr = sim.run(q0=q0, v0=v0, h=H, steps=100_000, params=ex.params)
    assert tr.max_residual <= 1e-10
    assert np.max(np.abs(tr.invariants["constraint"])) <= 1e-10 / H
    E = tr.invariants["energy"]
    assert np.max(np.abs(E - E[0])) <= 2.5e-5
    omega = np.diff(tr["q"][:, 2]) / H
    assert abs(omega[-1]) <= 1e-6 < abs(omega[0])


# -- bad input ------------------------------------------------------------------------------------
def test_initial_data_violating_the_constraint_is_refused():
    ex = M.chaplygin_sled()
    sim = solvers.compile(derive.lagrange_dirac(ex.model), backend="vm")
    with pytest.raises(ValueError, match="nonholonomic constraint"):
        sim.run(q0=[0, 0, 0], v0=[0, 1.0, 0], h=H, steps=10, params=ex.params)


def test_bad_arguments_named():
    ex = M.chaplygin_sled()
    with pytest.raises(derive.ModelError, match="variant"):
        derive.lagrange_dirac(ex.model, variant="0")
    with pytest.raises(derive.ModelError, match="constraint_set"):
        derive.lagrange_dirac(ex.model, constraint_set="left")
    with pytest.raises(derive.ModelError, match="initial='q'"):
        derive.lagrange_dirac(ex.model, initial="q")
    with pytest.raises(derive.ModelError, match="holonomic"):
        derive.lagrange_dirac(M.spherical_pendulum().model)
    with pytest.raises(ValueError, match="unknown rule"):
        derive.lagrange_dirac(ex.model, rule="simpson")


@pytest.mark.slow
def test_forces_and_other_rules_against_independent_dla():
    """Discrete forces (damping + a q-dependent drive) and the rules left (h L o phi^+), right and
    trapezoid: both variants give the q_k of an independent numpy DLA recursion with forces
    (D2 L_d + f^+_{k-1} + D1 L_d + f^-_k = A(q_k)^T lam_k, f^-/f^+ the rule's end-point weights of
    h F) over 300 steps (measured <= 3.2e-13, review 2026-12-13)."""
    q, v = derive.coordinates("x y theta")
    m, I, a, c = sp.symbols("m I a c", positive=True)
    th = q[2]
    L = m / 2 * ((v[0] - a * sp.sin(th) * v[2])**2 + (v[1] + a * sp.cos(th) * v[2])**2) + I / 2 * v[2]**2
    F = [-c * v[0], -c * v[1], -c * v[2] + sp.cos(q[0]) / 2]
    model = derive.Model(q, v, lagrangian=L, params=[m, I, a, c], forces=F, name="sled_forced",
                         nonholonomic=[-sp.sin(th) * v[0] + sp.cos(th) * v[1]])
    params = {m: 1.0, I: 0.2, a: 0.5, c: 0.3}
    A, n, h, steps = model.constraint_matrix(), 3, H, 300
    q0, v0 = [0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 1.0]
    weights = {"left": (1, 0), "right": (0, 1), "trapezoid": (sp.Rational(1, 2), sp.Rational(1, 2))}

    def ld(rule, x0, x1):
        b0, b1 = weights[rule]
        sub = lambda pt: {**dict(zip(q, pt)), **{va: (y - x) / h for va, x, y in zip(v, x0, x1)}}  # noqa: E731
        Ld = h * (b0 * L.xreplace(sub(x0)) + b1 * L.xreplace(sub(x1)))
        return Ld, sp.Matrix([h * b0 * f.xreplace(sub(x0)) for f in F]), sp.Matrix([h * b1 * f.xreplace(sub(x1)) for f in F])

    qm, qk, qp, pk = (sp.symbols(f"{s}0:{n}") for s in "abcp")
    lam = sp.symbols("l0:1")
    for rule in weights:
        Ld0, _, fp0 = ld(rule, qm, qk)
        Ld1, fm1, _ = ld(rule, qk, qp)
        D2 = sp.Matrix([sp.diff(Ld0, x) for x in qk]) + fp0
        D1 = sp.Matrix([sp.diff(Ld1, x) for x in qk]) + fm1
        for cs in ("+", "-"):
            qc = qk if cs == "+" else qp
            r = sp.Matrix([*(sp.Matrix(pk) + D1 - A.xreplace(dict(zip(q, qk))).T * sp.Matrix(lam)),
                           *(A.xreplace(dict(zip(q, qc))) * (sp.Matrix(qp) - sp.Matrix(qk)))]).xreplace(params)
            z = [*qp, *lam]
            f, J = sp.lambdify([z, qk, pk], list(r)), sp.lambdify([z, qk, pk], r.jacobian(z))
            d2 = sp.lambdify([qm, qk], list(D2.xreplace(params)))
            p = np.array([float(sp.diff(L, x).xreplace(params).xreplace({**dict(zip(q, q0)), **dict(zip(v, v0))}))
                          for x in v])
            Q = np.zeros((steps + 1, n))
            Q[0] = q0
            zz = np.concatenate([np.add(q0, h * np.asarray(v0)), [0.0]])
            for k in range(steps):
                if k:
                    p, zz = np.array(d2(Q[k - 1], Q[k]), float), np.concatenate([2 * Q[k] - Q[k - 1], zz[n:]])
                for _ in range(40):
                    dz = np.linalg.solve(np.array(J(zz, Q[k], p), float), np.array(f(zz, Q[k], p), float))
                    zz = zz - dz
                    if np.abs(dz).max() < 1e-15:
                        break
                Q[k + 1] = zz[:n]
            for variant in ("+", "-"):
                tr = solvers.compile(derive.lagrange_dirac(model, rule, variant, cs), backend="vm", tol=1e-13).run(
                    q0=q0, v0=v0, h=h, steps=steps, params=params)
                assert np.max(np.abs(tr["q"] - Q)) <= 1e-12, (rule, cs, variant)


def test_symmetric_composition_of_plus_and_minus_steps():
    """Delta^{d+} then Delta^{d-} at h/2 each (derive.compose) is symmetric: the rolling disk's
    theta_dot is conserved exactly (each alone multiplies it by r or 1/r per step) and the error
    against the closed-form circle falls at order 2 (measured 2.00)."""
    ex = M.rolling_disk()
    R = ex.params[ex.model.params[3]]
    T, w, Om, phi0 = 2.0, 2.0, 1.0, 0.2
    exact = np.array([R * w / Om * (np.sin(phi0 + Om * T) - np.sin(phi0)),
                      -R * w / Om * (np.cos(phi0 + Om * T) - np.cos(phi0)), w * T, phi0 + Om * T])
    steps = [derive.lagrange_dirac(ex.model, "midpoint", v) for v in ("+", "-")]
    eqs = derive.compose(steps, [sp.Rational(1, 2)] * 2, order=2)
    sim = solvers.compile(eqs, backend="vm")
    errs = []
    for h in (0.02, 0.01):
        tr = sim.run(q0=[0, 0, 0, phi0], v0=[R * w * np.cos(phi0), R * w * np.sin(phi0), w, Om], h=h,
                     steps=int(round(T / h)), params=ex.params)
        rates = np.diff(tr["q"], axis=0) / h
        assert np.ptp(rates[:, 2]) <= 1e-11 and np.ptp(rates[:, 3]) <= 1e-11
        errs.append(np.max(np.abs(tr["q"][-1] - exact)))
    assert abs(np.log2(errs[0] / errs[1]) - 2) <= 0.2, errs
    single = solvers.compile(steps[0], backend="vm").run(q0=[0, 0, 0, phi0], v0=[R * w * np.cos(phi0),
                                                          R * w * np.sin(phi0), w, Om], h=0.01, steps=50, params=ex.params)
    assert np.ptp(np.diff(single["q"][:, 2])) > 1e-6            # (+) alone drifts


@pytest.mark.parametrize("rule", ["midpoint", "gauss2"])
def test_model_symbols_named_like_the_derivations_own(rule):
    """Parameters named v_qL and p_qC (the printed names of the scheme's v_k and p_k) are other
    symbols: accepted, and the trajectory is that of the same circuit with other names."""
    ex = M.lc_circuit()
    m = ex.model
    l, C = m.params
    a, b = sp.symbols("v_qL p_qC", positive=True)
    alias = derive.Model(m.q, m.v, lagrangian=m.lagrangian.subs({l: a, C: b}), params=[a, b],
                         nonholonomic=list(m.nonholonomic), name="lc_alias", allow_degenerate=True)
    for variant in ("+", "-"):
        ref = solvers.compile(derive.lagrange_dirac(m, rule, variant=variant)).run(
            q0=[0, 1], v0=[0, 0], h=H, steps=100, params=ex.params)
        run = solvers.compile(derive.lagrange_dirac(alias, rule, variant=variant)).run(
            q0=[0, 1], v0=[0, 0], h=H, steps=100, params={"v_qL": ex.params[l], "p_qC": ex.params[C]})
        assert np.array_equal(run["q"], ref["q"])
    if rule == "midpoint":   # the worked principle too (it refused these names before)
        assert derive.dirac_principle(alias, rule, "+").latex().count("v_{qL}") >= 2
