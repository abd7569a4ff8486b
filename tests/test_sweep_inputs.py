"""Sweep and batch inputs that used to give silent wrong answers or confusing refusals:
ragged or inconsistent results (A2), two grid names for one quantity (A3), and g0 given as its
(3, 3) matrix in run_batch and sweep (C). Embedded engine only; small work."""
from __future__ import annotations

import numpy as np
import pytest

from dmech import derive
from dmech import solvers


@pytest.fixture(scope="module")
def pendulum():
    ex = derive.models.pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    g = next(s for s in ex.params if str(s) == "g")
    kw = dict(q0=[1.0], v0=[0.0], h=0.01, steps=20, params=ex.params)
    return sim, g, kw


@pytest.fixture(scope="module")
def body():
    ex = derive.models.free_rigid_body()
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(derive.SO3()), "trapezoid"))
    return sim, ex.params


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -- A2: results that do not stack -----------------------------------------------------------------

@pytest.mark.parametrize("chunk_size", [1, 2, None])
def test_ragged_callable_result_marks_the_odd_members_and_keeps_the_others(chunk_size):
    """A member whose array has another shape than the first member's was NaN with error ''."""
    def ramp(a):
        return {"v": np.arange(1.0, a + 1), "s": float(a)}

    ds = solvers.sweep(ramp, {"a": [1, 2, 1, 3]}, workers=1, chunk_size=chunk_size)
    np.testing.assert_array_equal(ds.v.values[[0, 2], 0], [1.0, 1.0])
    assert np.isnan(ds.v.values[[1, 3]]).all()
    np.testing.assert_array_equal(ds.s.values, [1.0, 2.0, 1.0, 3.0])   # the other key is kept for every member
    assert list(ds.error.values[[0, 2]]) == ["", ""]
    assert ds.error.values[1] == "inconsistent result: 'v' has shape (2,), but the point a=1 returned shape (1,)"
    assert "'v' has shape (3,)" in ds.error.values[3]


def test_callable_returning_different_keys_keeps_every_key_and_says_which_is_missing():
    """Keys the first member lacked were dropped, and nothing said so."""
    def either(a):
        return {"x": 1.0} if a == 1 else {"y": 2.0}

    ds = solvers.sweep(either, {"a": [1, 2]}, workers=1, chunk_size=1)
    assert set(ds.data_vars) >= {"x", "y"}
    assert ds.x.values[0] == 1.0 and ds.y.values[1] == 2.0
    assert ds.error.values[0] == "inconsistent result: no 'y', which the point a=2 returned"
    assert ds.error.values[1] == "inconsistent result: no 'x', which the point a=1 returned"


def test_reduce_whose_shape_depends_on_the_chunk_is_reported(pendulum):
    """A task whose reduced array had another shape was replaced by NaN as a whole, error ''."""
    sim, _, kw = pendulum
    ds = solvers.sweep(sim, {"g": [9.0, 9.5, 10.0]}, reduce=lambda b: {"m": np.zeros((len(b), len(b)))},
                       chunk_size=2, **kw)
    assert list(ds.error.values[:2]) == ["", ""] and (ds.m.values[:2] == 0).all()
    assert ds.error.values[2] == "inconsistent result: 'm' has shape (1,), but the point g=9.0 returned shape (2,)"


# -- A3: two names for one quantity ----------------------------------------------------------------

def test_parameter_given_by_name_and_as_symbol_is_refused(pendulum):
    sim, g, kw = pendulum
    red = lambda b: {"qN": b["q"][:, -1, 0]}   # noqa: E731
    with pytest.raises(ValueError, match=r"grid: 'g' \(str\) and g \(Symbol\) are both 'g'"):
        solvers.sweep(sim, {"g": [1.0, 2.0], g: [3.0, 4.0]}, reduce=red, **kw)
    with pytest.raises(ValueError, match=r"points: 'g' \(str\) and g \(Symbol\) are both 'g'"):
        solvers.sweep(sim, points={"g": [1.0, 2.0], g: [3.0, 4.0]}, reduce=red, **kw)
    with pytest.raises(ValueError, match=r"params: g \(Symbol\) and 'g' \(str\) are both 'g'"):
        solvers.sweep(sim, {"q0[0]": [0.1, 0.2]}, reduce=red, **(kw | {"params": {**kw["params"], "g": 1.0}}))


def test_initial_data_and_one_of_its_components_are_refused(pendulum):
    sim, _, kw = pendulum
    red = lambda b: {"qN": b["q"][:, -1, 0]}   # noqa: E731
    with pytest.raises(ValueError, match=r"swept 'q0\[0\]' and 'q0' both set 'q0'"):
        solvers.sweep(sim, {"q0[0]": [0.5, 1.0], "q0": [0.2, 0.3]}, reduce=red, **kw)
    with pytest.raises(ValueError, match=r"swept 'q0\[0\]' and 'q0\[00\]' both set 'q0\[0\]'"):
        solvers.sweep(sim, {"q0[0]": [0.5, 1.0], "q0[00]": [0.2, 0.3]}, reduce=red, **kw)


# -- C: g0 as a 3 x 3 matrix -----------------------------------------------------------------------

def test_run_batch_reads_g0_as_run_does(body):
    sim, P = body
    omega = [[0.1, 1.0, 0.1], [0.1, 2.0, 0.1]]
    kw = dict(omega0=omega, h=0.01, steps=10, params=P)
    flat = sim.run_batch(g0=_rz(0.3).ravel(), **kw)
    shared = sim.run_batch(g0=_rz(0.3), **kw)               # one (3, 3) matrix for every member
    np.testing.assert_array_equal(shared["g"], flat["g"])
    each = sim.run_batch(g0=np.stack([_rz(0.3), _rz(-0.5)]), **kw)    # (B, 3, 3)
    np.testing.assert_array_equal(each["g"][1], sim.run(g0=_rz(-0.5), omega0=omega[1], h=0.01, steps=10,
                                                         params=P)["g"])
    np.testing.assert_array_equal(each["g"], sim.run_batch(g0=np.stack([_rz(0.3), _rz(-0.5)]).reshape(2, 9),
                                                           **kw)["g"])
    state = sim.run_batch(state0={"g": _rz(0.3), "mu": [0.1, 1.0, 0.1]}, h=0.01, steps=3, params=P)
    assert state.ok.all() and np.array_equal(state["g"][0, 0], _rz(0.3).ravel())
    with pytest.raises(ValueError, match=r"g0 has shape \(2, 3, 2\)"):
        sim.run_batch(g0=np.zeros((2, 3, 2)), **kw)


def test_sweep_takes_g0_as_a_matrix_and_checks_fixed_data_first(body):
    sim, P = body
    kw = dict(omega0=[0.1, 1.0, 0.1], h=0.01, steps=20, params=P)
    red = lambda b: {"gN": b["g"][:, -1, :]}   # noqa: E731
    ds = solvers.sweep(sim, {"omega0[1]": [1.0, 2.0]}, g0=_rz(0.3), reduce=red, **kw)
    assert list(ds.error.values) == ["", ""]
    np.testing.assert_array_equal(ds.gN.values[1], sim.run(g0=_rz(0.3), **(kw | {"omega0": [0.1, 2.0, 0.1]}))["g"][-1])
    starts = np.stack([_rz(0.3), _rz(-1.0)])
    pts = solvers.sweep(sim, points={"g0": starts}, reduce=red, **kw)   # one (3, 3) matrix per point
    np.testing.assert_array_equal(pts.gN.values[1], sim.run(g0=_rz(-1.0), **kw)["g"][-1])
    # a component of a fixed (3, 3) g0 (off the group: not checked here)
    comp = solvers.sweep(sim, {"g0[4]": [1.0, 1.5]}, g0=_rz(0.0), reduce=red, check_initial=False, **kw)
    g0 = np.eye(3)
    g0[1, 1] = 1.5
    np.testing.assert_array_equal(comp.gN.values[1], sim.run(g0=g0, check_initial=False, **kw)["g"][-1])
    with pytest.raises(ValueError, match=r"sweep: g0= has shape \(2, 3, 3\); give one member's g0"):
        solvers.sweep(sim, {"omega0[1]": [1.0, 2.0]}, g0=starts, reduce=red, **kw)


def test_two_components_of_one_block_swept_together():
    """A grid over q0[0] and q0[1] with a fixed q0 (the parameter_sweeps notebook): the second
    component must fill the rows the first made, not tile them again."""
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    grid = {"q0[0]": [0.1, 0.2, 0.3], "q0[1]": [-0.1, 0.4]}
    ds = solvers.sweep(sim, grid, q0=[0.0, 0.0], v0=[0.0, 0.0], h=0.01, steps=5, params=ex.params)
    assert (ds["error"] == "").all()
    one = sim.run(q0=[0.3, 0.4], v0=[0.0, 0.0], h=0.01, steps=5, params=ex.params)
    np.testing.assert_array_equal(ds["q"].sel({"q0[0]": 0.3, "q0[1]": 0.4}).values, one["q"])
