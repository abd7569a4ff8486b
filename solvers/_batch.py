"""Batches of trajectories in compiled code on every core: ``Simulator.run_batch``.

C backend: the library holds ``<name>_run_many`` (solvers/_batch_driver.py), a C loop over a range of
members that runs each through ``<name>_simulate`` — its initial state from its initial data (the
generated ``<name>_init``, with the consistency check), the stepping driver ``<name>_run``, the
scan of its outputs — the same core a single ``Simulator.run`` calls. Python threads each take ranges
of members from a shared counter and call it through ctypes, which releases the GIL for the whole
call, so the threads run in parallel; no per-member work happens in Python. Ranges are short
(about 2·10^5 steps each) so that Ctrl-C lands between them. VM backend: the whole-run CasADi
Function is ``map``-ped over the members with CasADi's thread pool.

A member whose Newton iteration fails stops at that step; the others run to the end. The result is
one :class:`BatchTrajectory` whose arrays carry a leading member axis, rows after a member's
failure hold NaN, and ``failed_step`` / ``error`` say which members failed where.
"""
from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING, Mapping

import numpy as np

from ._checks import positive_int, start_time, step_count, step_size
from ._functions import LEGENDRE_CHECK
from ._kernel import singular
from ._layout import legendre_message
from ._params import real_array as _floats
from ._progress import AccuracyWarning, progress_bar, warn_once
from ._trajectory import BatchTrajectory
from .native._abi import CONSISTENCY_TOL, failure_reason

if TYPE_CHECKING:   # for annotations only: the Simulator module imports this one
    from ._simulate import Simulator

__all__ = ["run_batch", "default_threads"]


def default_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# -- argument handling -----------------------------------------------------------------------------

def _batch_size(shapes: dict[str, int]) -> int:
    sizes = {k: n for k, n in shapes.items() if n != 1}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"run_batch: the batched arguments have different numbers of members {sizes}; "
                         "give every batched argument the same leading length (or one row, which is shared)")
    return next(iter(sizes.values()), 1)


def _rows(a: np.ndarray, size: int, what: str) -> np.ndarray:
    """``a`` as (members, size).

    A single row (size,) or (1, size) is shared by all members, (B, size) gives one row per
    member, and a block of one entry also takes (B,), one value each. A block of k x k entries
    (a group element g0) also takes its matrix, as :meth:`Simulator.run` does: (k, k) shared, or
    (B, k, k) one per member, read row by row. No array reads two ways: (k, k) is never B rows of
    k x k entries, as that needs k = 1.
    """
    a = given = _floats(a, f"run_batch: {what}")
    k = math.isqrt(max(size, 0))
    square = k > 1 and k * k == size
    if a.ndim <= 1:   # one row shared by every member; for a block of size 1 also (B,): one value each
        a = a.reshape(-1, 1) if size == 1 else a.reshape(1, -1)
    elif square and a.shape[-2:] == (k, k) and a.ndim <= 3:   # matrices: (k, k) shared, (B, k, k) each
        a = a.reshape(-1, size)
    if a.ndim != 2 or a.shape[1] != size:
        raise ValueError(f"run_batch: {what} has shape {given.shape}; expected ({size},) for every member "
                         f"or (B, {size}) for one row per member"
                         + (f" (or as matrices: ({k}, {k}), or (B, {k}, {k}))" if square else ""))
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        raise ValueError(f"run_batch: {what} is not finite in members {bad[:10].tolist()}")
    return a


def _members(a, size: int | None, what: str) -> int:
    """How many members a block gives, read as :func:`_rows` reads it (``size`` None: a name the
    equations do not have, reported later with the expected names)."""
    if size is None:
        return np.atleast_2d(_floats(a, f"run_batch: {what}")).shape[0]
    return _rows(a, size, what).shape[0]


def _param_matrix(sim: "Simulator", params: Mapping | None) -> tuple[np.ndarray, int]:
    """Parameters as (members or 1, n_p): each value a number or one per member."""
    params = dict(params or {})
    arrays = {}
    for k, v in params.items():
        try:
            arrays[k] = v if isinstance(v, (str, bytes, bool, np.bool_)) else np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            arrays[k] = v  # not a number: the binder reports it
    # names, missing and non-number values are checked by the one parameter binder
    first = {k: (a.reshape(-1)[0].item() if isinstance(a, np.ndarray) and a.ndim <= 1 and a.size else a)
             for k, a in arrays.items()}
    sim.layout.binder.bind(first)   # names, missing and non-number values: the simulator's own binder
    names = sim.layout.binder.names
    cols = [np.zeros(0)] * len(names)
    for k, a in arrays.items():   # every key is known now: place it by the binder (no sympy printing)
        j = sim.layout.binder.position(k)
        if a.ndim > 1:
            raise ValueError(f"run_batch: parameter {names[j]} has shape {a.shape}; give a number or one value per member")
        cols[j] = a.reshape(-1)
    n = _batch_size({s: c.size for s, c in zip(names, cols)})
    P = np.empty((n, len(cols)))
    for j, c in enumerate(cols):
        P[:, j] = c
    bad = ~np.isfinite(P)
    if bad.any():
        names = sorted({names[j] for j in np.nonzero(bad)[1]})
        raise ValueError(f"run_batch: non-finite values for parameters {names}")
    sim.layout.binder.check_columns(P)     # every member's values against the symbols' assumptions
    return P, n


def _input_array(sim: "Simulator", u, steps: int) -> np.ndarray:
    """Inputs as (members or 1, steps, n_u)."""
    nu = sim.functions.sizes["u"]
    if u is None or nu == 0:
        U = sim.layout.inputs(u, steps)  # the single-run checks (missing u, u without inputs)
        return U.reshape(1, steps, nu)
    U = np.asarray(u, dtype=float)
    if U.ndim == 3:
        if U.shape[1:] != (steps, nu):
            raise ValueError(f"run_batch: u has shape {U.shape}; expected (B, {steps}, {nu}), ({steps}, {nu}) or ({nu},)")
        if not np.all(np.isfinite(U)):
            raise ValueError("run_batch: u contains non-finite values")
        return U
    return sim.layout.inputs(U, steps).reshape(1, steps, nu)


def _initial_states(sim: "Simulator", P: np.ndarray, h: float, B: int, state0, check: bool, initial: dict):
    """x0 and the first Newton guess of every member, as (B, nx) and (B, nz)."""
    e = sim.eqs
    if state0 is not None:
        if initial:
            raise ValueError("run_batch: give either state0= or initial data, not both")
        state0 = dict(state0)
        if set(state0) != set(e.state.names):   # (an unknown block was reported as "expected (-1,)")
            raise ValueError(f"run_batch: state0 must give exactly the state blocks {list(e.state.names)}, got "
                             f"{list(state0)}")
        rows = {k: _rows(v, e.state.sizes[k], f"state0[{k!r}]") for k, v in state0.items()}
        _batch_size({k: a.shape[0] for k, a in rows.items()} | {"params": P.shape[0], "batch": B})
        x0s, zgs = [], []
        for b in range(B):
            x0, zg0 = sim.initial_state(P[b % P.shape[0]], h, state0={k: a[b % a.shape[0]] for k, a in rows.items()})
            x0s.append(x0)
            zgs.append(zg0)
        return np.array(x0s).reshape(B, -1), np.array(zgs).reshape(B, -1)
    D = _data_matrix(sim, B, initial)
    x0, zg0, cons = (np.asarray(o, dtype=float) for o in sim.init.map(B)(D.T, P.T, h))
    if check:
        _check_consistency(sim, cons)
    return np.ascontiguousarray(x0.T.reshape(B, -1)), np.ascontiguousarray(zg0.T.reshape(B, -1))


def _data_matrix(sim: "Simulator", B: int, initial: dict) -> np.ndarray:
    """The initial data of every member as (B, n_d), checked (names, shapes, finite)."""
    e = sim.eqs
    names, sizes = e.initial_data.names, e.initial_data.sizes
    given = {k[:-1] if k.endswith("0") and k[:-1] in names else k: v for k, v in initial.items()}
    if e.time is not None:   # start time of a non-autonomous system: 0 unless given (t0=, one per member)
        given.setdefault("t", 0.0)
    missing = [f"{n}0" for n in names if n not in given]
    unknown = [k for k in given if k not in names]
    if missing or unknown:
        raise ValueError(f"run_batch: initial data: expected {[n + '0' for n in names]}"
                         + (f"; missing {missing}" if missing else "") + (f"; unknown {unknown}" if unknown else ""))
    D = np.empty((B, e.initial_data.size))
    i = 0
    for n in names:
        D[:, i:i + sizes[n]] = _rows(given[n], sizes[n], f"initial data {n}0")
        i += sizes[n]
    return D


def _check_consistency(sim: "Simulator", cons: np.ndarray) -> None:
    """Raise for members whose initial data violate the constraints (cons: (n_cons, B))."""
    if not cons.size:
        return
    i, problems = 0, []
    for cname, size in sim.functions.consistency_sizes.items():
        worst = np.abs(cons[i:i + size]).max(axis=0)
        i += size
        bad = np.flatnonzero(~(worst <= CONSISTENCY_TOL))
        if bad.size and cname == LEGENDRE_CHECK:
            raise ValueError(f"run_batch: members {bad[:10].tolist()}{' ...' if bad.size > 10 else ''}: "
                             + legendre_message(sim.eqs, "of those members"))
        if bad.size:
            problems.append(f"the {cname} in members {bad[:10].tolist()}{' ...' if bad.size > 10 else ''} "
                            f"(max {np.nanmax(worst[bad]):.2e} > {CONSISTENCY_TOL:g})")
    if problems:
        raise ValueError("run_batch: initial data violate " + "; ".join(problems) + ". Give initial data on "
                         "the constraint set, or pass check_initial=False to start from them anyway.")


def _check_legendre(sim: "Simulator", D: np.ndarray, P: np.ndarray, h: float, B: int) -> None:
    """The Legendre map's test of each member (maps too large for the generated init's check)."""
    f = sim.functions.legendre
    Pm = P if P.shape[0] == B else np.repeat(P[:1], B, axis=0)
    H = np.asarray(f.map(B)(D.T, Pm.T, h), dtype=float)
    n = H.shape[0]
    H = H.reshape(n, B, n).transpose(1, 0, 2)
    ok = np.isfinite(H).all(axis=(1, 2))
    bad = np.flatnonzero(ok & singular(np.where(ok[:, None, None], H, 1.0)))
    if bad.size:
        raise ValueError(f"run_batch: members {bad[:10].tolist()}{' ...' if bad.size > 10 else ''}: "
                         + legendre_message(sim.eqs, "of those members"))


# -- running ---------------------------------------------------------------------------------------

def run_batch(sim: "Simulator", *, h: float, steps: int, params: Mapping | None = None, u=None,
              state0: Mapping[str, object] | None = None, check_initial: bool = True,
              threads: int | None = None, t0: float = 0.0, verbose: bool = False, **initial) -> BatchTrajectory:
    """See :meth:`Simulator.run_batch`."""
    if "store_every" in initial:   # a Simulator.run option, not initial data
        raise TypeError("run_batch keeps every step (no store_every); thin the result instead, e.g. "
                        "batch['q'][:, ::k], or run the members one by one with Simulator.run(store_every=k)")
    h, steps = step_size(h), step_count(steps)
    if sim.eqs.time is not None and state0 is None and np.ndim(t0) > 0 and not isinstance(t0, (str, bytes)):
        initial = {"t0": t0} | initial  # one start time per member: initial data of the clock
        t0 = 0.0                        # (traj.t is then read off the members' clocks)
    t0 = start_time(t0)
    if sim.eqs.time is not None:  # non-autonomous: the clock starts at t0 (as in Simulator.run)
        if state0 is None:
            initial = {"t0": t0} | initial
        elif "clock" not in state0:
            state0 = dict(state0) | {"clock": [t0, 0.0]}
    threads = default_threads() if threads is None else threads
    threads = positive_int(threads, "threads")
    P, nP = _param_matrix(sim, params)
    U = _input_array(sim, u, steps)
    lead = {"params": nP, "u": U.shape[0]}
    if state0 is not None:
        lead |= {f"state0[{k!r}]": _members(v, sim.eqs.state.sizes.get(k), f"state0[{k!r}]")
                 for k, v in dict(state0).items()}
    sizes = sim.eqs.initial_data.sizes
    for k, v in initial.items():   # members per initial-data block (q0= or q=, as _data_matrix reads them)
        lead[k] = _members(v, sizes.get(k[:-1] if k.endswith("0") and k[:-1] in sizes else k), f"initial data {k}")
    B = _batch_size(lead)
    if check_initial and state0 is None and sim.functions.legendre is not None:
        _check_legendre(sim, _data_matrix(sim, B, initial), P, h, B)
    start = time.perf_counter()
    if sim.library is not None:   # initial states in C too, unless the members start from states
        D = _data_matrix(sim, B, initial) if state0 is None else None
        x0, zg0 = (None, None) if D is not None else _initial_states(sim, P, h, B, state0, check_initial, initial)
        X, Z, R, INV, fail, extra = _run_c(sim, x0, zg0, D, check_initial, U, P, h, steps, B, threads, verbose)
    else:
        x0, zg0 = _initial_states(sim, P, h, B, state0, check_initial, initial)
        X, Z, R, INV, fail, extra = _run_vm(sim, x0, zg0, U, P, h, steps, B, threads)
    wall = time.perf_counter() - start
    return _assemble(sim, X, Z, R, INV, np.broadcast_to(U, (B, steps, U.shape[2])), P, B, h, wall, fail, extra, t0)


def _run_c(sim, x0, zg0, D, check, U, P, h, steps, B, threads, verbose=False):
    """Every member through the compiled kernel (``<name>_run_many``): from its initial data D
    (initial state, consistency check, run and output checks all in C), or from x0, zg0."""
    with progress_bar(B, verbose=verbose, desc=f"{sim.eqs.name} batch", unit="member") as bar:
        X, Z, R, INV, NIT, TOL, CONS, FAIL, x0 = sim.kernel.run_members(
            steps=steps, D=D, x0=x0, zg0=zg0, U=U, P=P, h=h, check=check, threads=threads, bar=bar)
    if (FAIL == -2).any():
        raise MemoryError(f"{sim.eqs.name}: the compiled driver could not allocate its work arrays "
                          f"(members {np.flatnonzero(FAIL == -2)[:10].tolist()})")
    if check and (FAIL == -4).any():
        _check_consistency(sim, CONS.T)
    extra = {"newton_iterations": NIT, "tolerance": TOL}
    start = np.flatnonzero((FAIL == -3) | (FAIL == -5))
    if start.size:   # members that could not start: failed at step 0, every row NaN
        extra["_start"] = {int(b): ("evaluating the initial state failed" if FAIL[b] == -3 else
                                    f"the initial state {x0[b]} computed from the initial data is not finite "
                                    "(check the parameters: e.g. a zero mass or length)") for b in start}
        for a in (X, Z, R, INV, TOL):
            a[start] = np.nan
        NIT[start] = 0
        FAIL[start] = 0
    return X, Z, R, INV, FAIL, extra


def _run_vm(sim, x0, zg0, U, P, h, steps, B, threads):
    """The simulator's own VM chunk Function, mapped over the members (solvers/_vm.py)."""
    X, Z, R, INV, fail = sim.vm.run_members(x0, zg0, U, P, h, steps, threads)
    return X, Z, R, INV, fail, {}


def _assemble(sim, X, Z, R, INV, U, P, B, h, wall, fail, extra, t0=0.0) -> BatchTrajectory:
    e = sim.eqs
    elapsed = h * np.arange(R.shape[1] + 1)
    t = t0 + elapsed
    if sim.layout.clock is not None and B:   # non-autonomous: read the start times off the members' clocks
        starts = X[:, 0, sim.layout.clock] + X[:, 0, sim.layout.clock + 1] * h
        known = starts[np.isfinite(starts)]        # (a member refused at its start has NaN)
        if known.size and np.any(known != known[0]):
            t = starts[:, None] + elapsed           # one row of times per member
        elif known.size:
            t = known[0] + elapsed
    start_errors = extra.pop("_start", {})
    tol_applied = extra.get("tolerance")
    errors = np.full(B, "", dtype=object)
    for b in np.flatnonzero(fail >= 0):
        if b in start_errors:
            errors[b] = start_errors[b]
            continue
        k = int(fail[b])
        r = R[b, k]
        nit = extra.get("newton_iterations")
        code = -int(nit[b, k]) if nit is not None and nit[b, k] < 0 else 0
        if code > 1:  # the driver's own diagnosis
            what = f"step failed: {failure_reason(code)}"
        elif not math.isfinite(r) or not np.all(np.isfinite(X[b, k + 1])):
            what = "is not finite (singular Newton matrix or overflow)"
        else:
            limit = sim.tol if tol_applied is None else tol_applied[b, k]
            what = f"{r:.3e} is above tol = {limit:.1e} after {sim.functions.max_iter} iterations"
        errors[b] = f"Newton failed at step {k} (t = {(t[b] if t.ndim == 2 else t)[k]:.6g}): " + (what if code > 1 else f"the residual {what}")
        # rows after the failure were not computed: NaN, not leftovers
        X[b, k + 2:] = np.nan
        for a in (Z, R):
            a[b, k + 1:] = np.nan
        INV[b, k:] = np.nan  # the driver evaluates no invariants at a failed step
        for name, a in extra.items():
            a[b, k + 1:] = 0 if a.dtype.kind == "i" else np.nan
    if tol_applied is not None:
        ok = fail < 0
        above = tol_applied[ok] > sim.tol
        if above.any():
            warn_once(  # once per simulator, like Simulator.run's: a sweep's many batches report it once
                sim, "tol below round-off (batch)",
                f"{e.name}: tol = {sim.tol:.1e} is below the round-off level of the residual at "
                f"{int(above.sum())} steps of the batch; they were accepted where Newton stagnated, at residuals "
                f"up to {tol_applied[ok].max():.1e} (per step: traj.extra['tolerance']). Compile with a tol above "
                "that level to silence this (shown once per simulator).", AccuracyWarning, stacklevel=4)

    def split(arr, blocks):
        out, i = {}, 0
        for name, size in blocks.items():
            out[name] = arr[..., i:i + size]
            i += size
        return out

    inv, i = {}, 0
    for name, size in sim.functions.invariant_sizes.items():
        a = INV[..., i:i + size]
        inv[name] = a[..., 0] if size == 1 else a
        i += size
    labels = {name: list(syms) for name, syms in sim.layout.labels.items()}
    return BatchTrajectory(
        t=t, h=h, states=split(X, e.state.sizes), unknowns=split(Z, e.unknowns.sizes),
        inputs=split(np.ascontiguousarray(U), e.inputs.sizes), residual=R, invariants=inv,
        params={s: np.broadcast_to(P[:, j], (B,)).copy() for j, s in enumerate(sim.layout.binder.names)},
        tol=sim.tol, backend=sim.backend, wall_time=wall, extra=extra,
        failed_step=np.asarray(fail, dtype=np.int64), error=errors.astype(str), labels=labels)
