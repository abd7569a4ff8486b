"""Issue 25, items 2, 4 and 13: a Legendre map singular at the initial data is an error (C, VM,
batches, large maps checked by numpy); steps too large to resolve the motion give an
AccuracyWarning (energy spread of conservative runs, one-step energy jumps of forced runs, the
linearised step's angle before long runs or after short runs with many Newton iterations); a
'simulate' guess of a trajectory problem refuses such a simulation."""
import warnings

import numpy as np
import pytest
import sympy as sp

from dmech import derive, solvers

x, v, y, w = sp.symbols("x v y w", real=True)
k = sp.Symbol("k", positive=True)


@pytest.fixture(scope="module")
def singular_1d():
    m = derive.Model([x], [v], lagrangian=x**2 * v**2 / 2 - x**2 / 2, name="leg_sing1")
    return derive.euler_lagrange(m, "midpoint")


@pytest.mark.parametrize("backend", ["c", "vm"])
@pytest.mark.parametrize("v0", [100.0, 1.0, -3.0])
def test_singular_legendre_map_at_initial_data(singular_1d, backend, v0):
    sim = solvers.compile(singular_1d, backend=backend)
    for steps in (10, 3000):   # packed and chunked paths
        with pytest.raises(ValueError, match=r"Legendre map .* singular at the initial data q0 = \[0.0\]"):
            sim.run(q0=[0.0], v0=[v0], h=0.01, steps=steps)
    traj = sim.run(q0=[0.5], v0=[v0], h=0.001, steps=10)        # regular there
    assert traj["p"][0, 0] == pytest.approx(0.25 * v0)
    traj = sim.run(q0=[0.0], v0=[v0], h=0.01, steps=10, check_initial=False)   # the documented way out
    assert traj["p"][0, 0] == 0.0
    with pytest.raises(ValueError, match=r"members \[1\].*Legendre map"):
        sim.run_batch(q0=[[0.5], [0.0]], v0=[v0, v0], h=0.001, steps=10)


@pytest.mark.parametrize("rule", ["midpoint", "trapezoid"])
def test_singular_row_of_a_larger_hessian(rule):
    m = derive.Model([x, y], [v, w], lagrangian=x**2 * v**2 / 2 + (1 + y**2) * w**2 / 2 - x**2 / 2 - y**2 / 2,
                     name="leg_sing2")
    sim = solvers.compile(derive.euler_lagrange(m, rule))
    for steps in (5, 3000):
        with pytest.raises(ValueError, match=r"Legendre map .* q0 = \[0.0, 0.4\], v0 = \[1.0, 2.0\]"):
            sim.run(q0=[0.0, 0.4], v0=[1.0, 2.0], h=0.01, steps=steps)
    sim.run(q0=[0.3, 0.4], v0=[1.0, 2.0], h=0.01, steps=5)


@pytest.mark.parametrize("backend", ["c", "vm"])
@pytest.mark.parametrize("steps", [20, 3000])
def test_a_run_that_fails_anyway_keeps_its_solver_error(backend, steps):
    """A zero mass makes the Legendre map singular everywhere, and the step's Newton matrix
    singular at step 0: the run's SolverError stands (as before), with a note on the map."""
    mm = sp.Symbol("mm", real=True)
    ml = derive.Model([x], [v], lagrangian=mm * (v**2 / 2 - k * x**2 / 2), params=[mm, k], name="leg_zero")
    sim = solvers.compile(derive.euler_lagrange(ml), backend=backend)
    values = {"mm": 0.0, "k": 1.0}
    with pytest.raises(solvers.SolverError, match="step 0") as e:
        sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=steps, params=values)
    assert any("Legendre map" in note for note in getattr(e.value, "__notes__", []))


@pytest.mark.parametrize("backend", ["c", "vm"])
def test_large_legendre_map_checked_by_numpy(backend):
    n = 11   # above LEGENDRE_IN_C: not in the generated init, checked from StepFunctions.legendre
    xs, vs = sp.symbols(f"x0:{n}", real=True), sp.symbols(f"v0:{n}", real=True)
    L = xs[0]**2 * vs[0]**2 / 2 + sum((1 + a**2) * b**2 / 2 for a, b in zip(xs[1:], vs[1:])) \
        - sum(a**2 for a in xs) / 2
    sim = solvers.compile(derive.euler_lagrange(derive.Model(list(xs), list(vs), lagrangian=L, name="leg_big"),
                                                "midpoint"), backend=backend)
    assert sim.functions.legendre is not None
    q0 = [0.0] + [0.1] * (n - 1)
    with pytest.raises(ValueError, match="Legendre map"):
        sim.run(q0=q0, v0=[1.0] * n, h=0.01, steps=10)
    with pytest.raises(ValueError, match=r"members \[0\]"):
        sim.run_batch(q0=[q0, [0.3] + q0[1:]], v0=[1.0] * n, h=0.01, steps=10)
    sim.run(q0=[0.3] + q0[1:], v0=[1.0] * n, h=0.01, steps=10)


def test_legendre_check_skipped_where_p_is_given_or_degenerate():
    m = derive.Model([x], [v], lagrangian=x**2 * v**2 / 2 - x**2 / 2, name="leg_qp")
    eqs = derive.lagrange_dirac(m, "midpoint", initial="qp")
    assert eqs.legendre is None
    solvers.compile(eqs, backend="vm").run(q0=[0.0], p0=[0.0], h=0.01, steps=5)
    lc = derive.models.lc_circuit()   # degenerate by design
    eqs = derive.lagrange_dirac(lc.model, "midpoint")
    assert eqs.legendre is None


def test_euler_poincare_legendre_map():
    body = derive.models.free_rigid_body()
    eqs = derive.euler_poincare(body.model, derive.cayley(body.model.group), rule="trapezoid")
    assert eqs.legendre is not None
    sim = solvers.compile(eqs)
    params = dict(body.params)
    zero = {s: 0.0 for s in params if str(s) == "J1"}
    with pytest.raises(ValueError, match="Legendre map"):
        sim.run(g0=np.eye(3), **{f"{eqs.initial_data.names[1]}0": [0.1, 0.2, 0.3]}, h=0.01, steps=5,
                params=params | zero)


# -- unresolved steps ---------------------------------------------------------------------------------

def _quiet(sim, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", solvers.AccuracyWarning)
        return sim.run(**kw)


@pytest.fixture(scope="module")
def pendulum():
    ex = derive.models.pendulum()
    return ex, {b: solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend=b) for b in ("c", "vm")}


@pytest.mark.parametrize("backend", ["c", "vm"])
@pytest.mark.parametrize("q0,h,steps", [(3.0, 100.0, 100_000), (3.0, 100.0, 20000), (3.0, 100.0, 10), (2.0, 30.0, 10), (3.0, 2.0, 10), (3.0, 5.0, 10)])
def test_pendulum_huge_steps_warn(pendulum, backend, q0, h, steps):
    ex, sims = pendulum
    if backend == "vm" and steps == 10 and h > 10:
        pytest.skip("VM short runs: energy test only (no Newton counts), documented")
    with pytest.warns(solvers.AccuracyWarning, match=r"does not resolve the motion.*smaller h.*filterwarnings"):
        sims[backend].run(q0=[q0], v0=[0.0], h=h, steps=steps, params=ex.params)


@pytest.mark.parametrize("backend", ["c", "vm"])
@pytest.mark.parametrize("q0,h,steps", [(3.0, 0.1, 20000), (0.5, 0.1, 10), (np.pi / 2, 0.01, 2000), (0.0, 0.1, 100)])
def test_pendulum_resolved_steps_do_not_warn(pendulum, backend, q0, h, steps):
    ex, sims = pendulum
    _quiet(sims[backend], q0=[q0], v0=[0.0], h=h, steps=steps, params=ex.params)


def test_silenced(pendulum):
    ex, sims = pendulum
    with pytest.warns(solvers.AccuracyWarning):   # shown unless filtered
        sims["c"].run(q0=[3.0], v0=[0.0], h=100.0, steps=10, params=ex.params)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", category=solvers.AccuracyWarning)
        sims["c"].run(q0=[3.0], v0=[0.0], h=100.0, steps=10, params=ex.params)


@pytest.mark.parametrize("kval,h,warn", [(1e6, 0.01, True), (1e4, 0.1, True), (1e6, 1e-4, False), (1.0, 0.01, False)])
def test_stiff_quartic(kval, h, warn):
    m = derive.Model([x], [v], lagrangian=v**2 / 2 - k * x**4 / 4, params=[k], name="unres_quartic")
    sim = solvers.compile(derive.euler_lagrange(m, "midpoint"))
    kw = dict(q0=[1.0], v0=[0.0], h=h, steps=2000, params={k: kval})
    if warn:
        with pytest.warns(solvers.AccuracyWarning, match="energy spreads"):
            sim.run(**kw)
    else:
        _quiet(sim, **kw)


@pytest.fixture(scope="module")
def acrobot():
    dp = derive.models.double_pendulum()
    u = sp.Symbol("u", real=True)
    m = derive.Model(dp.model.q, dp.model.v, lagrangian=dp.model.lagrangian, params=dp.model.params,
                     forces=[0, u], inputs=[u], name="unres_acrobot")
    return dp, solvers.compile(derive.euler_lagrange(m, "midpoint"))


@pytest.mark.parametrize("h,amp,warn", [(0.05, 10.0, True), (0.005, 10.0, False), (0.01, 3.0, False)])
def test_forced_acrobot(acrobot, h, amp, warn):
    dp, sim = acrobot
    N = int(round(10 / h))
    kw = dict(q0=[0.0, 0.0], v0=[0.0, 0.0], h=h, steps=N, u=(amp * np.sin(h * np.arange(N))).reshape(-1, 1),
              params=dp.params)
    if warn:
        with pytest.warns(solvers.AccuracyWarning, match="in one step"):
            sim.run(**kw)
    else:
        _quiet(sim, **kw)


def test_double_pendulum_resolved_starts_do_not_warn():
    dp = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(dp.model, "midpoint"))
    rng = np.random.default_rng(3)
    for _ in range(30):
        _quiet(sim, q0=rng.uniform(-1, 1, 2), v0=rng.uniform(-0.5, 0.5, 2), h=0.01, steps=1000, params=dp.params)


def test_chain_and_rigid_body_do_not_warn():
    ch = derive.models.pendulum_chain(5)
    sim = solvers.compile(derive.euler_lagrange(ch.model, "midpoint"))
    _quiet(sim, q0=np.linspace(0.1, 0.5, 5), v0=np.zeros(5), h=0.01, steps=20000, params=ch.params)
    body = derive.models.free_rigid_body()
    eqs = derive.euler_poincare(body.model, derive.cayley(body.model.group), rule="trapezoid")
    _quiet(solvers.compile(eqs), g0=np.eye(3), **{f"{eqs.initial_data.names[1]}0": [0.1, 2.0, 0.3]}, h=0.01,
           steps=20000, params=body.params)


@pytest.mark.parametrize("N,refused", [(200, True), (2000, False)])
def test_simulate_guess_refuses_an_unresolved_simulation(acrobot, N, refused):
    """Item 13: guess='simulate' of the forced acrobot at h = T/N = 0.05 would seed the NLP with a
    trajectory 10^3 rad off the dynamics; it is refused (h = 0.005 is used)."""
    dp, sim = acrobot
    eqs = sim.eqs
    (u,) = eqs.inputs["u"]
    T = 10.0
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [np.pi, 0]})
    U = 10 * np.sin(T / N * np.arange(N))
    args = (ocp._param_vector(dp.params), ocp.spec.initial, ocp.spec.final, dp.params, "simulate", U)
    if refused:
        with pytest.raises(ValueError, match=r"guess='simulate'.*does not follow the dynamics.*larger N"):
            ocp._initial_guess(*args)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", solvers.AccuracyWarning)
            G = ocp._initial_guess(*args)
        assert np.isfinite(G["X"]).all()
