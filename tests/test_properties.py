"""Property tests of input validation: whatever a user passes to ``Model`` or
``Simulator.run``, dmech either accepts it and returns finite results, or raises one of its
documented exceptions (ModelError/ValueError, TypeError, SolverError, MemoryError) — never a
crash, a hang, another exception type or a NaN trajectory."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dmech import derive
from dmech import solvers

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                    derandomize=True)

q, v = derive.coordinates("x")
m, k, h_user = sp.symbols("m k h", positive=True)
stray = sp.Symbol("stray")

# expressions a user might pass: fine ones, undeclared symbols, velocity-free, degenerate, numbers,
# strings (payloads included), None, containers
atoms = st.sampled_from([q[0], v[0], m, k, h_user, stray, sp.Integer(0), sp.Float(2.5), sp.pi])
exprs = st.recursive(atoms, lambda c: st.one_of(
    st.tuples(c, c).map(lambda t: t[0] + t[1]), st.tuples(c, c).map(lambda t: t[0] * t[1]),
    c.map(lambda e: e ** 2), c.map(sp.cos), c.map(sp.sqrt)), max_leaves=6)
junk = st.one_of(st.none(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=8),
                 st.just("__import__('os').getcwd()"), st.lists(exprs, max_size=2))
potentials = st.recursive(st.sampled_from([q[0], k, h_user, sp.Integer(1)]), lambda c: st.one_of(
    st.tuples(c, c).map(lambda t: t[0] + t[1]), st.tuples(c, c).map(lambda t: t[0] * t[1]), c.map(sp.cos)),
    max_leaves=4)
good_L = potentials.map(lambda e: m * v[0] ** 2 / 2 - e)
lagrangians = st.one_of(good_L, good_L, good_L, exprs, junk)       # mostly well-formed
good_params = st.just([m, k, h_user])
param_lists = st.one_of(good_params, good_params, st.lists(st.sampled_from([m, k, h_user, stray]), max_size=4,
                                                           unique=True), junk)
constraint_lists = st.one_of(st.just(()), st.just(()), st.lists(exprs, max_size=1), junk)

DOCUMENTED = (derive.ModelError, ValueError, TypeError)


@pytest.mark.slow
@SETTINGS
@given(L=lagrangians, params=param_lists, holonomic=constraint_lists)
def test_model_accepts_or_raises_a_documented_error(L, params, holonomic):
    try:
        model = derive.Model(q, v, lagrangian=L, params=params, holonomic=holonomic, name="prop")
    except DOCUMENTED as e:
        event(f"refused: {type(e).__name__}")
        return
    event("accepted")
    assert isinstance(model.lagrangian, sp.Expr)
    assert model.lagrangian.free_symbols <= {*q, *v, *model.params}


_SIMS: dict = {}


def _sim(backend: str):
    if backend not in _SIMS:
        ex = derive.models.pendulum()
        _SIMS[backend] = (ex, solvers.compile(derive.euler_lagrange(ex.model), backend=backend))
    return _SIMS[backend]


numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.floats(-3.0, 3.0), st.integers(-5, 5), st.booleans(), st.text(max_size=4))
fine_vec = st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=1)
vectors = st.one_of(fine_vec, fine_vec, fine_vec, numbers, st.lists(numbers, max_size=3))
fine_steps = st.integers(1, 40)
steps_values = st.one_of(fine_steps, fine_steps, fine_steps, st.integers(-3, 0), st.booleans(),
                         st.floats(-1.0, 30.0), st.text(max_size=3))
fine_param = st.floats(0.1, 5.0)
param_values = st.one_of(fine_param, fine_param, fine_param, fine_param, fine_param, numbers)


@pytest.mark.parametrize("backend", ["vm", "c"])
@SETTINGS
@given(data=st.data())
def test_run_returns_finite_results_or_raises_a_documented_error(backend, data):
    """Start from well-formed arguments and replace a few (often none) by arbitrary values."""
    ex, sim = _sim(backend)
    names = [str(s) for s in ex.model.params]
    fine = dict(q0=data.draw(fine_vec, label="q0"), v0=data.draw(fine_vec, label="v0"),
                h=data.draw(st.floats(1e-3, 2.0), label="h"), steps=data.draw(fine_steps, label="steps"),
                params={n: data.draw(fine_param, label=n) for n in names}, store_every=1)
    wild = dict(q0=vectors, v0=vectors, h=numbers, steps=steps_values,
                params=st.dictionaries(st.sampled_from([*names, "other"]), param_values, max_size=4),
                store_every=st.sampled_from([2, 0, -1, True, 1.5]))
    for key in data.draw(st.lists(st.sampled_from(sorted(wild)), max_size=2, unique=True), label="replaced"):
        fine[key] = data.draw(wild[key], label=key)
    try:
        traj = sim.run(**fine)
    except (*DOCUMENTED, solvers.SolverError, MemoryError) as e:
        event(f"refused: {type(e).__name__}")
        return
    event("accepted")
    for block in (*traj.states.values(), *traj.unknowns.values()):
        assert np.all(np.isfinite(block))
    assert np.all(np.isfinite(traj.residual))
    assert np.all(traj.residual <= np.maximum(traj.tol, traj.extra.get("tolerance", traj.tol)))


# -- TrajectoryProblem: construction and a small solve --------------------------------------------
_xq, _xv = derive.coordinates("y")
(_u,) = derive.inputs("F")
_mass = sp.Symbol("m", positive=True)
_PUSHED = derive.euler_lagrange(derive.Model(_xq, _xv, lagrangian=_mass * _xv[0] ** 2 / 2, params=[_mass],
                                             forces=[_u], inputs=[_u], name="pushed_mass"), "midpoint")
_cost_atoms = st.sampled_from([_u, _xq[0], _xv[0], _mass, stray, sp.Integer(0), sp.Float(0.5)])
costs = st.one_of(st.recursive(_cost_atoms, lambda c: st.one_of(
    st.tuples(c, c).map(lambda t: t[0] + t[1]), st.tuples(c, c).map(lambda t: t[0] * t[1]),
    c.map(lambda e: e ** 2)), max_leaves=4), st.just(_u ** 2), junk)
numbers = st.one_of(st.floats(-2, 2), st.floats(allow_nan=True, allow_infinity=True), st.integers(-2, 3),
                    st.booleans(), st.text(max_size=3), st.none())
boundary = st.one_of(st.none(), st.just({"q": [0.0], "v": [0.0]}), st.just({"q": [1.0], "v": [0.0]}),
                     st.fixed_dictionaries({"q": st.lists(numbers, min_size=0, max_size=2)}),
                     st.dictionaries(st.sampled_from(["q", "v", "p", "zz"]), st.lists(numbers, max_size=2),
                                     max_size=2), junk)
bounds = st.one_of(st.none(), st.just({_u: (-5.0, 5.0)}),
                   st.dictionaries(st.sampled_from([_u, _xq[0], stray, "F"]), st.tuples(numbers, numbers),
                                   max_size=2), junk)
DOCUMENTED_OCP = (derive.ModelError, ValueError, TypeError, solvers.OptimizationError)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(running=costs, terminal=costs, N=st.one_of(st.integers(1, 8), st.integers(1, 8), st.integers(1, 8), numbers),
       T=st.one_of(st.floats(0.5, 3.0), st.floats(0.5, 3.0), st.floats(0.5, 3.0), numbers),
       initial=st.one_of(st.just({"q": [0.0], "v": [0.0]}), boundary),
       final=st.one_of(st.just({"q": [1.0], "v": [0.0]}), boundary), bnds=bounds)
def test_trajectory_problem_accepts_or_raises_a_documented_error(running, terminal, N, T, initial, final, bnds):
    try:
        ocp = solvers.TrajectoryProblem(_PUSHED, N=N, T=T, running_cost=running, terminal_cost=terminal,
                                        initial=initial, final=final, bounds=bnds)
    except DOCUMENTED_OCP as e:
        event(f"refused: {type(e).__name__}: {str(e)[:40]}")
        return
    if ocp.N > 12:          # keep each accepted example cheap
        event("accepted, not solved (large N)")
        return
    try:
        sol = ocp.solve({"m": 1.0})
    except DOCUMENTED_OCP as e:
        event(f"solve refused: {type(e).__name__}")
        return
    event("solved")
    assert np.isfinite(sol.cost)
    for name in ("q", "p", "u"):
        assert np.all(np.isfinite(sol[name])), name
