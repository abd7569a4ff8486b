"""Sweeps on a real dask.distributed LocalCluster (2 worker processes) and simulators pickled
into fresh processes. One cluster for the module; small work."""
from __future__ import annotations

import numpy as np
import pytest

from dmech import derive
from dmech import solvers

distributed = pytest.importorskip("distributed")



@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def dp():
    ex = derive.models.double_pendulum()
    return ex, derive.euler_lagrange(ex.model, "midpoint")


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["c", "vm"])
def test_cluster_sweep_equals_embedded(client, dp, backend):
    """The same grid on two worker processes and in this process: identical Datasets, including a
    member whose Newton failed (recorded, not raised)."""
    ex, eqs = dp
    sim = solvers.compile(eqs, backend=backend, max_iter=6)
    kw = dict(grid={"q0[0]": np.linspace(-1.0, 1.0, 4), "v0[1]": [0.0, -50.0]}, q0=[0.0, 0.5], v0=[0.0, 0.0],
              h=0.02, steps=60, params=ex.params, chunk_size=3)
    here = solvers.sweep(sim, **kw)
    there = solvers.sweep(sim, client=client, **kw)
    assert (here.failed_step >= 0).any() and (here.failed_step == -1).any()
    assert there.identical(here)
    assert len(client.scheduler_info()["workers"]) == 2


@pytest.mark.slow
def test_compiled_simulator_pickles_into_a_spawned_process(client, dp):
    """The cluster's workers are fresh processes started with 'spawn': a compiled Simulator sent
    there (re-opened by its library's content hash) runs to the same bits as here."""
    import dask

    assert dask.config.get("distributed.worker.multiprocessing-method") == "spawn"
    ex, eqs = dp
    sim = solvers.compile(eqs)
    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.0], h=0.01, steps=200, params=ex.params)

    def remote(s):
        import os
        return os.getpid(), s.run(**kw)["q"]

    pid, q = client.submit(remote, sim, pure=False).result()
    assert pid != __import__("os").getpid()
    assert np.array_equal(q, sim.run(**kw)["q"])


@pytest.mark.slow
def test_cluster_sweep_of_a_trajectory_problem(client):
    """A TrajectoryProblem pickles (its recipe, rebuilt on the worker): the same optima on the
    cluster as in this process, with continuation too; only the solve times differ."""
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    ocp = solvers.TrajectoryProblem(eqs, N=20, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [1.0, np.pi], "v": [0, 0]}, bounds={u: (-30, 30)})
    grid = {"m2": [0.3, 0.33, 0.36]}
    here = solvers.sweep(ocp, grid, params=ex.params)
    there = solvers.sweep(ocp, grid, params=ex.params, client=client)
    assert there.drop_vars("solve_time").identical(here.drop_vars("solve_time"))
    # continuation may reach another local optimum than the cold solves (here at m2 = 0.36, N = 20:
    # 67.946 from 0.33 against 68.095 cold); the cluster's chain is the embedded chain
    chained = solvers.sweep(ocp, grid, params=ex.params, client=client, continuation="m2")
    local = solvers.sweep(ocp, grid, params=ex.params, continuation="m2")
    assert (chained.success == 1).all()
    assert chained.drop_vars("solve_time").identical(local.drop_vars("solve_time"))
