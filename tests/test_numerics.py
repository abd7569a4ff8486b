"""Numerics at the edges (issues 12.4, 17, 10.2/10.3 C side): the compiled library holds only what
the driver calls, the driver template is real C, the driver reports singular and non-finite steps
(also under -ffast-math), the convergence test scales with the residual's terms, restarts from a
state continue the run, and the reported energy has the rule's order."""
import shutil
import subprocess
import warnings
from importlib import resources

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.solvers.native._codegen import DEFAULT_CFLAGS
from dmech.solvers._simulate import _build
from dmech.derive.models import nonholonomic as NH
from reference import reference_solution


# -- what is compiled --------------------------------------------------------------------------
def test_library_holds_only_what_the_driver_calls(tmp_path):
    """No fast_newton ``step`` (a second copy of residual and Jacobian), no separate update /
    post: the residual function returns the update and the next guess at the same iterate; a
    small model refactorises at every step, so its first iterate is one residual_jacobian call."""
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "gauss2"), directory=tmp_path)
    names = [f["name"] for f in sim.library.manifest["functions"]]
    assert sim.functions.fuse_first and not sim.functions.keep_jacobian
    assert sorted(names) == sorted(f"double_pendulum_{s}"
                                   for s in ("residual", "residual_jacobian", "jacobian", "invariants", "init"))
    source = "".join((sim.library.folder / f).read_text() for f in sim.library.manifest["sources"])
    assert "double_pendulum_residual" in source and "double_pendulum_init" in source
    assert "double_pendulum_step" not in source and "fast_newton" not in source
    # the compiled residual also gives the update: equal to the VM's at a random point
    rng = np.random.default_rng(0)
    z, x, p = rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4), sim.param_vector(ex.params)
    r, x_next, _ = sim.library.external("double_pendulum_residual")(z, x, [], p, 0.05)
    assert np.allclose(np.asarray(x_next).ravel(), np.asarray(sim.functions.update(z, x, [], p, 0.05)).ravel(),
                       rtol=1e-14, atol=1e-13)
    assert np.allclose(np.asarray(r).ravel(), np.asarray(sim.residual(z, x, [], p, 0.05)).ravel(), rtol=0, atol=0)
    # the first iterate's fused call gives the same residual and Jacobian as the separate ones
    r2, J2 = sim.library.external("double_pendulum_residual_jacobian")(z, x, [], p, 0.05)
    J = sim.library.external("double_pendulum_jacobian")(z, x, [], p, 0.05)
    assert np.allclose(np.asarray(r2), np.asarray(r), rtol=1e-15, atol=1e-15)
    assert np.allclose(np.asarray(J2), np.asarray(J), rtol=1e-15, atol=1e-15)


def test_newton_first_guess_extrapolates_and_every_step_is_corrected():
    """The driver's first guess extrapolates the predictor's past errors (up to degree 3): on a
    smooth double-pendulum run most steps need one Newton correction (2.2 per step with the
    last error alone, 1.33 measured), never none (an accepted extrapolation would leave an error
    of one sign at every step), and the result is the VM's (fast_newton from the plain predictor)."""
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    kw = dict(q0=[1.0, 0.5], v0=[0.3, -0.2], h=0.01, steps=2000, params=ex.params)
    c = solvers.compile(eqs).run(**kw)
    nit = np.asarray(c.extra["newton_iterations"])
    assert nit.min() >= 1 and nit.mean() < 1.6, (nit.min(), nit.mean())
    vm = solvers.compile(eqs, backend="vm").run(**kw)
    assert np.abs(c["q"] - vm["q"]).max() < 1e-10


def test_default_tol_run_stays_at_the_round_off_run():
    """A long run at the default tol follows the run to round-off (tol below it: accepted where
    Newton stagnates): every step takes a Newton correction, so the per-step errors left are
    round-off, not an accepted extrapolation's error of one sign. Sled, Dirac (+) midpoint,
    2e5 steps: 1.6e-8 in q; 1.1e-5 when first guesses within tol were accepted uncorrected."""
    sled = NH.chaplygin_sled()
    eqs = derive.lagrange_dirac(sled.model, "midpoint", "+")
    init = {f"{n}0": np.zeros(s) for n, s in eqs.initial_data.sizes.items()}
    init["q0"] = np.array([3.0, -2.0, 0.7])
    init["v0"] = np.array([np.cos(0.7), np.sin(0.7), 0.4]) * 0.8
    kw = dict(h=0.002, steps=200_000, params=sled.params, **init)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # tol 1e-15 is below round-off on purpose
        ref = solvers.compile(eqs, tol=1e-15).run(**kw)
    tr = solvers.compile(eqs).run(**kw)
    assert np.asarray(tr.extra["newton_iterations"]).min() >= 1
    assert np.abs(tr["q"] - ref["q"]).max() < 1e-7


def test_carry_layout_matches_the_template():
    """The carried state's size: one formula in dmech_abi.h (which the driver uses) and in _abi."""
    from dmech.solvers.native import _abi

    templates = resources.files("dmech.solvers.native").joinpath("templates")
    abi = templates.joinpath("dmech_abi.h").read_text()
    assert f"#define DMECH_NHIST {_abi.NHIST}\n" in abi
    assert "#define DMECH_CARRY_SIZE(nz) ((nz) * (nz) + (DMECH_NHIST + 2) * (nz) + 5)" in abi
    assert "#define DMECH_CARRY DMECH_CARRY_SIZE(NZ)" in templates.joinpath("run_driver.c").read_text()
    assert _abi.carry_size(3) == 9 + (_abi.NHIST + 2) * 3 + 5


def test_jacobian_in_column_blocks_equals_the_whole(tmp_path):
    """A large Jacobian is generated as column blocks (separate translation units, compiled in
    parallel, each at its own flags): the driver assembles them into the same matrix, and the
    run is the same to the last bit as with one Jacobian function."""
    ex = derive.models.pendulum_chain(3)
    eqs = derive.euler_lagrange(ex.model, "gauss2")
    whole = solvers.build_functions(eqs, block_ops=0)
    blocked = solvers.build_functions(eqs, block_ops=40)
    assert not whole.jacobian_parts and len(blocked.jacobian_parts) >= 3
    assert blocked.jacobian_columns[0] == 0 and blocked.jacobian_columns[-1] == eqs.unknowns.size
    sims = [solvers.Simulator(f, "c", _build(f, directory=tmp_path), {"directory": str(tmp_path)})
            for f in (whole, blocked)]
    names = [f["name"] for f in sims[1].library.manifest["functions"]]
    assert "chain3_jacobian" not in names and "chain3_jacobian0" in names
    rng = np.random.default_rng(3)
    z, x, p = rng.uniform(-1, 1, eqs.unknowns.size), rng.uniform(-1, 1, eqs.state.size), sims[0].param_vector(ex.params)
    J = [np.asarray(s.jacobian(z, x, [], p, 0.05)) for s in sims]
    assert np.array_equal(J[0], J[1]) and np.allclose(J[0], np.asarray(whole.jacobian(z, x, [], p, 0.05)), rtol=1e-14, atol=1e-14)
    runs = [s.run(q0=[0.3, 0.5, 0.7], v0=[0, 0.1, 0], h=0.02, steps=50, params=ex.params) for s in sims]
    assert np.array_equal(runs[0]["q"], runs[1]["q"]) and np.array_equal(runs[0]["p"], runs[1]["p"])


def test_units_compile_with_their_own_flags_and_rebuild_identically(tmp_path):
    """Every generated function is its own translation unit with its own flags (recorded in the
    manifest and part of the cache key); rebuilding from the entry's sources (what unpickling
    on another machine does) reproduces the same content hash."""
    from dmech.solvers.native._codegen import build_sources, library_sources

    from dmech.solvers._simulate import UNITS_MIN_OPS

    small = solvers.compile(derive.euler_lagrange(derive.models.double_pendulum().model), directory=tmp_path)
    assert len(small.library.manifest["sources"]) == 3           # all functions, driver, batch loop
    ex = derive.models.pendulum_chain(6)
    sim = solvers.compile(derive.euler_lagrange(ex.model, "gauss2"), directory=tmp_path)
    assert sum(f.n_instructions() for f in sim.functions.c_functions()) >= UNITS_MIN_OPS
    m = sim.library.manifest
    jac = [f.name() for f in sim.functions.c_functions() if f.name().startswith("chain6_jacobian")]
    jac_flags = ["-O0"] if sim.functions.keep_jacobian else ["-O1", "-fira-region=one"]   # (see UNIT_FLAGS)
    assert len(m["sources"]) >= 6 and jac and m["unit_flags"] == {
        "chain6_init.c": ["-O0"], **{f"{j}.c": jac_flags for j in jac}}
    src = library_sources(sim.library)
    again = build_sources(src.pop("name"), src.pop("source"), src.pop("header"), directory=tmp_path / "other", **src)
    assert again.manifest["hash"] == m["hash"] and again.manifest["unit_flags"] == m["unit_flags"]
    other = build_sources(**(library_sources(sim.library) | {"unit_flags": {}}), directory=tmp_path / "other")
    assert other.manifest["hash"] != m["hash"]


def test_translated_partial_sums_are_shared():
    """sympy flattens the chain's nested partial sums (the velocity of mass i sums i terms), so
    term-by-term translation made L's graph, and every derivative CasADi takes of it, grow as
    n^2; the translator builds each sum on the largest contained sum it already has: linear."""
    import casadi as ca
    from dmech.derive._equations import NamedFunction
    from dmech.solvers._translate import Translator

    ops = {}
    for n in (10, 20):
        m = derive.models.pendulum_chain(n).model
        syms = (*m.q, *m.v, *m.params)
        X = ca.SX.sym("x", len(syms))
        T = Translator({s: X[i] for i, s in enumerate(syms)}, {"L": NamedFunction(syms, m.lagrangian)})
        L = T.signature_values(syms)
        ops[n] = ca.Function("L", [X], [ca.cse(L)]).n_instructions()
        values = np.random.default_rng(n).uniform(0.2, 1.5, len(syms))
        want = float(sp.lambdify(syms, m.lagrangian)(*values))
        assert abs(float(ca.Function("L", [X], [L])(values)) - want) <= 1e-13 * abs(want)
    assert ops[20] <= 2 * ops[10]        # (term by term: 721 vs 244)


def test_deep_expression_translates_without_touching_the_recursion_limit(monkeypatch):
    """An expression nested far deeper than Python's recursion limit (a 5000-fold composition)
    translates, and the translator no longer raises ``sys.setrecursionlimit`` for the duration (a
    process-wide setting another thread could see, or restore under it)."""
    import math
    import sys

    import casadi as ca
    from dmech.solvers._translate import Translator

    x = sp.Symbol("x")
    e, want, x0 = x, 0.3, 0.3
    for i in range(5000):    # unevaluated (sympy's own evaluation recurses), hashed level by level
        e = sp.Add(sp.sin(e, evaluate=False), sp.Rational(1, 2), evaluate=False) if i % 2 else \
            sp.cos(e, evaluate=False)
        hash(e)
        want = math.sin(want) + 0.5 if i % 2 else math.cos(want)
    calls = []
    monkeypatch.setattr(sys, "setrecursionlimit", lambda n: calls.append(n))
    X = ca.SX.sym("x")
    out = Translator({x: X})([e])
    assert calls == []
    assert abs(float(ca.Function("f", [X], [out])(x0)) - want) <= 1e-14

def test_gauss_legendre_constants_are_the_derived_ones():
    """The tabulated Gauss nodes and weights are the roots of the shifted Legendre polynomials
    and the integrals of their Lagrange basis, as sympy derives them."""
    from dmech.derive._rules import derived_gauss_legendre, gauss_legendre

    for s in (1, 2, 3):
        rule = gauss_legendre(s)
        assert (rule.nodes, rule.weights) == derived_gauss_legendre(s)
    with pytest.raises(ValueError, match="s must be 1, 2 or 3"):
        gauss_legendre(4)


def test_driver_template_is_package_data_and_compiles_alone(tmp_path):
    template = resources.files("dmech.solvers.native").joinpath("templates", "run_driver.c")
    assert template.is_file()
    text = template.read_text()
    assert solvers.driver_source("m", {"x": 2, "z": 1, "u": 0, "inv": 1}).endswith(text)
    cc = solvers.find_compiler()
    for flags in (["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror"], ["-O2", "-ffast-math", "-Werror"]):
        subprocess.run([cc, *flags, "-c", str(template), "-o", str(tmp_path / "d.o")], check=True,
                       capture_output=True, text=True)


# -- driver robustness (C side) -----------------------------------------------
FAST_MATH = ("-O2", "-ffast-math", "-fPIC", "-shared")


def _massless_pendulum():
    (th,), (w,) = derive.coordinates("theta")
    m = sp.Symbol("m", real=True)     # (a positive m would refuse the value 0)
    l, g = sp.symbols("l g", positive=True)
    model = derive.Model((th,), (w,), lagrangian=m * l**2 * w**2 / 2 + m * g * l * sp.cos(th),
                         params=[m, l, g], name="pendulum_m")
    return derive.euler_lagrange(model), {m: 0.0, l: 1.0, g: 9.81}


def _log_pendulum():
    """A potential log(q): the residual is NaN once q < 0."""
    (x,), (w,) = derive.coordinates("x")
    k = sp.Symbol("k", positive=True)
    model = derive.Model((x,), (w,), lagrangian=w**2 / 2 - k * x * sp.log(x), params=[k], name="logpot")
    return derive.euler_lagrange(model), {k: 1.0}


@pytest.mark.parametrize("cflags", [DEFAULT_CFLAGS, FAST_MATH], ids=["default", "fast-math"])
def test_driver_reports_singular_matrix_and_nan_residual(cflags, tmp_path):
    eqs, params = _massless_pendulum()
    sim = solvers.compile(eqs, directory=tmp_path, cflags=cflags)
    with pytest.raises(solvers.SolverError, match=r"step 0 .*Newton matrix .* is singular") as e:
        sim.run(q0=[0.3], v0=[0.0], h=0.01, steps=50, params=params)
    assert e.value.step == 0
    eqs, params = _log_pendulum()
    sim = solvers.compile(eqs, directory=tmp_path, cflags=cflags)
    with pytest.raises(solvers.SolverError, match=r"not finite") as e:
        sim.run(q0=[0.05], v0=[-1.0], h=0.01, steps=500, params=params)
    assert 0 < e.value.step < 500 and np.all(np.isfinite(e.value.trajectory["q"][:-1]))


# -- tolerances that scale (17.2) ----------------------------------------------------------------
@pytest.mark.parametrize("h", [1e-5, 1e-6])
def test_small_steps_converge_at_default_settings(h):
    """The default test |r_i| <= tol + rtol s_i works where the residual's round-off exceeds
    tol = 1e-12 (terms ~ q/h): no failure, no warning, and the state moves as it should."""
    ex = derive.models.pendulum_chain(10)
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    q0 = np.linspace(0.3, 0.6, 10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = sim.run(q0=q0, v0=np.zeros(10), h=h, steps=2000, params=ex.params)
        big = sim.run(q0=q0 + 2000 * np.pi, v0=np.ones(10), h=h, steps=500, params=ex.params)
    assert tr.max_residual <= sim.tol and big.max_residual <= sim.tol
    # accurate, not just accepted: against DOP853 (rtol 1e-12). The discretisation error h^2 t is
    # negligible here; what remains is the round-off of (q_{k+1} - q_k)/h accumulated over 2000
    # steps (measured 7e-12 at h = 1e-5, 1e-10 at 1e-6, the same as iterating to round-off)
    ref = reference_solution(ex.model, ex.params, q0, np.zeros(10), tr.t[-1]).y[:10, -1]
    assert np.abs(tr["q"][-1] - ref).max() <= {1e-5: 2e-11, 1e-6: 2e-10}[h]


@pytest.mark.slow
def test_million_step_chaotic_gauss2_run_at_default_settings():
    """A chaotic double-pendulum orbit (the links turn over, angles grow) for 10^6 gauss2 steps."""
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "gauss2"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = sim.run(q0=[2.0, 2.5], v0=[0.0, 3.0], h=0.01, steps=1_000_000, params=ex.params)
    assert tr.steps == 1_000_000 and tr.max_residual <= sim.tol
    assert np.abs(tr["q"]).max() > 50          # it did turn over: the scale of q grew
    E = tr.invariants["energy"]
    assert np.abs(E - E[0]).max() <= 1e-4 * abs(E[0])   # measured 5.5e-5 (close passages)


def test_absolute_convergence_option():
    ex = derive.models.pendulum_chain(10)
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    sim = solvers.compile(eqs, rtol=0)
    with pytest.warns(RuntimeWarning, match="below the round-off level"):
        sim.run(q0=np.linspace(0.3, 0.6, 10), v0=np.zeros(10), h=1e-5, steps=50, params=ex.params)
    with pytest.raises(ValueError, match="rtol"):
        solvers.compile(eqs, rtol=-1.0, backend="vm")


# -- restarts (17.3) ---------------------------------------------------------------------------
def _schemes():
    dp = derive.models.double_pendulum()
    out = [(f"EL-{r}", derive.euler_lagrange(dp.model, r), dp.params, dict(q0=[2.0, -1.0], v0=[0.5, 1.0]))
           for r in ("midpoint", "trapezoid", "left", "gauss2", "gauss3")]
    ke = derive.models.knife_edge()
    out.append(("DLA-midpoint", derive.lagrange_dalembert(ke.model, "midpoint", "midpoint"), ke.params,
                dict(q0=[5.0, -3.0, 2.0], v0=[0.0, 0.0, 1.3])))
    sled = NH.chaplygin_sled()
    for variant in ("+", "-"):
        out.append((f"Dirac{variant}-gauss2", derive.lagrange_dirac(sled.model, "gauss2", variant), sled.params,
                    None))
    rb = derive.models.free_rigid_body()
    out.append(("EP-trapezoid", derive.euler_poincare(rb.model, derive.cayley(rb.model.group), rule="trapezoid"),
                rb.params, dict(g0=np.eye(3), omega0=[0.2, 1.1, 0.1])))
    return out


SCHEMES = _schemes()


@pytest.mark.parametrize("label, eqs, params, initial", SCHEMES, ids=[s[0] for s in SCHEMES])
def test_split_run_equals_single_run(label, eqs, params, initial):
    # Newton to round-off (absolute tol below it: the driver accepts where Newton stagnates), so
    # that the two runs can agree to round-off rather than to a tolerance
    sim = solvers.compile(eqs, tol=1e-15, rtol=0)
    if initial is None:  # the sled's data: on the constraint, away from the origin
        initial = {f"{n}0": np.zeros(s) for n, s in eqs.initial_data.sizes.items()}
        initial["q0"] = np.array([3.0, -2.0, 0.7])[:eqs.initial_data.sizes["q"]]
        if "v0" in initial:
            th = initial["q0"][2]
            initial["v0"] = np.array([np.cos(th), np.sin(th), 0.4]) * 0.8
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # tol is below round-off on purpose
        full = sim.run(h=0.02, steps=200, params=params, **initial)
        k = 120
        rest = sim.run(state0={n: full.states[n][k] for n in full.states}, h=0.02, steps=80, params=params)
    for n in full.states:
        scale = max(1.0, np.abs(full.states[n]).max())
        assert np.abs(rest.states[n] - full.states[n][k:]).max() <= 1e-12 * scale, n


@pytest.mark.parametrize("name", ["linux", "NULL"])
def test_model_named_like_a_predefined_macro_compiles(name, tmp_path):
    """The driver pasted the model's name through DMECH_CAT(DMECH_NAME, suffix), which expands a
    name that is a macro itself (gcc predefines linux = 1; NULL is ((void*)0)): a CompileError.
    Every <name>_<suffix> is now a #define of its own (solvers.native._driver.DRIVER_FUNCTIONS)."""
    import re

    from dmech.solvers.native._driver import DRIVER_FUNCTIONS, driver_template

    used = set(re.findall(r"DMECH_FN\((\w+)\)", driver_template())) - {"suffix"}
    assert used == set(DRIVER_FUNCTIONS)
    ex = derive.models.pendulum()
    m = derive.Model(ex.model.q, ex.model.v, lagrangian=ex.model.lagrangian, params=ex.model.params, name=name)
    sim = solvers.compile(derive.euler_lagrange(m, "midpoint"), backend="c", directory=tmp_path)
    ref = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    run = dict(q0=[0.1], v0=[0.0], h=0.01, steps=50, params=ex.params)
    np.testing.assert_allclose(sim.run(**run)["q"], ref.run(**run)["q"], atol=1e-13)
