"""Trust under real use: unusual but legal input, NaN and singular steps, threads,
processes, a hostile or read-only cache. Each test fails on the code before the fix."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers


def _renamed(symbols, names):
    """Fresh user symbols with the given names and the old symbols' assumptions."""
    return {s: sp.Symbol(n, **s.assumptions0) for s, n in zip(symbols, names)}


def _vm(eqs):
    return solvers.compile(eqs, backend="vm")


# -- 10.1 internal symbols never alias user symbols ----------------------------------------------
def test_pendulum_length_named_h_is_not_the_step():
    ex = derive.models.pendulum()
    m, l, g = ex.model.params
    h_user = sp.Symbol("h", positive=True)          # the same name and assumptions as the step
    model = derive.Model(ex.model.q, ex.model.v, lagrangian=ex.model.lagrangian.xreplace({l: h_user}),
                         params=[m, h_user, g], name="pend_h")
    vals = {m: 1.0, g: 9.81}
    got = _vm(derive.euler_lagrange(model)).run(q0=[1.0], v0=[0.0], h=0.01, steps=300,
                                                 params=vals | {h_user: 0.7})
    ref = _vm(derive.euler_lagrange(ex.model)).run(q0=[1.0], v0=[0.0], h=0.01, steps=300,
                                                   params=vals | {l: 0.7})
    np.testing.assert_allclose(got["q"], ref["q"], rtol=0, atol=1e-10)


def test_coordinate_named_like_a_momentum():
    """Coordinates "x p_x": two uncoupled oscillators, checked against their closed form."""
    q, v = derive.coordinates("x p_x")
    w1, w2 = 1.0, 2.0
    L = (v[0] ** 2 + v[1] ** 2) / 2 - (w1**2 * q[0] ** 2 + w2**2 * q[1] ** 2) / 2
    sim = _vm(derive.euler_lagrange(derive.Model(q, v, lagrangian=L, name="osc_px")))
    h, n = 1e-3, 2000
    traj = sim.run(q0=[1.0, 1.0], v0=[0.0, 0.0], h=h, steps=n)
    t = traj.t
    np.testing.assert_allclose(traj["q"][:, 0], np.cos(w1 * t), atol=1e-6)
    np.testing.assert_allclose(traj["q"][:, 1], np.cos(w2 * t), atol=1e-6)
    E = traj.invariants["energy"]
    assert np.ptp(E) < 1e-5 * abs(E[0])


def test_params_named_like_the_unknowns_and_multipliers():
    """A Cartesian pendulum (holonomic, multiplier mu_0) whose params are named x_next and mu_0."""
    q, v = derive.coordinates("x y")
    g, l = sp.Symbol("x_next", real=True), sp.Symbol("mu_0", real=True)  # as the internal ones were
    L = (v[0] ** 2 + v[1] ** 2) / 2 - g * q[1]
    model = derive.Model(q, v, lagrangian=L, params=[g, l], holonomic=[q[0] ** 2 + q[1] ** 2 - l**2],
                         name="cart_pend")
    th0 = 0.5
    traj = _vm(derive.euler_lagrange(model)).run(
        q0=[np.sin(th0), -np.cos(th0)], v0=[0.0, 0.0], h=1e-3, steps=1000, params={g: 9.81, l: 1.0})
    # against the angle form theta'' = -g sin(theta), integrated to high accuracy
    from scipy.integrate import solve_ivp
    ref = solve_ivp(lambda t, y: [y[1], -9.81 * np.sin(y[0])], (0, 1.0), [th0, 0.0], rtol=1e-12, atol=1e-12)
    th = np.arctan2(traj["q"][-1, 0], -traj["q"][-1, 1])
    assert abs(th - ref.y[0, -1]) < 1e-5
    assert np.max(np.abs(traj.invariants["holonomic_violation"])) < 1e-10


def test_dirac_and_euler_poincare_params_named_h():
    ex = derive.models.lc_circuit()
    lsym, C = ex.model.params
    ren = _renamed([lsym], ["h"])
    model = derive.Model(ex.model.q, ex.model.v, lagrangian=ex.model.lagrangian.xreplace(ren),
                         params=[ren[lsym], C], nonholonomic=ex.model.nonholonomic, allow_degenerate=True,
                         name="lc_h")
    args = dict(q0=[0.0, 0.0], v0=[1.0, 1.0], h=0.01, steps=200)
    got = _vm(derive.lagrange_dirac(model)).run(**args, params={ren[lsym]: 1.0, C: 0.25})
    ref = _vm(derive.lagrange_dirac(ex.model)).run(**args, params=ex.params)
    np.testing.assert_allclose(got["q"], ref["q"], atol=1e-10)

    ex = derive.models.free_rigid_body()
    J = tuple(ex.model.params)
    ren = _renamed(J, ["h", "mu_1", "g_1_1"])
    model = derive.ReducedModel(ex.model.group, ex.model.xi, ex.model.lagrangian.xreplace(ren),
                                params=[ren[s] for s in J], name="rb_h", algebra_name="omega")
    tau = derive.cayley(ex.model.group)
    args = dict(g0=np.eye(3).ravel(), omega0=[0.3, 1.0, 0.2], h=0.01, steps=200)
    got = _vm(derive.euler_poincare(model, tau, rule="left")).run(
        **args, params={ren[s]: v for s, v in ex.params.items()})
    ref = _vm(derive.euler_poincare(ex.model, tau, rule="left")).run(**args, params=ex.params)
    np.testing.assert_allclose(got["mu"], ref["mu"], atol=1e-10)


def test_internal_symbols_print_readably():
    eqs = derive.euler_lagrange(derive.models.pendulum().model)
    assert str(eqs.h) == "h" and [str(s) for s in eqs.unknowns["q_next"]] == ["theta_next"]
    assert eqs.h != sp.Symbol("h", positive=True)


# -- a tiny model compiled once for the C tests ------------------------------------------------
def _tiny(k_name: str = "c", name: str = "rel_tiny"):
    q, v = derive.coordinates("x")
    c = sp.Symbol(k_name, positive=True)
    return derive.euler_lagrange(derive.Model(q, v, lagrangian=v[0] ** 2 / 2 - c * q[0] ** 2 / 2,
                                              params=[c], name=name))


@pytest.fixture(scope="module")
def cache_root(tmp_path_factory):
    return tmp_path_factory.mktemp("rel_cache")


@pytest.fixture(scope="module")
def tiny_c(cache_root):
    return solvers.compile(_tiny(), directory=cache_root)


def _nan_constraint_model():
    """A free particle with the holonomic constraint sqrt(c) x = 0: for c < 0 the constraint row
    is NaN while the Newton guess makes every other row vanish (CasADi's norm_inf skips NaN)."""
    q, v = derive.coordinates("x")
    c = sp.Symbol("c", real=True)
    return derive.Model(q, v, lagrangian=v[0] ** 2 / 2, params=[c], holonomic=[sp.sqrt(c) * q[0]], name="rel_nan")


# -- 10.2 NaN is never accepted as converged ------------------------------------------------------
@pytest.mark.parametrize("cflags", [None, ("-O2", "-fPIC", "-shared", "-ffast-math")], ids=["vm", "c-fast-math"])
def test_nan_residual_is_a_failure_naming_the_step(cflags, cache_root):
    eqs = derive.euler_lagrange(_nan_constraint_model())
    sim = _vm(eqs) if cflags is None else solvers.compile(eqs, cflags=cflags, directory=cache_root)
    args = dict(q0=[0.0], v0=[0.0], h=0.01, steps=5, params={"c": -1.0})
    with pytest.raises(ValueError, match="initial data violate the holonomic constraint.*not finite"):
        sim.run(**args)
    with pytest.raises(solvers.SolverError, match="step 0 .*not finite") as e:
        sim.run(**args, check_initial=False)
    assert e.value.step == 0
    # loading a -ffast-math library must not switch this process to flush subnormals to zero
    assert np.float64(5e-324) * 1.0 > 0


# -- 10.3 a singular Newton matrix is reported ----------------------------------------------------
def _real_mass_pendulum():
    """The pendulum with its mass declared real, not positive: m = 0 is then a legal value."""
    (th,), (w,) = derive.coordinates("theta")
    m = sp.Symbol("m", real=True)
    l, g = sp.symbols("l g", positive=True)
    model = derive.Model((th,), (w,), lagrangian=m * l**2 * w**2 / 2 + m * g * l * sp.cos(th),
                         params=[m, l, g], name="pendulum_m")
    return model, {"m": 1.0, "l": 1.0, "g": 9.81}


@pytest.mark.parametrize("backend", ["vm", "c"])
def test_zero_mass_pendulum_is_a_singular_newton_matrix(backend, cache_root):
    model, values = _real_mass_pendulum()
    eqs = derive.euler_lagrange(model)
    sim = _vm(eqs) if backend == "vm" else solvers.compile(eqs, directory=cache_root)
    with pytest.raises(solvers.SolverError, match="step 0 .*singular"):
        sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=20, params=values | {"m": 0.0})


def test_parameter_values_must_satisfy_their_symbols_assumptions():
    """A parameter declared positive (or integer, ...) lets sympy simplify with it (sqrt(m**2) ->
    m): a value outside it ran silently on equations that do not hold there. Refused by every
    binder (run, run_batch per member, a trajectory problem), with the symbol and the fix."""
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model)
    sim = _vm(eqs)
    m = ex.model.params[0]
    with pytest.raises(derive.ModelError, match=r"m = 0.0 \(declared positive\)"):
        sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=2, params=ex.params | {m: 0.0})
    with pytest.raises(derive.ModelError, match=r"m = -1.0 in members \[1\] \(declared positive\)"):
        sim.run_batch(q0=[0.5], v0=[0.0], h=0.01, steps=2, params=ex.params | {m: np.array([1.0, -1.0])})
    n = sp.Symbol("n", integer=True)
    (x,), (w,) = derive.coordinates("x")
    osc = derive.Model((x,), (w,), lagrangian=w**2 / 2 - n**2 * x**2 / 2, params=[n], name="osc_n")
    sim_n = _vm(derive.euler_lagrange(osc))
    with pytest.raises(derive.ModelError, match=r"n = 2.5 \(declared integer\)"):
        sim_n.run(q0=[0.5], v0=[0.0], h=0.01, steps=2, params={n: 2.5})
    assert sim_n.run(q0=[0.5], v0=[0.0], h=0.01, steps=2, params={n: 2}).steps == 2
    # sympy constants and 0-d arrays are numbers
    assert sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=2, params=ex.params | {m: sp.pi}).params["m"] == np.pi
    assert sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=2, params=ex.params | {m: np.array(2.0)}).params["m"] == 2.0
    # a masked entry is not a value (it ran as the value under the mask)
    with pytest.raises(ValueError, match="masked entries"):
        sim.run(q0=np.ma.array([0.5], mask=[1]), v0=[0.0], h=0.01, steps=2, params=ex.params)


# -- 10.9 re-entrant runs from threads, and the C call releases the GIL ---------------------------
def test_concurrent_runs_of_one_simulator_are_independent(tiny_c):
    from concurrent.futures import ThreadPoolExecutor

    cs = np.linspace(0.5, 3.0, 24)
    want = {c: tiny_c.run(q0=[1.0], v0=[0.0], h=0.01, steps=300, params={"c": c}) for c in cs}

    def one(c):
        t = tiny_c.run(q0=[1.0], v0=[0.0], h=0.01, steps=300, params={"c": c})
        return c, t

    with ThreadPoolExecutor(4) as pool:
        for c, t in pool.map(one, list(cs) * 4):
            np.testing.assert_array_equal(t["q"], want[c]["q"])
            np.testing.assert_array_equal(t.extra["newton_iterations"], want[c].extra["newton_iterations"])
            assert t.params == {"c": c}
    assert not hasattr(tiny_c, "_last")


def test_c_loop_releases_the_gil(tiny_c):
    """While one thread is inside the C loop, the main thread keeps running Python."""
    import threading
    import time

    def spin(seconds):
        n, end = 0, time.perf_counter() + seconds
        while time.perf_counter() < end:
            n += 1
        return n

    solo = spin(0.3) / 0.3
    done = threading.Event()
    th = threading.Thread(target=lambda: (tiny_c.run(q0=[1.0], v0=[0.0], h=1e-3, steps=2_000_000,
                                                     params={"c": 1.0}, store_every=1000), done.set()))
    t0 = time.perf_counter()
    th.start()
    n = 0
    while not done.is_set():
        n += 1
        time.perf_counter()
    th.join()
    rate = n / (time.perf_counter() - t0)
    assert rate > 0.2 * solo, (rate, solo)   # ~0 if the GIL were held during the C loop


# -- 10.10 pickling, process pools -----------------------------------------------------------------
def test_simulator_pickles_and_reopens_its_library(tiny_c):
    import pickle

    again = pickle.loads(pickle.dumps(tiny_c))
    assert again.backend == "c" and again.library.path == tiny_c.library.path
    a = tiny_c.run(q0=[1.0], v0=[0.0], h=0.01, steps=100, params={"c": 2.0})
    b = again.run(q0=[1.0], v0=[0.0], h=0.01, steps=100, params={"c": 2.0})
    np.testing.assert_array_equal(a["q"], b["q"])
    vm = pickle.loads(pickle.dumps(_vm(_tiny())))
    np.testing.assert_allclose(vm.run(q0=[1.0], v0=[0.0], h=0.01, steps=100, params={"c": 2.0})["q"], a["q"],
                               atol=1e-10)


def _final_q(args):
    sim, c = args
    return float(sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=200, params={"c": c})["q"][-1, 0])


def test_process_pool_over_a_simulator_and_failing_inputs(tiny_c):
    import multiprocessing as mp

    cs = [0.5, 1.0, 2.0]
    want = [_final_q((tiny_c, c)) for c in cs]
    with mp.get_context("spawn").Pool(2) as pool:
        got = pool.map_async(_final_q, [(tiny_c, c) for c in cs]).get(timeout=300)
        assert got == want
        with pytest.raises(derive.ModelError, match="non-finite values"):
            pool.map_async(_final_q, [(tiny_c, c) for c in (1.0, float("nan"))]).get(timeout=300)


# -- 10.4 linearize / step_map validate like run --------------------------------------------------
def test_linearize_and_step_map_validate_their_arguments():
    ex = derive.models.pendulum()
    sim = _vm(derive.euler_lagrange(ex.model))
    ok = dict(u=None, params=ex.params, h=0.01)
    A, B = sim.linearize([0.3, 0.0], **ok)
    assert A.shape == (2, 2) and np.all(np.isfinite(A))
    for f in (sim.linearize, sim.step_map):
        with pytest.raises(ValueError, match="has 1 entries, expected 2"):
            f([0.3], **ok)
        with pytest.raises(ValueError, match="h must be a positive finite number"):
            f([0.3, 0.0], **(ok | {"h": -0.01}))
        with pytest.raises(ValueError, match="not finite"):
            f([np.nan, 0.0], **ok)
        with pytest.raises(ValueError, match="u given but the equations have no inputs"):
            f([0.3, 0.0], **(ok | {"u": [1.0]}))
    model, values = _real_mass_pendulum()
    with pytest.raises(solvers.SolverError, match="singular"):
        _vm(derive.euler_lagrange(model)).linearize([0.3, 0.0], **(ok | {"params": values | {"m": 0.0}}))


# -- 10.5 strings are never evaluated as code -----------------------------------------------------
def test_strings_are_refused_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(marker)!r}).write_text('x') or 1"
    q, v = derive.coordinates("x")
    c = sp.Symbol("c", positive=True)
    L = v[0] ** 2 / 2 - c * q[0] ** 2 / 2
    attempts = [dict(lagrangian=payload), dict(lagrangian=L, params=[payload]),
                dict(lagrangian=L, params=[c], holonomic=[payload]),
                dict(lagrangian=L, params=[c], forces=[payload])]
    for kw in attempts:
        with pytest.raises(TypeError, match="does not evaluate strings"):
            derive.Model(q, v, **kw)
    G = derive.SO3()
    w = sp.symbols("w1:4", real=True)
    with pytest.raises(TypeError, match="does not evaluate strings"):
        derive.ReducedModel(G, w, payload)
    with pytest.raises(TypeError, match="does not evaluate strings"):
        derive.ReducedModel(G, w, sum(x**2 for x in w), torques=[payload, 0, 0])
    sim = _vm(derive.euler_lagrange(derive.Model(q, v, lagrangian=L, params=[c])))
    with pytest.raises(ValueError, match="must be real numbers"):
        sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=2, params={"c": payload})
    assert not marker.exists()


# -- 10.12 edges -----------------------------------------------------------------------------------
def test_argument_edges_are_refused():
    eqs = _tiny()
    for kw, msg in [(dict(tol=float("inf")), "tol must be a positive finite"), (dict(tol=True), "tol must be"),
                    (dict(max_iter=0), "max_iter must be a positive integer"),
                    (dict(max_iter=2.5), "max_iter must be"), (dict(cflags="-O3"), "cflags must be a sequence")]:
        with pytest.raises((ValueError, TypeError), match=msg):
            solvers.compile(eqs, backend="vm", **kw)
    sim = _vm(eqs)
    ok = dict(q0=[1.0], v0=[0.0], h=0.01, steps=4, params={"c": 1.0})
    for kw, msg in [({"h": True}, "h must be"), ({"steps": True}, "steps must be"),
                    ({"params": {"c": "1.0"}}, "must be real numbers"), ({"params": {"c": True}}, "real numbers"),
                    ({"store_every": 3}, "multiple of store_every"), ({"q0": "1"}, "string")]:
        with pytest.raises((ValueError, TypeError), match=msg):
            sim.run(**(ok | kw))
    # numpy reads ["1"] as 1.0 and drops imaginary parts: both refused, in runs and batches
    compiled = solvers.compile(eqs)
    with pytest.raises(TypeError, match="u must be numbers, got strings"):   # "0.5" was read as 0.5
        solvers.compile(_forced_tiny(), backend="vm").run(q0=[1.0], v0=[0.0], h=0.01, steps=3, u=["0.5"])
    for kw, msg in [({"q0": ["1"]}, "got strings"), ({"q0": np.array([b"1"])}, "got strings"),
                    ({"q0": [1.0 + 2.0j]}, "complex"), ({"q0": [True]}, "got booleans"),
                    ({"q0": np.array([True])}, "got booleans")]:
        for run in (sim.run, compiled.run, compiled.run_batch):
            with pytest.raises(TypeError, match=msg):
                run(**(ok | kw))


def test_auto_backend_falls_back_when_the_compiler_fails(cache_root):
    with pytest.warns(RuntimeWarning, match="the C compiler failed.*falling back"):
        sim = solvers.compile(_tiny(), backend="auto", cflags=["-fno-such-flag-dmech"], directory=cache_root)
    assert sim.backend == "vm"
    with pytest.raises(solvers.CompileError):
        solvers.compile(_tiny(), backend="c", cflags=["-fno-such-flag-dmech"], directory=cache_root)


def test_same_c_text_different_model_gets_its_own_manifest(tiny_c, cache_root):
    other = solvers.compile(_tiny(k_name="stiffness"), directory=cache_root)
    assert other.library.folder != tiny_c.library.folder
    assert other.library.manifest["layout"]["p (params)"] == ["stiffness"]
    assert tiny_c.library.manifest["layout"]["p (params)"] == ["c"]


def test_store_every_keeps_every_kth_step_exactly(tiny_c):
    args = dict(q0=[1.0], v0=[0.0], h=0.01, steps=5000, params={"c": 1.0})   # several chunks
    full, thin = tiny_c.run(**args), tiny_c.run(**args, store_every=10)
    np.testing.assert_array_equal(thin["q"], full["q"][::10])
    np.testing.assert_array_equal(thin.t, full.t[::10])
    np.testing.assert_array_equal(thin.invariants["energy"], full.invariants["energy"][::10])
    assert thin.max_residual == full.max_residual and thin.steps == full.steps == 5000
    vm = _vm(_tiny()).run(**args, store_every=10)
    np.testing.assert_allclose(vm["q"], thin["q"], atol=1e-9)


def test_store_every_invariants_across_chunks_that_do_not_align(tiny_c, monkeypatch):
    """The driver evaluates the invariants at the kept steps only (<name>_run_every, phase
    (-g) % k at a chunk starting at step g): chunks of 7 steps against k = 10 keep them exact."""
    import dmech.solvers._kernel as K

    args = dict(q0=[1.0], v0=[0.0], h=0.01, steps=700, params={"c": 1.0})
    full = tiny_c.run(**args)
    monkeypatch.setattr(K, "FIRST_CHUNK", 7)
    monkeypatch.setattr(K, "CHUNK_SECONDS", 0.0)      # every chunk as short as allowed (64 steps)
    thin = tiny_c.run(**args, store_every=10)
    np.testing.assert_array_equal(thin["q"], full["q"][::10])
    np.testing.assert_array_equal(thin.invariants["energy"], full.invariants["energy"][::10])


def test_a_run_that_cannot_fit_says_what_it_needs(tiny_c):
    with pytest.raises(MemoryError, match=r"needs [\d.]+ GiB .*store_every=") as e:
        tiny_c.run(q0=[1.0], v0=[0.0], h=0.01, steps=10**12, params={"c": 1.0})
    assert "bytes per stored step" in str(e.value)


def test_ctrl_c_lands_quickly_during_a_long_c_run(tiny_c):
    import signal
    import threading
    import time

    class Interrupted(Exception):
        pass

    def handler(signum, frame):
        raise Interrupted

    old = signal.signal(signal.SIGINT, handler)
    sent = []
    timer = threading.Timer(0.3, lambda: (sent.append(time.perf_counter()), signal.raise_signal(signal.SIGINT)))
    try:
        timer.start()
        with pytest.raises(Interrupted):
            tiny_c.run(q0=[1.0], v0=[0.0], h=1e-4, steps=50_000_000, params={"c": 1.0}, store_every=10_000)
        latency = time.perf_counter() - sent[0]
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, old)
    assert latency < 0.5, latency   # chunks of ~0.05 s; generous for a loaded machine


@pytest.mark.slow
def test_build_folder_of_a_killed_compile_is_cleaned_up(tmp_path):
    """kill -9 mid-compile leaves a ``.build-*`` folder; a later build removes it once it is stale
    (older than an hour: a younger one may belong to a build still running in another process)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = ("import sympy as sp\nfrom dmech import derive, solvers\n"
              "q, v = derive.coordinates('x')\n"
              "c = sp.Symbol('c', positive=True)\n"
              "m = derive.Model(q, v, lagrangian=v[0]**2/2 - c*sp.cos(q[0])*q[0]**2, params=[c], name='rel_killed')\n"
              f"solvers.compile(derive.euler_lagrange(m, 'gauss2'), directory={str(tmp_path)!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=str(tmp_path))
    deadline = time.time() + 120
    left = []
    while time.time() < deadline and proc.poll() is None:
        left = list(tmp_path.glob(".build-*"))
        if left and any(left[0].glob("*.c")):
            break
        time.sleep(0.005)
    assert left, "the compile finished before a build folder was seen"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert left[0].exists()                                  # the leftover of the killed build
    old = time.time() - 7200
    os.utime(left[0], (old, old))
    fresh = tmp_path / ".build-still-running"
    fresh.mkdir()
    solvers.compile(_tiny(name="rel_after_kill"), directory=tmp_path)
    assert not left[0].exists() and fresh.exists()


def test_huge_finite_parameters_are_bound():
    """Finite values near the largest double are legal; the finiteness check summed them
    (math.fsum raised OverflowError for 1e308 + 1e308)."""
    from dmech.solvers._params import ParamBinder
    a, b = sp.symbols("a b")
    binder = ParamBinder((a, b), "test")
    assert binder.vector({a: 1e308, b: 1e308}).tolist() == [1e308, 1e308]
    assert binder.vector({"a": 1e308, b: 1e308}).tolist() == [1e308, 1e308]
    with pytest.raises(derive.ModelError, match="non-finite"):
        binder.vector({a: 1e308, b: float("inf")})


@pytest.mark.parametrize("rule, links", [("midpoint", 2), ("gauss2", 2), ("midpoint", 10)])
def test_long_run_in_chunks_equals_one_call(rule, links):
    """A long run() goes through the C loop in chunks; what one step hands the next (the Newton
    predictor's correction and, for the 10-link chain, the kept Newton factors) is carried from
    chunk to chunk, so it is bit-identical to the batch member run in one call, and
    verbose=True (other chunk sizes) changes nothing either."""
    ex = derive.models.double_pendulum() if links == 2 else derive.models.pendulum_chain(links)
    sim = solvers.compile(derive.euler_lagrange(ex.model, rule))
    assert sim.functions.keep_jacobian == (links == 10)   # chosen by cost: Jacobian + LU vs residuals
    q0, v0 = np.linspace(0.3, 0.6, links), np.zeros(links)
    kw = dict(h=0.01, steps=4000, params=ex.params)
    one = sim.run_batch(q0=q0[None], v0=v0[None], threads=1, **kw)
    for verbose in (False, True):
        tr = sim.run(q0=q0, v0=v0, verbose=verbose, **kw)
        assert np.array_equal(tr["q"], one["q"][0]) and np.array_equal(tr["p"], one["p"][0])


def test_kept_newton_factors_reach_the_same_solution(tmp_path):
    """Keeping the Newton matrix's factors across steps changes the iterates, not the solution:
    a 10-link chain agrees with fresh factors at every step to the tolerance's level."""
    from dmech.solvers._simulate import Simulator, _build
    ex = derive.models.pendulum_chain(10)
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    runs = []
    for keep in (True, False):
        f = solvers.build_functions(eqs, keep_jacobian=keep)
        assert f.keep_jacobian is keep
        sim = Simulator(f, "c", _build(f, directory=tmp_path), {"directory": tmp_path})
        assert "#define DMECH_KEEP_JAC %d" % keep in (sim.library.folder / "chain10_run.c").read_text()
        runs.append(sim.run(q0=np.linspace(0.3, 0.6, 10), v0=np.zeros(10), h=0.01, steps=300, params=ex.params))
    assert np.abs(runs[0]["q"] - runs[1]["q"]).max() < 1e-10
    assert runs[0].max_residual <= 1e-12 and runs[1].max_residual <= 1e-12
    with pytest.raises(ValueError, match="keep_jacobian must be"):
        solvers.build_functions(eqs, keep_jacobian="yes")


def test_strings_reach_no_sympify_through_any_public_entry(tmp_path):
    """Each of these ran a string as Python code (sympify inside sp.Matrix, .subs, sp.log, ...)
    before dmech's no_strings check saw it: groups, group maps, representations, Advected,
    compose, Rule, the RFDE helpers taking values, Translator, Blocks, a model helper."""
    import dataclasses

    from dmech.derive._rfde import method_of_steps
    from dmech.derive.models.nonholonomic import lotka_volterra_hamiltonian
    from dmech.derive.models.delay import negative_feedback

    marker = tmp_path / "pwned"
    C = f"__import__('pathlib').Path({str(marker)!r}).write_text('x') or 1"
    G = derive.SO3()
    rep = G.standard()
    tau = derive.cayley(G)
    w = sp.Symbol("w")
    rot = sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]])
    user_map = derive.group_map(derive.SO2(), rot, [w])
    rb = derive.models.free_rigid_body()
    step = derive.euler_poincare(rb.model, tau, "trapezoid")
    dd = negative_feedback()
    (a,) = dd.model.params
    steps = method_of_steps(dd.model, dd.history, 1, params={a: 1})
    sim = solvers.compile_rfde(dd.model)
    M = [[C, 0, 0], [0, 1, 0], [0, 0, 1]]
    calls = {
        "MatrixGroup basis": lambda: derive.MatrixGroup("X", ([[C]],)),
        "MatrixGroup fixed": lambda: derive.MatrixGroup("X", (sp.Matrix([[0, 1], [0, 0]]),), fixed=((1, 0, C),)),
        "element": lambda: G.element([C] * 9), "vee": lambda: G.vee(M),
        "in_algebra_residual": lambda: G.in_algebra_residual(M), "Ad": lambda: G.Ad(M),
        "inverse": lambda: G.inverse(M), "defect": lambda: G.defect(M),
        "rep(g)": lambda: rep(M), "act": lambda: rep.act([1, 0, 0], [C, 0, 0]),
        "diamond": lambda: rep.diamond([C, 0, 0], [1, 0, 0]),
        "cotangent_lift": lambda: rep.cotangent_lift(sp.eye(3), [C, 0, 0]),
        "representation algebra=": lambda: derive.representation(G, lambda g: g, algebra=[M] * 3),
        "representation action": lambda: derive.representation(G, lambda g: M),
        "GroupMap()": lambda: tau([C, 0, 0]), "dtau": lambda: tau.dtau([C, 0, 0]),
        "applied": lambda: tau.applied("tau", [C, 0, 0]), "user dtau": lambda: user_map.dtau([C]),
        "group_map matrix": lambda: derive.group_map(derive.SO2(), [[C, 0], [0, 1]], [w]),
        "group_map callable": lambda: derive.group_map(derive.SO2(), lambda x: [[C, 0], [0, 1]]),
        "Advected": lambda: derive.Advected("Gamma", sp.symbols("G1:4"), rep, (0, 0, C)),
        "compose": lambda: derive.compose(step, [C]),
        "Rule": lambda: derive.Rule("r", 1, (C,), (1,), 2, True, ""),
        "History.pieces": lambda: dd.history.pieces(C),
        "method_of_steps T": lambda: method_of_steps(dd.model, dd.history, C, params={a: 1}),
        "LinearRFDE.r": lambda: dd.model.r({a: C}),
        "StepsSolution.numeric": lambda: steps.numeric({a: C}),
        "breaking_points": lambda: solvers.breaking_points(dd.model, dd.history, 2.0, {a: C}),
        "RFDESolver.mesh": lambda: sim.mesh(dd.history, 0.25, {a: C}),
        "Translator": lambda: solvers.Translator({})([C]),
        "Blocks": lambda: derive.Blocks((("q_next", (C,)),)),
        "replace(eqs, invariants=)": lambda: solvers.compile(dataclasses.replace(step, invariants={"e": [C]})),
        "lotka_volterra_hamiltonian": lambda: lotka_volterra_hamiltonian(C, C, 1, 1, 1, 1),
    }
    for name, call in calls.items():
        with pytest.raises(TypeError, match="does not evaluate strings"):
            call()
        assert not marker.exists(), f"{name} ran the string"


def _forced_tiny():
    """x'' = -x + u: one input."""
    q, v = derive.coordinates("x")
    (u,) = derive.inputs("u")
    return derive.euler_lagrange(derive.Model(q, v, lagrangian=v[0] ** 2 / 2 - q[0] ** 2 / 2, forces=[u], inputs=[u],
                                              name="forced_tiny"), "midpoint")


def test_batch_selection_one_dof_rows_and_clear_messages():
    """Audit 2 (minor): batch[0:1] raised TypeError (unhashable slice); a 1-DOF batch's q0 of shape
    (B,) was reported as '(1, B)'; run_batch(store_every=2) was 'unknown initial data'; linearize
    with state= spoke of 'state0' and without h of 'h = None'; a fractional clock step k ran."""
    ex = derive.models.pendulum()
    sim = _vm(derive.euler_lagrange(ex.model))
    b = sim.run_batch(q0=[0.1, 0.5, 0.2], v0=[0.0], h=0.01, steps=3, params=ex.params)   # (B,) for n = 1
    rows = sim.run_batch(q0=[[0.1], [0.5], [0.2]], v0=[0.0], h=0.01, steps=3, params=ex.params)
    assert len(b) == 3 and np.array_equal(b["q"], rows["q"])
    part = b[1:]
    assert isinstance(part, solvers.BatchTrajectory) and len(part) == 2
    np.testing.assert_array_equal(part["q"], b["q"][1:])
    np.testing.assert_array_equal(part[1]["q"], b[2]["q"])
    assert b[np.array([True, False, True])].params["m"].shape == (2,) and len(b[[0, 2]]) == 2
    with pytest.raises(TypeError, match="keeps every step"):
        sim.run_batch(q0=[0.1], v0=[0.0], h=0.01, steps=4, params=ex.params, store_every=2)
    with pytest.raises(ValueError, match=r"^state must give exactly the state blocks"):
        sim.linearize(state={"q": [0.1]}, params=ex.params, h=0.01)
    with pytest.raises(TypeError, match="step size h is needed"):
        sim.linearize(state={"q": [0.1], "p": [0.0]}, params=ex.params)
    drv = derive.models.driven_pendulum()
    sim_t = _vm(derive.euler_lagrange(drv.model))
    with pytest.raises(ValueError, match=r"clock'\] = \[1.0, 2.5\].*whole number"):
        sim_t.run(state0={"q": [0.1], "p": [0.0], "clock": [1.0, 2.5]}, params=drv.params, h=0.1, steps=2)
    np.testing.assert_allclose(sim_t.run(state0={"q": [0.1], "p": [0.0], "clock": [1.0, 2.0]},
                                         params=drv.params, h=0.1, steps=2).t, [1.2, 1.3, 1.4])


def test_structurally_singular_newton_matrix_is_a_solver_error_on_the_vm():
    """An unknown in no residual row: CasADi's rootfinder raised its internal assertion
    ('!sp_jac_.is_singular()', RuntimeError) on the VM; now a SolverError naming the unknown, like
    the C backend's singular Newton matrix at step 0."""
    import dataclasses

    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    r, (z0, z1) = list(eqs.residual), eqs.unknowns.flat()
    bad = dataclasses.replace(eqs, residual=sp.Matrix([r[0].subs(z1, 0), r[1].subs(z1, 0)]))
    with pytest.raises(solvers.SolverError, match=r"structural rank 1 of 2.*\['theta2_next'\] appear in no residual row"):
        _vm(bad).run(q0=[0.1, 0.2], v0=[0.0, 0.0], h=0.01, steps=3, params=ex.params)


def test_run_batch_state0_with_an_unknown_block_names_the_blocks():
    ex = derive.models.pendulum()
    sim = _vm(derive.euler_lagrange(ex.model))
    with pytest.raises(ValueError, match=r"state0 must give exactly the state blocks \['q', 'p'\], got \['x'\]"):
        sim.run_batch(state0={"x": [0.1]}, h=0.01, steps=2, params=ex.params)   # was "expected (-1,)"
    assert sim.run_batch(state0={"q": [0.1], "p": [0.0]}, h=0.01, steps=2, params=ex.params)["q"].shape == (1, 3, 1)
