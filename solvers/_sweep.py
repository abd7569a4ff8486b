"""``solvers.sweep``: a study over a grid or a list of parameters / initial data, gathered into an
``xarray.Dataset``, run in this process on every core or on a Dask cluster.

One data flow for every engine: the points are split into chunks; each chunk is one task that
runs the target over its members (a compiled :meth:`Simulator.run_batch` for a simulator, one
solve per point for a trajectory problem, one call per point for a callable) and returns plain
numpy arrays with a leading member axis plus each member's status and error message; the chunks
are concatenated in order and reshaped to the grid. A failing member is recorded, never raised.

An interrupt (SIGINT: Ctrl-C, a notebook's "interrupt kernel") ends the study: unfinished tasks are
cancelled, the worker processes are stopped, and :class:`SweepInterrupted` (a KeyboardInterrupt)
carries the Dataset of the members that finished. ``timeout=`` bounds each member of a problem or
callable sweep: the member runs in a worker process whose alarm signal ends it (recorded as an
error "timed out"); the caller's own signal handlers are never touched.

On Dask the target is sent to each worker once (``client.scatter(..., broadcast=True)``); a
compiled simulator pickles as its equations' content hash and re-opens the library from the
cache on the worker (see docs/scaling.md), so nothing is compiled per task.
"""
from __future__ import annotations

import math
import multiprocessing
import re
import signal
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ._batch import default_threads
from ._progress import logger, optional_import, progress_bar
from ._simulate import Simulator
from ._trajectory import Trajectory, trajectory_table
from .ocp import SolveInterrupted, TrajectoryProblem

__all__ = ["sweep", "SweepSpec", "SweepInterrupted"]

_KEY = re.compile(r"^(?P<base>[^\[\]]+)(\[(?P<idx>\d+)\])?$")


@dataclass(frozen=True)
class SweepSpec:
    """What every task needs: how to turn swept values into the target's arguments."""

    kind: str                      # 'simulator', 'problem' or 'callable'
    keys: tuple[str, ...]          # swept names, e.g. ('g', 'q0[1]')
    fixed: dict                    # the other arguments (h=, steps=, q0=, params=, ...)
    reduce: Callable | None
    continuation: bool = False     # warm-start each member from the one before (problems)
    timeout: float | None = None   # seconds per member (problems and callables, in worker processes)


class SweepInterrupted(KeyboardInterrupt):
    """A sweep ended by an interrupt (SIGINT). ``dataset`` holds every member: those that
    finished with their results, the others with the error ``"interrupted: not run"`` (or not
    finished). A ``KeyboardInterrupt``, so an interrupted study stops like any other code."""

    def __init__(self, msg: str, dataset=None):
        super().__init__(msg)
        self.dataset = dataset

    def __reduce__(self):
        return (type(self), (str(self), self.dataset))


class _MemberTimeout(BaseException):
    """Raised by the alarm in a worker process when a member runs past ``timeout`` (a
    BaseException, so a target's own ``except Exception`` does not swallow it)."""


def sweep(target, grid: Mapping | None = None, *, points: Mapping | None = None, client=None,
          chunk_size: int | None = None, reduce: Callable | None = None, continuation: str | None = None,
          verbose: bool = False, workers: int | None = None, progress: bool | None = None,
          timeout: float | None = None, **fixed):
    """Run ``target`` over a grid or a list of points and gather the results in a Dataset.

    Parameters
    ----------
    target : Simulator, TrajectoryProblem or callable
        A :class:`Simulator` runs each chunk as one compiled :meth:`~Simulator.run_batch`; a
        ``TrajectoryProblem`` is solved at each point (``solve(params, guess=...)``); a callable is
        called as ``target(**fixed, **point)`` and returns a number, a dict of arrays or a
        :class:`Trajectory`. On a cluster the target must pickle.
    grid : dict name -> 1-D values
        The Cartesian product of the values; each name becomes a dimension with those
        coordinates. A name is a parameter (``"g"`` or its Symbol), one component of initial data
        (``"q0[1]"``), or (for callables) a keyword argument. Two names for one quantity (``"g"``
        and its Symbol, ``"q0"`` and ``"q0[0]"``) raise ``ValueError``.
    points : dict name -> sequence of equal length
        Instead of a grid: a list of points along one dimension ``point``; a value may be a whole
        vector per point (``"q0"`` of shape (M, n)).
    client : dask.distributed.Client, optional
        Run the chunks as tasks on this client's cluster (a ``LocalCluster`` or a scheduler's
        address: ``Client("tcp://host:8786")``). Default: this process, on every core.
    chunk_size : int, optional
        Members per task (default: about four tasks per core or worker thread; one continuation
        chain per task).
    reduce : callable, optional
        Simulators only: ``reduce(batch) -> {name: array (B, ...)}`` keeps only these per-member
        results (e.g. the energy error) instead of whole trajectories; it runs in the task.
    continuation : str, optional
        Trajectory problems only: a grid name; points are solved in order along it, each from
        the previous solution (``guess=``), one chain per combination of the other names.
    verbose : bool
        Show progress (Dask's progress bar with ``client``, else tqdm if installed), one step
        per task. ``progress=`` is the older spelling.
    workers : int, optional
        Embedded engine, trajectory problems and callables: processes to run the tasks on
        (default: every core; 1 runs them in this process). Each process is spawned once per
        sweep and receives the pickled target once; a target that does not pickle (e.g. a
        function defined inside another) runs in this process. Continuation chains stay in
        order, one chain per task. Simulators always run as compiled batches on every core.
        Starting the processes takes seconds (imports): for a few cheap points use 1.
    timeout : float, optional
        Trajectory problems and callables, embedded engine: seconds each member may take. Each
        member then runs in a worker process (even with ``workers=1``; the target must pickle),
        whose alarm ends a member that runs longer: its ``error`` is ``"timed out after T s"`` and
        the study goes on. A member stuck in compiled code that never returns to Python is ended
        only when it returns (Ipopt returns to Python at every iteration).
    **fixed
        The target's other arguments: for a simulator ``h=, steps=, params=, q0=, v0=, u=``...,
        for a problem ``params=, guess=, u=``, for a callable its keywords. Fixed initial data
        are one member's block, shared by every point, in a layout :meth:`Simulator.run` takes
        (e.g. ``g0=`` as the (3, 3) matrix); anything else raises ``ValueError`` before any work.

    Returns
    -------
    xarray.Dataset
        Swept names as coordinates, then the results: for a simulator the blocks (``q``, ``p``,
        ...) over ``time`` / ``step`` and ``<block>_dim`` (symbol names), residuals, invariants;
        for a problem also ``cost``, ``success``, ``status``, ``iterations``; for every target
        ``failed_step`` (-1 or the first failed step of a simulation) and ``error`` ('' or the
        message). A result whose shape (or presence) differs between members takes the shape of
        the first member in grid order that returned it; every other member without an error gets
        NaN there and the error ``"inconsistent result: ..."`` naming the key and both shapes.
        Save with ``ds.to_netcdf(path, engine="h5netcdf")``.

    Raises
    ------
    SweepInterrupted
        On SIGINT (Ctrl-C, a notebook's interrupt): the study ends at once (worker processes are
        stopped) and the exception's ``dataset`` holds the members that finished.
    """
    if progress is not None:   # the older spelling
        import warnings

        warnings.warn("sweep(progress=...) is now verbose=...", DeprecationWarning, stacklevel=2)
        verbose = verbose or bool(progress)
    progress = bool(verbose)
    optional_import("xarray", "solvers.sweep")   # the result is a Dataset: say so before running anything
    kind = _kind(target)
    shape, dims, coords, values = _points(grid, points)
    keys = tuple(values)
    if continuation is not None:
        if kind != "problem":
            raise ValueError("continuation= warm-starts trajectory problems; the target is a " + kind)
        if grid is None or str(continuation) not in dims:
            raise ValueError(f"continuation={continuation!r} must be one of the grid's names {list(dims)}")
    if timeout is not None:
        if kind == "simulator":
            raise ValueError("timeout= bounds the members of trajectory-problem and callable sweeps; a simulator's "
                             "members run together in one compiled batch (bound its steps instead)")
        if client is not None:
            raise ValueError("timeout= is for the embedded engine (worker processes); on a Dask cluster "
                             "use the cluster's own limits")
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float, np.integer, np.floating)) \
                or not 0 < float(timeout) < math.inf:
            raise ValueError(f"timeout must be a positive finite number of seconds, got {timeout!r}")
        timeout = float(timeout)
    if reduce is not None and kind != "simulator":
        raise ValueError("reduce= applies to simulator sweeps; a callable can return what it wants to keep")
    fixed = dict(fixed)
    if isinstance(fixed.get("params"), Mapping):  # names, not Symbols, travel to the workers
        fixed["params"] = _by_name(fixed["params"], "params")
    spec = SweepSpec(kind, keys, fixed, reduce, continuation is not None, timeout)
    _check_keys(target, spec)
    _check_values(spec, values)
    M = int(np.prod(shape))
    order = _member_order(shape, dims, continuation)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if client is not None:
        workers = _cluster_threads(client)
    elif workers is None:
        workers = default_threads()
    tasks = _chunks(order, M, spec, int(workers), chunk_size, shape, dims, continuation)
    payloads = [{k: v[idx] for k, v in values.items()} for idx in tasks]
    results = [None] * len(payloads)
    try:
        if client is None:
            _run_embedded(target, spec, payloads, progress, workers, results)
        else:
            _run_dask(client, target, spec, payloads, progress, results)
    except KeyboardInterrupt as e:
        done = sum(r is not None for r in results)
        partial = [r if r is not None else _status_record(len(next(iter(p.values()))), "interrupted: not run")
                   for r, p in zip(results, payloads)]
        ds = _gather(partial, tasks, M, shape, dims, coords, values, grid is None)
        raise SweepInterrupted(f"sweep interrupted ({type(e).__name__}): {done} of {len(payloads)} tasks finished; "
                               "their members are in this exception's .dataset, the others have the error "
                               "'interrupted: not run'", ds) from e
    return _gather(results, tasks, M, shape, dims, coords, values, grid is None)


def _status_record(n: int, error: str) -> dict:
    """The record of a task none of whose ``n`` members produced a result."""
    return {"__status__": (np.full(n, -1, dtype=np.int64), np.full(n, error))}


# -- points ----------------------------------------------------------------------------------------

def _kind(target) -> str:
    if isinstance(target, Simulator):
        return "simulator"
    if isinstance(target, TrajectoryProblem):
        return "problem"
    if callable(target):
        return "callable"
    raise TypeError(f"sweep() takes a Simulator, a TrajectoryProblem or a callable, got {type(target).__name__}")


def _points(grid, points):
    if (grid is None) == (points is None):
        raise ValueError("give exactly one of grid= (a Cartesian product) or points= (a list of points)")
    if grid is not None:
        axes = {k: np.asarray(v) for k, v in _by_name(grid, "grid").items()}
        for k, a in axes.items():
            if a.ndim != 1 or a.size == 0:
                raise ValueError(f"grid[{k!r}] must be a non-empty 1-D sequence of values, got shape {a.shape}")
        shape = tuple(a.size for a in axes.values())
        mesh = np.meshgrid(*axes.values(), indexing="ij") if axes else []
        values = {k: m.reshape(-1) for k, m in zip(axes, mesh)}
        return shape, tuple(axes), axes, values
    vals = {k: np.asarray(v) for k, v in _by_name(points, "points").items()}
    lengths = {k: (a.shape[0] if a.ndim else 0) for k, a in vals.items()}
    if not vals or len(set(lengths.values())) != 1 or 0 in lengths.values():
        raise ValueError(f"points= needs sequences of one common, non-zero length; got lengths {lengths}")
    n = next(iter(lengths.values()))
    return (n,), ("point",), {"point": np.arange(n)}, vals


def _by_name(mapping: Mapping, what: str) -> dict:
    """``mapping`` keyed by names (``str`` of each key), refusing two keys with one name, e.g.
    ``"g"`` and the Symbol g: one would silently replace the other."""
    out, given = {}, {}
    for k, v in dict(mapping).items():
        name = str(k)
        if name in out:
            raise ValueError(f"{what}: {given[name]!r} ({type(given[name]).__name__}) and {k!r} "
                             f"({type(k).__name__}) are both {name!r}; give each name once")
        out[name], given[name] = v, k
    return out


def _split_key(key: str) -> tuple[str, int | None]:
    m = _KEY.match(key)
    if not m:
        raise ValueError(f"cannot read the swept name {key!r}: use a parameter name, or initial data "
                         "with an optional component, e.g. 'q0[1]'")
    return m["base"], None if m["idx"] is None else int(m["idx"])


def _check_keys(target, spec: SweepSpec) -> None:
    """Refuse, before any work is shipped, names the target does not have, two names for one
    quantity (``"q0"`` with ``"q0[0]"``, or ``"q0[1]"`` with ``"q0[01]"``: one would override the
    other), and fixed initial data that are not one member's block."""
    if spec.kind == "callable":
        return
    eqs = target.eqs
    pnames = [str(s) for s in eqs.params]
    dnames = {f"{n}0": s for n, s in eqs.initial_data.sizes.items()}
    if spec.kind == "simulator":
        _check_fixed_data(spec, dnames)
    seen: dict[tuple[str, int | None], str] = {}
    for key in spec.keys:
        base, idx = _split_key(key)
        for (b, i), other in seen.items():
            if b == base and (i is None or idx is None or i == idx):
                what = base if None in (i, idx) else f"{base}[{idx}]"
                raise ValueError(f"swept {other!r} and {key!r} both set {what!r}; sweep each quantity under one name")
        seen[base, idx] = key
        if base in pnames and idx is None:
            continue
        if spec.kind == "simulator" and base in dnames:
            if idx is not None and idx >= dnames[base]:
                raise ValueError(f"swept {key!r}: {base} has {dnames[base]} components")
            if idx is not None and base not in spec.fixed:
                raise ValueError(f"swept {key!r}: give the other components of {base} as {base}=[...]")
            continue
        choices = pnames + (list(dnames) if spec.kind == "simulator" else [])
        raise ValueError(f"swept {key!r} is not a parameter{' or initial data' if spec.kind == 'simulator' else ''} "
                         f"of {eqs.name!r}; choose from {choices}")


def _check_fixed_data(spec: SweepSpec, dnames: Mapping[str, int]) -> None:
    """Fixed initial data (``q0=``, ``g0=`` ...) are one member's block, shared by every point, in
    any layout :meth:`Simulator.run` reads (e.g. g0 as its (3, 3) matrix); values per point are
    swept instead (``points={"q0": ...}``). Refused here rather than in every member's task."""
    for name, size in dnames.items():
        if name not in spec.fixed:
            continue
        try:
            a = np.asarray(spec.fixed[name], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"sweep: {name}= must be numbers, got {spec.fixed[name]!r}") from None
        if a.size != size:
            raise ValueError(f"sweep: {name}= has shape {a.shape}; give one member's {name} ({size} entries, as "
                             f"Simulator.run takes it), shared by every point; sweep values per point with "
                             f"points={{{name!r}: ...}} or its components with grid={{'{name}[i]': ...}}")


def _check_values(spec: SweepSpec, values: Mapping[str, np.ndarray]) -> None:
    """Parameters and initial data take real numbers: strings, booleans, complex or object values
    are refused before any work (NaN and inf are a member's failure, recorded like a Newton
    failure). A callable's keyword arguments may be anything."""
    if spec.kind == "callable":
        return
    for key, v in values.items():
        a = np.asarray(v)
        if a.dtype.kind not in "iuf":
            what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "strings"}.get(a.dtype.kind,
                                                                                           f"{a.dtype} values")
            raise ValueError(f"swept {key!r} takes real numbers, got {what}: {a.ravel()[:4].tolist()}")


def _member_order(shape, dims, continuation) -> np.ndarray:
    """Members in the order tasks take them: continuation chains contiguous, in grid order."""
    M = int(np.prod(shape))
    if continuation is None:
        return np.arange(M)
    axis = dims.index(str(continuation))
    idx = np.arange(M).reshape(shape)
    return np.moveaxis(idx, axis, -1).reshape(-1)


def _cluster_threads(client) -> int:
    info = client.scheduler_info()
    return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))


def _chunks(order, M, spec, workers, chunk_size, shape, dims, continuation) -> list[np.ndarray]:
    if continuation is not None:
        n = shape[dims.index(str(continuation))]
        return [order[i:i + n] for i in range(0, M, n)]
    if chunk_size is None:
        chunk_size = max(1, math.ceil(M / (4 * workers)))
        if spec.kind == "simulator":  # bound a task's memory: ~2·10^6 steps
            chunk_size = max(1, min(chunk_size, 2_000_000 // max(int(spec.fixed.get("steps", 1)), 1)))
    if isinstance(chunk_size, bool) or not (isinstance(chunk_size, (int, np.integer)) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    return [order[i:i + chunk_size] for i in range(0, M, int(chunk_size))]


# -- engines ---------------------------------------------------------------------------------------

def _run_embedded(target, spec, payloads, progress, workers, out):
    """This machine: a simulator's chunks are compiled batches on every core (threads); a
    problem's or a callable's chunks go to ``workers`` spawned processes, which each receive
    the pickled target once (always with ``timeout=``: its alarm lives in the workers). Fills
    ``out`` (one record per task) as tasks finish."""
    with progress_bar(len(payloads), verbose=progress, desc="sweep", unit="task") as bar:
        if spec.kind != "simulator" and ((workers > 1 and len(payloads) > 1) or spec.timeout is not None):
            blob = _pickled(target)
            if blob is not None:
                return _run_processes(blob, spec, payloads, min(workers, len(payloads)), bar, out)
            if spec.timeout is not None:
                raise TypeError(f"sweep(timeout=...) runs each member in a worker process, so the target must pickle; "
                                f"{type(target).__name__} does not (e.g. a function defined inside another): define "
                                "it at module level, or leave timeout out")
        for i, p in enumerate(payloads):
            try:
                out[i] = run_chunk(target, spec, p, default_threads())
            except _ChunkInterrupted as e:
                out[i] = e.record
                raise (e.__cause__ or KeyboardInterrupt("sweep interrupted")) from None   # the original interrupt
            bar.update(1)


def _pickled(target) -> bytes | None:
    import pickle   # (imported here: only the process engine needs it)

    try:
        return pickle.dumps(target)
    except Exception as e:  # e.g. a function defined inside another: it runs in this process
        logger.info("sweep: the target does not pickle (%s); running it in this process", _message(e))
        return None


#: the usual reason a spawned worker dies at once: the script that called sweep() re-runs its
#: top level in every worker (spawn imports the main module) and starts processes there again
_SPAWN_HINT = (" (the worker processes are spawned and import the main module: a script that calls "
               "sweep() must guard its top level with `if __name__ == '__main__':`; or pass workers=1)")


def _run_processes(blob: bytes, spec, payloads, workers: int, bar, out):
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    before = {p.pid for p in multiprocessing.active_children()}
    # spawn, not fork: CasADi's and the compile cache's threads and locks do not survive a fork
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(blob,))
    try:
        futures = {pool.submit(_worker_chunk, spec, p): i for i, p in enumerate(payloads)}
        for f in as_completed(futures):
            i = futures[f]
            try:
                out[i] = f.result()
            except Exception as e:  # the worker died or the result did not pickle
                n = len(next(iter(payloads[i].values())))
                why = _message(e)
                if isinstance(e, BrokenProcessPool):
                    why += _SPAWN_HINT
                out[i] = _status_record(n, f"task failed: {why}")
            bar.update(1)
    except BaseException:
        # an interrupt: leave at once. shutdown(wait=True) would wait for the running members (a
        # hanging one for ever); cancel the rest and stop this pool's processes (the children
        # started since the pool was made: the executor has no public way to name them)
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in multiprocessing.active_children():
            if proc.pid not in before:
                proc.terminate()
        raise
    pool.shutdown(wait=True)
    if all(r is not None and len(r) == 1 and _SPAWN_HINT in str(r["__status__"][1][0]) for r in out):
        import warnings

        warnings.warn("sweep: every task failed because its worker process died" + _SPAWN_HINT,
                      RuntimeWarning, stacklevel=4)


_WORKER_TARGET = None   # the unpickled target of a sweep's worker process (one per process)


def _worker_init(blob: bytes) -> None:
    import pickle

    global _WORKER_TARGET
    _WORKER_TARGET = pickle.loads(blob)


def _worker_chunk(spec, payload):
    return run_chunk(_WORKER_TARGET, spec, payload, 1)


def _run_dask(client, target, spec, payloads, progress, out):
    try:
        [shared] = client.scatter([target], broadcast=True, hash=False)
    except Exception as e:  # the target (or something it holds) does not pickle
        raise TypeError(f"sweep(client=...): the target {type(target).__name__} cannot be sent to the workers "
                        f"({_message(e)}); run it with the embedded engine (client=None), or sweep a "
                        "picklable callable that builds it on the worker") from e
    futures = [client.submit(_task, shared, spec, p, pure=False) for p in payloads]
    if progress:
        from distributed import progress as dask_progress

        dask_progress(futures)
    try:
        for i, (f, p) in enumerate(zip(futures, payloads)):
            try:
                out[i] = f.result()
            except Exception as e:  # the task itself died (worker lost, unpicklable result, ...)
                out[i] = _status_record(len(next(iter(p.values()))), f"task failed: {_message(e)}")
    except BaseException:   # an interrupt: the cluster stops the tasks not finished
        client.cancel([f for f, r in zip(futures, out) if r is None])
        raise


def _task(target, spec, payload):
    """One task on a Dask worker: the worker's threads run the chunk."""
    threads = 1
    try:
        from distributed import get_worker

        w = get_worker()
        threads = int(getattr(w, "nthreads", None) or w.state.nthreads)
    except (ImportError, ValueError, AttributeError):
        pass
    return run_chunk(target, spec, payload, threads)


def run_chunk(target, spec: SweepSpec, payload: dict[str, np.ndarray], threads: int) -> dict:
    """Run one chunk: ``payload`` holds each swept name's values for the chunk's members.

    Returns ``{var: (dims after the member axis, array with a leading member axis)}``, the
    shared coordinates under ``__coords__``, attributes under ``__attrs__`` and
    ``__status__ = (failed_step, error)``.
    """
    n = len(next(iter(payload.values())))
    if spec.kind == "simulator":
        return _simulator_chunk(target, spec, payload, n, threads)
    return _pointwise_chunk(target, spec, payload, n)


def _simulator_chunk(sim, spec, payload, n, threads):
    try:
        return _simulator_run(sim, spec, payload, n, threads)
    except Exception:  # bad input in some member (e.g. off the constraint set): find which, one by one
        return _isolate(sim, spec, payload, n, threads)


def _isolate(sim, spec, payload, n, threads):
    records, status = [], (np.full(n, -1, dtype=np.int64), np.full(n, "", dtype=object))
    coords, attrs = {}, {}
    for b in range(n):
        try:
            r = _simulator_run(sim, spec, {k: v[b:b + 1] for k, v in payload.items()}, 1, threads)
        except Exception as e:
            records.append(None)
            status[1][b] = _message(e)
            continue
        status[0][b], status[1][b] = r["__status__"][0][0], r["__status__"][1][0]
        coords, attrs = r["__coords__"] or coords, r["__attrs__"] or attrs
        records.append({k: (dims, a[0]) for k, (dims, a) in r.items() if not k.startswith("__")})
    out = _stack_members(records, status)
    out["__coords__"], out["__attrs__"] = coords, attrs
    return out


def _simulator_run(sim, spec, payload, n, threads):
    fixed = dict(spec.fixed)
    params = {str(k): v for k, v in dict(fixed.pop("params", None) or {}).items()}
    run_kw = {k: fixed.pop(k) for k in ("h", "steps", "u", "check_initial", "state0") if k in fixed}
    initial = fixed
    data_names = {f"{d}0" for d in sim.eqs.initial_data.names}
    for name in data_names & initial.keys():   # one member's block (_check_fixed_data), e.g. g0 as (3, 3):
        if np.ndim(initial[name]) > 1:          # flat, as Simulator.run reads it, so run_batch sees one row
            initial[name] = np.asarray(initial[name], dtype=float).reshape(-1)
    for key, vals in payload.items():
        base, idx = _split_key(key)
        if base not in data_names:
            params[base] = np.asarray(vals, dtype=float)
        elif idx is None:
            initial[base] = np.asarray(vals, dtype=float).reshape(n, -1)
        else:
            row = np.asarray(initial[base], dtype=float)   # one member's flat block, or rows already
            rows = row.copy() if row.ndim == 2 else np.tile(row.reshape(-1), (n, 1))   # (another component)
            rows[:, idx] = vals
            initial[base] = rows
    batch = sim.run_batch(**run_kw, params=params, threads=threads, **initial)
    status = (batch.failed_step, batch.error)
    if spec.reduce is not None:
        out = {}
        for name, a in dict(spec.reduce(batch)).items():
            a = np.asarray(a)
            if a.ndim == 0 or a.shape[0] != n:
                raise ValueError(f"reduce() returned {name!r} with shape {a.shape}; expected a leading axis of "
                                 f"{n} (one row per member)")
            out[str(name)] = (tuple(f"{name}_dim{i}" for i in range(a.ndim - 1)), a)
        return out | {"__status__": status, "__coords__": {}, "__attrs__": {}}
    tab = trajectory_table(batch)
    out = {k: (dims[1:], data) for k, (dims, data, attrs) in tab.variables.items()
           if dims[:1] == ("member",) and k not in ("failed_step", "error")}
    coords = {k: v for k, v in tab.coords.items() if k != "member"}
    attrs = {k: tab.attrs[k] for k in ("h", "tol", "backend")}
    return out | {"__status__": status, "__coords__": coords, "__attrs__": attrs}


def _pointwise_chunk(target, spec, payload, n):
    """Trajectory problems and callables: one call per member (a continuation chain in order)."""
    results, status = [], (np.full(n, -1, dtype=np.int64), np.full(n, "", dtype=object))
    previous = None
    for b in range(n):
        point = {k: _scalar(v[b]) for k, v in payload.items()}
        alarm = _Alarm(spec.timeout)
        try:
            if spec.kind == "problem":
                fixed = dict(spec.fixed)
                params = {str(k): v for k, v in dict(fixed.pop("params", None) or {}).items()} | point
                if spec.continuation and previous is not None:
                    fixed["guess"] = previous
                sol = target.solve(params, **fixed)
                previous = sol
                results.append(_solution_record(sol))
            else:
                results.append(_callable_record(target(**spec.fixed, **point)))
        except (_MemberTimeout, SolveInterrupted) as e:
            if not alarm.fired:   # a real interrupt: it ends the study, keeping the members done
                raise _ChunkInterrupted(_partial(results, status, n)) from e
            results.append(None)
            status[1][b] = f"timed out after {spec.timeout:g} s"
            previous = None       # a continuation restarts from its own guess
        except Exception as e:
            results.append(None)
            status[1][b] = _message(e)
            sol = getattr(e, "solution", None)
            if spec.kind == "problem" and sol is not None:
                results[-1] = _solution_record(sol)
        except KeyboardInterrupt as e:
            raise _ChunkInterrupted(_partial(results, status, n)) from e
        finally:
            alarm.cancel()
    return _stack_members(results, status)


class _ChunkInterrupted(KeyboardInterrupt):
    """An interrupt inside a task, carrying the record of the members it finished."""

    def __init__(self, record: dict):
        super().__init__("interrupted")
        self.record = record


def _partial(results: list, status, n: int) -> dict:
    """The record of a task interrupted after ``len(results)`` of its ``n`` members."""
    done = len(results)
    status[1][done:] = "interrupted: not run"
    return _stack_members(results + [None] * (n - done), status)


class _Alarm:
    """A one-shot SIGALRM after ``seconds`` that raises :class:`_MemberTimeout`, in a sweep's worker
    process only (``seconds=None``: nothing). Ipopt's interrupt check turns it into a
    ``SolveInterrupted``; ``fired`` tells either from a real interrupt."""

    def __init__(self, seconds: float | None):
        self.fired = False
        self.seconds = seconds
        if seconds is not None:
            self.previous = signal.signal(signal.SIGALRM, self._ring)
            signal.setitimer(signal.ITIMER_REAL, seconds)

    def _ring(self, signum, frame):
        self.fired = True
        raise _MemberTimeout()

    def cancel(self) -> None:
        if self.seconds is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.previous)


def _scalar(v):
    a = np.asarray(v)
    return a.item() if a.ndim == 0 else a


def _message(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def _solution_record(sol) -> dict:
    rec = {"cost": ((), np.float64(sol.cost)), "success": ((), np.int8(bool(sol.success))),
           "status": ((), np.str_(sol.status)), "iterations": ((), np.int64(sol.iterations)),
           "max_violation": ((), np.float64(sol.max_violation)), "T": ((), np.float64(sol.T)),
           "solve_time": ((), np.float64(sol.solve_time))}
    traj = _trajectory_record(trajectory_table(sol.trajectory))
    for k in rec:  # e.g. a per-step 'cost' invariant next to the total cost
        if k in traj:
            traj[f"trajectory_{k}"] = traj.pop(k)
    return rec | traj


def _trajectory_record(tab) -> dict:
    rec = {k: (dims, data) for k, (dims, data, attrs) in tab.variables.items() if k != "params"}
    rec["__coords__"] = {k: v for k, v in tab.coords.items()}
    return rec


def _callable_record(r) -> dict:
    if isinstance(r, Trajectory):
        return _trajectory_record(trajectory_table(r))
    if not isinstance(r, Mapping):
        r = {"result": r}
    out = {}
    for k, v in r.items():
        a = np.asarray(v)
        if a.dtype.kind == "O":
            raise TypeError(f"the callable returned {k!r} of type {type(v).__name__}; return numbers or arrays")
        out[str(k)] = (tuple(f"{k}_dim{i}" for i in range(a.ndim)), a)
    return out


def _text(a: np.ndarray) -> bool:
    return a.dtype.kind in "US"


def _layout(a: np.ndarray) -> tuple:
    """What the members' values of one result must share to be stacked: shape, text or numbers."""
    return a.shape, _text(a)


def _stack(rows: Sequence[np.ndarray | None], like: np.ndarray) -> np.ndarray:
    """Rows of ``like``'s layout stacked along a new leading axis, NaN ('' for text) where None."""
    if all(x is not None for x in rows):
        return np.stack(rows)
    out = np.full((len(rows), *like.shape), "" if _text(like) else np.nan, dtype=object if _text(like) else float)
    for i, x in enumerate(rows):
        if x is not None:
            out[i] = x
    return out.astype(str) if _text(like) else out


def _stack_members(records: Sequence[dict | None], status) -> dict:
    """Per-member records (None where a member failed) stacked along a new leading axis.

    A result that every record holds in one layout becomes ``(dims, array)``, NaN ('' for text)
    where a member failed. Any other (shapes differ, or some records lack it) stays
    ``(None, [(dims, array) or None per member])``: whether a member is the odd one out is
    decided over the whole sweep by :func:`_gather`, so it does not depend on the chunks.
    """
    out: dict[str, Any] = {"__status__": (status[0], status[1].astype(str)), "__attrs__": {}}
    present = [r for r in records if r is not None]
    out["__coords__"] = present[0].get("__coords__", {}) if present else {}
    for k in dict.fromkeys(k for r in present for k in r if not k.startswith("__")):
        entries = [None if r is None or k not in r else (r[k][0], np.asarray(r[k][1])) for r in records]
        given = [e for e in entries if e is not None]
        if len(given) == len(present) and len({_layout(a) for _, a in given}) == 1:
            out[k] = (given[0][0], _stack([None if e is None else e[1] for e in entries], given[0][1]))
        else:
            out[k] = (None, entries)
    return out


# -- gathering -------------------------------------------------------------------------------------

def _gather(results, tasks, M, shape, dims, coords, values, is_points):
    xr = optional_import("xarray", "solvers.sweep")

    order = np.concatenate(tasks)
    inverse = np.empty(M, dtype=np.int64)
    inverse[order] = np.arange(M)
    failed = np.concatenate([r["__status__"][0] for r in results])[inverse]
    error = np.concatenate([np.asarray(r["__status__"][1], dtype=str) for r in results])[inverse]
    had_error = error != ""                # before any inconsistency is recorded: the same for every key
    first = next((r for r in results if len(r) > 3), results[0])
    data_vars, extra_coords = {}, dict(first.get("__coords__", {}))
    where = (lambda m: f"point {m}") if is_points else (lambda m: "the point " + ", ".join(
        f"{k}={_scalar(v[m])!r}" for k, v in values.items()))
    odd: dict[int, list[str]] = {}         # member -> how its results differ from the others'
    for k in dict.fromkeys(k for r in results for k in r if not k.startswith("__")):  # every key any member returned
        vdims, arr = _gather_key(k, results, tasks, inverse, had_error, odd, where)
        data_vars[k] = (dims + tuple(vdims), arr.reshape(shape + arr.shape[1:]))
    if odd:
        error = error.astype(object)
        for m, why in odd.items():
            more = f"; and {len(why) - 3} more" if len(why) > 3 else ""   # e.g. every block of a Trajectory
            error[m] = "inconsistent result: " + "; ".join(why[:3]) + more
        error = error.astype(str)
    data_vars["failed_step"] = (dims, failed.reshape(shape))
    data_vars["error"] = (dims, error.reshape(shape))
    all_coords = dict(coords) | {k: v for k, v in extra_coords.items() if k not in dims}
    if is_points:  # the swept values along 'point'
        for k, v in values.items():
            vv = np.asarray(v)
            all_coords[k] = (("point",) + tuple(f"{k}_dim{i}" for i in range(vv.ndim - 1)), vv)
    ds = xr.Dataset(data_vars, coords=all_coords, attrs=dict(first.get("__attrs__", {})) | {"dmech_format": "dmech-sweep-1"})
    return ds


def _gather_key(k, results, tasks, inverse, had_error, odd, where) -> tuple[tuple, np.ndarray]:
    """Result ``k`` of every member, in grid order: ``(dims, array (M, ...))``.

    When the members that returned ``k`` do not agree, the first of them in grid order without an
    error sets the layout; every other member without an error whose ``k`` has another layout,
    or is missing, is listed in ``odd`` (member -> reasons naming the key and both layouts, its
    error) and gets NaN or '' there: a ragged result is never a silent NaN, nor a key dropped.
    """
    parts = [r.get(k) for r in results]
    stacked = [p for p in parts if p is not None and p[0] is not None]
    if (len(stacked) == sum(p is not None for p in parts)
            and len({(a.shape[1:], _text(a)) for _, a in stacked}) == 1
            and all(p is not None or had_error[idx].all() for p, idx in zip(parts, tasks))):
        vdims, a = stacked[0]   # one layout throughout; a task without k is one whose members all failed
        blocks = []
        for p, idx in zip(parts, tasks):
            if p is None:
                blocks.append(np.full((len(idx), *a.shape[1:]), "" if _text(a) else np.nan,
                                      dtype=a.dtype if a.dtype.kind in "USf" else float))
            else:
                blocks.append(p[1])
        return vdims, np.concatenate([x.astype(float) if x.dtype != a.dtype and not _text(a) else x
                                      for x in blocks])[inverse]
    entries = [None] * len(inverse)          # member by member: (dims, array) or None
    for p, idx in zip(parts, tasks):
        if p is not None:
            for m, e in zip(idx, p[1] if p[0] is None else [(p[0], row) for row in p[1]]):
                entries[m] = e
    given = [m for m, e in enumerate(entries) if e is not None]
    ref = next((m for m in given if not had_error[m]), given[0])
    vdims, like = entries[ref]
    rows = []
    for m, e in enumerate(entries):
        same = e is not None and _layout(e[1]) == _layout(like)
        rows.append(e[1] if same else None)
        if not same and not had_error[m]:
            odd.setdefault(m, []).append(f"no {k!r}, which {where(ref)} returned" if e is None else
                                         f"{k!r} has {_describe(e[1])}, but {where(ref)} returned {_describe(like)}")
    return vdims, _stack(rows, like)


def _describe(a: np.ndarray) -> str:
    return f"shape {a.shape}" + (" (text)" if _text(a) else "")
