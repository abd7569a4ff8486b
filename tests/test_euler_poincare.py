"""Discrete Euler–Poincaré equations with advected parameters (derive._euler_poincare).

Checked against: the equations printed in DESIGN.md §1.2 (symbolically), exact discrete
conservation laws, continuous (Kirchhoff) equations integrated by scipy DOP853 (convergence
order), and the Munk-moment stability of steady translation.
"""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from dmech import derive
from dmech import solvers
from dmech.derive import ModelError
from dmech.derive._groups import hat3


def test_underwater_vehicle_equals_printed_equations():
    """Left rule + Cayley map: the derived EP-xi and EP-eta rows equal, as sympy expressions, the two
    equations printed in DESIGN.md §1.2, for general symmetric J, M and symbolic m, rhoV, g, r, h.
    The incoming momenta mu_k, pi_k are replaced by their update from step k-1."""
    ex = derive.models.underwater_vehicle(diagonal=False)
    mdl = ex.model
    eqs = derive.euler_poincare(mdl, derive.cayley(mdl.group), rule="left").explicit()
    P = {str(s): s for s in mdl.params}
    J = sp.Matrix(3, 3, lambda i, j: P[f"J{min(i, j) + 1}{max(i, j) + 1}"])
    M = sp.Matrix(3, 3, lambda i, j: P[f"M{min(i, j) + 1}{max(i, j) + 1}"])
    m, rhoV, g = P["m"], P["rhoV"], P["g"]
    r = sp.Matrix([P["r1"], P["r2"], P["r3"]])
    h = eqs.h
    w, nu, a = (sp.Matrix(eqs.unknowns["omega"]), sp.Matrix(eqs.unknowns["nu"]), sp.Matrix(eqs.state["a"]))
    wp = sp.Matrix(sp.symbols("wp1:4", real=True))
    nup = sp.Matrix(sp.symbols("nup1:4", real=True))
    prev = dict(zip(w, wp)) | dict(zip(nu, nup))
    incoming = {s: e.xreplace(prev) for blk in ("mu", "pi") for s, e in zip(eqs.state[blk], eqs.update[blk])}
    assert all(e.free_symbols <= set(mdl.params) | {h} | set(wp) | set(nup) for e in incoming.values())
    res = eqs.residual.xreplace(incoming)

    def side(x):
        Jx = J * x
        return Jx, hat3(x) * Jx, (x.T * x)[0] * Jx + hat3(x) * (hat3(x) * Jx)

    Jw, cw, qw = side(w)
    Jp, cp, qp = side(wp)
    I = sp.eye(3)
    tau_prev = (I - h * hat3(wp) / 2).inv() * (I + h * hat3(wp) / 2)
    eq1 = (Jw + h / 2 * cw + h**2 / 4 * qw) - (Jp - h / 2 * cp + h**2 / 4 * qp
                                             - h * rhoV * g * hat3(r) * a + h * hat3(M * nu) * nu)
    eq2 = h * (m * g - rhoV * g) * a + tau_prev.T * M * nup - M * nu
    printed = sp.Matrix.vstack(eq1, eq2)
    assert res.shape == printed.shape == (6, 1)
    for i in range(6):
        assert sp.cancel(sp.together(res[i] - printed[i])) == 0, f"row {i} differs"
    # A wrong sign (the seed's printed "- tau^T") would be detected:
    assert sp.cancel(sp.together(res[3] - (eq2[0] - 2 * (tau_prev.T * M * nup)[0]))) != 0


def _rigid_start():
    return dict(g0=np.eye(3), omega0=[0.2, 1.1, 0.1])


@pytest.fixture(scope="module")
def rigid_body_run():
    ex = derive.models.free_rigid_body()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="left")
    sim = solvers.compile(eqs, tol=1e-14)
    return sim.run(**_rigid_start(), h=0.01, steps=100_000, params=ex.params), ex, eqs


def _no_drift(E):
    """Energy error: bounded (the last tenth's mean error no larger than the first tenth's
    amplitude) - a drifting integrator fails this over 10^5 steps."""
    err = E - E[0]
    n = len(E) // 10
    return abs(err[-n:].mean() - err[:n].mean()), np.abs(err[:n]).max(), np.abs(err).max()


def test_free_rigid_body_conservation(rigid_body_run):
    """10^5 steps: R_k orthogonal to 1e-12; spatial momentum R_k (dtau^{-1}_{h w_k})^T J w_k constant to
    ~1e-12 relative (Newton tol 1e-14; asserted below 3e-12, see the measurement below); energy error
    bounded with no drift."""
    tr, ex, _ = rigid_body_run
    assert tr.steps == 100_000 and tr.max_residual <= 1e-14
    R = tr["g"].reshape(-1, 3, 3)
    orth = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max()
    assert orth < 1e-12
    assert np.abs(tr.invariants["group_defect"]).max() < 1e-12
    S = tr.invariants["spatial_momentum"]
    # Newton converges to ~1e-16 (median), so what remains is floating-point round-off accumulated in
    # R_{k+1} = R_k tau_k: measured 0.1-1.4e-12 relative over 10^5 steps for four initial conditions.
    assert np.median(tr.residual) < 1e-15
    assert np.abs(S - S[0]).max() / np.linalg.norm(S[0]) < 3e-12
    # the conserved spatial momentum: R_k (I - h w^/2 + h^2 w w^T/4)^T J w_k
    w, h = tr["omega"][-1], tr.h
    J = np.diag([ex.params[s] for s in ex.model.params])
    Dinv = np.eye(3) - h * np.array(hat3(sp.Matrix(w)), float) / 2 + h**2 * np.outer(w, w) / 4
    # (the toolkit computes Ad*_{R^{-1}} as vee(R^T E_j R); it equals R up to the orthogonality defect)
    assert np.abs(R[-2] @ Dinv.T @ J @ w - S[-1]).max() < 1e-12
    drift, early, total = _no_drift(tr.invariants["energy"])
    assert drift < early and total < 2 * early


def test_free_rigid_body_c_equals_vm(rigid_body_run):
    """The same numbers from the compiled C loop and CasADi's VM."""
    tr, ex, eqs = rigid_body_run
    vm = solvers.compile(eqs, tol=1e-14, backend="vm").run(**_rigid_start(), h=0.01, steps=50, params=ex.params)
    # different operation order in C and the VM: round-off level, measured 6e-15 after 50 steps
    assert np.abs(vm["g"] - tr["g"][:51]).max() < 1e-13
    assert np.abs(vm["omega"] - tr["omega"][:50]).max() < 1e-13


def test_heavy_top_conservation():
    """10^5 steps: |Gamma_k| = 1 and R_k^T e3 = Gamma_k, vertical spatial momentum constant to 1e-12
    relative, R orthogonal, energy bounded."""
    ex = derive.models.heavy_top()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    sim = solvers.compile(eqs, tol=1e-14)
    tr = sim.run(g0=np.eye(3), omega0=[1.0, 0.5, 4.0], h=0.005, steps=100_000, params=ex.params)
    Gam = tr["Gamma"]
    assert np.abs(np.linalg.norm(Gam, axis=1) - 1).max() < 1e-12
    R = tr["g"].reshape(-1, 3, 3)
    assert np.abs(np.einsum("kji,j->ki", R, [0, 0, 1]) - Gam).max() < 1e-12
    assert np.abs(tr.invariants["group_defect"]).max() < 1e-12
    S = tr.invariants["spatial_momentum"]
    assert np.abs(S[:, 2] - S[0, 2]).max() / np.linalg.norm(S[0]) < 1e-12
    assert np.ptp(S[:, 0]) > 1e-2          # the horizontal components are not conserved (gravity torque)
    drift, early, total = _no_drift(tr.invariants["energy"])
    assert drift < early and total < 2 * early


# -- convergence against the continuous Kirchhoff equations --------------------------------------

def _kirchhoff_rhs(p):
    M = np.diag([p["m1"], p["m2"], p["m3"]])
    J = np.diag([p["J1"], p["J2"], p["J3"]])
    Mi, Ji = np.linalg.inv(M), np.linalg.inv(J)
    r = np.array([p["r1"], p["r2"], p["r3"]])
    W = (p["m"] - p["rhoV"]) * p["g"]
    B = p["rhoV"] * p["g"]

    def f(t, y):
        R, eta, nu, w = y[:9].reshape(3, 3), y[9:12], y[12:15], y[15:18]
        a = R[2]                                            # R^T e3
        Mnu, Jw = M @ nu, J @ w
        dnu = Mi @ (np.cross(Mnu, w) + W * a)               # p' = p x w + (mg - rhoV g) a
        dw = Ji @ (np.cross(Jw, w) + np.cross(Mnu, nu) - B * np.cross(r, a))
        return np.concatenate([(R @ hat3n(w)).ravel(), nu - np.cross(w, eta), dnu, dw])
    return f


def hat3n(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


@pytest.mark.parametrize("mapname,rule,order", [("cayley", "left", 1), ("cayley", "trapezoid", 2),
                                                ("exp", "trapezoid", 2), ("cayley", "right", 1)])
def test_underwater_vehicle_convergence(mapname, rule, order):
    """Error of (R_N, q_N) at T = 2 against DOP853 (rtol 1e-12) on the full vehicle (gravity, buoyancy,
    Munk moment): fitted order within 0.3 of the rule's order."""
    ex = derive.models.underwater_vehicle()
    G = ex.model.group
    tau = derive.cayley(G) if mapname == "cayley" else derive.expmap(G)
    sim = solvers.compile(derive.euler_poincare(ex.model, tau, rule=rule), tol=1e-13)
    p = {str(k): v for k, v in ex.params.items()}
    R0 = _rot(0.3, -0.2, 0.5)
    eta0, nu0, w0 = R0.T @ np.array([0.5, 0.0, -1.0]), np.array([1.0, 0.2, -0.3]), np.array([0.4, -0.6, 0.8])
    T = 2.0
    ref = solve_ivp(_kirchhoff_rhs(p), (0, T), np.concatenate([R0.ravel(), eta0, nu0, w0]), method="DOP853",
                    rtol=1e-12, atol=1e-12)
    RT = ref.y[:9, -1].reshape(3, 3)
    qT = RT @ ref.y[9:12, -1]
    hs = [0.02, 0.01, 0.005, 0.0025]
    errs = []
    for h in hs:
        tr = sim.run(g0=R0, omega0=w0, eta0=eta0, nu0=nu0, h=h, steps=int(round(T / h)), params=ex.params)
        RN = tr["g"][-1].reshape(3, 3)
        qN = RN @ tr["eta"][-1]
        errs.append(max(np.abs(RN - RT).max(), np.abs(qN - qT).max()))
    fit = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(fit - order) < 0.3, (fit, errs)


def _rot(a, b, c):
    """A rotation matrix (exact Rodrigues formula) for the axis-angle vector (a, b, c)."""
    w = np.array([a, b, c])
    th = np.linalg.norm(w)
    K = hat3n(w / th)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


# -- Munk moment ----------------------------------------------------------------------------------

def test_munk_moment_instability():
    """Neutral vehicle (rhoV = m, r = 0), M = diag(1.2, 1.8, 2.5): steady translation along x (smallest
    m_i) with a 1e-6 perturbation of omega grows by more than four orders of magnitude in 20 s; along z
    (largest m_i) it stays within 100x of the perturbation."""
    ex = derive.models.underwater_vehicle()
    P = {str(k): k for k in ex.params}
    params = dict(ex.params) | {P["rhoV"]: ex.params[P["m"]], P["r1"]: 0.0, P["r2"]: 0.0, P["r3"]: 0.0}
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid"))
    grow = {}
    for axis in (0, 2):
        nu0 = np.zeros(3)
        nu0[axis] = 1.0
        tr = sim.run(g0=np.eye(3), omega0=[1e-6, 1e-6, 1e-6], eta0=[0, 0, 0], nu0=nu0, h=0.01, steps=2000,
                     params=params)
        grow[axis] = np.abs(tr["omega"]).max() / 1e-6
    assert grow[0] > 1e4, grow
    assert grow[2] < 1e2, grow


# -- SE(2): a planar rigid body in an ideal fluid ---------------------------------------------------

@pytest.mark.parametrize("mapname", ["cayley", "exp"])
def test_planar_body_se2_against_continuous(mapname):
    """SE(2) Kirchhoff: P' = -omega x P (Px' = w Py, Py' = -w Px), Pi' = Px v2 - Py v1, g' = g xi^.
    l depends on xi only, so every rule gives one symmetric scheme: order 2. Planar momentum
    (spatial, Ad*) conserved to solver tolerance."""
    ex = derive.models.planar_body_in_fluid()
    G = ex.model.group
    tau = derive.cayley(G) if mapname == "cayley" else derive.expmap(G)
    eqs = derive.euler_poincare(ex.model, tau, rule="left")
    sim = solvers.compile(eqs, tol=1e-13)
    J, m1, m2 = (ex.params[s] for s in ex.model.params)

    def f(t, y):
        th, x, yy, w, v1, v2 = y
        return [w, np.cos(th) * v1 - np.sin(th) * v2, np.sin(th) * v1 + np.cos(th) * v2,
                (m1 - m2) * v1 * v2 / J, w * m2 * v2 / m1, -w * m1 * v1 / m2]

    y0 = [0.0, 0.0, 0.0, 0.3, 1.0, 0.5]
    T = 3.0
    ref = solve_ivp(f, (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    gT = np.array([[np.cos(ref[0]), -np.sin(ref[0]), ref[1]], [np.sin(ref[0]), np.cos(ref[0]), ref[2]], [0, 0, 1]])
    hs = [0.04, 0.02, 0.01]
    errs = []
    for h in hs:
        tr = sim.run(g0=np.eye(3), xi0=y0[3:], h=h, steps=int(round(T / h)), params=ex.params)
        g = np.vstack([tr["g"][-1].reshape(2, 3), [0, 0, 1]])
        errs.append(np.abs(g - gT).max())
        S = tr.invariants["spatial_momentum"]
        assert np.abs(S - S[0]).max() < 1e-11
    fit = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(fit - 2) < 0.3, (fit, errs)


# -- body-frame torques as inputs --------------------------------------------------------------------

def test_forced_rigid_body_against_continuous():
    """Free rigid body with body torque u - c omega (inputs u): trapezoid converges at order 2 to
    J w' = J w x w + u - c w; the energy decreases when u = 0."""
    G = derive.SO3()
    w = sp.symbols("w1:4", real=True)
    u = derive.inputs("u1 u2 u3")
    J = sp.symbols("J1:4", positive=True)
    c = sp.Symbol("c", positive=True)
    ell = sum(Ji * wi**2 for Ji, wi in zip(J, w)) / 2
    model = derive.ReducedModel(G, w, ell, params=[*J, c], torques=[ui - c * wi for ui, wi in zip(u, w)],
                                inputs=u, name="forced_body", algebra_name="omega")
    sim = solvers.compile(derive.euler_poincare(model, derive.cayley(G), rule="trapezoid"), tol=1e-13)
    Jv, cv, uv = np.array([1.0, 2.0, 3.0]), 0.2, np.array([0.3, -0.1, 0.2])
    params = dict(zip(J, Jv)) | {c: cv}
    w0 = np.array([0.5, 1.0, -0.3])

    def f(t, y):
        R, om = y[:9].reshape(3, 3), y[9:]
        return np.concatenate([(R @ hat3n(om)).ravel(), (np.cross(Jv * om, om) + uv - cv * om) / Jv])

    T = 2.0
    ref = solve_ivp(f, (0, T), np.concatenate([np.eye(3).ravel(), w0]), method="DOP853", rtol=1e-12, atol=1e-12)
    RT = ref.y[:9, -1].reshape(3, 3)
    hs = [0.02, 0.01, 0.005]
    errs = []
    for h in hs:
        n = int(round(T / h))
        tr = sim.run(g0=np.eye(3), omega0=w0, h=h, steps=n, params=params, u=uv)
        errs.append(np.abs(tr["g"][-1].reshape(3, 3) - RT).max())
    fit = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(fit - 2) < 0.3, (fit, errs)
    E = sim.run(g0=np.eye(3), omega0=w0, h=0.01, steps=500, params=params, u=np.zeros(3)).invariants["energy"]
    assert np.all(np.diff(E) < 0)


# -- bad input -----------------------------------------------------------------------------------------

def test_bad_reduced_models_are_reported():
    G = derive.SO3()
    w = sp.symbols("w1:4", real=True)
    a = sp.symbols("a1:4", real=True)
    k = sp.Symbol("k")
    with pytest.raises(ModelError) as e:
        derive.ReducedModel(G, w[:2], w[0]**2 + k * a[0],
                            advected=[derive.Advected("a", a[:2], G.standard(), (0, 0, 1))])
    msg = str(e.value)
    assert "2 algebra symbols xi given but SO3 has dimension 3" in msg
    assert "acts on R^3 but 2 symbols" in msg
    assert "undeclared symbols ['k']" in msg
    with pytest.raises(ModelError, match="does not depend on the algebra velocities xi"):
        derive.ReducedModel(G, w, a[2], advected=[derive.Advected("a", a, G.standard(), (0, 0, 1))])
    with pytest.raises(ModelError, match="representation is of SE2, not SO3"):
        derive.ReducedModel(G, w, sum(x**2 for x in w),
                            advected=[derive.Advected("a", a, derive.SE2().standard(), (0, 0, 1))])
    with pytest.raises(ModelError, match="Hessian of l"):
        derive.ReducedModel(G, w, w[0]**2 + w[1]**2)


def test_bad_scheme_arguments():
    ex = derive.models.free_rigid_body()
    with pytest.raises(ValueError, match="needs an intermediate frame"):
        derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="midpoint")
    with pytest.raises(ModelError, match="GroupMap of SO3"):
        derive.euler_poincare(ex.model, derive.cayley(derive.SE3()))
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group)), backend="vm")
    with pytest.raises(ValueError, match="group constraint g0 in SO3"):
        sim.run(g0=[[1, 0, 0], [0, 1, 0.1], [0, 0, 1]], omega0=[0, 0, 1], h=0.01, steps=2, params=ex.params)
    # a reflection satisfies R^T R = I but is not in SO(3): it ran, on the other component of O(3)
    for s_ in (sim, solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group)))):
        with pytest.raises(ValueError, match=r"orientation of g0 in SO3 \(det R = \+1\): residual \[-2\.\]"):
            s_.run(g0=np.diag([1.0, 1.0, -1.0]), omega0=[0, 0, 1], h=0.01, steps=2, params=ex.params)
    pb = derive.models.planar_body_in_fluid()
    se2 = solvers.compile(derive.euler_poincare(pb.model, derive.cayley(pb.model.group)), backend="vm")
    with pytest.raises(ValueError, match="orientation of g0 in SE2"):
        se2.run(g0=np.diag([-1.0, 1.0, 1.0]), xi0=[0.1, 0.2, 0], h=0.01, steps=2, params=pb.params)
    assert se2.run(g0=np.eye(3), xi0=[0.1, 0.2, 0], h=0.01, steps=2, params=pb.params).steps == 2


# -- SE(3) body with coupled rotation-translation under gravity ----------------
def ep_reference(ex, g0, xi0, T):
    """Continuous Euler–Poincaré with one advected parameter, integrated by DOP853 (rtol 1e-12):
    d/dt dl/dxi = ad_xi^T dl/dxi + dl/da <> a,  a' = -xi . a,  g' = g hat(xi) (dl/dxi free of a)."""
    mdl, P = ex.model, ex.params
    G, adv, xs = mdl.group, mdl.advected[0], list(mdl.xi)
    asyms, k, s, n = list(adv.symbols), len(adv.symbols), mdl.group.size, len(mdl.xi)
    L = mdl.lagrangian.xreplace(P)
    mu = sp.Matrix([sp.diff(L, x) for x in xs])
    la = sp.Matrix([sp.diff(L, x) for x in asyms])
    f = sp.lambdify([xs, asyms], [sp.hessian(L, xs), G.ad(xs).T * mu + adv.representation.diamond(la, asyms),
                                  -adv.representation.act(xs, asyms)], "numpy")
    hat = sp.lambdify([xs], G.hat(xs), "numpy")

    def rhs(t, y):
        x, a, g = y[:n], y[n:n + k], y[n + k:].reshape(s, s)
        H, r, ad = f(x, a)
        return np.concatenate([np.linalg.solve(np.array(H, float), np.array(r, float).ravel()),
                               np.array(ad, float).ravel(), (g @ np.array(hat(x), float)).ravel()])
    gi = np.linalg.inv(g0)
    a0 = np.array(adv.representation(sp.Matrix(gi)).evalf(), float) @ np.array([float(v) for v in adv.spatial])
    sol = solve_ivp(rhs, (0, T), np.concatenate([xi0, a0, g0.ravel()]), method="DOP853", rtol=1e-12, atol=1e-12)
    return sol.y[n + k:, -1].reshape(s, s)


SE3_XI0 = np.array([0.5, -0.3, 1.0, 0.2, 0.0, 0.5])


@pytest.fixture(scope="module")
def se3_runs():
    ex = derive.models.rigid_body_se3()
    G = ex.model.group
    out = {}
    for rule in ("left", "trapezoid"):
        sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(G), rule), backend="vm")
        out[rule] = {h: sim.run(g=np.eye(4).ravel(), xi=SE3_XI0, h=h, steps=int(round(1.0 / h)), params=ex.params)
                     for h in (0.02, 0.01)}
    return ex, out


def test_se3_body_converges_to_continuous(se3_runs):
    """g_N at T = 1 against DOP853 of the continuous equations: left order 1, trapezoid order 2."""
    ex, runs = se3_runs
    gT = ep_reference(ex, np.eye(4), SE3_XI0, 1.0)
    idx = [4 * i + j for i, j in ex.model.group.free_entries]
    for rule, order in (("left", 1), ("trapezoid", 2)):
        errs = [np.max(np.abs(runs[rule][h]["g"][-1] - gT.ravel()[idx])) for h in (0.02, 0.01)]
        assert abs(np.log2(errs[0] / errs[1]) - order) <= 0.3, (rule, errs)


def test_se3_body_energy_and_momentum(se3_runs):
    """Energy error of the trapezoid rule is O(h^2) (the invariant at frame k alone had an O(h)
    offset from the falling body's potential: the spread halved, not quartered, with h); the spatial
    momentum about e_3 and along e_1, e_2 (the symmetries gravity leaves) is conserved to round-off."""
    _, runs = se3_runs
    spread = [np.ptp(runs["trapezoid"][h].invariants["energy"]) for h in (0.02, 0.01)]
    assert abs(np.log2(spread[0] / spread[1]) - 2) <= 0.3, spread
    for rule in ("left", "trapezoid"):
        J = runs[rule][0.01].invariants["spatial_momentum"]
        assert np.max(np.ptp(J[:, [2, 3, 4]], axis=0)) <= 1e-9, rule
        assert np.ptp(J[:, 5]) > 1.0                       # the vertical linear momentum changes (falling)


def test_se3_rules_coincide_when_l_depends_on_xi_only():
    """Without gravity l = l(xi): left, right and trapezoid are one scheme (l^d = h l(xi_k) for all)."""
    ex = derive.models.rigid_body_se3(gravity=False)
    G = ex.model.group
    runs = [solvers.compile(derive.euler_poincare(ex.model, derive.cayley(G), rule), backend="vm").run(
        g=np.eye(4).ravel(), xi=SE3_XI0, h=0.05, steps=40, params=ex.params) for rule in ("left", "right", "trapezoid")]
    for tr in runs[1:]:
        assert np.max(np.abs(tr["g"] - runs[0]["g"])) <= 1e-12
    J = runs[0].invariants["spatial_momentum"]
    assert np.max(np.ptp(J, axis=0)) <= 1e-10                # full spatial momentum, angular and linear


def test_full_momentum_map_and_casimirs():
    """Underwater vehicle: the vertical component of the full spatial momentum R mu + q x (R pi) is
    conserved (the reported one omitted q x p and varied by 0.59 over 400 steps). Heavy top: the
    Casimirs |Gamma| and <mu, Gamma> and the vertical spatial momentum are conserved to round-off."""
    ex = derive.models.underwater_vehicle()
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "left"), backend="vm")
    tr = sim.run(g=np.eye(3).ravel(), omega=[0.4, -0.6, 0.8], eta=[0.5, 0.0, -1.0], nu=[1.0, 0.2, -0.3], h=0.01,
                 steps=400, params=ex.params)
    J = tr.invariants["spatial_momentum"]
    R = tr["g"].reshape(-1, 3, 3)
    q = np.einsum("kij,kj->ki", R, tr["eta"])
    by_hand = np.einsum("kij,kj->ki", R, tr["mu"]) + np.cross(q, np.einsum("kij,kj->ki", R, tr["pi"]))
    assert np.max(np.abs(J - by_hand[:len(J)])) <= 1e-12
    assert np.ptp(J[:, 2]) <= 1e-10 and np.ptp(J[:, 0]) > 0.1
    ex = derive.models.heavy_top()
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "trapezoid"), backend="vm")
    inv = sim.run(g=np.eye(3).ravel(), omega=[1.0, 0.5, 0.3], h=0.01, steps=400, params=ex.params).invariants
    assert np.ptp(inv["casimir_norm_Gamma"]) <= 1e-13 and np.ptp(inv["casimir_mu_dot_Gamma"]) <= 1e-12
    assert np.ptp(inv["spatial_momentum"][:, 2]) <= 1e-12


# -- discrete Kelvin–Noether theorem ----------------------------------------------------
def _cayley_outgoing(J, w, h):
    """(dtau^{-1}_{h w})^T J w for the Cayley map on SO(3), typed by hand (DESIGN.md §1.2):
    J w + (h/2) w x J w + (h^2/4) w (w . J w), one row per step."""
    Jw = w * J
    return Jw + h / 2 * np.cross(w, Jw) + h**2 / 4 * w * np.sum(w * Jw, axis=1, keepdims=True)


def test_kelvin_noether_heavy_top_and_vehicle_against_hand_formulas():
    """K(a) = a (the advected vector in the adjoint representation of SO(3)). Left rule, Cayley: the
    hand-typed outgoing momentum gives I^+_k = <a_k, (dtau^{-1}_{h w_k})^T J w_k>; the reported
    <a_k, mu_k> equals I^+_{k-1}. Heavy top: conserved to round-off (Pi . Gamma). Vehicle: the
    balance law I^+_k - I^+_{k-1} = h <a_k, M nu_k x nu_k> (the buoyancy term r x a drops out),
    to round-off while I itself moves by ~0.3; trapezoid: I_{k+1} - I_k = reported source."""
    h = 0.01
    ex = derive.models.heavy_top()
    P = {str(k): v for k, v in ex.params.items()}
    tr = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "left"), backend="vm").run(
        g=np.eye(3).ravel(), omega=[1.0, 0.5, 0.3], h=h, steps=300, params=ex.params)
    J = np.array([P["J1"], P["J2"], P["J3"]])
    I_hand = np.sum(tr["Gamma"][:-1] * _cayley_outgoing(J, tr["omega"], h), axis=1)
    I = tr.invariants["kelvin_noether_Gamma"].ravel()
    assert np.max(np.abs(I[1:] - I_hand[:-1])) <= 1e-12
    assert np.ptp(I_hand) <= 1e-12 and abs(I_hand[0]) > 0.1

    ex = derive.models.underwater_vehicle()
    P = {str(k): v for k, v in ex.params.items()}
    J, M = np.array([P["J1"], P["J2"], P["J3"]]), np.array([P["m1"], P["m2"], P["m3"]])
    start = dict(g=np.eye(3).ravel(), omega=[0.4, -0.6, 0.8], eta=[0.5, 0.0, -1.0], nu=[1.0, 0.2, -0.3])
    runs = {rule: solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule,
                                                        kelvin_noether_source=True),
                                  backend="vm").run(**start, h=h, steps=300, params=ex.params)
            for rule in ("left", "trapezoid")}
    tr = runs["left"]
    a, nu = tr["a"][:-1], tr["nu"]
    I_hand = np.sum(a * _cayley_outgoing(J, tr["omega"], h), axis=1)
    source_hand = h * np.sum(a * np.cross(M * nu, nu), axis=1)
    assert np.max(np.abs(np.diff(I_hand) - source_hand[1:])) <= 1e-12
    assert np.ptp(I_hand) > 0.1                                   # a balance law, not a conservation law
    I, S = tr.invariants["kelvin_noether_a"].ravel(), tr.invariants["kelvin_noether_a_source"].ravel()
    assert np.max(np.abs(I[1:] - I_hand[:-1])) <= 1e-12 and np.max(np.abs(S - source_hand)) <= 1e-14
    # The one-sided rule's energy is E at its own frame k (the frame-(k+1) half nearly doubled the
    # per-step invariant work): 1/2 nu.M nu + 1/2 w.J w - (m - rhoV) g eta.a + rhoV g r.a
    w, eta = tr["omega"], tr["eta"][:-1]
    r = np.array([P["r1"], P["r2"], P["r3"]])
    E_hand = 0.5 * np.sum(M * nu**2 + J * w**2, axis=1) - (P["m"] - P["rhoV"]) * P["g"] * np.sum(eta * a, axis=1) \
        + P["rhoV"] * P["g"] * a @ r
    assert np.max(np.abs(tr.invariants["energy"].ravel() - E_hand)) <= 1e-12
    tr = runs["trapezoid"]
    I, S = tr.invariants["kelvin_noether_a"].ravel(), tr.invariants["kelvin_noether_a_source"].ravel()
    assert np.max(np.abs(np.diff(I) - S[:-1])) <= 1e-12 and np.ptp(I) > 0.1


def test_kelvin_noether_se3_vertical_momentum(se3_runs):
    """SE(3) body under gravity, K(a) = (0, n) with a = (n, d) the ground plane seen from the body:
    I_k = <n_k, linear part of mu_k> read from the trajectory's own blocks, and the balance law is
    the impulse of gravity, I_{k+1} - I_k = -h m g exactly, for both rules."""
    ex, runs = se3_runs
    P = {str(k): v for k, v in ex.params.items()}
    for rule in ("left", "trapezoid"):
        tr = runs[rule][0.01]
        I_hand = np.sum(tr["a"][:, :3] * tr["mu"][:, 3:], axis=1)
        I = tr.invariants["kelvin_noether_vertical"].ravel()
        assert np.max(np.abs(I - I_hand[:-1])) <= 1e-12
        assert np.max(np.abs(np.diff(I_hand) + 0.01 * P["m"] * P["g"])) <= 1e-12, rule


def test_kelvin_noether_with_a_point_of_C():
    """The theorem's manifold C as an advected parameter l does not depend on: the spatial origin
    seen from the body, o = g^{-1} (0, 0, 0, 1) in homogeneous coordinates (c, w). K(o, a) =
    (w n, c x n), the rotation about the vertical axis through the origin, is equivariant; its
    quantity, the angular momentum about that axis, is conserved to round-off under gravity.
    K = (n, c x n), equivariant only where w = 1, is refused."""
    ex = derive.models.rigid_body_se3()
    m = ex.model
    o = sp.symbols("o1:5", real=True)
    n, c = sp.Matrix(m.advected[0].symbols[:3]), sp.Matrix(o[:3])
    kw = dict(params=m.params, advected=[*m.advected, derive.Advected("o", o, m.group.standard(), (0, 0, 0, 1))],
              name="se3_axis", algebra_name="xi")
    model = derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"axis": (*(o[3] * n), *c.cross(n))}, **kw)
    tr = solvers.compile(derive.euler_poincare(model, derive.cayley(m.group), "trapezoid"), backend="vm").run(
        g=np.eye(4).ravel(), xi=SE3_XI0, h=0.01, steps=100, params=ex.params)
    I = tr.invariants["kelvin_noether_axis"].ravel()
    assert np.ptp(I) <= 1e-12 and abs(I[0]) > 0.1
    with pytest.raises(ModelError, match="not equivariant"):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"axis": (*n, *c.cross(n))}, **kw)


def test_kelvin_noether_maps_are_checked():
    """A K that is not equivariant (rotation about the plane normal needs a point on the axis), of
    the wrong length, or using other symbols is refused with the reason."""
    ex = derive.models.rigid_body_se3()
    m = ex.model
    a = m.advected[0].symbols
    kw = dict(params=m.params, advected=m.advected, name="k", algebra_name="xi")
    with pytest.raises(ModelError, match="not equivariant"):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"spin": (*a[:3], 0, 0, 0)}, **kw)
    with pytest.raises(ModelError, match="give 6"):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"short": a[:3]}, **kw)
    with pytest.raises(ModelError, match="only advected symbols"):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"v": (0, 0, 0, *m.xi[:3])}, **kw)
    with pytest.raises(ModelError, match="not ending in '_source'"):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"vertical_source": (0, 0, 0, *a[:3])}, **kw)
    with pytest.raises(TypeError):
        derive.ReducedModel(m.group, m.xi, m.lagrangian, kelvin_noether={"s": ("a1",) * 6}, **kw)


# -- higher order by symmetric composition --------------------------------------------
@pytest.mark.parametrize("order,hs", [(4, (0.05, 0.025)),
                                      pytest.param(6, (0.025, 0.0125), marks=pytest.mark.slow)])
def test_triple_jump_orders_on_the_heavy_top(order, hs):
    """derive.compose(trapezoid, triple_jump(order)): g_N at T = 1 against DOP853, fitted order
    within 0.35 of 4 and 6 (measured 3.92 and 5.94; order 6 is pre-asymptotic above h = 0.05: 5.24
    from h = 0.1); the vertical spatial momentum stays conserved (composition of momentum-preserving
    steps)."""
    ex = derive.models.heavy_top()
    w0 = np.array([1.0, 0.5, 0.3])
    gT = ep_reference(ex, np.eye(3), w0, 1.0).ravel()
    base = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "trapezoid")
    eqs = derive.compose(base, derive.triple_jump(order), order=order)
    assert eqs.order == order
    sim = solvers.compile(eqs, backend="vm", tol=1e-14)
    errs = []
    for h in hs:
        tr = sim.run(g=np.eye(3).ravel(), omega=w0, h=h, steps=int(round(1.0 / h)), params=ex.params)
        errs.append(np.max(np.abs(tr["g"][-1] - gT)))
        assert np.ptp(tr.invariants["spatial_momentum"][:, 2]) <= 1e-12
    assert abs(np.log2(errs[0] / errs[1]) - order) <= 0.35, errs


def test_triple_jump_order_4_on_the_underwater_vehicle():
    """Vehicle (gravity, buoyancy, Munk moment): compose(trapezoid, triple_jump(4)) converges at
    order 4 in (R_N, q_N) at T = 1 against DOP853 (measured 3.99; triple_jump(6): 5.98, not tested)."""
    ex = derive.models.underwater_vehicle()
    p = {str(k): v for k, v in ex.params.items()}
    R0 = _rot(0.3, -0.2, 0.5)
    eta0, nu0, w0 = R0.T @ np.array([0.5, 0.0, -1.0]), np.array([1.0, 0.2, -0.3]), np.array([0.4, -0.6, 0.8])
    ref = solve_ivp(_kirchhoff_rhs(p), (0, 1.0), np.concatenate([R0.ravel(), eta0, nu0, w0]), method="DOP853",
                    rtol=1e-12, atol=1e-12)
    RT = ref.y[:9, -1].reshape(3, 3)
    qT = RT @ ref.y[9:12, -1]
    base = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "trapezoid")
    sim = solvers.compile(derive.compose(base, derive.triple_jump(4), order=4), backend="vm", tol=1e-13)
    errs = []
    for h in (0.05, 0.025):
        tr = sim.run(g0=R0, omega0=w0, eta0=eta0, nu0=nu0, h=h, steps=int(round(1.0 / h)), params=ex.params)
        RN = tr["g"][-1].reshape(3, 3)
        errs.append(max(np.abs(RN - RT).max(), np.abs(RN @ tr["eta"][-1] - qT).max()))
    assert abs(np.log2(errs[0] / errs[1]) - 4) <= 0.3, errs
