"""Every example model pickles (the built-in representations hold no lambdas) and unpickles to an
equal one; the exported main.c refuses initial data off the constraint set and non-positive
STEPS, and prints the times the steps used; from_mechanics says what it accepts."""
import dataclasses
import functools
import inspect
import pickle
import random
import shutil
import subprocess

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive.models import optimal_control

needs_make = pytest.mark.skipif(shutil.which("make") is None or solvers.find_compiler() is None,
                                reason="needs make and a C compiler")


def _roundtrip(obj):
    return pickle.loads(pickle.dumps(obj))


def _same(a, b) -> bool:
    """Structural equality of (unpickled) models: dataclass fields, containers, sympy objects,
    and callables (the same function or method, or partials of it with equal arguments)."""
    if isinstance(a, functools.partial):
        return isinstance(b, functools.partial) and a.func is b.func and _same(a.args, b.args) \
            and _same(a.keywords, b.keywords)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (sp.Basic, sp.MatrixBase)):
        return a == b
    if inspect.ismethod(a):   # e.g. adjoint()'s action G.Ad
        return inspect.ismethod(b) and a.__func__ is b.__func__ and _same(a.__self__, b.__self__)
    if callable(a):
        return a is b
    return a == b


def _examples():
    """Every example in derive.models (default arguments, plus the variants with arguments)."""
    out = {}
    for name in derive.models.__all__:
        f = getattr(derive.models, name)
        if inspect.isclass(f):
            continue
        out[name] = f(3) if name == "pendulum_chain" else f()
    out["underwater_vehicle(diagonal=False)"] = derive.models.underwater_vehicle(False)
    out["rigid_body_se3(gravity=False)"] = derive.models.rigid_body_se3(False)
    for name in optimal_control.__all__:
        out[f"optimal_control.{name}"] = getattr(optimal_control, name)()
    return out


def test_every_example_pickles_to_an_equal_example():
    failed = []
    for name, ex in _examples().items():
        try:
            back = _roundtrip(ex)
        except Exception as e:   # collect them all: the message names every example that fails
            failed.append(f"{name}: {type(e).__name__}: {e}")
            continue
        if not _same(ex, back):
            failed.append(f"{name}: the unpickled example differs")
    assert not failed, "\n".join(failed)


def _symbols(eqs):
    """The equations' symbols in a fixed order (their internal symbols are new in each derivation)."""
    blocks = (eqs.state, eqs.unknowns, eqs.inputs, eqs.initial_data)
    return [eqs.h, *[s for b in blocks for _, syms in b for s in syms], *eqs.params]


LIE_EXAMPLES = {
    "heavy_top": derive.models.heavy_top,
    "underwater_vehicle": derive.models.underwater_vehicle,
    "underwater_vehicle_full": lambda: derive.models.underwater_vehicle(False),
    "rigid_body_se3": derive.models.rigid_body_se3,
    "thrusted_underwater_vehicle": optimal_control.thrusted_underwater_vehicle,
}


@pytest.mark.parametrize("name", LIE_EXAMPLES)
def test_unpickled_lie_group_model_derives_the_same_equations(name):
    model = LIE_EXAMPLES[name]().model
    back = _roundtrip(model)
    a = derive.euler_poincare(model, derive.cayley(model.group), "trapezoid")
    b = derive.euler_poincare(back, derive.cayley(back.group), "trapezoid")
    rename = dict(zip(_symbols(b), _symbols(a)))
    assert a.residual.free_symbols <= set(_symbols(a))
    assert b.residual.xreplace(rename) == a.residual
    for (_, ua), (_, ub) in zip(a.update, b.update):
        assert sp.Tuple(*ub).xreplace(rename) == sp.Tuple(*ua)
    assert list(a.consistency) == list(b.consistency)
    for k in a.consistency:
        assert b.consistency[k].xreplace(rename) == a.consistency[k]


def test_unpickled_heavy_top_runs_bit_for_bit():
    ex = derive.models.heavy_top()
    runs = []
    for model in (ex.model, _roundtrip(ex.model)):
        eqs = derive.euler_poincare(model, derive.cayley(model.group), "trapezoid")
        sim = solvers.compile(eqs, backend="vm")
        runs.append(sim.run(g0=np.eye(3), omega0=[0.5, -1.0, 2.0], h=0.01, steps=20, params=ex.params))
    for block in ("g", "Gamma", "mu"):
        assert np.array_equal(runs[0][block], runs[1][block]), block


def test_builtin_representations_pickle_and_act_the_same():
    SO3, SE3 = derive.SO3(), derive.SE3()
    P = derive.product(derive.SO3(), derive.Rn(3))
    reps = [SO3.standard(), SO3.adjoint(), SO3.coadjoint(), SO3.trivial(2), SE3.standard(), SE3.rotation(),
            SE3.coadjoint(), P.factor(0, P.factors[0].standard()),
            derive.direct_sum(SO3.standard(), SO3.coadjoint())]
    rng = random.Random(7)
    for rep in reps:
        back = _roundtrip(rep)
        assert _same(rep, back), rep
        g = rep.group.random_element(rng)
        assert back(g) == rep(g) and back.action(g) == rep.action(g), rep
        assert back.algebra == rep.algebra, rep


# -- the exported example program ---------------------------------------------------------------

def _build(eqs, folder):
    """export_c, then the documented build: `make` in the folder."""
    solvers.export_c(eqs, folder)
    subprocess.run(["make", "-s", f"CC={solvers.find_compiler()}"], cwd=folder, check=True,
                   capture_output=True, text=True)
    return folder / f"{eqs.name}_demo"


@pytest.fixture(scope="module")
def heavy_top_demo(tmp_path_factory):
    ex = derive.models.heavy_top()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "trapezoid")
    return ex, eqs, _build(eqs, tmp_path_factory.mktemp("export") / "heavy top")


def _run(exe, steps, h, data, params):
    numbers = [x if isinstance(x, str) else repr(float(x)) for x in (*data, *params)]
    return subprocess.run([str(exe), str(steps), str(h), *numbers],
                          capture_output=True, text=True, timeout=60)


@needs_make
def test_exported_main_refuses_initial_data_off_the_group(heavy_top_demo):
    ex, eqs, exe = heavy_top_demo
    p = [ex.params[s] for s in eqs.params]
    omega0 = [0.5, -1.0, 2.0]
    ok = _run(exe, 20, 0.01, [*np.eye(3).ravel(), *omega0], p)
    assert ok.returncode == 0, ok.stderr
    tr = solvers.compile(eqs).run(g0=np.eye(3), omega0=omega0, h=0.01, steps=20, params=ex.params)
    data = np.loadtxt(ok.stdout.splitlines())
    assert np.abs(data[:, 0] - tr.t).max() == 0
    assert np.abs(data[:, 1:10] - tr["g"]).max() <= 1e-12
    # g0 with a 2 on the diagonal (not orthogonal), and a reflection (orthogonal, det -1)
    stretched = np.diag([1.0, 2.0, 1.0])
    reflected = np.diag([1.0, -1.0, 1.0])
    for g0, what in ((stretched, "group constraint g0 in SO3"), (reflected, "orientation of g0")):
        with pytest.raises(ValueError, match=what):
            solvers.compile(eqs, backend="vm").run(g0=g0, omega0=omega0, h=0.01, steps=2, params=ex.params)
        bad = _run(exe, 3, 0.01, [*g0.ravel(), *omega0], p)
        assert bad.returncode == 5 and bad.stdout == "", (bad.returncode, bad.stdout[:200])
        assert f"initial data violate the {what}" in bad.stderr, bad.stderr


@needs_make
def test_exported_main_refuses_non_positive_steps_and_h(heavy_top_demo):
    ex, eqs, exe = heavy_top_demo
    p = [ex.params[s] for s in eqs.params]
    data = [*np.eye(3).ravel(), 0.5, -1.0, 2.0]
    for steps, h, what in ((-3, 0.01, "STEPS"), (0, 0.01, "STEPS"), ("2x", 0.01, "STEPS"),
                           (3, -0.01, "H"), (3, 0.0, "H"), (3, "nan", "H")):
        out = _run(exe, steps, h, data, p)
        assert out.returncode == 2 and out.stdout == "", (steps, h, out.returncode)
        assert f"{what} must be a positive" in out.stderr, out.stderr
    # the data and parameters are numbers too (atof read "abc" as 0)
    for bad_data, bad_p, what in ((["abc", *data[1:]], p, "d 0"), (data, [*p[:-1], "1e400"], f"p {len(p) - 1}")):
        out = _run(exe, 3, 0.01, bad_data, bad_p)
        assert out.returncode == 2 and f"{what} must be a finite number" in out.stderr, out.stderr


@needs_make
def test_exported_main_prints_the_times_of_a_time_dependent_model(tmp_path):
    ex = derive.models.driven_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    assert [n for n, _ in eqs.initial_data] == ["q", "v", "t"]
    exe = _build(eqs, tmp_path / "driven")
    p = [ex.params[s] for s in eqs.params]
    out = _run(exe, 50, 0.01, [1.0, 0.0, 5.0], p)
    assert out.returncode == 0, out.stderr
    data = np.loadtxt(out.stdout.splitlines())
    tr = solvers.compile(eqs).run(q0=[1.0], v0=[0.0], t0=5.0, h=0.01, steps=50, params=ex.params)
    assert tr.t[0] == 5.0
    assert np.abs(data[:, 0] - tr.t).max() <= 1e-12
    assert np.abs(data[:, 1] - tr["q"][:, 0]).max() <= 1e-12


# -- from_mechanics: what it accepts -------------------------------------------------------------

@pytest.fixture(scope="module")
def pendulum_mechanics():
    from sympy.physics.mechanics import Lagrangian, Particle, Point, ReferenceFrame, dynamicsymbols

    th = dynamicsymbols("theta")
    m, l, g = sp.symbols("m l g", positive=True)
    N = ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [th, N.z])
    O = Point("O")
    O.set_vel(N, 0)
    P = O.locatenew("P", -l * A.y)
    P.v2pt_theory(O, N, A)
    bob = Particle("bob", P, m)
    bob.potential_energy = -m * g * l * sp.cos(th)
    return th, N, Lagrangian(N, bob)


def test_from_mechanics_says_a_kanes_method_is_not_accepted(pendulum_mechanics):
    from sympy.physics.mechanics import KanesMethod, dynamicsymbols

    th, N, _ = pendulum_mechanics
    u = dynamicsymbols("u")
    km = KanesMethod(N, q_ind=[th], u_ind=[u], kd_eqs=[th.diff(dynamicsymbols._t) - u])
    with pytest.raises(derive.ModelError, match="or a LagrangesMethod, got a KanesMethod") as info:
        derive.from_mechanics(km, [th], name="kane")
    assert "Lagrangian(N, *bodies)" in str(info.value)


def test_from_mechanics_says_q_is_a_list(pendulum_mechanics):
    th, _, L = pendulum_mechanics
    with pytest.raises(derive.ModelError, match=r"q must be a list of dynamicsymbols q\(t\): write q=\[theta\(t\)\]"):
        derive.from_mechanics(L, th, name="single")
    with pytest.raises(derive.ModelError, match="q must be a list of dynamicsymbols q\\(t\\), got a int"):
        derive.from_mechanics(L, 3, name="number")
    # the accepted forms still work
    for q in ([th], (th,), sp.Matrix([th])):
        assert [str(s) for s in derive.from_mechanics(L, q, name="ok").q] == ["theta"]
