"""Batches in compiled code, sweeps and save/load, in this process.

The cluster engine and pickling into other processes are in tests/test_scale_cluster.py.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dmech import derive
from dmech import solvers

H, STEPS = 0.02, 120


@pytest.fixture(scope="module")
def dp():
    ex = derive.models.double_pendulum()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


@pytest.fixture(scope="module")
def sims(dp):
    """max_iter=6 makes fast starts fail at a known step, slow ones succeed."""
    _, eqs = dp
    return {b: solvers.compile(eqs, backend=b, max_iter=6) for b in ("c", "vm")}


def _g(ex):
    return next(s for s in ex.params if str(s) == "g")


@pytest.mark.parametrize("backend", ["c", "vm"])
def test_batch_equals_one_by_one_runs(dp, sims, backend):
    """Stacked q0, shared v0, one g per member: each member is the single run with its data."""
    ex, _ = dp
    sim = sims[backend]
    q0 = np.array([[1.0, 0.5], [0.2, -0.3], [-0.7, 0.1], [0.4, 0.4], [1.2, -0.2]])
    gs = np.array([9.81, 3.7, 9.81, 24.8, 1.6])
    batch = sim.run_batch(q0=q0, v0=[0.0, 0.0], h=H, steps=STEPS, params={**ex.params, _g(ex): gs})
    assert isinstance(batch, solvers.BatchTrajectory) and len(batch) == 5 and batch.ok.all()
    assert batch["q"].shape == (5, STEPS + 1, 2) and batch.residual.shape == (5, STEPS)
    for b in range(5):
        one = sim.run(q0=q0[b], v0=[0, 0], h=H, steps=STEPS, params={**ex.params, _g(ex): gs[b]})
        for name in ("q", "p", "q_next"):
            # C: the very same compiled code per member; VM: CasADi's map of the same Function
            assert np.abs(batch[name][b] - one[name]).max() <= (0.0 if backend == "c" else 1e-13), name
        assert np.abs(batch.invariants["energy"][b] - one.invariants["energy"]).max() <= 1e-13
        assert batch.params["g"][b] == gs[b]
    assert np.abs(batch["q"][0, -1] - batch["q"][1, -1]).max() > 1e-2  # members really differ


@pytest.mark.parametrize("backend", ["c", "vm"])
def test_failing_member_is_isolated(dp, sims, backend):
    """A member whose Newton fails stops at that step (NaN after); the others run to the end and
    equal their single runs; the failing ones match the single run's SolverError."""
    ex, _ = dp
    sim = sims[backend]
    v0 = np.array([[0.0, 0.0], [4.0, -4.0], [30.0, -30.0], [50.0, -50.0], [0.0, 0.0]])
    batch = sim.run_batch(q0=[1.0, 0.5], v0=v0, h=H, steps=STEPS, params=ex.params)
    assert (~batch.ok).sum() >= 2 and batch.ok[0] and batch.ok[4]
    for b in range(5):
        try:
            one = sim.run(q0=[1.0, 0.5], v0=v0[b], h=H, steps=STEPS, params=ex.params)
            assert batch.failed_step[b] == -1 and batch.error[b] == ""
            assert np.abs(batch["q"][b] - one["q"]).max() <= (0.0 if backend == "c" else 1e-13)
        except solvers.SolverError as e:
            k = e.step
            assert batch.failed_step[b] == k and f"step {k}" in batch.error[b]
            assert np.abs(batch["q"][b, :k + 2] - e.trajectory["q"]).max() <= (0.0 if backend == "c" else 1e-13)
            assert np.isnan(batch["q"][b, k + 2:]).all() and np.isnan(batch.residual[b, k + 1:]).all()
            assert np.isnan(batch.invariants["energy"][b, k:]).all()  # none at or after the failed step
            assert batch.member(b).steps == k + 1
    assert np.isfinite(batch.max_residual) and batch.max_residual <= sim.tol


def test_threads_split_changes_nothing_and_inputs_broadcast():
    """Members split over 1 or 3 threads give identical results; per-member inputs (B, N, n_u)."""
    ex = derive.models.cart_pole()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    B, N = 37, 40
    rng = np.random.default_rng(1)
    u = rng.normal(size=(B, N, 1))
    kw = dict(q0=rng.uniform(-0.5, 0.5, (B, 2)), v0=[0.0, 0.0], h=0.05, steps=N, params=ex.params, u=u)
    one, three = sim.run_batch(**kw, threads=1), sim.run_batch(**kw, threads=3)
    assert np.array_equal(one["q"], three["q"]) and one.ok.all()
    for b in (0, 17, 36):
        single = sim.run(q0=kw["q0"][b], v0=[0, 0], h=0.05, steps=N, params=ex.params, u=u[b])
        assert np.array_equal(single["q"], one["q"][b])
    shared = sim.run_batch(**(kw | {"u": u[5]}))  # one input sequence for every member
    assert np.array_equal(shared["q"][5], one["q"][5]) and not np.array_equal(shared["q"][6], one["q"][6])


def test_batch_input_errors(dp, sims):
    ex, _ = dp
    sim = sims["c"]
    with pytest.raises(ValueError, match="different numbers of members"):
        sim.run_batch(q0=np.zeros((3, 2)), v0=np.zeros((2, 2)), h=H, steps=5, params=ex.params)
    with pytest.raises(ValueError, match=r"initial data q0 has shape \(3, 3\)"):
        sim.run_batch(q0=np.zeros((3, 3)), v0=[0, 0], h=H, steps=5, params=ex.params)
    with pytest.raises(ValueError, match=r"not finite in members \[1\]"):
        sim.run_batch(q0=[[0, 0], [np.nan, 0]], v0=[0, 0], h=H, steps=5, params=ex.params)
    with pytest.raises(ValueError, match=r"non-finite values for parameters \['g'\]"):
        sim.run_batch(q0=[0, 0], v0=[0, 0], h=H, steps=5, params={**ex.params, _g(ex): [9.81, np.inf]})
    with pytest.raises(derive.ModelError, match="missing values"):
        sim.run_batch(q0=[0, 0], v0=[0, 0], h=H, steps=5, params={})
    with pytest.raises(ValueError, match="threads"):
        sim.run_batch(q0=[0, 0], v0=[0, 0], h=H, steps=5, params=ex.params, threads=0)


def _same(a, b):
    assert type(a) is type(b)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.residual, b.residual, equal_nan=True)
    for part in ("states", "unknowns", "inputs", "invariants", "extra", "params"):
        A, B = getattr(a, part), getattr(b, part)
        assert list(A) == list(B), part
        for k in A:
            assert np.asarray(A[k]).dtype == np.asarray(B[k]).dtype, (part, k)
            assert np.array_equal(A[k], B[k], equal_nan=True), (part, k)
    assert (a.h, a.tol, a.backend, a.wall_time) == (b.h, b.tol, b.backend, b.wall_time)
    if isinstance(a, solvers.BatchTrajectory):
        assert np.array_equal(a.failed_step, b.failed_step) and list(a.error) == list(b.error)
        assert a.labels == b.labels


def test_trajectories_round_trip_exactly(dp, sims, tmp_path):
    """Single and batched trajectories (with a failed member's NaN rows) through xarray, netCDF
    and npz come back identical, dtypes included."""
    ex, _ = dp
    sim = sims["c"]
    single = sim.run(q0=[1.0, 0.5], v0=[0, 0], h=H, steps=STEPS, params=ex.params)
    batch = sim.run_batch(q0=[1.0, 0.5], v0=[[0, 0], [10, -10]], h=H, steps=STEPS, params=ex.params)
    assert not batch.ok.all()
    for i, tr in enumerate((single, batch)):
        ds = tr.to_xarray()
        _same(tr, solvers.Trajectory.from_xarray(ds))
        ds.to_netcdf(tmp_path / f"t{i}.nc", engine="h5netcdf")
        _same(tr, solvers.Trajectory.from_xarray(xr.load_dataset(tmp_path / f"t{i}.nc", engine="h5netcdf")))
        tr.to_npz(tmp_path / f"t{i}.npz")
        _same(tr, solvers.Trajectory.from_npz(tmp_path / f"t{i}.npz"))
    assert list(batch.to_xarray()["q"].coords["q_dim"].values) == ["theta1", "theta2"]


def test_sweep_grid_equals_batches_and_saves_exactly(dp, sims, tmp_path):
    """A grid over a parameter and one component of q0: the Dataset's coordinates are the swept
    values, each cell equals the run with that point's data, and it reloads identically."""
    ex, _ = dp
    sim = sims["c"]
    grid = {"q0[0]": np.linspace(-1.0, 1.0, 5), "g": [9.81, 3.7]}
    ds = solvers.sweep(sim, grid, q0=[0.0, 0.5], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params, chunk_size=3)
    assert ds["q"].dims == ("q0[0]", "g", "time", "q_dim") and (ds.failed_step == -1).all()
    for q00 in (-1.0, 0.5):
        one = sim.run(q0=[q00, 0.5], v0=[0, 0], h=H, steps=STEPS, params={**ex.params, _g(ex): 3.7})
        assert np.array_equal(ds["q"].sel({"q0[0]": q00, "g": 3.7}).values, one["q"])
        assert np.array_equal(ds["energy"].sel({"q0[0]": q00, "g": 3.7}).values, one.invariants["energy"])
    ds.to_netcdf(tmp_path / "sweep.nc", engine="h5netcdf")
    assert xr.load_dataset(tmp_path / "sweep.nc", engine="h5netcdf").identical(ds)
    pytest.importorskip("zarr")   # in the scale extra
    ds.to_zarr(tmp_path / "sweep.zarr", zarr_format=2)   # v2: its string dtype is specified (v3 warns)
    back = xr.open_zarr(tmp_path / "sweep.zarr").load()
    assert back.identical(ds), "a sweep dataset reloads from zarr exactly (values, dtypes, coordinates)"


def test_sweep_records_failures_instead_of_raising(dp, sims):
    """A Newton failure, an off-constraint start and an exception in a callable are recorded per
    member with their message; the rest of the sweep completes."""
    ex, _ = dp
    energy = lambda tr: {"drift": np.abs(tr.invariants["energy"] - tr.invariants["energy"][:, :1]).max(axis=1)}
    ds = solvers.sweep(sims["c"], points={"v0": [[0, 0], [10, -10], [1, 1]]}, q0=[1.0, 0.5], h=H, steps=STEPS,
                       params=ex.params, reduce=energy)
    assert list(ds.failed_step.values[[0, 2]]) == [-1, -1] and ds.failed_step.values[1] >= 0
    assert "Newton failed at step" in str(ds.error.values[1]) and ds.drift.values[0] < 1e-2

    sph = derive.models.spherical_pendulum()
    s = solvers.compile(derive.euler_lagrange(sph.model, "midpoint"), backend="vm")
    ds = solvers.sweep(s, points={"q0": [[0.0, 0.0, -1.0], [0.0, 0.3, -1.0]]}, v0=[0.1, 0, 0], h=0.01, steps=20,
                       params=sph.params)
    assert ds.failed_step.values[0] == -1 and np.isfinite(ds["q"].values[0]).all()
    assert "violate" in str(ds.error.values[1]) and np.isnan(ds["q"].values[1]).all()

    def f(a, b):
        if a == 2:
            raise ZeroDivisionError("a = 2 is not allowed")
        return {"x": a * b, "y": np.arange(3) * a}

    ds = solvers.sweep(f, {"a": [0, 1, 2, 3]}, b=2.0)
    assert list(ds.x.values[[0, 1, 3]]) == [0.0, 2.0, 6.0] and np.isnan(ds.x.values[2])
    assert ds.error.values[2] == "ZeroDivisionError: a = 2 is not allowed" and ds.y.shape == (4, 3)
    with pytest.raises(ValueError, match="not a parameter or initial data"):
        solvers.sweep(sims["c"], {"gravity": [1.0]}, q0=[0, 0], v0=[0, 0], h=H, steps=5, params=ex.params)
    # values of the wrong type are the whole sweep's error, before any work (they were recorded
    # per member as "could not convert string to float", and booleans ran as 1.0 and 0.0)
    kw = dict(q0=[0, 0], v0=[0, 0], h=H, steps=5, params=ex.params)
    with pytest.raises(ValueError, match="swept 'g' takes real numbers, got strings"):
        solvers.sweep(sims["c"], {"g": ["9.81", "1.6"]}, **kw)
    with pytest.raises(ValueError, match="swept 'q0\\[0\\]' takes real numbers, got booleans"):
        solvers.sweep(sims["c"], {"q0[0]": [True, False]}, **kw)
    with pytest.raises(ValueError, match="chunk_size must be a positive integer, got True"):
        solvers.sweep(sims["c"], {"g": [9.81, 1.6]}, chunk_size=True, **kw)


def _point_work(a, b):
    """A picklable sweep target (module level): what it computed, and in which process."""
    import os

    return {"x": a * b, "pid": os.getpid()}


@pytest.mark.slow
def test_embedded_sweep_of_a_callable_runs_on_worker_processes():
    """The embedded engine sends a picklable callable's tasks to spawned processes:
    the numbers equal an in-process run (workers=1), computed in the worker processes."""
    import os

    grid = {"a": np.arange(8.0)}
    serial = solvers.sweep(_point_work, grid, b=3.0, workers=1)
    assert set(serial.pid.values.tolist()) == {os.getpid()}
    parallel = solvers.sweep(_point_work, grid, b=3.0, workers=2, chunk_size=2)
    assert np.array_equal(parallel.x.values, serial.x.values) and (parallel.failed_step == -1).all()
    pids = set(parallel.pid.values.tolist())
    assert os.getpid() not in pids and 1 <= len(pids) <= 2, pids   # which worker takes a task is the pool's choice


@pytest.mark.slow
def test_sweep_of_trajectory_problem_with_continuation():
    """Cart-pole swing-up over the pole mass: continuation along it gives the same optima as cold
    starts, with fewer Ipopt iterations in total."""
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    ocp = solvers.TrajectoryProblem(eqs, N=30, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [1.0, np.pi], "v": [0, 0]}, bounds={u: (-30, 30)})
    grid = {"m2": [0.3, 0.32, 0.34, 0.36]}
    cold = solvers.sweep(ocp, grid, params=ex.params)
    warm = solvers.sweep(ocp, grid, params=ex.params, continuation="m2")
    assert (cold.success == 1).all() and (warm.success == 1).all()
    assert np.abs(cold.cost - warm.cost).max() <= 1e-6 * np.abs(cold.cost).max()
    assert int(warm.iterations.sum()) < int(cold.iterations.sum())
    assert warm["q"].dims == ("m2", "time", "q_dim")


def test_batch_of_a_non_autonomous_model_starts_every_clock_at_t0():
    """Driven pendulum: a batch started at t0 equals the single runs started at t0 (and differs
    from a start at 0: the time really enters the steps)."""
    ex = derive.models.driven_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    kw = dict(h=0.02, steps=50, params=ex.params)
    q0 = np.array([[0.4], [-0.3], [1.0]])
    late = sim.run_batch(q0=q0, v0=[0.2], t0=0.5, **kw)
    assert np.array_equal(late.t, 0.5 + 0.02 * np.arange(51)) and late.ok.all()
    for b in range(3):
        assert np.array_equal(late["q"][b], sim.run(q0=q0[b], v0=[0.2], t0=0.5, **kw)["q"])
    early = sim.run_batch(q0=q0, v0=[0.2], **kw)
    assert np.abs(early["q"][:, -1] - late["q"][:, -1]).max() > 1e-3


def test_short_run_is_lazy_yet_identical_and_verbose_runs_match(dp, sims, capsys):
    """A short C run (one call of <name>_simulate_packed, fields made on first access) equals the
    chunked path that verbose=True takes, bit for bit; it pickles as a plain Trajectory; and
    verbose=True shows progress for run and run_batch."""
    import pickle

    ex, _ = dp
    sim = sims["c"]
    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params)
    fast = sim.run(**kw)
    assert type(fast) is solvers.Trajectory and "_raw" in vars(fast)   # not materialised yet
    back = pickle.loads(pickle.dumps(fast))
    shown = sim.run(**kw, verbose=True)
    for tr in (back, shown):
        for name in ("q", "p", "q_next"):
            assert np.array_equal(tr[name], fast[name])
        assert np.array_equal(tr.residual, fast.residual) and np.array_equal(tr.t, fast.t)
        assert np.array_equal(tr.invariants["energy"], fast.invariants["energy"])
        assert np.array_equal(tr.extra["newton_iterations"], fast.extra["newton_iterations"])
        assert tr.params == fast.params
    sim.run_batch(q0=[[1.0, 0.5], [0.2, 0.1]], v0=[0, 0], h=H, steps=STEPS, params=ex.params, verbose=True)
    err = capsys.readouterr().err
    assert f"{STEPS}/{STEPS}" in err and "2/2" in err, err


def test_initial_states_are_computed_in_c_for_runs_and_batches(dp, sims, monkeypatch):
    """A short run and a batch from initial data compute the initial state inside the compiled
    entry points (no call of the CasADi init Function from Python), with the same
    numbers and the same refusals as before."""
    import copy

    ex, _ = dp
    sim = copy.copy(sims["c"])   # a copy (its library re-opened): patching it leaves the fixture alone

    def refuse(*a, **k):
        raise AssertionError("the initial state was computed in Python")

    monkeypatch.setattr(sim, "init", refuse)
    monkeypatch.setattr(sim.kernel, "init_values", refuse)
    one = sim.run(q0=[1.0, 0.5], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params)
    batch = sim.run_batch(q0=[[1.0, 0.5], [0.3, -0.2]], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params)
    assert np.array_equal(batch["q"][0], one["q"]) and np.array_equal(batch["p"][0], one["p"])
    with pytest.raises(ValueError, match=r"initial data v0 is not finite"):
        sim.run(q0=[1.0, 0.5], v0=[np.nan, 0.0], h=H, steps=STEPS, params=ex.params)
    sph = derive.models.spherical_pendulum()
    s = solvers.compile(derive.euler_lagrange(sph.model, "midpoint"))
    on, off = [0.0, 0.0, -1.0], [0.0, 0.3, -1.0]
    with pytest.raises(ValueError, match=r"initial data violate the .* in members \[1\]"):
        s.run_batch(q0=[on, off], v0=[0.1, 0, 0], h=0.01, steps=5, params=sph.params)
    with pytest.raises(ValueError, match=r"initial data violate the"):
        s.run(q0=off, v0=[0.1, 0, 0], h=0.01, steps=5, params=sph.params)
    ok = s.run_batch(q0=[on, off], v0=[0.1, 0, 0], h=0.01, steps=5, params=sph.params, check_initial=False)
    assert ok.ok.all() and np.array_equal(ok["q"][0], s.run(q0=on, v0=[0.1, 0, 0], h=0.01, steps=5, params=sph.params)["q"])


def test_batch_round_off_warning_once_per_simulator(dp):
    """tol below round-off: a batch warns once per simulator, like run()."""
    import warnings

    ex, eqs = dp
    sim = solvers.compile(eqs, tol=1e-17, rtol=0)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        for _ in range(3):
            sim.run_batch(q0=[[1.0, 0.5], [0.3, 0.1]], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params)
    assert len([x for x in w if issubclass(x.category, solvers.AccuracyWarning)]) == 1


@pytest.mark.slow
def test_sweep_from_an_unguarded_script_says_why_its_workers_died(tmp_path):
    """A script that calls sweep() at its top level, without `if __name__ == '__main__':`: the
    spawned workers re-run it and die; the sweep records why in `error`, with the fix, and warns."""
    import subprocess
    import sys
    import textwrap

    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        import sys, warnings
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
        from dmech import solvers

        def work(a):
            return a * 2.0

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ds = solvers.sweep(work, {{"a": [1.0, 2.0, 3.0]}}, workers=2, chunk_size=1)
        print("ERROR:", ds.error.values[0])
        print("WARNED:", any("__main__" in str(w.message) for w in caught))
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert "ERROR: task failed: BrokenProcessPool" in out.stdout and "if __name__ == '__main__':" in out.stdout
    assert "WARNED: True" in out.stdout
