"""derive.from_mechanics: systems built with sympy.physics.mechanics (frames, points, particles,
rigid bodies, loads, constraints) give the same discrete equations and trajectories as the
hand-written dmech models, and their continuous limit is LagrangesMethod's equations (integrated
by scipy's DOP853)."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from sympy.physics.mechanics import (LagrangesMethod, Lagrangian, Particle, Point, ReferenceFrame, RigidBody,
                                     dynamicsymbols, inertia)

from dmech import derive
from dmech import solvers


def double_pendulum_mechanics():
    th1, th2 = dynamicsymbols("theta1 theta2")
    m1, m2, l1, l2, g = sp.symbols("m1 m2 l1 l2 g", positive=True)
    N = ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [th1, N.z])
    B = N.orientnew("B", "Axis", [th2, N.z])
    O = Point("O")
    O.set_vel(N, 0)
    P1 = O.locatenew("P1", -l1 * A.y)
    P1.v2pt_theory(O, N, A)
    P2 = P1.locatenew("P2", -l2 * B.y)
    P2.v2pt_theory(P1, N, B)
    bobs = [Particle("b1", P1, m1), Particle("b2", P2, m2)]
    for b, m in zip(bobs, (m1, m2)):
        b.potential_energy = m * g * b.point.pos_from(O).dot(N.y)
    return Lagrangian(N, *bobs), [th1, th2], [m1, m2, l1, l2, g]


def rolling_disk_mechanics():
    """A rigid disk: heading phi about the vertical, rolling angle theta about its axle."""
    x, y, th, ph = dynamicsymbols("x y theta phi")
    m, I, J, R = sp.symbols("m I J R", positive=True)
    N = ReferenceFrame("N")
    H = N.orientnew("H", "Axis", [ph, N.z])
    D = H.orientnew("D", "Axis", [th, H.y])
    C = Point("C")
    C.set_vel(N, x.diff() * N.x + y.diff() * N.y)
    disk = RigidBody("disk", C, D, m, (inertia(D, J, I, J), C))
    t = dynamicsymbols._t
    cons = [x.diff(t) - R * sp.cos(ph) * th.diff(t), y.diff(t) - R * sp.sin(ph) * th.diff(t)]
    return Lagrangian(N, disk), [x, y, th, ph], cons, [m, I, J, R]


def two_link_arm_mechanics():
    """Two rods in a vertical plane, relative joint angles, joint torques tau1 (ground-link 1)
    and tau2 (link 1-link 2) as loads on the frames."""
    q1, q2 = dynamicsymbols("q1 q2")
    tau1, tau2 = dynamicsymbols("tau1 tau2")
    m1, m2, l1, l2, g = sp.symbols("m1 m2 l1 l2 g", positive=True)
    N = ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [q1, N.z])
    B = A.orientnew("B", "Axis", [q2, A.z])
    O = Point("O")
    O.set_vel(N, 0)
    C1 = O.locatenew("C1", -l1 / 2 * A.y)
    C1.v2pt_theory(O, N, A)
    E = O.locatenew("E", -l1 * A.y)
    E.v2pt_theory(O, N, A)
    C2 = E.locatenew("C2", -l2 / 2 * B.y)
    C2.v2pt_theory(E, N, B)
    links = [RigidBody("link1", C1, A, m1, (inertia(A, 0, 0, m1 * l1**2 / 12), C1)),
             RigidBody("link2", C2, B, m2, (inertia(B, 0, 0, m2 * l2**2 / 12), C2))]
    for body, m in zip(links, (m1, m2)):
        body.potential_energy = m * g * body.masscenter.pos_from(O).dot(N.y)
    loads = [(A, tau1 * N.z - tau2 * N.z), (B, tau2 * N.z)]
    return Lagrangian(N, *links), [q1, q2], loads, N, [tau1, tau2], [m1, m2, l1, l2, g]


def two_link_arm_by_hand():
    q, v = derive.coordinates("q1 q2")
    u = derive.inputs("tau1 tau2")
    m1, m2, l1, l2, g = sp.symbols("m1 m2 l1 l2 g", positive=True)
    c1 = sp.Matrix([l1 / 2 * sp.sin(q[0]), -l1 / 2 * sp.cos(q[0])])
    c2 = sp.Matrix([l1 * sp.sin(q[0]) + l2 / 2 * sp.sin(q[0] + q[1]), -l1 * sp.cos(q[0]) - l2 / 2 * sp.cos(q[0] + q[1])])
    vq = sp.Matrix(v)
    T = (m1 * (c1.jacobian(q) * vq).dot(c1.jacobian(q) * vq) + m2 * (c2.jacobian(q) * vq).dot(c2.jacobian(q) * vq)
         + m1 * l1**2 / 12 * v[0]**2 + m2 * l2**2 / 12 * (v[0] + v[1])**2) / 2
    V = g * (m1 * c1[1] + m2 * c2[1])
    return derive.Model(q, v, lagrangian=T - V, params=[m1, m2, l1, l2, g], forces=list(u), inputs=u,
                        name="arm_hand")


def _same_residuals(a, b, rng, n=4):
    """The explicit residuals and updates of two DiscreteEquations agree at random points."""
    ea, eb = a.explicit(), b.explicit()
    assert [s.name for s in ea.params] == [s.name for s in eb.params]
    assert ea.state.sizes == eb.state.sizes and ea.unknowns.sizes == eb.unknowns.sizes
    fs = []
    for e in (ea, eb):
        args = [*e.unknowns.flat(), *e.state.flat(), *e.inputs.flat(), *e.params, e.h]
        fs.append(sp.lambdify(args, [*e.residual, *e.update.flat()], "numpy"))
    nargs = ea.unknowns.size + ea.state.size + ea.inputs.size + len(ea.params) + 1
    for _ in range(n):
        x = rng.uniform(0.3, 1.2, nargs)
        ra, rb = np.array(fs[0](*x), float), np.array(fs[1](*x), float)
        assert np.abs(ra - rb).max() <= 1e-12 * max(1.0, np.abs(ra).max())


def test_double_pendulum_matches_the_dmech_model():
    L, q, params = double_pendulum_mechanics()
    model = derive.Model.from_mechanics(L, q, params=params, name="dp_mech")
    assert [s.name for s in model.q] == ["theta1", "theta2"] and model.v[0].name == "theta1_dot"
    ex = derive.models.double_pendulum()
    a, b = (derive.euler_lagrange(m, "midpoint") for m in (model, ex.model))
    _same_residuals(a, b, np.random.default_rng(0))
    vals = {s: ex.params[t] for s, t in zip(model.params, ex.model.params)}
    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.3], h=0.01, steps=300)
    ta = solvers.compile(a, backend="vm").run(params=vals, **kw)
    tb = solvers.compile(b, backend="vm").run(params=ex.params, **kw)
    assert np.abs(ta["q"] - tb["q"]).max() <= 1e-11
    assert r"\dot{\theta}_{1}" in a._repr_latex_()


def test_rolling_disk_rigid_body_and_nonholonomic_constraints():
    L, q, cons, params = rolling_disk_mechanics()
    model = derive.from_mechanics(L, q, nonholonomic=cons, params=params, name="disk_mech")
    ex = derive.models.rolling_disk()
    assert [s.name for s in model.params] == [s.name for s in ex.model.params]
    a, b = (derive.lagrange_dalembert(m, "midpoint", "midpoint") for m in (model, ex.model))
    _same_residuals(a, b, np.random.default_rng(1))
    vals = {s: ex.params[t] for s, t in zip(model.params, ex.model.params)}
    R = ex.params[ex.model.params[3]]
    kw = dict(q0=[0.0, 0.0, 0.0, 0.2], v0=[R * 2.0 * np.cos(0.2), R * 2.0 * np.sin(0.2), 2.0, 0.7], h=0.01, steps=400)
    ta = solvers.compile(a, backend="vm").run(params=vals, **kw)
    tb = solvers.compile(b, backend="vm").run(params=ex.params, **kw)
    assert np.abs(ta["q"] - tb["q"]).max() <= 1e-11
    # the same through LagrangesMethod (constraints taken from it)
    lm = LagrangesMethod(L, q, nonhol_coneqs=cons)
    from_lm = derive.from_mechanics(lm, params=params, name="disk_lm")
    assert from_lm.nonholonomic == model.nonholonomic


@pytest.fixture(scope="module")
def arm():
    L, q, loads, N, taus, params = two_link_arm_mechanics()
    model = derive.from_mechanics(L, q, forces=loads, frame=N, inputs=taus, params=params, name="arm_mech")
    return model, (L, q, loads, N, taus, params)


def test_two_link_arm_joint_torques_by_virtual_work(arm):
    model, _ = arm
    tau1, tau2 = model.inputs
    assert [sp.simplify(f) for f in model.forces] == [tau1, tau2]
    hand = two_link_arm_by_hand()
    a, b = (derive.euler_lagrange(m, "midpoint") for m in (model, hand))
    _same_residuals(a, b, np.random.default_rng(2))


def test_continuous_limit_is_lagranges_method_with_dop853(arm):
    model, (L, q, loads, N, taus, params) = arm
    vals = dict(zip(params, [1.0, 0.7, 1.0, 0.8, 9.81]))
    u = {taus[0]: 0.6, taus[1]: -0.3}
    lm = LagrangesMethod(L, q, forcelist=loads, frame=N)
    lm.form_lagranges_equations()
    t = dynamicsymbols._t
    qs = sp.symbols("a0:2")
    vs = sp.symbols("b0:2")
    sub = {**dict(zip([x.diff(t) for x in q], vs)), **dict(zip(q, qs)), **u, **vals}
    Mf = sp.lambdify([*qs, *vs], lm.mass_matrix_full.subs(sub), "numpy")
    Ff = sp.lambdify([*qs, *vs], lm.forcing_full.subs(sub), "numpy")
    y0 = np.array([0.8, -0.4, 0.0, 0.5])
    T = 1.0
    ref = solve_ivp(lambda _, y: np.linalg.solve(Mf(*y), Ff(*y)).ravel(), (0, T), y0, method="DOP853",
                    rtol=1e-12, atol=1e-12).y[:2, -1]
    sim = solvers.compile(derive.euler_lagrange(model, "midpoint"), backend="vm")
    params_by_sym = {s: vals[s] for s in model.params}
    U = np.array([u[taus[0]], u[taus[1]]])
    errs = []
    for h in (0.02, 0.01):
        tr = sim.run(q0=y0[:2], v0=y0[2:], h=h, steps=int(round(T / h)), params=params_by_sym, u=U)
        errs.append(np.abs(tr["q"][-1] - ref).max())
    assert errs[1] < 2e-3
    assert 1.8 < np.log2(errs[0] / errs[1]) < 2.2, errs


def test_clear_errors_for_what_cannot_be_converted():
    th = dynamicsymbols("theta")
    t = dynamicsymbols._t
    m = sp.Symbol("m", positive=True)
    N = ReferenceFrame("N")
    P = Point("P")
    with pytest.raises(derive.ModelError, match="derivatives"):
        derive.from_mechanics(m * th.diff(t) ** 2 / 2 + th.diff(t, 2), [th])
    with pytest.raises(derive.ModelError, match="explicitly on the time"):
        derive.from_mechanics(m * th.diff(t) ** 2 / 2 + sp.cos(t) * th, [th])
    with pytest.raises(derive.ModelError, match="inertial frame"):
        derive.from_mechanics(m * th.diff(t) ** 2 / 2, [th], forces=[(P, m * N.x)])
    with pytest.raises(derive.ModelError, match="Point .force. or a ReferenceFrame"):
        derive.from_mechanics(m * th.diff(t) ** 2 / 2, [th], forces=[(3, m * N.x)], frame=N)
    with pytest.raises(derive.ModelError, match="dynamicsymbols"):
        derive.from_mechanics(m * th.diff(t) ** 2 / 2, [sp.Symbol("theta")])
