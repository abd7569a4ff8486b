"""The trajectory-optimisation package (solvers.ocp): a user-defined transcription, pickling into
a fresh process, re-solves without sympy work, and the guard against strings as expressions."""
from __future__ import annotations

import multiprocessing
import pickle
import sys
from concurrent.futures import ProcessPoolExecutor

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers


@pytest.fixture(scope="module")
def cart():
    ex = derive.models.cart_pole()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


def problem(eqs, N=20, **kw):
    (u,) = eqs.inputs["u"]
    args = dict(N=N, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                final={"q": [1, np.pi], "v": [0, 0]}, bounds={u: (-20, 20)}) | kw
    return solvers.TrajectoryProblem(eqs, **args)


class Shooting(solvers.Transcription):
    """Single shooting through the compiled Newton step: only the inputs and boundary data are
    decision variables; the states come from ``f.step`` (an MX graph with CasADi's rootfinder)."""

    name = "shooting"
    kind = "MX"

    def build(self, spec, f, nlp, P, H):
        e, N = spec.eqs, spec.N
        D0, DN = nlp.variable("d0", f.sizes["d"]), nlp.variable("dN", f.sizes["d"])
        U = nlp.variable("u", f.sizes["u"], N)
        x, zg, _ = f.init(D0, P, H)
        X, Z = [x], []
        for k in range(N):
            x, zg, z, _, _ = f.step(x, zg, U[:, k], P, H)
            X.append(x)
            Z.append(z)
        X, Z = ca.horzcat(*X), ca.horzcat(*Z)
        nlp.constrain(X[:, N] - f.init(DN, P, H)[0], 0, 0, "final condition")
        uk = ca.SX.sym("u", f.sizes["u"])
        cost = solvers.Translator(dict(zip(e.inputs.flat(), ca.vertsplit(uk))))([spec.running_cost])
        J = H * ca.sum2(ca.Function("l", [uk], [cost]).map(N)(U))
        for j, (lo, hi) in enumerate(spec.input_bounds):
            nlp.bound(U[j, :], lo, hi)
        return solvers.ocp.Outputs(X=X, Z=Z, U=U, D0=D0, DN=DN, J=J)


def test_user_defined_shooting_transcription_finds_the_dmoc_optimum(cart):
    """Shooting through the compiled step and the position-only DMOC transcribe the same discrete
    problem: from the DMOC optimum, shooting stays at it (its own Ipopt iterations, its own
    constraint set), and the states it reports come from the Newton stepper."""
    ex, eqs = cart
    ref = problem(eqs).solve(ex.params)
    ocp = problem(eqs, transcription=Shooting(), ipopt_options={"hessian_approximation": "limited-memory"})
    assert ocp.transcription == "shooting" and ocp.n_variables == 2 * 4 + 20
    sol = ocp.solve(ex.params, guess=ref)
    assert sol.success and sol.transcription == "shooting"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
    assert np.abs(sol["q"] - ref["q"]).max() <= 1e-7 and np.abs(sol["u"] - ref["u"]).max() <= 1e-6
    assert sol.trajectory.max_residual <= 1e-8
    # from a poor guess the iterations do work (zero inputs are far from the optimum)
    far = ocp.solve(ex.params, u=np.full(20, 0.5))
    assert far.success and far.iterations > 5 and far.cost <= 1.01 * ref.cost + 1e-6


def test_position_dmoc_builds_on_mx_too(cart):
    """The built-in transcription with kind = "MX" (as a user subclass might set it) is the same
    NLP on CasADi's MX graph: same cost and inputs as on SX (it failed inside the node-state
    assembly, an SX matrix filled with MX expressions)."""
    ex, eqs = cart
    ref = problem(eqs).solve(ex.params)
    tr = solvers.ocp.PositionDMOC()
    tr.kind = "MX"
    sol = problem(eqs, transcription=tr).solve(ex.params)
    assert sol.success and sol.cost == pytest.approx(ref.cost, rel=1e-10)
    assert np.abs(sol["u"] - ref["u"]).max() <= 1e-6
    # a state bound: is q's row a decision variable? (the MX probe read the node matrix, whose
    # momentum rows depend on the NLP parameters, and failed on them as free symbols)
    x = eqs.state["q"][0]
    tight = dict(bounds={eqs.inputs["u"][0]: (-20, 20), x: (-2, 1.1)})      # the optimum reaches 1.2
    sx, mx = problem(eqs, **tight).solve(ex.params), problem(eqs, transcription=tr, **tight).solve(ex.params)
    assert mx.success and mx.cost == pytest.approx(sx.cost, rel=1e-10) and sx.cost > ref.cost
    assert sx["q"][:, 0].max() <= 1.1 + 1e-9 and np.abs(mx["q"] - sx["q"]).max() <= 1e-7


def test_problem_pickles_and_solves_identically_in_a_spawned_process(cart):
    ex, eqs = cart
    ocp = problem(eqs, N=15)
    here = ocp.solve(ex.params)
    again = pickle.loads(pickle.dumps(ocp))
    assert again.solve(ex.params).cost == here.cost
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        there = pool.submit(ocp.solve, ex.params).result(timeout=300)
    assert there.cost == here.cost and np.array_equal(there["u"], here["u"])
    assert there.iterations == here.iterations


def test_resolve_with_new_parameters_does_no_sympy_work(cart, monkeypatch):
    ex, eqs = cart
    ocp = problem(eqs, N=15)
    first = ocp.solve(ex.params)

    def forbidden(*args, **kwargs):
        raise AssertionError("sympy work during a re-solve")

    for target in (sp, sys.modules["sympy.core.sympify"]):
        monkeypatch.setattr(target, "sympify", forbidden)
    for name in ("xreplace", "subs", "doit", "free_symbols"):
        monkeypatch.setattr(sp.Basic, name, property(forbidden) if name == "free_symbols" else forbidden)
    monkeypatch.setattr(solvers.Translator, "__call__", forbidden)
    heavier = dict(ex.params) | {k: 0.5 for k in ex.params if str(k) == "m2"}
    second = ocp.solve(heavier, guess=first)
    assert second.success and second.cost != pytest.approx(first.cost, rel=1e-3)


@pytest.mark.parametrize("change, what", [
    (dict(running_cost="u**2"), "running_cost"),
    (dict(terminal_cost=["x"]), "terminal_cost"),
    (dict(path_constraints=[("u + 1", -1, 1)]), "path_constraints"),
])
def test_strings_are_refused_as_expressions(cart, change, what):
    ex, eqs = cart
    with pytest.raises(TypeError, match=what):
        problem(eqs, N=5, **change)


def test_default_ipopt_options_exported_and_not_shared(cart):
    ex, eqs = cart
    assert solvers.DEFAULT_IPOPT_OPTIONS["tol"] == 1e-10
    ocp = problem(eqs, N=5, ipopt_options={"tol": 1e-6})
    assert ocp.ipopt_options["tol"] == 1e-6 and solvers.DEFAULT_IPOPT_OPTIONS["tol"] == 1e-10


_THREADS_SCRIPT = r"""
import sys, threading
sys.path.insert(0, {root!r})
import numpy as np
from dmech import derive, solvers
ex = derive.models.cart_pole(); eqs = derive.euler_lagrange(ex.model, "midpoint"); (u,) = eqs.inputs["u"]
pb = solvers.TrajectoryProblem(eqs, N=20, T=2.0, running_cost=u**2, initial={{"q": [0, 0], "v": [0, 0]}},
                               final={{"q": [1, np.pi], "v": [0, 0]}}, bounds={{u: (-20, 20)}})
m2 = next(s for s in ex.params if str(s) == "m2")
values = (0.2, 0.3, 0.4, 0.5)
want = {{v: pb.solve({{**ex.params, m2: v}}).cost for v in values}}
got = {{}}
def one(v):
    got[v] = pb.solve({{**ex.params, m2: v}}).cost
threads = [threading.Thread(target=one, args=(v,)) for v in values]
[t.start() for t in threads]; [t.join() for t in threads]
assert got == want, (got, want)
print("ok")
"""


def test_one_problem_solved_from_several_threads():
    """Two threads solving one TrajectoryProblem crashed the interpreter (SIGSEGV in the shared
    nlpsol instance); the NLP's Ipopt calls now run one at a time, with the sequential results.
    (In a subprocess: on the old code the crash would take pytest with it.)"""
    import subprocess
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT.format(root=root)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", (out.returncode, out.stderr[-2000:])
