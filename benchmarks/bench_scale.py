"""Scale benchmarks: call overhead, batches on 1 and 2 cores, a sweep on a 2-worker
Dask LocalCluster against 1 worker, and how cost grows with the number of trajectories.

Everything is measured side by side in one run; `uptime` is printed before and after because the
development machine is shared (ratios measured under load understate the speed-ups: another job
on the second core takes it away from the 2-thread run). Wall time and this process's CPU time
are both reported: CPU-seconds per wall-second shows how many cores a run really had.
Run: .venv/bin/python benchmarks/bench_scale.py [--quick]
"""
from __future__ import annotations

import ctypes
import os
import platform
import subprocess
import sys
import threading
import time
import warnings

import numpy as np

from dmech import derive
from dmech import solvers

H = 0.01
QUICK = "--quick" in sys.argv


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def timed(f, *a, **kw):
    w0, c0 = time.perf_counter(), time.process_time()
    out = f(*a, **kw)
    return out, time.perf_counter() - w0, time.process_time() - c0


def starts(B, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (B, 2)), rng.uniform(-0.5, 0.5, (B, 2))


def call_overhead(sim, params):
    """A 10-step run() against the same C work called directly.

    Returns the medians (seconds) of: run(); run() plus reading one block (the Trajectory's
    arrays are views made on first access); one ctypes call of <name>_simulate_packed on a
    prepared buffer (exactly the C work of that run: initial state, 10 steps, output checks,
    plus the ctypes transit); and 10 x the per-step cost of a 10^5-step run."""
    from dmech.solvers.native._batch_driver import HEADER

    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.0], h=H, params=params)
    for _ in range(200):
        sim.run(steps=10, **kw)

    def median(f, n=2000):
        t = []
        for _ in range(n):
            t0 = time.perf_counter()
            f()
            t.append(time.perf_counter() - t0)
        return float(np.median(t))

    total = median(lambda: sim.run(steps=10, **kw))
    read = median(lambda: sim.run(steps=10, **kw)["q"])
    s = sim.functions.sizes
    n = 10
    arr = (ctypes.c_double * (sim._base + (n + 1) * s["x"] + n * sim._per_step))()
    buf = np.frombuffer(arr)
    o = HEADER + s["p"]
    buf[HEADER:o] = sim.param_vector(params)
    buf[o:o + s["d"]] = [1.0, 0.5, 0.0, 0.0]
    buf[:5] = [H, sim.tol, sim.functions.max_iter, 1e-9, 1.0]
    addr, fn = ctypes.addressof(arr), sim._packed
    assert fn(n, addr, None) == -1
    c_work = median(lambda: fn(n, addr, None))
    long = sim.run(steps=100_000, **kw)
    per_step = long.wall_time / 100_000
    return total, read, c_work, per_step


OLD_COMMIT = "af68117"   # main before the batch rework: its serial run_batch is the baseline


def old_serial(B, N, seed):
    """The pre-issue-11 reference measured, not assumed: dmech's derive/ and solvers/ at
    OLD_COMMIT (git archive) in a subprocess: the median of a 10-step run() and that commit's
    run_batch (a serial Python loop of run() calls) over B starts of N steps. None without git."""
    import json
    import tempfile
    import textwrap
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = textwrap.dedent(f"""
        import json, time, numpy as np, derive, solvers
        ex = derive.models.double_pendulum()
        sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
        rng = np.random.default_rng({seed})
        q0, v0 = rng.uniform(-1.0, 1.0, ({B}, 2)), rng.uniform(-0.5, 0.5, ({B}, 2))
        kw = dict(h={H}, params=ex.params)
        for _ in range(200):
            sim.run(q0=[1.0, 0.5], v0=[0.0, 0.0], steps=10, **kw)
        t = []
        for _ in range(2000):
            t0 = time.perf_counter(); sim.run(q0=[1.0, 0.5], v0=[0.0, 0.0], steps=10, **kw); t.append(time.perf_counter() - t0)
        w0, c0 = time.perf_counter(), time.process_time()
        sim.run_batch(q0=q0, v0=v0, steps={N}, **kw)   # at OLD_COMMIT: a Python loop of run() calls
        print(json.dumps({{"call": float(np.median(t)), "wall": time.perf_counter() - w0, "cpu": time.process_time() - c0}}))
    """)
    try:
        with tempfile.TemporaryDirectory() as d:
            tar = subprocess.run(["git", "-C", str(root), "archive", OLD_COMMIT, "derive", "solvers"],
                                 capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", d], input=tar, check=True)
            env = dict(os.environ, PYTHONPATH=d)
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                 timeout=900, cwd=d)
            if out.returncode:
                print(f"    (old-code reference failed: {out.stderr.strip().splitlines()[-1:]})")
                return None
            return json.loads(out.stdout.strip().splitlines()[-1])
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"    (old-code reference not measured: {e})")
        return None


def serial_run_batch(sim, q0, v0, steps, params):
    """A Python loop of today's run() calls, one trajectory each."""
    return [sim.run(q0=a, v0=b, h=H, steps=steps, params=params) for a, b in zip(q0, v0)]


def per_member_threads(sim, q0, v0, steps, params, threads):
    """The alternative design: Python threads, one GIL-free ctypes call of <name>_run per member."""
    p = sim.param_vector(params)
    s = sim.functions.sizes
    B = len(q0)
    x0, zg0, _ = (np.asarray(o) for o in sim.init.map(B)(np.hstack([q0, v0]).T, p, H))
    x0, zg0 = np.ascontiguousarray(x0.T), np.ascontiguousarray(zg0.T)
    X = np.empty((B, steps + 1, s["x"]))
    Z = np.empty((B, steps, s["z"]))
    R, TOL = np.empty((B, steps)), np.empty((B, steps))
    INV = np.empty((B, steps, s["inv"]))
    NIT = np.empty((B, steps), dtype=np.int64)
    f = getattr(sim.library.cdll, f"{sim.eqs.name}_run")
    f.restype = ctypes.c_longlong
    f.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p] * 4 + [ctypes.c_double, ctypes.c_double,
                                                                 ctypes.c_longlong] + [ctypes.c_void_p] * 6
    dummy = np.zeros(1)
    nxt, lock = iter(range(B)), threading.Lock()

    def work():
        while True:
            with lock:
                b = next(nxt, None)
            if b is None:
                return
            f(steps, x0[b].ctypes.data, zg0[b].ctypes.data, dummy.ctypes.data, p.ctypes.data, H, sim.tol,
              sim.functions.max_iter, X[b].ctypes.data, Z[b].ctypes.data, R[b].ctypes.data, INV[b].ctypes.data,
              NIT[b].ctypes.data, TOL[b].ctypes.data)

    pool = [threading.Thread(target=work) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return X


def energy_drift(batch):
    E = batch.invariants["energy"]
    return {"energy_drift": np.nanmax(np.abs(E - E[:, :1]), axis=1)}


def warm_memory(gib: float = 2.0) -> float:
    """Touch (and free) ``gib`` GiB once. On a freshly booted virtual machine the first touch of
    memory the guest never used is slow (measured: 1.7 s for 800 MB the first time in a process,
    0.04 s every later time, in any process), which would be charged to whichever row runs first
    (the first run_batch writes 0.8 GB of outputs); returns the seconds it took."""
    t0 = time.perf_counter()
    a = np.empty(int(gib * 2 ** 30 / 8))
    a[::512] = 1.0
    del a
    return time.perf_counter() - t0


def main() -> None:
    print(f"memory warm-up (first touch of 2 GiB on this VM): {warm_memory():.2f} s")
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    P = ex.params
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
          f"casadi {__import__('casadi').__version__}")
    print(f"before: {uptime()}")
    print("double pendulum, midpoint rule, h = 0.01, tol 1e-12\n")

    total, read, c_work, per_step = call_overhead(sim, P)
    print(f"(1) a 10-step run(): {total * 1e6:.1f} us per call (median of 2000); {read * 1e6:.1f} us with traj['q'] read")
    print(f"    the same C work called directly (one ctypes call: initial state, 10 steps, checks): {c_work * 1e6:.1f} us")
    print(f"    overhead = run() - that C call: {(total - c_work) * 1e6:.1f} us (target <= 20 us); "
          f"with the block read: {(read - c_work) * 1e6:.1f} us")
    print(f"    (10 x {per_step * 1e6:.2f} us/step of a 10^5-step run = {10 * per_step * 1e6:.1f} us: run() minus that, "
          f"i.e. counting the initial state and the ctypes call as overhead too: {(total - 10 * per_step) * 1e6:.1f} us)\n")

    B, N = (2000, 1000) if QUICK else (10_000, 1000)
    q0, v0 = starts(B)
    warnings.simplefilter("ignore", RuntimeWarning)
    sim.run_batch(q0=q0[:10], v0=v0[:10], h=H, steps=10, params=P)
    rows = []
    b1, w1, c1 = timed(sim.run_batch, q0=q0, v0=v0, h=H, steps=N, params=P, threads=1)
    rows.append(("run_batch, 1 thread", w1, c1))
    b2, w2, c2 = timed(sim.run_batch, q0=q0, v0=v0, h=H, steps=N, params=P, threads=2)
    rows.append(("run_batch, 2 threads", w2, c2))
    assert np.array_equal(b1["q"], b2["q"]) and b1.ok.all()
    del b1, b2
    Xp, wp, cp = timed(per_member_threads, sim, q0, v0, N, P, 2)
    rows.append(("per-member ctypes calls, 2 Python threads", wp, cp))
    del Xp
    nser = B if not QUICK else B // 4
    _, ws, cs = timed(serial_run_batch, sim, q0[:nser], v0[:nser], N, P)
    ws, cs = ws * B / nser, cs * B / nser
    rows.append(("serial loop of today's run()", ws, cs))
    old = old_serial(nser, N, seed=0)
    if old is not None:
        wo, co = old["wall"] * B / nser, old["cpu"] * B / nser
        rows.append((f"serial run_batch at {OLD_COMMIT} (before the batch rework)", wo, co))
    print(f"(2) {B} trajectories x {N} steps" + (f" (serial loops timed on {nser} and scaled)" if nser < B else "") + ":")
    print(f"    {'':50s} {'wall s':>8s} {'cpu s':>8s} {'cores used':>10s} {'us/traj':>8s}")
    for name, w, c in rows:
        print(f"    {name:50s} {w:8.2f} {c:8.2f} {c / w:10.2f} {w / B * 1e6:8.1f}")
    print(f"    2 threads vs 1: {w1 / w2:.2f}x (target >= 1.8)   C loop vs per-member calls (2 threads): {wp / w2:.2f}x")
    if old is not None:
        print(f"    2 threads vs the old serial run_batch: {wo / w2:.2f}x (target >= 5); vs a loop of today's run(): "
              f"{ws / w2:.2f}x; a 10-step run() at {OLD_COMMIT}: {old['call'] * 1e6:.1f} us")
        print(f"    bound: the C loop costs {c1 / B * 1e6:.0f} CPU-us per member ({c1 / (B * N) * 1e9:.0f} ns/step, 1 thread); "
              f"the old serial loop {co / B * 1e6:.0f}; so on 2 ideal cores run_batch can beat it by at most "
              f"2 x {co:.2f} / {c1:.2f} = {2 * co / c1:.2f}x (CPU-time ratio, load-robust) unless the step itself "
              "gets cheaper\n")
    else:
        print(f"    2 threads vs a loop of today's run(): {ws / w2:.2f}x\n")

    Bs, Ns = (2000, 10) if QUICK else (10_000, 10)
    qs, vs = starts(Bs, seed=2)
    short = []
    for name, f in (("run_batch, 2 threads", lambda: sim.run_batch(q0=qs, v0=vs, h=H, steps=Ns, params=P, threads=2)),
                    ("per-member ctypes calls, 2 Python threads", lambda: per_member_threads(sim, qs, vs, Ns, P, 2)),
                    ("serial loop of run()", lambda: serial_run_batch(sim, qs, vs, Ns, P))):
        _, w, c = timed(f)
        short.append((name, w, c))
    print(f"(2b) short trajectories, {Bs} x {Ns} steps (where per-member work in Python shows):")
    for name, w, c in short:
        print(f"    {name:50s} {w:8.3f} {c:8.3f} {c / w:10.2f} {w / Bs * 1e6:8.1f}")
    print(f"    C loop vs per-member calls: {short[1][1] / short[0][1]:.2f}x; vs serial run(): "
          f"{short[2][1] / short[0][1]:.2f}x\n")

    print("(3) cost vs number of trajectories (100 steps each, 2 threads):")
    print(f"    {'trajectories':>12s} {'wall s':>8s} {'us/traj':>8s} {'ns/step':>8s} {'MB out':>8s}")
    for n in ([100, 1000, 10_000] if QUICK else [100, 1000, 10_000, 100_000]):
        qa, va = starts(n, seed=1)
        b, w, _ = timed(sim.run_batch, q0=qa, v0=va, h=H, steps=100, params=P, threads=2)
        mb = sum(a.nbytes for d in (b.states, b.unknowns, b.invariants, b.extra) for a in d.values()) + b.residual.nbytes
        print(f"    {n:12d} {w:8.3f} {w / n * 1e6:8.1f} {w / (n * 100) * 1e9:8.0f} {mb / 1e6:8.1f}")
        del b
    print()
    cluster_bench(sim, P, q0, v0, N)
    print(f"after: {uptime()}")


def cluster_bench(sim, P, q0, v0, N):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        print("(4) not measured: dask.distributed is not installed (pip install 'dmech[scale]')")
        return
    import pickle

    try:
        pickle.loads(pickle.dumps(sim))
    except Exception as e:  # noqa: BLE001
        print(f"(4) not measured: a compiled Simulator does not pickle here ({type(e).__name__}: {e})")
        return
    B = len(q0) // (2 if not QUICK else 1)
    grid = {"q0": q0[:B], "v0": v0[:B]}
    times, cpu = {}, {}
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cl, \
                Client(cl) as client:
            solvers.sweep(sim, points={k: v[:8] for k, v in grid.items()}, client=client, h=H, steps=10,
                          params=P, reduce=energy_drift)  # warm: workers import dmech, open the library
            before = client.run(time.process_time)
            _, w, _ = timed(solvers.sweep, sim, points=grid, client=client, h=H, steps=N, params=P,
                            reduce=energy_drift, chunk_size=B // 16)
            after = client.run(time.process_time)
            times[workers] = w
            cpu[workers] = sum(after[k] - before[k] for k in after)
            pids = client.run(os.getpid)
            threads = [v["nthreads"] for v in client.scheduler_info()["workers"].values()]
            assert len(set(pids.values())) == workers and os.getpid() not in pids.values() and threads == [1] * workers
            if workers == 2:
                n = 200
                t0 = time.perf_counter()
                client.gather(client.map(lambda i: i, range(n), pure=False))
                per_task = (time.perf_counter() - t0) / n
                t0 = time.perf_counter()
                solvers.sweep(sim, points={k: v[:64] for k, v in grid.items()}, client=client, h=H, steps=1,
                              params=P, reduce=energy_drift, chunk_size=1)
                per_chunk = (time.perf_counter() - t0) / 64
    print(f"(4) sweep of {B} trajectories x {N} steps (energy drift kept), 16 tasks of {B // 16} members, "
          "LocalCluster of worker processes with 1 thread each:")
    print(f"    1 worker {times[1]:.2f} s ({times[1] / 16:.3f} s per task), 2 workers {times[2]:.2f} s: "
          f"{times[1] / times[2]:.2f}x (target >= 1.6)")
    print(f"    worker CPU: 1 worker {cpu[1]:.2f} s ({cpu[1] / times[1]:.2f} cores used), 2 workers {cpu[2]:.2f} s "
          f"({cpu[2] / times[2]:.2f} cores used); ideal 2-worker speed-up at this CPU cost: "
          f"{2 * cpu[1] / cpu[2]:.2f}x")
    print(f"    scheduling overhead: {per_task * 1e3:.2f} ms per trivial task; {per_chunk * 1e3:.2f} ms per "
          "one-member sweep task (send, run, gather)\n")


if __name__ == "__main__":
    main()
