"""One vocabulary across capabilities: warning categories, once-per-simulator warnings, the
exception hierarchy, parameter and backend spellings (with deprecated aliases)."""
import pickle
import warnings

import pytest

from dmech import derive
from dmech import solvers


def test_round_off_warning_once_per_simulator_and_filterable():
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.0], h=0.01, steps=200, params=ex.params)
    sim = solvers.compile(eqs, tol=1e-17, rtol=0)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        sim.run(**kw)
        sim.run(**kw)
    ours = [x for x in w if issubclass(x.category, solvers.AccuracyWarning)]
    assert len(ours) == 1 and issubclass(ours[0].category, RuntimeWarning)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        warnings.simplefilter("ignore", solvers.AccuracyWarning)
        solvers.compile(eqs, tol=1e-17, rtol=0).run(**kw)  # a new simulator would warn, but the filter applies
    assert not [x for x in w if issubclass(x.category, solvers.DmechWarning)]


ERRORS = [(derive.ModelError, ValueError), (solvers.SolverError, RuntimeError), (solvers.CompileError, RuntimeError),
          (solvers.TranslationError, ValueError), (solvers.OptimizationError, RuntimeError),
          (solvers.MelnikovError, ValueError), (solvers.RFDEError, RuntimeError)]


@pytest.mark.parametrize("cls,builtin", ERRORS, ids=[c.__name__ for c, _ in ERRORS])
def test_exception_hierarchy_as_documented(cls, builtin):
    assert issubclass(cls, derive.DmechError) and issubclass(cls, builtin)
    assert solvers.DmechError is derive.DmechError
    from pathlib import Path

    table = (Path(__file__).resolve().parents[1] / "docs" / "vocabulary.md").read_text()
    assert f"`{cls.__name__}`" in table


def test_linearize_and_step_map_take_named_state_blocks():
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    state = {"q": [1.0, 0.5], "p": [0.1, -0.2]}
    A, B = sim.linearize(state=state, h=0.01, params=ex.params)
    A2, _ = sim.linearize([1.0, 0.5, 0.1, -0.2], None, ex.params, 0.01)  # the flat form still works
    assert A.shape == (4, 4) and B.shape == (4, 0) and (A == A2).all()
    assert (sim.step_map(state, params=ex.params, h=0.01)[0] == sim.step_map(state=state, params=ex.params, h=0.01)[0]).all()
    with pytest.raises(ValueError, match="state blocks"):
        sim.linearize(state={"q": [1.0, 0.5]}, h=0.01, params=ex.params)
    with pytest.raises(TypeError, match="needs the state"):
        sim.linearize(h=0.01, params=ex.params)


def test_params_spelling_and_deprecated_aliases():
    import sympy as sp

    ex = derive.models.negative_feedback()
    a = ex.model.params[0] if ex.model.params else None
    vals = dict(ex.params)
    new = derive.method_of_steps(ex.model, ex.history, 1, params=vals).numeric()
    with pytest.warns(DeprecationWarning, match="params="):
        old = derive.method_of_steps(ex.model, ex.history, 1, values=vals).numeric()
    assert isinstance(a, sp.Symbol)
    assert float(new(0.7)[0, 0]) == float(old(0.7)[0, 0]) == pytest.approx(1 - vals[a] * 0.7, abs=1e-14)


def test_trajectory_problem_backend_codegen_alias_verbose_and_unchanged_by_solve(capfd):
    import numpy as np

    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    kw = dict(N=8, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]}, final={"q": [0.3, 0.2], "v": [0, 0]})
    with pytest.raises(ValueError, match="backend must be"):
        solvers.TrajectoryProblem(eqs, backend="gpu", **kw)
    ocp = solvers.TrajectoryProblem(eqs, **kw)
    assert ocp.backend == "vm"
    s1 = ocp.solve(ex.params, initial={"q": [0.1, 0], "v": [0, 0]})
    capfd.readouterr()
    s2 = ocp.solve(ex.params)  # the earlier initial= did not change the problem
    quiet = capfd.readouterr().out
    assert np.allclose(s1["q"][0], [0.1, 0]) and np.allclose(s2["q"][0], [0, 0])
    with pytest.warns(DeprecationWarning, match="backend='c'"):
        loud_ocp = solvers.TrajectoryProblem(eqs, codegen=False, verbose=True, **kw)
    assert loud_ocp.backend == "vm"
    loud_ocp.solve(ex.params)
    loud = capfd.readouterr().out
    assert "inf_pr" not in quiet and "inf_pr" in loud  # Ipopt's iteration table: one flag away
