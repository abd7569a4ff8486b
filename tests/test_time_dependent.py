"""Non-autonomous systems (Model(..., time=t)): forces, Lagrangians and constraints that depend on
time, evaluated at the rule's quadrature times, against independent references (DOP853 on the
continuous equations, closed forms), the clock over 10^6 steps, and the errors for bad input."""
import pickle

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from dmech import derive
from dmech import solvers
from reference import fit_order


def _values(ex):
    return {str(k): v for k, v in ex.params.items()}


def _pendulum_reference(ex, y0, t0, T):
    """DOP853 on the continuous equations, written by hand from the models' docstrings."""
    P = _values(ex)
    if ex.model.name == "driven_pendulum":
        def f(t, y):
            return [y[1], (-P["m"] * P["g"] * P["l"] * np.sin(y[0]) + P["A"] * np.cos(P["omega"] * t))
                    / (P["m"] * P["l"]**2)]
    else:  # Kapitza: theta'' = -(g + y_p''(t)) sin(theta) / l with y_p = a cos(omega t)
        def f(t, y):
            return [y[1], -(P["g"] - P["a"] * P["omega"]**2 * np.cos(P["omega"] * t)) * np.sin(y[0]) / P["l"]]
    return solve_ivp(f, (t0, t0 + T), y0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


ORDER_CASES = [  # rule, order, step sizes (each divides T)
    ("midpoint", 2, [0.1, 0.05, 0.025, 0.0125]),
    ("trapezoid", 2, [0.1, 0.05, 0.025, 0.0125]),
    ("gauss2", 4, [0.1, 0.05, 0.025]),
]


@pytest.mark.parametrize("example", ["driven_pendulum", "kapitza_pendulum"])
@pytest.mark.parametrize("rule, order, hs", ORDER_CASES, ids=[c[0] for c in ORDER_CASES])
def test_order_against_dop853(example, rule, order, hs):
    """A time-dependent force (driven pendulum) and a time-dependent Lagrangian (vertically
    oscillating pivot) keep the rule's order when L and F are evaluated at t_k + c_i h; the
    reference starts at t0 = 0.7, so a time offset error would show."""
    ex = getattr(derive.models, example)()
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule), backend="vm")
    y0, t0, T = [0.4, 0.2], 0.7, 2.0
    ref = _pendulum_reference(ex, y0, t0, T)
    errs = []
    for h in hs:
        tr = sim.run(q0=[y0[0]], v0=[y0[1]], h=h, steps=int(round(T / h)), params=ex.params, t0=t0)
        assert tr.t[-1] == pytest.approx(t0 + T, abs=1e-12)
        errs.append(abs(tr["q"][-1, 0] - ref[0]))
    assert abs(fit_order(hs, errs) - order) <= 0.15, (errs, fit_order(hs, errs))


def test_time_at_quadrature_nodes_not_at_step_start():
    """Regression guard: evaluating the force at t_k instead of t_k + c_i h makes midpoint first
    order. The discrete momentum of a free particle with F = cos(omega t) increases by exactly
    h cos(omega t_{k+1/2}) per step (the midpoint quadrature of the impulse)."""
    (x,), (xd,) = derive.coordinates("x")
    t, w = sp.Symbol("t", real=True), sp.Symbol("omega", positive=True)
    model = derive.Model((x,), (xd,), lagrangian=xd**2 / 2, params=[w], forces=[sp.cos(w * t)], time=t,
                         name="shaken_mass")
    for rule, c in (("midpoint", [0.5]), ("trapezoid", [0.0, 1.0])):
        sim = solvers.compile(derive.euler_lagrange(model, rule), backend="vm")
        h, t0 = 0.1, 0.3
        tr = sim.run(q0=[0.0], v0=[0.0], h=h, steps=20, params={w: 2.0}, t0=t0)
        k = np.arange(20)
        exact = sum(h / len(c) * np.cos(2.0 * (t0 + (k + ci) * h)) for ci in c)
        np.testing.assert_allclose(np.diff(tr["p"][:, 0]), exact, atol=1e-13)


def test_clock_is_exact_over_a_million_steps():
    """t_k = t_0 + k h from a step counter, in the compiled C loop: after 10^6 steps the times are
    exactly t0 + h*arange (accumulating t += h would be 1.7e-8 off at h = 1e-3), and the forcing
    is still applied at the right time (momentum increments h cos(omega t_{k+1/2}) to 1e-12;
    the accumulated time's error would make them 3e-11 off)."""
    (x,), (xd,) = derive.coordinates("x")
    t, w = sp.Symbol("t", real=True), sp.Symbol("omega", positive=True)
    model = derive.Model((x,), (xd,), lagrangian=xd**2 / 2, params=[w], forces=[sp.cos(w * t)], time=t,
                         name="shaken_mass")
    sim = solvers.compile(derive.euler_lagrange(model, "midpoint"))
    N, h, t0, W = 10**6, 1e-3, 0.25, 2.0
    tr = sim.run(q0=[0.0], v0=[np.sin(W * t0) / W], h=h, steps=N, params={w: W}, t0=t0)  # bounded x
    assert tr.backend == "c"
    assert np.array_equal(tr.t, t0 + h * np.arange(N + 1))
    assert np.array_equal(tr["clock"][:, 1], np.arange(N + 1)) and np.all(tr["clock"][:, 0] == t0)
    k = np.arange(N - 1000, N)
    inc = np.diff(tr["p"][-1001:, 0])
    assert np.abs(inc - h * np.cos(W * (t0 + (k + 0.5) * h))).max() < 1e-12
    p_exact = np.sin(W * t0) / W + h * np.sin(N * W * h / 2) / np.sin(W * h / 2) * np.cos(W * t0 + N * W * h / 2)
    assert abs(tr["p"][-1, 0] - p_exact) < 1e-10


def test_restart_from_a_state_at_t0():
    """run(t0=...) from the state reached at t0 continues the same trajectory; a state0 without
    the clock block starts the clock at t0; C and VM backends agree."""
    ex = derive.models.driven_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    sim_c, sim_vm = solvers.compile(eqs), solvers.compile(eqs, backend="vm")
    h, n = 0.02, 50
    full = sim_c.run(q0=[0.4], v0=[0.2], h=h, steps=2 * n, params=ex.params, t0=0.5)
    assert np.allclose(full.t, 0.5 + h * np.arange(2 * n + 1), rtol=0, atol=0)
    vm = sim_vm.run(q0=[0.4], v0=[0.2], h=h, steps=2 * n, params=ex.params, t0=0.5)
    np.testing.assert_allclose(vm["q"], full["q"], atol=1e-11)
    half = sim_c.run(state0={"q": full["q"][n], "p": full["p"][n]}, h=h, steps=n, params=ex.params,
                     t0=full.t[n])
    np.testing.assert_allclose(half.t, full.t[n:], atol=1e-13)
    np.testing.assert_allclose(half["q"], full["q"][n:], atol=1e-11)
    # the same start time through a state0 with the clock given explicitly
    clocked = sim_c.run(state0={"q": full["q"][n], "p": full["p"][n], "clock": [0.5, n]}, h=h, steps=n,
                        params=ex.params)
    np.testing.assert_allclose(clocked["q"], full["q"][n:], atol=1e-13)
    np.testing.assert_allclose(clocked.t, full.t[n:], atol=0)
    # starting elsewhere in time changes the motion (the system is not autonomous)
    other = sim_c.run(q0=[0.4], v0=[0.2], h=h, steps=2 * n, params=ex.params, t0=0.0)
    assert np.abs(other["q"][-1] - full["q"][-1]).max() > 1e-2


def test_run_batch_start_times():
    """run_batch starts a non-autonomous batch at t0 = 0 like run, or at one t0 per member."""
    ex = derive.models.driven_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    batch = sim.run_batch(q0=[[0.1], [0.2]], v0=[0.0], t0=[[0.0], [1.0]], h=0.1, steps=5, params=ex.params)
    for b, t0 in enumerate((0.0, 1.0)):
        one = sim.run(q0=[0.1 * (b + 1)], v0=[0.0], t0=t0, h=0.1, steps=5, params=ex.params)
        np.testing.assert_allclose(batch[b]["q"], one["q"], atol=1e-13)
        np.testing.assert_allclose(batch[b].t, one.t, atol=1e-15)
        # the batch's own time axis is each member's too (it was the shared 0 ... 0.5 of t0 = 0)
        np.testing.assert_allclose(batch.t[b], one.t, atol=1e-15)
    assert batch.t.shape == (2, 6)
    for path in ("npz", "xarray"):   # the dataset keeps the time since the start and the starts
        if path == "xarray":
            pytest.importorskip("xarray")
            ds = batch.to_xarray()
            np.testing.assert_allclose(ds["start_time"].values, [0.0, 1.0])
            np.testing.assert_allclose(ds["time"].values, 0.1 * np.arange(6))
        else:
            import tempfile
            with tempfile.TemporaryDirectory() as d:
                back = type(batch).from_npz(batch.to_npz(f"{d}/b.npz"))
            np.testing.assert_array_equal(back.t, batch.t)
    default = sim.run_batch(q0=[[0.1], [0.2]], v0=[0.0], h=0.1, steps=5, params=ex.params)
    np.testing.assert_allclose(default["q"][0], batch["q"][0], atol=1e-13)
    assert default.t.shape == (6,) and default.t[0] == 0.0
    later = sim.run_batch(q0=[[0.1], [0.2]], v0=[0.0], h=0.1, steps=5, params=ex.params, t0=2.0)
    np.testing.assert_allclose(later.t, 2.0 + 0.1 * np.arange(6), atol=1e-15)


def test_autonomous_run_t0_shifts_the_time_axis_only():
    ex = derive.models.pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    a = sim.run(q0=[0.3], v0=[0.0], h=0.1, steps=5, params=ex.params)
    b = sim.run(q0=[0.3], v0=[0.0], h=0.1, steps=5, params=ex.params, t0=2.0)
    assert np.array_equal(a["q"], b["q"]) and np.array_equal(b.t, 2.0 + a.t)


@pytest.mark.parametrize("rule, order, hs", [("midpoint", 2, [0.1, 0.05, 0.025, 0.0125]),
                                              ("gauss2", 4, [0.1, 0.05, 0.025])])
def test_moving_holonomic_constraint(rule, order, hs):
    """Cartesian pendulum on a vertically oscillating pivot, phi(q, t) = 0 imposed at t_{k+1} (and
    at the interior control points' times for gauss2): the angle converges at the rule's order to
    the Kapitza pendulum's DOP853 solution, the constraint holds to round-off, and initial
    velocities must include the pivot's motion (dphi/dt)."""
    ex = derive.models.moving_pivot_pendulum()
    P = _values(ex)
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule), backend="vm")
    yp = lambda t: P["a"] * np.cos(P["omega"] * t)  # noqa: E731
    dyp = lambda t: -P["a"] * P["omega"] * np.sin(P["omega"] * t)  # noqa: E731
    th0, thd0, t0, T = 0.4, 0.2, 0.7, 2.0
    q0 = [np.sin(th0), yp(t0) - np.cos(th0)]
    v0 = [np.cos(th0) * thd0, dyp(t0) + np.sin(th0) * thd0]
    ref = _pendulum_reference(derive.models.kapitza_pendulum(), [th0, thd0], t0, T)
    errs = []
    for h in hs:
        tr = sim.run(q0=q0, v0=v0, h=h, steps=int(round(T / h)), params=ex.params, t0=t0)
        assert np.abs(tr.invariants["holonomic_violation"]).max() < 1e-10
        x, y = tr["q"][-1]
        errs.append(abs(np.arctan2(x, yp(tr.t[-1]) - y) - ref[0]))
    assert abs(fit_order(hs, errs) - order) <= 0.15, errs
    with pytest.raises(ValueError, match="dphi/dt"):
        sim.run(q0=q0, v0=[v0[0], v0[1] - dyp(t0)], h=0.1, steps=2, params=ex.params, t0=t0)


def _blade_exact(t, P, s0):
    G, W = P["g"] * np.sin(P["alpha"]), P["omega"]
    return np.array([s0 * np.sin(W * t) / W - G * np.sin(W * t)**2 / (2 * W**2),
                     s0 * (1 - np.cos(W * t)) / W - G / W * (t / 2 - np.sin(2 * W * t) / (4 * W))]).T


@pytest.mark.slow
def test_moving_nonholonomic_constraint_all_routes():
    """A knife edge turned at the rate omega, A(t) v = 0: discrete Lagrange–d'Alembert with the
    midpoint constraint set (A at t_{k+1/2}) converges at order 2 to the closed form, and the
    (+) and (-) Lagrange–Dirac routes derived from their principles give the same trajectory."""
    ex = derive.models.turned_blade()
    P, s0, T = _values(ex), 0.5, 2.0
    sims = {"dalembert": solvers.compile(derive.lagrange_dalembert(ex.model, "midpoint", "midpoint"), backend="vm"),
            "dirac+": solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "+", "midpoint"), backend="vm"),
            "dirac-": solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", "-", "midpoint"), backend="vm")}
    hs, errs = [0.1, 0.05, 0.025, 0.0125], []
    for h in hs:
        trs = {k: s.run(q0=[0, 0], v0=[s0, 0], h=h, steps=int(round(T / h)), params=ex.params) for k, s in sims.items()}
        errs.append(np.abs(trs["dalembert"]["q"] - _blade_exact(trs["dalembert"].t, P, s0)).max())
        for k in ("dirac+", "dirac-"):
            np.testing.assert_allclose(trs[k]["q"], trs["dalembert"]["q"], atol=1e-11)
    assert abs(fit_order(hs, errs) - 2) <= 0.15, errs


@pytest.mark.slow
def test_moving_nonholonomic_constraint_at_the_galerkin_nodes():
    """gauss2 with the constraints at the quadrature nodes (A(q_i, t_k + c_i h)): order 4 to the
    closed form, and the Dirac route gives the same trajectory."""
    ex = derive.models.turned_blade()
    P, s0, T = _values(ex), 0.5, 2.0
    dla = solvers.compile(derive.lagrange_dalembert(ex.model, "gauss2"), backend="vm")
    dirac = solvers.compile(derive.lagrange_dirac(ex.model, "gauss2", "+"), backend="vm")
    hs, errs = [0.2, 0.1, 0.05], []
    for h in hs:
        a = dla.run(q0=[0, 0], v0=[s0, 0], h=h, steps=int(round(T / h)), params=ex.params)
        b = dirac.run(q0=[0, 0], v0=[s0, 0], h=h, steps=int(round(T / h)), params=ex.params)
        errs.append(np.abs(a["q"] - _blade_exact(a.t, P, s0)).max())
        np.testing.assert_allclose(b["q"], a["q"], atol=1e-12)
    assert abs(fit_order(hs, errs) - 4) <= 0.15, errs


def test_dirac_matches_euler_lagrange_with_time_dependent_lagrangian():
    ex = derive.models.kapitza_pendulum()
    el = solvers.compile(derive.euler_lagrange(ex.model, "gauss2"), backend="vm")
    dirac = solvers.compile(derive.lagrange_dirac(ex.model, "gauss2", "-"), backend="vm")
    a = el.run(q0=[0.4], v0=[0.2], h=0.05, steps=40, params=ex.params, t0=0.3)
    b = dirac.run(q0=[0.4], v0=[0.2], h=0.05, steps=40, params=ex.params, t0=0.3)
    np.testing.assert_allclose(b["q"], a["q"], atol=1e-11)


@pytest.mark.parametrize("variant, rule, order", [("+", "midpoint", 2), ("-", "gauss2", 4)])
def test_dirac_degenerate_lagrangian_with_a_periodic_force(variant, rule, order):
    """A Lagrangian linear in the velocities (degenerate), L = (x y' - y x')/2 - (x^2 + y^2)/2, with
    the force (A cos(omega t), 0): x' = -y, y' = x - A cos(omega t). Both Dirac variants, from q0
    alone, converge at the rule's order to DOP853 from t0 = 0.4."""
    q, v = derive.coordinates("x y")
    t, A, w = sp.Symbol("t", real=True), sp.Symbol("A", positive=True), sp.Symbol("omega", positive=True)
    L = (q[0] * v[1] - q[1] * v[0]) / 2 - (q[0]**2 + q[1]**2) / 2
    model = derive.Model(q, v, lagrangian=L, params=[A, w], forces=[A * sp.cos(w * t), 0], time=t,
                         allow_degenerate=True, name="driven_rotor")
    t0, T = 0.4, 3.0
    ref = solve_ivp(lambda s, y: [-y[1], y[0] - 0.7 * np.cos(1.7 * s)], (t0, t0 + T), [1.0, 0.0],
                    method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    hs = [0.1, 0.05, 0.025]
    sim = solvers.compile(derive.lagrange_dirac(model, rule, variant), backend="vm")
    errs = [np.abs(sim.run(q0=[1.0, 0.0], h=h, steps=int(round(T / h)), params={A: 0.7, w: 1.7}, t0=t0)["q"][-1]
                   - ref).max() for h in hs]
    assert abs(fit_order(hs, errs) - order) <= 0.15, errs


def test_equations_carry_the_clock_and_pickle():
    ex = derive.models.driven_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    assert eqs.state.names == ("q", "p", "clock") and eqs.initial_data.names == ("q", "v", "t")
    assert eqs.time == ex.model.time and eqs.clock.free_symbols <= {*eqs.state["clock"], eqs.h}
    assert ex.model.time not in set().union(*(r.free_symbols for r in eqs.residual))
    again = pickle.loads(pickle.dumps(eqs))
    assert again.state.names == eqs.state.names
    assert derive.euler_lagrange(derive.models.pendulum().model).time is None


# -- bad input -----------------------------------------------------------------------------------

def _pendulum_parts():
    q, v = derive.coordinates("theta")
    t = sp.Symbol("t", real=True)
    g = sp.Symbol("g", positive=True)
    return q, v, t, g, v[0]**2 / 2 + g * sp.cos(q[0])


def test_undeclared_time_points_to_time_keyword():
    q, v, t, g, L = _pendulum_parts()
    with pytest.raises(derive.ModelError, match=r"time=t"):
        derive.Model(q, v, lagrangian=L, params=[g], forces=[sp.sin(t)])
    with pytest.raises(derive.ModelError, match=r"time=t"):
        derive.Model(q, v, lagrangian=L * sp.cos(t), params=[g])


@pytest.mark.parametrize("bad, match", [
    ("t", "plain sympy Symbol"),
    (sp.Symbol("t") + 1, "plain sympy Symbol"),
])
def test_time_must_be_a_symbol(bad, match):
    q, v, t, g, L = _pendulum_parts()
    with pytest.raises(derive.ModelError, match=match):
        derive.Model(q, v, lagrangian=L, params=[g], time=bad)


def test_time_cannot_have_another_role():
    q, v, t, g, L = _pendulum_parts()
    with pytest.raises(derive.ModelError, match=r"more than one role.*\['t'\]"):
        derive.Model(q, v, lagrangian=L + t, params=[g, t], time=t)
    with pytest.raises(derive.ModelError, match=r"more than one role.*\['theta'\]"):
        derive.Model(q, v, lagrangian=L, params=[g], time=q[0])


def test_user_symbols_named_like_internals_do_not_alias():
    """The clock's symbols are Dummies: a user may call a parameter k, t_0 or clock."""
    (x,), (xd,) = derive.coordinates("x")
    t = sp.Symbol("t", real=True)
    k, t_0 = sp.symbols("k t_0", real=True)
    model = derive.Model((x,), (xd,), lagrangian=xd**2 / 2, params=[k, t_0], forces=[k * sp.cos(t - t_0)], time=t)
    sim = solvers.compile(derive.euler_lagrange(model, "midpoint"), backend="vm")
    tr = sim.run(q0=[0.0], v0=[0.0], h=0.1, steps=10, params={k: 2.0, t_0: 0.4}, t0=1.0)
    exact = 0.1 * 2.0 * np.cos(1.0 + (np.arange(10) + 0.5) * 0.1 - 0.4)
    np.testing.assert_allclose(np.diff(tr["p"][:, 0]), exact, atol=1e-13)


def test_bad_t0_and_missing_time_for_discrete_lagrangian():
    ex = derive.models.driven_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    for bad in (float("nan"), float("inf"), "0", [0.0, 1.0]):
        with pytest.raises(ValueError, match=r"t0 \(the start time\) must be a finite real number"):
            sim.run(q0=[0.1], v0=[0.0], h=0.1, steps=2, params=ex.params, t0=bad)
    q1 = (sp.Symbol("theta_next"),)
    with pytest.raises(derive.ModelError, match="start time t="):
        derive.discrete_lagrangian(ex.model, derive.midpoint, [ex.model.q, q1], sp.Symbol("h"))


def test_euler_poincare_refuses_explicit_time_clearly():
    G = derive.SO3()
    w = sp.symbols("w1:4", real=True)
    t = sp.Symbol("t", real=True)
    with pytest.raises(derive.ModelError, match="euler_poincare does not support explicit time"):
        derive.ReducedModel(group=G, xi=w, lagrangian=sum(x**2 for x in w) / 2 * (2 + sp.sin(t)))


# -- trajectory optimisation (DMOC) with explicit time -----------------------------------------------

def _tracking_problem():
    """x'' = u + A sin(omega t) (a known time-varying disturbance), cost int (u - B cos(omega t))^2:
    the optimal u - B cos(omega t) is affine in t (Pontryagin), which gives a closed form."""
    (x,), (xd,) = derive.coordinates("x")
    t = sp.Symbol("t", real=True)
    (u,) = derive.inputs("u")
    A, B, w = sp.symbols("A B omega", positive=True)
    model = derive.Model((x,), (xd,), lagrangian=xd**2 / 2, params=[A, B, w], forces=[u + A * sp.sin(w * t)],
                         inputs=[u], time=t, name="disturbed_mass")
    return derive.euler_lagrange(model, "midpoint"), t, u, (A, B, w), {"A": 1.5, "B": 2.0, "omega": 3.0}


def _tracking_optimum(P, T, c0=0.0):
    """Closed-form optimum of the continuous problem from rest at 0 to rest at x = 1: u = r + a + b t."""
    from scipy.integrate import quad
    s = lambda t: P["B"] * np.cos(P["omega"] * t) + P["A"] * np.sin(P["omega"] * t)  # noqa: E731
    S1 = quad(s, 0, T, epsabs=1e-14)[0]
    S2 = quad(lambda t: (T - t) * s(t), 0, T, epsabs=1e-14)[0]
    a, b = np.linalg.solve([[T, T**2 / 2], [T**2 / 2, T**3 / 6]], [-S1, 1 - S2])
    return a, b, a * a * T + a * b * T**2 + b * b * T**3 / 3 + c0 * T


BOUNDARY = dict(initial={"q": [0.0], "v": [0.0]}, final={"q": [1.0], "v": [0.0]})


@pytest.mark.parametrize("transcription", ["dmoc", "generic"])
def test_dmoc_time_varying_tracking_converges_to_closed_form(transcription):
    """Time-dependent dynamics and a time-varying tracking cost: the DMOC optimum (cost, and u_k
    against the continuous optimal control at t_{k+1/2}) converges at order 2."""
    eqs, t, u, (A, B, w), P = _tracking_problem()
    T = 2.0
    a, b, J = _tracking_optimum(P, T)
    Ns, cost_err, u_err = [20, 40, 80], [], []
    for N in Ns:
        sol = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=(u - B * sp.cos(w * t))**2,
                                        transcription=transcription, **BOUNDARY).solve(P)
        assert sol.success and sol.transcription == transcription
        np.testing.assert_allclose(sol.t, T / N * np.arange(N + 1), rtol=0, atol=1e-12)
        tm = sol.t[:-1] + T / N / 2
        cost_err.append(abs(sol.cost - J))
        u_err.append(np.abs(sol["u"][:, 0] - (P["B"] * np.cos(P["omega"] * tm) + a + b * tm)).max())
    hs = [T / N for N in Ns]
    assert abs(fit_order(hs, cost_err) - 2) <= 0.15, cost_err
    assert abs(fit_order(hs, u_err) - 2) <= 0.15, u_err


def test_dmoc_free_final_time_scales_the_clock():
    """With a free final time t_k = k T/N moves with T: the optimal T converges at order 2 to the
    minimiser of the closed-form J(T), and the free-T optimum is the minimum over fixed-T problems."""
    from scipy.optimize import minimize_scalar
    eqs, t, u, (A, B, w), P = _tracking_problem()
    c0 = 0.05
    cost = (u - B * sp.cos(w * t))**2 + c0
    best = minimize_scalar(lambda T: _tracking_optimum(P, T, c0)[2], bounds=(1, 4), method="bounded",
                           options={"xatol": 1e-12})
    errs = []
    for N in (20, 40):
        sol = solvers.TrajectoryProblem(eqs, N=N, T=(1.0, 4.0), running_cost=cost, **BOUNDARY).solve(P)
        errs.append(abs(sol.T - best.x))
        assert sol.t[-1] == pytest.approx(sol.T, abs=1e-14)
    assert errs[1] < errs[0] / 3.5 and errs[1] < 1e-3, errs
    for dT in (-0.02, 0.02):
        fixed = solvers.TrajectoryProblem(eqs, N=40, T=sol.T + dT, running_cost=cost, **BOUNDARY).solve(P)
        assert fixed.cost > sol.cost + 1e-3


def test_dmoc_start_time_terminal_time_and_path_constraints():
    """initial={'t': t0} starts the clock at t0 (one forcing period later: the same optimum); the
    terminal cost sees t_N = t0 + T; a time-dependent path constraint holds at t_{k+1/2}."""
    eqs, t, u, (A, B, w), P = _tracking_problem()
    T, N, period = 2.0, 40, 2 * np.pi / 3.0
    cost = (u - B * sp.cos(w * t))**2
    base = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=cost, **BOUNDARY).solve(P)
    later = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=cost, terminal_cost=0.1 * t,
                                      initial={"q": [0.0], "v": [0.0], "t": [period]},
                                      final=BOUNDARY["final"]).solve(P, guess="simulate")
    np.testing.assert_allclose(later["u"], base["u"], atol=1e-7)
    assert later.cost == pytest.approx(base.cost + 0.1 * (period + T), abs=1e-9)
    np.testing.assert_allclose(later.t, period + base.t, atol=1e-13)
    # the optimiser's dynamics are the simulator's: replaying the inputs from t0 reproduces the motion
    replay = solvers.compile(eqs, backend="vm").run(q0=[0.0], v0=[0.0], h=T / N, steps=N, params=P,
                                                    u=later["u"], t0=period)
    np.testing.assert_allclose(replay["q"], later["q"], atol=1e-9)
    limit = 0.3
    capped = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=cost, **BOUNDARY,
                                       path_constraints=[(u - B * sp.cos(w * t), -np.inf, limit)]).solve(P)
    gap = capped["u"][:, 0] - P["B"] * np.cos(P["omega"] * (capped.t[:-1] + T / N / 2))
    assert gap.max() <= limit + 1e-8 and gap.max() >= limit - 1e-8 and capped.cost > base.cost
    with pytest.raises(ValueError, match="final time is t_0 \\+ T"):
        solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=cost, initial=BOUNDARY["initial"],
                                  final={"q": [1.0], "v": [0.0], "t": [2.0]})


def test_galerkin_dmoc_with_time_at_the_quadrature_nodes():
    """The Galerkin DMOC (Model + rule='gauss2': controls, forces and costs at t_k + c_i h) keeps
    order 4 on the time-dependent tracking problem: cost and node controls against the closed form."""
    eqs, t, u, (A, B, w), P = _tracking_problem()
    model = derive.Model(eqs.initial_data["q"], eqs.initial_data["v"], lagrangian=eqs.initial_data["v"][0]**2 / 2,
                         params=[A, B, w], forces=[u + A * sp.sin(w * t)], inputs=[u], time=t, name="disturbed_mass")
    T = 2.0
    a, b, J = _tracking_optimum(P, T)
    Ns, cost_err, u_err = [5, 10, 20], [], []
    for N in Ns:
        sol = solvers.TrajectoryProblem(model, N=N, T=T, rule="gauss2", running_cost=(u - B * sp.cos(w * t))**2,
                                        **BOUNDARY).solve(P)
        nodes = sol.nodes
        cost_err.append(abs(sol.cost - J))
        u_err.append(np.abs(nodes["u"][..., 0] - (P["B"] * np.cos(P["omega"] * nodes["t"]) + a + b * nodes["t"])).max())
    hs = [T / N for N in Ns]
    assert abs(fit_order(hs, cost_err) - 4) <= 0.3, cost_err
    assert abs(fit_order(hs, u_err) - 4) <= 0.3, u_err


def test_dmoc_final_velocity_holds_with_galerkin_interior_points():
    """Regression: with a Galerkin waist and L quadratic (the residual linear in the interior
    points) the final condition was relaxed along the interior points as if they were multipliers,
    so p_N was free and the reported optimum wrong (cost 3.0 instead of about 12). Double integrator
    x'' = u from rest at 0 to rest at 1 in T = 1: the optimum of int u^2 is 12 (u = 6 - 12 t)."""
    (x,), (xd,) = derive.coordinates("x")
    (u,) = derive.inputs("u")
    model = derive.Model((x,), (xd,), lagrangian=xd**2 / 2, forces=[u], inputs=[u], name="double_integrator")
    eqs = derive.euler_lagrange(model, "gauss2")
    sol = solvers.TrajectoryProblem(eqs, N=20, T=1.0, running_cost=u**2, **BOUNDARY).solve({})
    assert abs(sol["p"][-1, 0]) < 1e-9
    assert sol.cost == pytest.approx(12.0, abs=0.05)   # 12.03: the O(h^2) error of u held per step
