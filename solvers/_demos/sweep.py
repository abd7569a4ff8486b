"""Demo section: a stability map of the double pendulum, swept on a local Dask cluster."""
from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np

from dmech import derive
from dmech import solvers

TITLE = "Sweeps at scale: double-pendulum energy-error map on a 2-worker Dask LocalCluster"
ORDER = 90

N_GRID, STEPS, H = 24, 2000, 0.01


def summary(batch) -> dict:
    """Kept per trajectory (computed on the workers): the largest energy error |E_k - E_0| and the
    largest |theta2|, a flip of the outer arm marking the chaotic region."""
    E = batch.invariants["energy"]
    return {"energy_error": np.nanmax(np.abs(E - E[:, :1]), axis=1),
            "max_theta2": np.nanmax(np.abs(batch["q"][:, :, 1]), axis=1)}


async def _stop_workers(cluster, timeout: float) -> None:
    """Stop every worker of ``cluster`` and wait up to ``timeout`` s for each process to exit.

    The cluster's own close gives a worker process 4 s (0.8 x the nanny's default 5 s) to exit
    and then kills it with "Worker process still alive after 4.0 seconds, killing": on a loaded
    machine the exit of a process that imported sympy and CasADi can take that long. Stopped here
    first (after the client, before the scheduler) each exits on its own; the cluster's close then
    finds no worker left to kill."""
    await asyncio.gather(*(w.close(timeout=timeout) for w in list(cluster.workers.values())))


def run(outdir: Path) -> list[str]:
    import importlib.util
    import pickle

    import matplotlib.pyplot as plt

    missing = [m for m in ("xarray", "distributed", "h5netcdf") if importlib.util.find_spec(m) is None]
    if missing:
        return [f"skipped: needs {', '.join(missing)} (pip install 'dmech[scale]')"]


    ex = derive.models.double_pendulum()
    # tol 1e-11: above the residual's round-off floor for every start of the map (no warnings)
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), tol=1e-11)
    grid = {"q0[0]": np.linspace(-np.pi * 0.95, np.pi * 0.95, N_GRID), "q0[1]": np.linspace(-np.pi * 0.95, np.pi * 0.95, N_GRID)}
    kw = dict(q0=[0.0, 0.0], v0=[0.0, 0.0], h=H, steps=STEPS, params=ex.params, reduce=summary)
    lines = []
    try:
        pickle.dumps(sim)
        can_ship = True
    except Exception as e:  # noqa: BLE001 - reported in the output
        can_ship, why = False, f"{type(e).__name__}: {e}"
    t0 = time.perf_counter()
    if can_ship:
        from distributed import Client, LocalCluster

        # shut down in order: the client, then the workers (waiting for their processes to exit),
        # then the scheduler (leaving the outer block)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
            with Client(cluster) as client:
                t_up = time.perf_counter() - t0
                t0 = time.perf_counter()
                ds = solvers.sweep(sim, grid, client=client, **kw)
                wall = time.perf_counter() - t0
                where = f"LocalCluster, 2 worker processes (start-up {t_up:.1f} s)"
            cluster.sync(_stop_workers, cluster, 60)
    else:
        ds = solvers.sweep(sim, grid, **kw)
        wall = time.perf_counter() - t0
        where = f"embedded engine (this process, every core): the compiled Simulator does not pickle yet ({why})"
    n = N_GRID * N_GRID
    err = ds["energy_error"].values
    ok = ds["failed_step"].values < 0
    lines.append(f"{n} trajectories x {STEPS} steps on the {where}: {wall:.1f} s, "
                 f"{wall / (n * STEPS) * 1e6:.2f} us per step overall; {int((~ok).sum())} failed")
    lines.append(f"energy error max_k |E_k - E_0| (J): median {np.median(err[ok]):.1e}, max {err[ok].max():.1e}; "
                 f"outer arm flips in "
                 f"{int((ds['max_theta2'].values > np.pi).sum())} of {n} starts")
    path = outdir / "sweep_double_pendulum_map.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    lines.append(f"dataset: {path.name} ({path.stat().st_size / 1e3:.0f} kB)")

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    ext = [grid["q0[0]"][0], grid["q0[0]"][-1], grid["q0[1]"][0], grid["q0[1]"][-1]]
    im = ax[0].imshow(np.log10(err.T), origin="lower", extent=ext, aspect="auto", cmap="viridis")
    fig.colorbar(im, ax=ax[0], label="log10 max |E_k - E_0|")
    ax[0].set(title=f"energy error over {STEPS} steps (h = {H})", xlabel="theta1(0)", ylabel="theta2(0)")
    im = ax[1].imshow(ds["max_theta2"].values.T > np.pi, origin="lower", extent=ext, aspect="auto", cmap="gray_r")
    ax[1].set(title="outer arm flips (|theta2| > pi)", xlabel="theta1(0)", ylabel="theta2(0)")
    fig.tight_layout()
    png = outdir / "sweep_double_pendulum_map.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines.append(f"plot: {png.name}")
    return lines
