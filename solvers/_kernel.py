"""One compiled library bound once: its entry points, the buffers a run writes, the chunked loop.

A :class:`Kernel` binds the C entry points of one library (``<name>_run_every``,
``<name>_simulate_packed``, ``<name>_run_many``, ``<name>_init``, ``<name>_residual``; the
calling convention is in ``solvers/native``) when a :class:`~dmech.solvers.Simulator` is made or
unpickled. Both ``Simulator.run`` and ``run_batch`` call it; nothing per run is kept on it, so one
kernel runs from many threads at once (each ctypes call releases the GIL).
"""
from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .native import _abi
from .native._codegen import Library
from ._trajectory import SolverError

__all__ = ["Kernel", "CFunction", "RunResult", "first_bad", "singular", "layout", "allocate", "keep_every",
           "split_members", "memory_message", "PHYSICAL_MEMORY", "F8"]

VOID = ctypes.c_void_p
F8 = 8                       # bytes per double (and per long long)
CHUNK_SECONDS = 0.05         # a long run returns to Python about this often (Ctrl-C, other signals)
FIRST_CHUNK = 1024           # steps in the first chunk, before the cost per step is known
STEPS_PER_CALL = 200_000     # batch: steps per C call of one thread, so that Ctrl-C lands within ~0.2 s


class CFunction:
    """A function CasADi generated in C, called through ctypes by address (no CasADi call, no
    sympy). Work space is allocated per call, so concurrent calls from threads are independent."""

    def __init__(self, cdll: ctypes.CDLL, name: str):
        self.name = name
        self.f = getattr(cdll, name)
        self.f.restype = ctypes.c_int
        self.f.argtypes = [VOID, VOID, VOID, VOID, ctypes.c_int]
        work = getattr(cdll, f"{name}_work")
        work.restype = ctypes.c_int
        sz = [ctypes.c_longlong() for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        self.n_arg, self.n_res, self.n_iw, self.n_w = (int(s.value) for s in sz)

    def __call__(self, args: Sequence[int], res: Sequence[int]) -> int:
        na = max(self.n_arg, len(args))
        ptr = (VOID * (na + max(self.n_res, len(res))))(*args, *([None] * (na - len(args))), *res)
        work = (ctypes.c_double * (self.n_iw + self.n_w + 1))()    # iw (8-byte ints), then w
        p, w = ctypes.addressof(ptr), ctypes.addressof(work)
        return self.f(p, p + F8 * na, w, w + F8 * self.n_iw, 0)


@dataclass
class RunResult:
    """What one run produced (local to the call: nothing per run is kept on the Simulator)."""

    X: np.ndarray          # stored states (rows 0, k, 2k, ...)
    Z: np.ndarray          # unknowns of the stored steps
    R: np.ndarray          # max residual over each block of k steps
    INV: np.ndarray
    U: np.ndarray
    extra: dict
    fail: int = -1         # first failed step (absolute index), -1 if none
    reason: str = ""       # "tol", "nonfinite", "singular" or "code<n>" (the driver's failure code n)
    residual: float = math.nan   # the failed step's residual and the tolerance applied to it
    tol: float = math.nan

    def marked(self) -> "RunResult":
        """This result with the failed step's invariants as NaN (not computed: the C driver stops
        before evaluating them, and the VM's values at an unconverged iterate mean nothing either).
        The failed step's state and unknowns stay the last Newton iterate, its residual says how
        far that is from a solution."""
        if self.fail < 0 or not len(self.INV):
            return self
        INV = np.array(self.INV, dtype=float)
        INV[-1] = np.nan
        return dataclasses.replace(self, INV=INV)


def first_bad(X1: np.ndarray, Z: np.ndarray, R: np.ndarray, INV: np.ndarray | None = None) -> int:
    """Index of the first step whose next state, unknowns, residual (or invariants, where given:
    the VM; the C driver checks its own) is not finite, else -1.

    Checked in numpy, so it holds even when user cflags such as -ffast-math remove the C
    driver's own isfinite tests."""
    bad = ~np.isfinite(R)
    if INV is not None and INV.size:
        bad |= ~np.isfinite(INV).all(axis=1)
    if X1.size:
        bad |= ~np.isfinite(X1).all(axis=1)
    if Z.size:
        bad |= ~np.isfinite(Z).all(axis=1)
    return int(np.argmax(bad)) if bad.any() else -1


def singular(J: np.ndarray) -> np.ndarray:
    """For a stack of Newton matrices (n, m, m): which are numerically singular.

    Rows are equilibrated first (constraint rows and dynamics rows have different scales); a
    matrix is singular when its smallest singular value is below m eps times its largest, the
    tolerance of ``numpy.linalg.matrix_rank``."""
    if J.shape[-1] == 0:
        return np.zeros(J.shape[0], dtype=bool)
    scale = np.abs(J).max(axis=2, keepdims=True)
    zero_row = (scale[..., 0] == 0).any(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        Js = J / np.where(scale == 0, 1.0, scale)
    ok = np.isfinite(Js).all(axis=(1, 2))
    s = np.zeros((J.shape[0], J.shape[-1]))
    if ok.any():
        s[ok] = np.linalg.svd(Js[ok], compute_uv=False)
    return zero_row | ~ok | (s[:, -1] <= J.shape[-1] * np.finfo(float).eps * s[:, 0])


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


PHYSICAL_MEMORY = _physical_memory()


def memory_message(name: str, steps: int, k: int, need: int, total: int) -> str:
    per = need / max(steps // k, 1)
    fit = f"; this machine has {total / 2**30:.1f} GiB" if total else ""
    sugg = max(2, math.ceil(need / (0.25 * total))) if total else 10
    return (f"{name}: a run of {steps} steps storing every {k} step(s) needs "
            f"{need / 2**30:.2f} GiB for its outputs ({per:.0f} bytes per stored step){fit}. Pass "
            f"store_every=k to keep every k-th step (e.g. store_every={sugg} needs about "
            f"{need / sugg / 2**30:.2f} GiB), or run fewer steps at a time (restart with state0=).")


def allocate(name: str, sizes: dict[str, int], steps: int, k: int, chunk_rows: int) -> np.ndarray:
    """The output arrays of a run (rows kept every k steps) and a chunk scratch for k > 1, as one buffer."""
    nx, nz, ninv = sizes["x"], sizes["z"], sizes["inv"]
    m = steps // k
    per_step = nz + ninv + 3                   # Z, INV, R, TOL, NIT
    kept = (m + 1) * nx + m * per_step
    scratch = 0 if k == 1 else (chunk_rows + 1) * nx + chunk_rows * per_step
    tail = 2 * nx + nz + ninv + sizes["p"] + 1             # current state, guess, post's outputs, P
    need = F8 * (kept + scratch + tail)
    total = PHYSICAL_MEMORY
    if total and need > total:
        raise MemoryError(memory_message(name, steps, k, need, total))
    try:
        return np.empty(kept + scratch + tail)
    except MemoryError:
        raise MemoryError(memory_message(name, steps, k, need, total)) from None


def layout(buf: np.ndarray, rows: int, nx: int, nz: int, ninv: int, at: int = 0):
    """Views X (rows+1, nx), Z, R, TOL, INV, NIT (rows, ...) at ``at`` in ``buf``; X|Z|R are
    contiguous so one sum checks them all for NaN/inf."""
    sizes = ((rows + 1) * nx, rows * nz, rows, rows, rows * ninv, rows)
    offs = [at]
    for n in sizes:
        offs.append(offs[-1] + n)
    o = offs
    X = buf[o[0]:o[1]].reshape(rows + 1, nx)
    Z = buf[o[1]:o[2]].reshape(rows, nz)
    INV = buf[o[4]:o[5]].reshape(rows, ninv)
    return (X, Z, buf[o[2]:o[3]], buf[o[3]:o[4]], INV, buf[o[5]:o[6]].view(np.int64)), tuple(offs)


def keep_every(g, c, k, src, dst) -> None:
    """Copy the rows of steps g..g+c-1 (chunk ``src``) that a run storing every k-th keeps."""
    Xs, Zs, Rs, TOLs, INVs, NITs = src
    X, Z, R, TOL, INV, NIT = dst
    i = np.arange((-g) % k, c, k)                  # steps g + i with (g + i) % k == 0
    j = (g + i) // k
    Z[j], TOL[j], INV[j], NIT[j] = Zs[i], TOLs[i], INVs[i], NITs[i]
    r = np.arange((-g) % k or k, c + 1, k)         # states g + r with (g + r) % k == 0
    X[(g + r) // k] = Xs[r]
    if g == 0:
        X[0] = Xs[0]
    with np.errstate(invalid="ignore"):   # a failed step's NaN residual is kept as NaN
        np.maximum.at(R, (g + np.arange(c)) // k, Rs[:c])


def split_members(call: Callable[[int, int], None], B: int, per_call: int, threads: int) -> None:
    """Run ``call(b0, b1)`` over ranges of members covering 0..B, on ``threads`` threads."""
    ranges = iter([(b, min(b + per_call, B)) for b in range(0, B, per_call)])
    if threads == 1 or B <= per_call:
        for b0, b1 in ranges:  # Ctrl-C lands between ranges
            call(b0, b1)
        return
    lock, stop, errors = threading.Lock(), threading.Event(), []

    def worker():
        try:
            while not stop.is_set():
                with lock:
                    r = next(ranges, None)
                if r is None:
                    return
                call(*r)
        except BaseException as e:  # pragma: no cover - a ctypes call does not raise
            errors.append(e)
            stop.set()

    pool = [threading.Thread(target=worker, daemon=True) for _ in range(min(threads, math.ceil(B / per_call)))]
    for t in pool:
        t.start()
    try:
        for t in pool:
            while t.is_alive():
                t.join(0.05)
    except KeyboardInterrupt:
        stop.set()  # the running ranges finish (each is short); nothing half-written is returned
        for t in pool:
            t.join()
        raise
    if errors:
        raise errors[0]


class Kernel:
    """The entry points of one compiled library, bound once (see the module docstring).

    Parameters
    ----------
    library : Library
        The compiled library (its manifest names the equations).
    name : str
        The equations' name (the prefix of every C symbol).
    sizes : dict
        Block sizes (``StepFunctions.sizes``): x, z, u, p, d, cons, inv.
    tol : float
        Newton tolerance.
    max_iter : int
        Newton iterations per step.
    """

    def __init__(self, library: Library, name: str, sizes: dict[str, int], tol: float, max_iter: int):
        cdll = library.cdll
        self.library, self.name, self.sizes, self.tol, self.max_iter = library, name, dict(sizes), tol, max_iter
        self.run_every = _abi.bind(cdll, name, "run_every")
        self.simulate_packed = _abi.bind(cdll, name, "simulate_packed")
        self.run_many = _abi.bind(cdll, name, "run_many")
        self.init = CFunction(cdll, f"{name}_init")
        # the compiled residual returns (r, x_next, zg_next): the next guess between chunks
        self.post = CFunction(cdll, f"{name}_residual")

    # -- initial state -----------------------------------------------------------------------------
    def init_values(self, data: np.ndarray, p: np.ndarray, h: float):
        """(x0, zg0, consistency) from the flat initial data ``data``, in C."""
        s = self.sizes
        nd, npar, nx, nz, nc = s["d"], s["p"], s["x"], s["z"], s["cons"]
        buf = (ctypes.c_double * (nd + npar + 1 + nx + nz + nc))()
        v = np.frombuffer(buf, dtype=float)
        v[:nd] = data
        v[nd:nd + npar] = p
        v[nd + npar] = h
        a = ctypes.addressof(buf)
        o = nd + npar + 1
        if self.init((a, a + F8 * nd, a + F8 * (nd + npar)),
                     (a + F8 * o, a + F8 * (o + nx), a + F8 * (o + nx + nz))):
            raise SolverError(f"{self.name}: evaluating the initial state failed")
        return v[o:o + nx], v[o + nx:o + nx + nz], v[o + nx + nz:]

    # -- one run in chunks ---------------------------------------------------------------------------
    def run_chunks(self, x0, zg0, U, p, h, steps, k, bar) -> RunResult:
        """The C loop in chunks of steps (about CHUNK_SECONDS each), each chunk starting from the
        last state with the Newton guess the driver itself would have used: bit-identical to one
        call. Between chunks Python can take Ctrl-C and move the progress bar."""
        s = self.sizes
        nx, nz, nu, ninv = s["x"], s["z"], s["u"], s["inv"]
        chunk = min(steps, FIRST_CHUNK)
        scratch_rows = min(steps, 1 << 16) if k > 1 else 0
        buf = allocate(self.name, s, steps, k, scratch_rows)
        m = steps // k
        (X, Z, R, TOL, INV, NIT), offs = layout(buf, m, nx, nz, ninv)
        if k > 1:
            (Xs, Zs, Rs, TOLs, INVs, NITs), offs = layout(buf, scratch_rows, nx, nz, ninv, offs[-1])
            R[:] = 0.0
        o = offs[-1]
        po = o + 2 * nx + nz + ninv                     # after cur, zg and post's (discarded) outputs
        cur, zg = buf[o:o + nx], buf[o + nx:o + nx + nz]
        cur[:] = x0
        zg[:] = zg0
        buf[po:po + len(p)] = p
        a = buf.ctypes.data
        ua = U.ctypes.data if nu else a                 # any valid address for an empty array
        pa = a + F8 * po
        cur_a, zg_a = a + F8 * o, a + F8 * (o + nx)
        carry = np.zeros(_abi.carry_size(nz))           # what one step hands the next (zero: nothing yet)
        g, fail, reason = 0, -1, ""
        while g < steps:
            c = min(chunk, steps - g, scratch_rows if k > 1 else steps)
            if k == 1:
                ptrs = (a + F8 * (offs[0] + g * nx), a + F8 * (offs[1] + g * nz), a + F8 * (offs[2] + g),
                        a + F8 * (offs[4] + g * ninv), a + F8 * (offs[5] + g), a + F8 * (offs[3] + g))
            else:
                ptrs = (a + F8 * offs[0], a + F8 * offs[1], a + F8 * offs[2], a + F8 * offs[4],
                        a + F8 * offs[5], a + F8 * offs[3])
            t0 = time.perf_counter()
            rc = self.run_every(c, k, (-g) % k, cur_a, zg_a, ua + F8 * g * nu, pa, h, self.tol,
                                self.max_iter, *ptrs, carry.ctypes.data)
            elapsed = time.perf_counter() - t0
            if rc == -2:
                raise MemoryError(f"{self.name}: the compiled driver could not allocate its work arrays")
            Xc, Zc, Rc, TOLc, INVc, NITc = ((X[g:], Z[g:], R[g:], TOL[g:], INV[g:], NIT[g:]) if k == 1 else
                                            (Xs, Zs, Rs, TOLs, INVs, NITs))
            done = c if rc < 0 else int(rc) + 1
            region = Xc[1:done + 1], Zc[:done], Rc[:done]
            if k == 1 and g == 0 and done == steps:     # X|Z|R are contiguous: one reduction
                total = buf[offs[0]:offs[3]].sum()
            else:
                total = region[0].sum() + region[1].sum() + region[2].sum()
            bad = -1 if math.isfinite(total) else first_bad(*region)
            if bad >= 0:
                fail, reason = g + bad, "nonfinite"
            elif rc >= 0:   # the driver's failure code is NIT[k] = -code
                fail, reason = g + int(rc), _abi.failure_kind(int(NITc[int(rc)]))
            last = (done - 1) if fail < 0 else (fail - g)
            if k > 1:
                keep_every(g, last + 1, k, (Xs, Zs, Rs, TOLs, INVs, NITs), (X, Z, R, TOL, INV, NIT))
            if fail >= 0:
                return RunResult(X[:(fail + 1) // k + 1], Z[:fail // k + 1], R[:fail // k + 1], INV[:fail // k + 1],
                                 U[::k][:fail // k + 1], {"newton_iterations": NIT[:fail // k + 1],
                                                          "tolerance": TOL[:fail // k + 1]},
                                 fail, reason, float(Rc[fail - g]), float(TOLc[fail - g]))
            g += c
            bar.update(c)
            if g < steps:   # the next chunk starts from the last state with the driver's own guess
                cur[:] = Xc[c]
                zin = (a + F8 * (offs[1] + (c - 1) * nz)) if k > 1 else (a + F8 * (offs[1] + (g - 1) * nz))
                xin = (a + F8 * (offs[0] + (c - 1) * nx)) if k > 1 else (a + F8 * (offs[0] + (g - 1) * nx))
                hb = ctypes.c_double(h)
                if self.post((zin, xin, ua + F8 * (g - 1) * nu, pa, ctypes.addressof(hb)), (None, None, zg_a)):
                    raise SolverError(f"{self.name}: evaluating the update failed at step {g - 1}")
                chunk = max(64, min(1 << 22, int(c * CHUNK_SECONDS / max(elapsed, 1e-9))))
        return RunResult(X, Z, R, INV, U[::k] if k > 1 else U, {"newton_iterations": NIT[:m], "tolerance": TOL[:m]})

    # -- a batch of members ----------------------------------------------------------------------------
    def run_members(self, *, steps: int, D, x0, zg0, U, P, h: float, check: bool, threads: int, bar):
        """Every member through ``<name>_run_many``: from its initial data D (initial state,
        consistency check, run and output checks all in C), or from x0, zg0 when D is None.
        Returns (X, Z, R, INV, NIT, TOL, CONS, FAIL) with a leading member axis."""
        s = self.sizes
        B = x0.shape[0] if D is None else D.shape[0]
        X = np.empty((B, steps + 1, s["x"]))
        Z = np.empty((B, steps, s["z"]))
        R = np.empty((B, steps))
        INV = np.empty((B, steps, s["inv"]))
        NIT = np.empty((B, steps), dtype=np.int64)
        TOL = np.empty((B, steps))
        FAIL = np.empty(B, dtype=np.int64)
        INFO = np.zeros((B, 2), dtype=np.int64)
        CONS = np.zeros((B, s["cons"]))
        if x0 is None:
            x0, zg0 = np.empty((B, s["x"])), np.empty((B, s["z"]))
        x0, zg0 = np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(zg0, dtype=float)
        Uc, Pc = np.ascontiguousarray(U), np.ascontiguousarray(P)
        dummy = np.zeros(1)

        def ptr(a):
            return (a if a.size else dummy).ctypes.data

        sU = 0 if U.shape[0] == 1 else steps * s["u"]
        sP = 0 if P.shape[0] == 1 else s["p"]
        Dp = None if D is None else ptr(np.ascontiguousarray(D))
        args = (steps, Dp, s["d"], ptr(x0), ptr(zg0), ptr(Uc), sU, ptr(Pc), sP, h, self.tol, self.max_iter,
                _abi.CONSISTENCY_TOL, int(bool(check)), ptr(X), ptr(Z), ptr(R), ptr(INV), ptr(NIT), ptr(TOL),
                ptr(CONS), ptr(FAIL), ptr(INFO))
        per_call = max(1, min(math.ceil(B / (4 * threads)), STEPS_PER_CALL // steps))
        fn = self.run_many

        def call(b0, b1):
            fn(b0, b1, *args)
            bar.update(b1 - b0)   # tqdm's update is thread-safe

        split_members(call, B, per_call, threads)
        return X, Z, R, INV, NIT, TOL, CONS, FAIL, x0
