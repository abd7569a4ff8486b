"""compile() and the Simulator: the N-step loop runs in compiled C (or CasADi's VM).

The C backend compiles CasADi's code for the residual, its Jacobian and the update together
with a small driver, ``<name>_run`` (solvers/_driver.py), that loops over the steps with Newton's
method and stops at the first step whose residual is above the tolerance or not finite. Python
calls it once per trajectory through ctypes, so no per-step work crosses into Python. The VM
backend runs the same equations through CasADi's ``fast_newton`` inside ``mapaccum``.
"""
from __future__ import annotations

import ctypes
import math
import os
import time
from dataclasses import dataclass, field, fields as _dataclass_fields
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from dmech.derive import DiscreteEquations

from dmech.solvers.native._batch_driver import HEADER, batch_source
from dmech.solvers.native._codegen import (DEFAULT_CFLAGS, CompileError, Library, build_library, build_sources, find_compiler,
                       library_sources, open_library, warn_fallback)
from dmech.solvers.native._driver import carry_size, driver_source, failure_reason
from dmech.solvers.native._export import export_c, exported_functions, manifest
from ._progress import AccuracyWarning, progress_bar, warn_once
from ._functions import StepFunctions, build_functions
from ._params import ParamBinder, real_array as _floats   # _floats: the name _batch imports too
from dmech.derive._errors import DmechError

__all__ = ["compile", "export_c", "Simulator", "Trajectory", "SolverError", "driver_source"]


class SolverError(DmechError, RuntimeError):
    """A step failed (residual above tolerance or non-finite). ``trajectory`` holds the steps
    up to and including the failed one; ``step`` is its index."""

    def __init__(self, msg: str, step: int | None = None, trajectory: "Trajectory | None" = None):
        super().__init__(msg)
        self.step = step
        self.trajectory = trajectory


@dataclass
class Trajectory:
    """A discrete trajectory: ``traj["q"]`` etc. for state, unknown and input blocks.

    Attributes
    ----------
    t : ndarray (N+1,)
        t0 + k h; for non-autonomous equations read from the carried clock (t_0, k), i.e. exactly
        the times the steps used.
    h : float
    states : dict name -> ndarray (N+1, size)
    unknowns : dict name -> ndarray (N, size), solved at each step (e.g. q_next, multipliers)
    inputs : dict name -> ndarray (N, size)
    residual : ndarray (N,)
        max |residual| reached at each step (with ``store_every=k``: the largest over each block
        of k steps, one entry per stored step).
    invariants : dict name -> ndarray (N,) or (N, size), evaluated at each step
    params : dict
    extra : dict
        C backend: ``newton_iterations`` and the ``tolerance`` applied at each step.
    """

    t: np.ndarray
    h: float
    states: dict[str, np.ndarray]
    unknowns: dict[str, np.ndarray]
    inputs: dict[str, np.ndarray]
    residual: np.ndarray
    invariants: dict[str, np.ndarray]
    params: dict
    tol: float
    backend: str
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)
    store_every: int = 1

    # -- the lazy form of short compiled runs (_lazy_trajectory): fields made on first access --
    def __getattr__(self, name):
        raw = self.__dict__.get("_raw")
        if raw is None or name not in _LAZY:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        d = self.__dict__
        d[name] = value = _lazy_field(name, d["h"], *raw)
        if _LAZY.issubset(d):   # everything made: the plain form, fields in declaration order
            fields = {k: d[k] for k in _FIELDS}
            d.clear()
            d.update(fields)
        return value

    def __getstate__(self) -> dict:
        if "_raw" in self.__dict__:
            for name in _LAZY:
                getattr(self, name)
        return dict(self.__dict__)

    def __getitem__(self, name: str) -> np.ndarray:
        for blocks in ("states", "unknowns", "inputs"):   # one at a time: a lazy one makes only what it needs
            d = getattr(self, blocks)
            if name in d:
                return d[name]
        raise KeyError(f"no block {name!r}; states {list(self.states)}, unknowns {list(self.unknowns)}, "
                       f"inputs {list(self.inputs)}")

    @property
    def steps(self) -> int:
        """Steps taken (``store_every`` times the number of stored steps)."""
        return len(self.residual) * self.store_every

    @property
    def max_residual(self) -> float:
        """Largest Newton residual (max norm) over all steps."""
        return float(self.residual.max()) if self.residual.size else 0.0

    # -- save and load (solvers/_storage.py): exact round trips, batches included ------------------
    def to_xarray(self):
        """This trajectory as an ``xarray.Dataset`` (dims ``time``, ``step``, ``<block>_dim``, and
        ``member`` for a batch); save it with ``.to_netcdf(path, engine="h5netcdf")``."""
        from ._storage import table_to_dataset, trajectory_table

        return table_to_dataset(trajectory_table(self))

    def to_npz(self, path) -> Path:
        """Write this trajectory to a ``.npz`` file (no pickles); read it with :meth:`from_npz`."""
        from ._storage import save_npz, trajectory_table

        return save_npz(trajectory_table(self), path)

    @classmethod
    def from_xarray(cls, ds) -> "Trajectory":
        """The trajectory (or ``BatchTrajectory``) that :meth:`to_xarray` made ``ds`` from."""
        from ._storage import dataset_to_table, trajectory_from_table

        return trajectory_from_table(dataset_to_table(ds))

    @classmethod
    def from_npz(cls, path) -> "Trajectory":
        """The trajectory (or ``BatchTrajectory``) saved by :meth:`to_npz`."""
        from ._storage import load_npz, trajectory_from_table

        return trajectory_from_table(load_npz(path))

    def __repr__(self) -> str:
        return (f"Trajectory({self.steps} steps, h={self.h}, backend={self.backend}, "
                f"max residual {self.max_residual:.2e}, states {list(self.states)})")


_LAZY = frozenset(("t", "states", "unknowns", "inputs", "residual", "invariants", "params", "extra"))
_FIELDS = tuple(f.name for f in _dataclass_fields(Trajectory))


def _lazy_field(name: str, h: float, buf: np.ndarray, n: int, U: np.ndarray, p: np.ndarray, t0: float, w):
    """One field of a lazy Trajectory (see _lazy_trajectory) from its run's packed buffer."""
    nx, nz, ninv = w.nx, w.nz, w.ninv
    o1 = w.base + (n + 1) * nx
    o2 = o1 + n * nz
    o3 = o2 + n
    o4 = o3 + n
    if name == "states":
        X = buf[w.base:o1].reshape(n + 1, nx)
        return {k: X[:, a:b] for k, a, b in w.states}
    if name == "unknowns":
        Z = buf[o1:o2].reshape(n, nz)
        return {k: Z[:, a:b] for k, a, b in w.unknowns}
    if name == "inputs":
        return {k: U[:, a:b] for k, a, b in w.inputs}
    if name == "residual":
        return buf[o2:o3]
    o5 = o4 + n * ninv
    if name == "invariants":
        INV = buf[o4:o5].reshape(n, ninv)
        return {k: INV[:, a] if b - a == 1 else INV[:, a:b] for k, a, b in w.invariants}
    if name == "params":
        return dict(zip(w.names, p))
    if name == "extra":
        return {"newton_iterations": buf[o5:o5 + n].view(np.int64), "tolerance": buf[o3:o4]}
    if w.clock is None:   # name == "t"
        return t0 + h * np.arange(n + 1)
    X = buf[w.base:o1].reshape(n + 1, nx)
    return X[:, w.clock] + X[:, w.clock + 1] * h


class _Wrapping:
    """How the packed buffer of one compiled run maps onto Trajectory fields (built once per
    Simulator; plain tuples, so it pickles)."""

    __slots__ = ("states", "unknowns", "inputs", "invariants", "names", "clock", "nx", "nz", "ninv", "base")

    def __init__(self, states, unknowns, inputs, invariants, names, clock, nx, nz, ninv, base):
        self.states, self.unknowns, self.inputs, self.invariants = states, unknowns, inputs, invariants
        self.names, self.clock, self.nx, self.nz, self.ninv, self.base = names, clock, nx, nz, ninv, base

    def __reduce__(self):
        return (_Wrapping, tuple(getattr(self, k) for k in self.__slots__))


def _lazy_trajectory(buf: np.ndarray, n: int, U: np.ndarray, p: np.ndarray, t0: float, h: float, tol: float,
                     wall: float, wrap: _Wrapping) -> Trajectory:
    """The :class:`Trajectory` of a short compiled run: its arrays are views of the run's one
    buffer, made on first access (``Trajectory.__getattr__``), so a run call costs the C work
    plus microseconds. It behaves, compares and pickles like an eagerly built one."""
    traj = object.__new__(Trajectory)
    d = traj.__dict__
    d["h"], d["tol"], d["backend"], d["wall_time"], d["store_every"] = h, tol, "c", wall, 1
    d["_raw"] = (buf, n, U, p, t0, wrap)
    return traj


_VOID = ctypes.c_void_p
_F8 = 8                      # bytes per double (and per long long)
_CHUNK_SECONDS = 0.05        # a long run returns to Python about this often (Ctrl-C, other signals)
_FIRST_CHUNK = 1024          # steps in the first chunk, before the cost per step is known


class _CFunction:
    """A function CasADi generated in C, called through ctypes by address (no CasADi call, no
    sympy). Work space is allocated per call, so concurrent calls from threads are independent."""

    def __init__(self, cdll: ctypes.CDLL, name: str):
        self.name = name
        self.f = getattr(cdll, name)
        self.f.restype = ctypes.c_int
        self.f.argtypes = [_VOID, _VOID, _VOID, _VOID, ctypes.c_int]
        work = getattr(cdll, f"{name}_work")
        work.restype = ctypes.c_int
        sz = [ctypes.c_longlong() for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        self.n_arg, self.n_res, self.n_iw, self.n_w = (int(s.value) for s in sz)

    def __call__(self, args: Sequence[int], res: Sequence[int]) -> int:
        na = max(self.n_arg, len(args))
        ptr = (_VOID * (na + max(self.n_res, len(res))))(*args, *([None] * (na - len(args))), *res)
        work = (ctypes.c_double * (self.n_iw + self.n_w + 1))()    # iw (8-byte ints), then w
        p, w = ctypes.addressof(ptr), ctypes.addressof(work)
        return self.f(p, p + _F8 * na, w, w + _F8 * self.n_iw, 0)


@dataclass
class _Run:
    """What one run produced (local to the call: nothing per run is kept on the Simulator)."""

    X: np.ndarray          # stored states (rows 0, k, 2k, ...)
    Z: np.ndarray          # unknowns of the stored steps
    R: np.ndarray          # max residual over each block of k steps
    INV: np.ndarray
    U: np.ndarray
    extra: dict
    fail: int = -1         # first failed step (absolute index), -1 if none
    reason: str = ""       # "tol", "nonfinite" or "singular"


def _first_bad(X1: np.ndarray, Z: np.ndarray, R: np.ndarray) -> int:
    """Index of the first step whose next state, unknowns or residual is not finite, else -1.

    Checked in numpy, so it holds even when user cflags such as -ffast-math remove the C
    driver's own isfinite tests."""
    bad = ~np.isfinite(R)
    if X1.size:
        bad |= ~np.isfinite(X1).all(axis=1)
    if Z.size:
        bad |= ~np.isfinite(Z).all(axis=1)
    return int(np.argmax(bad)) if bad.any() else -1


def _singular(J: np.ndarray) -> np.ndarray:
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


def _positive_int(value, what: str) -> int:
    if type(value) is int and value >= 1:
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def _positive_real(value, what: str) -> float:
    if type(value) is float and 0.0 < value < math.inf:
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{what} must be a positive finite number, got {value!r}")
    return float(value)


def _finite(a: np.ndarray) -> bool:
    """All entries finite (one reduction; the entry-wise test only when the sum overflows)."""
    return math.isfinite(a.sum()) or bool(np.isfinite(a).all())


def _vector(value, size: int, what: str, finite: bool = True) -> np.ndarray:
    """A finite float vector of exactly ``size`` entries (no broadcasting)."""
    a = _floats(value, what).reshape(-1)
    if a.size != size:
        raise ValueError(f"{what} has {a.size} entries, expected {size}")
    if finite and not _finite(a):
        raise ValueError(f"{what} is not finite: {a}")
    return a


class Simulator:
    """Compiled discrete equations: run trajectories, evaluate residuals, linearise steps.

    Build with :func:`compile`. ``backend`` is ``'c'`` (generated C, loop in C) or ``'vm'``
    (CasADi's virtual machine, loop in ``mapaccum`` chunks).

    Everything a run needs is prepared here, once: parameter order, block layout, the C entry
    points. A run keeps nothing on the Simulator, so one Simulator can run from many threads at
    once (the C loop releases the GIL), and it pickles: the other process re-opens the library by
    its content hash, or rebuilds it from the shipped CasADi Functions.
    """

    @property
    def step(self) -> ca.Function:
        """The Newton step in CasADi (``StepFunctions.step``, built when first used)."""
        return self.functions.step

    def __init__(self, functions: StepFunctions, backend: str, library: Library | None,
                 build: Mapping | None = None):
        self.functions = functions
        self.eqs: DiscreteEquations = functions.eqs
        self.backend = backend
        self.library = library
        self.tol = functions.tol
        self._build = dict(build or {})
        self._sizes = functions.sizes
        self._prepare()

    def _prepare(self) -> None:
        """Layouts and entry points, computed once (no sympy after this)."""
        e, f = self.eqs, self.functions
        self._binder = ParamBinder(e.params, repr(e.name))
        self._data_blocks = tuple(e.initial_data.sizes.items())
        keys: dict[str, str] = {}
        for n in e.initial_data.names:
            keys[n] = keys[f"{n}0"] = n
        self._data_keys = keys
        # component names of each block (BatchTrajectory.labels), printed once here, not per batch
        self._labels = {name: tuple(str(s) for s in syms) for blocks in (e.state, e.unknowns, e.inputs)
                        for name, syms in blocks}

        def spans(sizes):
            out, i = [], 0
            for name, size in sizes.items():
                out.append((name, i, i + size))
                i += size
            return tuple(out)

        self._state_spans = spans(e.state.sizes)
        # column of the carried clock (t_0, k) of non-autonomous equations, else None
        self._clock = next((a for name, a, _ in self._state_spans if name == "clock"), None) \
            if e.time is not None else None
        self._unknown_spans = spans(e.unknowns.sizes)
        self._input_spans = spans(e.inputs.sizes)
        self._inv_spans = spans(f.invariant_sizes)
        self._cons_spans = spans(f.consistency_sizes)
        self._chunks: dict[int, ca.Function] = {}      # caches shared by all runs (built once each)
        self._jac_maps: dict[int, ca.Function] = {}
        self._linearization: ca.Function | None = None
        self._data_solver: ca.Function | None = None
        self._run_c = self._init_c = self._post_c = self._packed = None
        s = self._sizes
        self._base = HEADER + s["p"] + s["d"] + s["x"] + s["z"] + s["cons"]   # where X starts
        self._per_step = s["x"] + s["z"] + 3 + s["inv"]                        # X, Z, R, TOL, INV, NIT
        self._max_iter = float(f.max_iter)
        self._layout_info = _Wrapping(self._state_spans, self._unknown_spans, self._input_spans, self._inv_spans,
                                      self._binder.names, self._clock, s["x"], s["z"], s["inv"], self._base)
        lib = self.library
        if lib is not None:
            name = e.name
            args = [ctypes.c_longlong, _VOID, _VOID, _VOID, _VOID, ctypes.c_double, ctypes.c_double,
                    ctypes.c_longlong, _VOID, _VOID, _VOID, _VOID, _VOID, _VOID]
            # self._run_c(n, every, first, x0, ...): chunks carry what one step hands the next, and a
            # run keeping every k-th step evaluates the invariants at those steps only
            # (solvers/templates/run_driver.c); libraries built before these entry points: fallbacks
            if hasattr(lib.cdll, f"{name}_run_every"):
                fn = getattr(lib.cdll, f"{name}_run_every")
                fn.restype, fn.argtypes = ctypes.c_longlong, [args[0], ctypes.c_longlong, ctypes.c_longlong,
                                                              *args[1:], _VOID]
                self._run_c = fn
            elif hasattr(lib.cdll, f"{name}_run_carry"):
                fn = getattr(lib.cdll, f"{name}_run_carry")
                fn.restype, fn.argtypes = ctypes.c_longlong, [*args, _VOID]
                self._run_c = lambda n, every, first, *a, _run=fn: _run(n, *a)
            else:
                fn = getattr(lib.cdll, f"{name}_run")
                fn.restype, fn.argtypes = ctypes.c_longlong, args
                self._run_c = lambda n, every, first, *a, _run=fn: _run(n, *a[:-1])
            self._init_c = _CFunction(lib.cdll, f"{name}_init")
            try:   # one whole run from initial data in C (solvers/_batch_driver.py)
                packed = getattr(lib.cdll, f"{name}_simulate_packed")
            except AttributeError:   # a library built before the entry point existed
                packed = None
            else:
                packed.restype = ctypes.c_longlong
                packed.argtypes = [ctypes.c_longlong, _VOID, _VOID]
            self._packed = packed
            # the compiled residual returns (r, x_next, zg_next): the next guess between chunks
            self._post_c = _CFunction(lib.cdll, f"{name}_residual")
            # the library holds what the driver calls; step (fast_newton) stays in the VM
            self.init = lib.external(f"{name}_init")
            self.residual = _first_output(lib.external(f"{name}_residual"))
            self.jacobian = f.compiled_jacobian(lib.external)
        else:
            self.init = f.init
            self.residual, self.jacobian = f.residual, f.jacobian

    # -- pickling: ship the CasADi Functions, re-open the library by content hash ---------------
    def __getstate__(self) -> dict:
        lib = self.library
        return {"functions": self.functions, "backend": self.backend, "build": self._build,
                "library": None if lib is None else {"folder": str(lib.folder), "hash": lib.manifest.get("hash"),
                                                     "sources": library_sources(lib)}}

    def __setstate__(self, state: dict) -> None:
        self.functions = state["functions"]
        self.eqs = self.functions.eqs
        self.backend = state["backend"]
        self.tol = self.functions.tol
        self._build = dict(state["build"])
        self._sizes = self.functions.sizes
        self.library = None
        if state["library"] is not None:
            info = state["library"]
            self.library = open_library(info["folder"], info["hash"])
            if self.library is None:   # not on this machine (or altered): rebuild the same C text
                src = dict(info["sources"])
                self.library = build_sources(src.pop("name"), src.pop("source"), src.pop("header"),
                                             directory=self._build.get("directory"), **src)
        self._prepare()

    def __repr__(self) -> str:
        where = f", library={self.library.path}" if self.library else ""
        return f"Simulator({self.eqs.name!r}, {self.eqs.scheme}/{self.eqs.rule}, backend={self.backend!r}{where})"

    # -- argument handling ---------------------------------------------------------------------
    def param_vector(self, params: Mapping | None) -> np.ndarray:
        """Parameter values in the equations' order; keys are Symbols or their names."""
        return self._binder.vector(params)

    def _init_values(self, parts, p: np.ndarray, h: float):
        """(x0, zg0, consistency) from the initial-data blocks ``parts``: the generated C
        directly, else CasADi."""
        s = self._sizes
        nd, npar, nx, nz, nc = s["d"], s["p"], s["x"], s["z"], s["cons"]
        buf = (ctypes.c_double * (nd + npar + 1 + nx + nz + nc))()
        v = np.frombuffer(buf, dtype=float)
        i = 0
        for a in parts:
            v[i:i + a.size] = a
            i += a.size
        if not _finite(v[:nd]):
            n, a = next((n, a) for (n, _), a in zip(self._data_blocks, parts) if not np.isfinite(a).all())
            raise ValueError(f"initial data {n}0 is not finite: {a}")
        if self._init_c is None:
            return tuple(np.asarray(o, dtype=float).reshape(-1) for o in self.init(v[:nd], p, h))
        v[nd:nd + npar] = p
        v[nd + npar] = h
        a = ctypes.addressof(buf)
        o = nd + npar + 1
        if self._init_c((a, a + _F8 * nd, a + _F8 * (nd + npar)),
                        (a + _F8 * o, a + _F8 * (o + nx), a + _F8 * (o + nx + nz))):
            raise SolverError(f"{self.eqs.name}: evaluating the initial state failed")
        return v[o:o + nx], v[o + nx:o + nx + nz], v[o + nx + nz:]

    def _data_parts(self, initial: Mapping[str, object]) -> list[np.ndarray]:
        """The initial data blocks from ``q0=, v0=`` ... (names checked, not finiteness)."""
        keys = self._data_keys
        given: dict[str, object] = {}
        unknown = []
        for k, val in initial.items():
            n = keys.get(k)
            if n is None:
                unknown.append(k)
            else:
                given[n] = val
        missing = [f"{n}0" for n, _ in self._data_blocks if n not in given]
        if missing or unknown:
            raise ValueError(f"initial data: expected {[n + '0' for n, _ in self._data_blocks]}"
                             + (f"; missing {missing}" if missing else "")
                             + (f"; unknown {unknown}" if unknown else ""))
        return [_vector(given[n], size, f"initial data {n}0", finite=False) for n, size in self._data_blocks]

    def _check_consistency(self, cons: np.ndarray) -> None:
        if cons.size and not np.all(np.abs(cons) <= 1e-9):   # NaN fails this test too
            for cname, a, b in self._cons_spans:
                val = cons[a:b]
                if not np.all(np.abs(val) <= 1e-9):
                    raise ValueError(
                        f"initial data violate the {cname}: residual {val} (max {np.max(np.abs(val)):.2e} > 1e-9"
                        f"{' or not finite' if not np.all(np.isfinite(val)) else ''}). Give initial data on the "
                        "constraint set (project them yourself), or pass check_initial=False to start from "
                        "them anyway.")

    def _initial(self, initial: Mapping[str, object], p: np.ndarray, h: float, check: bool):
        parts = self._data_parts(initial)
        x0, zg0, cons = self._init_values(parts, p, h)
        if check:
            self._check_consistency(cons)
        if not _finite(x0):
            raise ValueError(f"the initial state {x0} computed from the initial data is not finite "
                             "(check the parameters: e.g. a zero mass or length)")
        return x0, zg0

    def initial_state(self, p: np.ndarray, h: float, *, state0: Mapping[str, object] | None = None,
                      check_initial: bool = True, t0: float = 0.0, **initial) -> tuple[np.ndarray, np.ndarray]:
        """The state at k = 0 and a first Newton guess, from initial data (``q0=, v0=``, checked
        against the constraints) or from a state (``state0={"q": ..., "p": ...}``). Non-autonomous
        equations start their clock at ``t0`` (the initial data ``t``; a ``state0`` without the
        ``clock`` block gets (t0, 0))."""
        if self.eqs.time is not None:
            if state0 is None:
                initial = {"t0": t0} | initial
            elif "clock" not in state0:
                state0 = dict(state0) | {"clock": [t0, 0.0]}
        if state0 is None:
            return self._initial(initial, p, h, check_initial)
        if initial:
            raise ValueError("give either state0= or initial data, not both")
        x0 = self._state_vector(state0)
        return x0, self._guess_from_state(x0, p, h)

    def _state_vector(self, state0: Mapping[str, object], what: str = "state0") -> np.ndarray:
        sizes = self.eqs.state.sizes
        if not isinstance(state0, Mapping) or set(state0) != set(sizes):
            raise ValueError(f"{what} must give exactly the state blocks {list(sizes)}, got "
                             f"{list(state0) if isinstance(state0, Mapping) else type(state0).__name__}")
        x = np.concatenate([_vector(state0[n], size, f"{what}[{n!r}]") for n, size in sizes.items()])
        if self._clock is not None and not float(x[self._clock + 1]).is_integer():
            raise ValueError(f"{what}['clock'] = {x[self._clock:self._clock + 2].tolist()}: the clock is (t_0, k) with k "
                             "the number of steps taken, a whole number; give (t, 0) to start at time t")
        return x

    def _inputs(self, u, steps: int) -> np.ndarray:
        nu = self._sizes["u"]
        if nu == 0:
            if u is not None and np.asarray(u).size:
                raise ValueError("u given but the equations have no inputs")
            return np.zeros((steps, 0))
        if u is None:
            raise ValueError(f"the equations have {nu} inputs {list(self.eqs.inputs.flat())}; pass u= "
                             f"with shape ({steps}, {nu}) or ({nu},) for a constant input")
        U = _floats(u, "u")
        if U.shape == (nu,):
            U = np.tile(U, (steps, 1))
        elif U.ndim == 1 and nu == 1 and U.size == steps:
            U = U.reshape(steps, 1)
        if U.shape != (steps, nu):
            raise ValueError(f"u has shape {np.asarray(u).shape}; expected ({steps}, {nu}) or ({nu},)")
        if not _finite(U):
            raise ValueError("u contains non-finite values")
        return np.ascontiguousarray(U)

    # -- running -------------------------------------------------------------------------------
    def run(self, *, h: float, steps: int, params: Mapping | None = None, u=None,
            state0: Mapping[str, object] | None = None, check_initial: bool = True, store_every: int = 1,
            t0: float = 0.0, verbose: bool = False, **initial) -> Trajectory:
        """Simulate ``steps`` steps of size ``h``.

        Parameters
        ----------
        h : float
            Time step (> 0).
        steps : int
        params : dict
            Values for every parameter (keys: Symbols or names).
        u : array (steps, n_u) or (n_u,), optional
            Inputs held over each step; required when the equations have inputs.
        state0 : dict, optional
            Start from this state (block name -> values) instead of initial data.
        check_initial : bool
            Check the initial data against the constraints (default True).
        t0 : float
            Start time; ``traj.t = t0 + h * arange(steps + 1)``. Non-autonomous equations
            (``Model(..., time=t)``) are evaluated at these times. A ``state0`` without the
            ``clock`` block starts its clock at t0; one with it, e.g. ``"clock": [t_0, k]``,
            continues that clock (t0 is then not used).
        store_every : int
            Keep every ``store_every``-th state (steps 0, k, 2k, ...; ``steps`` must be a multiple)
            and the unknowns, inputs and invariants of the steps leaving them; ``traj.residual``
            then holds the largest residual of each block of k steps. For long runs that would
            not fit in memory.
        verbose : bool
            Show a progress bar (tqdm, if installed) over the steps. The loop then runs in
            chunks of steps, each continuing from the last with the same Newton guess, so the
            trajectory is bit-identical to a run without it.
        **initial
            Initial data by block name with a trailing 0, e.g. ``q0=..., v0=...``.

        Returns
        -------
        Trajectory

        Raises
        ------
        SolverError
            If a step's Newton residual is above tolerance, its Newton matrix is singular, or its
            state, unknowns or residual are not finite; the message names the first such step and
            the trajectory up to it is attached.
        MemoryError
            If the outputs do not fit in memory; the message says what the run needs.
        """
        h = _positive_real(h, "h")
        steps = _positive_int(steps, "steps")
        k = _positive_int(store_every, "store_every")
        if steps % k:
            raise ValueError(f"steps = {steps} must be a multiple of store_every = {k}")
        if self._packed is not None and k == 1 and steps <= _FIRST_CHUNK and not verbose:
            p = self._binder.values(params)
            return self._run_packed(p, h, steps, u, _check_t0(t0), check_initial, state0, initial)
        p = self._binder.vector(params)
        t0 = _check_t0(t0)
        x0, zg0 = self.initial_state(p, h, state0=state0, check_initial=check_initial, t0=t0, **initial)
        U = self._inputs(u, steps)
        tic = time.perf_counter()
        if self._run_c:
            out = self._run_compiled(x0, zg0, U, p, h, steps, k, verbose)
        else:
            out = self._run_vm(x0, zg0, U, p, h, steps, k, verbose=verbose)
        traj = self._trajectory(out, p, h, k, time.perf_counter() - tic, t0)
        if out.fail >= 0:
            raise self._failure(out, traj, h, t0)
        applied = out.extra.get("tolerance")
        if applied is not None and applied.size and float(applied.max()) > self.tol:
            self._warn_tolerance(applied)
        return traj

    def _warn_tolerance(self, applied: np.ndarray) -> None:
        worst = float(applied.max())
        warn_once(  # once per simulator: a loop of runs reports it once
            self, "tol below round-off",
            f"{self.eqs.name}: tol = {self.tol:.1e} is below the round-off level of the residual at "
            f"{int((applied > self.tol).sum())} of {len(applied)} stored steps; they were accepted where "
            f"Newton stagnated, at residuals up to {worst:.1e} (per step: traj.extra['tolerance']). "
            "Compile with a tol above that level to silence this (shown once per simulator).",
            AccuracyWarning, stacklevel=3)

    def _fill_data(self, arr, buf: np.ndarray, at: int, initial: Mapping[str, object], t0: float) -> None:
        """Write the initial data blocks into the ctypes array ``arr`` (``buf`` views it) from
        index ``at``, checked like :meth:`_initial`; finiteness is checked by the C entry point."""
        D = buf[at:at + self._sizes["d"]]
        if self.eqs.time is not None:
            initial = {"t0": t0} | initial
        keys, blocks = self._data_keys, self._data_blocks
        given = {}
        for key, val in initial.items():
            n = keys.get(key)
            if n is None or n in given:
                return self._fill_data_checked(D, initial)
            given[n] = val
        if len(given) != len(blocks):
            return self._fill_data_checked(D, initial)
        i = 0
        for n, size in blocks:
            val = given[n]
            t = type(val)
            try:   # lists and tuples of exactly ``size`` floats or ints go straight in (ctypes checks both;
                # booleans, which ctypes would read as 0 and 1, take the full check, which refuses them)
                if (t is not list and t is not tuple) or bool in map(type, val):
                    raise TypeError
                arr[at + i:at + i + size] = val
            except (TypeError, ValueError, OverflowError):   # arrays, other shapes, strings: the full check
                D[i:i + size] = _vector(val, size, f"initial data {n}0", finite=False)
            i += size
        return None

    def _fill_data_checked(self, D, initial) -> None:
        parts = self._data_parts(initial)
        D[:] = np.concatenate(parts) if parts else D[:0]

    def _run_packed(self, p, h, n, u, t0, check, state0, initial) -> Trajectory:
        """A short run as one call of ``<name>_simulate_packed``: initial state, steps and the
        checks of the outputs all in C, on one buffer that the Trajectory's arrays view."""
        s = self._sizes
        npar, nd, nx, nz = s["p"], s["d"], s["x"], s["z"]
        arr = (ctypes.c_double * (self._base + (n + 1) * nx + n * self._per_step))()
        buf = np.frombuffer(arr)
        o = HEADER + npar
        arr[HEADER:o] = p
        if state0 is None:
            self._fill_data(arr, buf, o, initial, t0)
            arr[4] = 1.0 if check else 0.0
        else:
            x0, zg0 = self.initial_state(np.array(p), h, state0=state0, check_initial=check, t0=t0, **initial)
            buf[o + nd:o + nd + nx] = x0
            buf[o + nd + nx:o + nd + nx + nz] = zg0
            arr[4] = 2.0
        U = self._inputs(u, n)
        arr[0], arr[1], arr[2], arr[3] = h, self.tol, self._max_iter, 1e-9
        tic = time.perf_counter()
        rc = self._packed(n, ctypes.addressof(arr), U.ctypes.data if s["u"] else None)
        wall = time.perf_counter() - tic
        if rc == -1:
            traj = _lazy_trajectory(buf, n, U, p, t0, h, self.tol, wall, self._layout_info)
            if arr[6]:
                self._warn_tolerance(traj.extra["tolerance"])
            return traj
        return self._packed_failure(int(rc), buf, n, U, p, h, t0, wall, initial)

    def _packed_failure(self, rc, buf, n, U, p, h, t0, wall, initial):
        s, name = self._sizes, self.eqs.name
        p = np.array(p, dtype=float)
        o = HEADER + s["p"]
        nd, nx, nz = s["d"], s["x"], s["z"]
        if rc == -2:
            raise MemoryError(f"{name}: the compiled driver could not allocate its work arrays")
        if rc == -3:
            raise SolverError(f"{name}: evaluating the initial state failed")
        if rc == -6:
            i = 0
            for bn, size in self._data_blocks:
                a = buf[o + i:o + i + size]
                if not np.isfinite(a).all():
                    raise ValueError(f"initial data {bn}0 is not finite: {a.copy()}")
                i += size
        x0 = buf[o + nd:o + nd + nx].copy()
        if rc == -4:
            c0 = o + nd + nx + nz
            self._check_consistency(buf[c0:c0 + s["cons"]])
        if rc == -5 or rc < 0:
            raise ValueError(f"the initial state {x0} computed from the initial data is not finite "
                             "(check the parameters: e.g. a zero mass or length)")
        w = self._layout_info
        o1 = w.base + (n + 1) * nx
        o2 = o1 + n * nz
        o3, o4 = o2 + n, o2 + 2 * n
        o5 = o4 + n * s["inv"]
        X, Z, R = buf[w.base:o1].reshape(n + 1, nx), buf[o1:o2].reshape(n, nz), buf[o2:o3]
        TOL, INV, NIT = buf[o3:o4], buf[o4:o5].reshape(n, s["inv"]), buf[o5:o5 + n].view(np.int64)
        if buf[5]:
            reason = "nonfinite"
        else:   # the driver's failure code is NIT[k] = -code (solvers._driver.FAILURES)
            code = -int(NIT[rc]) if NIT[rc] < 0 else 1
            reason = {1: "tol", 2: "singular"}.get(code, f"code{code}")
        f1 = rc + 1
        out = _Run(X[:f1 + 1], Z[:f1], R[:f1], INV[:f1], U[:f1],
                   {"newton_iterations": NIT[:f1], "tolerance": TOL[:f1], "_r": float(R[rc]), "_tol": float(TOL[rc])},
                   rc, reason)
        raise self._failure(out, self._trajectory(out, p, h, 1, wall, t0), h, t0)

    def _failure(self, out: _Run, traj: Trajectory, h: float, t0: float = 0.0) -> SolverError:
        f, name = out.fail, self.eqs.name
        if out.reason == "singular":
            what = ("Newton matrix (the residual's Jacobian in the unknowns) is singular: the step has no "
                    "unique solution (e.g. a zero mass, dependent or degenerate constraints, a singular "
                    "mass matrix)")
        elif out.reason.startswith("code"):
            what = f"step failed: {failure_reason(int(out.reason[4:]))}"
        elif out.reason == "nonfinite":
            what = ("residual, unknowns or next state are not finite: the Newton system is singular (e.g. "
                    "dependent or degenerate constraints, a singular mass matrix) or the dynamics overflowed")
        else:
            what = (f"residual {out.extra['_r']:.3e} is above tol = {out.extra['_tol']:.1e} after "
                    f"{self.functions.max_iter} iterations")
        return SolverError(
            f"{name}: Newton failed at step {f} (t = {t0 + f * h:.6g}): the {what}. Try a smaller h, a looser "
            "tol (solvers.compile(eqs, tol=...)), or check the parameters and initial data.",
            step=f, trajectory=traj)

    def run_batch(self, *, h: float, steps: int, params: Mapping | None = None, u=None,
                  state0: Mapping[str, object] | None = None, check_initial: bool = True,
                  threads: int | None = None, t0: float = 0.0, verbose: bool = False,
                  **initial) -> "BatchTrajectory":
        """Run a batch of trajectories in compiled code, split over ``threads`` (default: every core).

        Initial data (``q0=`` of shape (B, n) or (n,); a block of one entry also (B,), a k x k
        block such as ``g0`` also (k, k) or (B, k, k)), ``state0`` blocks, parameter values (a
        number or a (B,) array each) and ``u`` ((B, steps, n_u) or one input shared by all) broadcast
        against each other. A member whose Newton iteration fails does not stop the others: see
        ``failed_step`` and ``error`` of the returned :class:`~solvers.BatchTrajectory`, whose arrays
        have a leading member axis; ``t = t0 + h * arange(steps + 1)`` (non-autonomous equations
        start every member's clock at ``t0``, or at one ``t0`` per member, shape (B,) or (B, 1):
        ``traj.t`` is then (B, steps + 1), each member's own times; its dataset (``to_xarray``,
        ``to_npz``) has the time since the start as ``time`` and the starts as ``start_time``).
        ``verbose=True`` shows a progress bar over the members (tqdm, if installed).
        Implemented in ``solvers/_batch.py``.
        """
        from ._batch import run_batch

        return run_batch(self, h=h, steps=steps, params=params, u=u, state0=state0, check_initial=check_initial,
                         threads=threads, t0=t0, verbose=verbose, **initial)

    def _guess_from_state(self, x0, p, h, from_data: bool = True):
        """First Newton guess when starting from state ``x0``: the initial data d that map to
        ``x0`` (init(d).x0 = x0, solved by Newton from d = the state's matching blocks, e.g.
        v from p through the Legendre transform), and their guess init(d).zg0 — the same guess a
        run from initial data makes, so every rule (interior Galerkin points included) starts
        from the motion through x0. Falls back to q_next = q when the data cannot be recovered
        (no square map, or Newton fails), and always for ``from_data=False`` (``step_map``)."""
        init = self.functions.init
        nd = self.eqs.initial_data.size
        if from_data and nd == x0.size:
            d0 = self._blocks_by_name(self.eqs.initial_data, self.eqs.state, x0)
            solver = self._data_solver
            if solver is None:  # built once per Simulator (milliseconds), shared by all runs
                d, pp, hh = ca.MX.sym("d", init.size_in(0)), ca.MX.sym("p", init.size_in(1)), ca.MX.sym("h")
                xt = ca.MX.sym("x", init.size1_out(0))
                g = ca.Function("g", [d, ca.vertcat(xt, pp, hh)], [init(d, pp, hh)[0] - xt])
                solver = self._data_solver = ca.rootfinder(
                    "data_from_state", "newton", g, {"abstol": 1e-14, "max_iter": 30, "error_on_fail": False})
            d = np.asarray(solver(d0, np.concatenate([x0, p, [h]])), dtype=float).reshape(-1)
            x_back, zg, _ = (np.asarray(o, dtype=float).reshape(-1) for o in init(d, p, h))
            if np.all(np.isfinite(zg)) and np.abs(x_back - x0).max() <= 1e-10 * max(1.0, np.abs(x0).max()):
                return zg
        zg = np.zeros(self._sizes["z"])
        if from_data:
            d0 = self._blocks_by_name(self.eqs.initial_data, self.eqs.state, x0)
            zg = np.nan_to_num(np.asarray(init(d0, p, h)[1], dtype=float).reshape(-1), nan=0.0, posinf=0.0, neginf=0.0)
        st, un = self.eqs.state, self.eqs.unknowns
        if "q" in st.names and "q_next" in un.names:
            i, j, nq = self._offset(st, "q"), self._offset(un, "q_next"), len(st["q"])
            zg[j:j + nq] = x0[i:i + nq]
        return zg

    @staticmethod
    def _offset(blocks, name):
        return sum(size for n, size in blocks.sizes.items() if blocks.names.index(n) < blocks.names.index(name))

    @classmethod
    def _blocks_by_name(cls, target, source, values):
        """A vector laid out like ``target`` holding ``source``'s blocks of the same name (else 0)."""
        out = np.zeros(target.size)
        for n, size in target.sizes.items():
            if n in source.names and source.sizes[n] == size:
                i, j = cls._offset(target, n), cls._offset(source, n)
                out[i:i + size] = values[j:j + size]
        return out

    def _allocate(self, steps: int, k: int, chunk_rows: int):
        """The output arrays of a run (rows kept every k steps) and a chunk scratch for k > 1."""
        s = self._sizes
        nx, nz, ninv = s["x"], s["z"], s["inv"]
        m = steps // k
        per_step = nz + ninv + 3                   # Z, INV, R, TOL, NIT
        kept = (m + 1) * nx + m * per_step
        scratch = 0 if k == 1 else (chunk_rows + 1) * nx + chunk_rows * per_step
        tail = 2 * nx + nz + ninv + s["p"] + 1             # current state, guess, post's outputs, P
        need = _F8 * (kept + scratch + tail)
        total = _PHYSICAL_MEMORY
        if total and need > total:
            raise MemoryError(self._memory_message(steps, k, need, total))
        try:
            return np.empty(kept + scratch + tail)
        except MemoryError:
            raise MemoryError(self._memory_message(steps, k, need, total)) from None

    def _memory_message(self, steps, k, need, total):
        per = need / max(steps // k, 1)
        fit = f"; this machine has {total / 2**30:.1f} GiB" if total else ""
        sugg = max(2, math.ceil(need / (0.25 * total))) if total else 10
        return (f"{self.eqs.name}: a run of {steps} steps storing every {k} step(s) needs "
                f"{need / 2**30:.2f} GiB for its outputs ({per:.0f} bytes per stored step){fit}. Pass "
                f"store_every=k to keep every k-th step (e.g. store_every={sugg} needs about "
                f"{need / sugg / 2**30:.2f} GiB), or run fewer steps at a time (restart with state0=).")

    @staticmethod
    def _layout(buf: np.ndarray, rows: int, nx: int, nz: int, ninv: int, at: int = 0):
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

    def _run_compiled(self, x0, zg0, U, p, h, steps, k, verbose: bool = False) -> _Run:
        """The C loop in chunks of steps (about _CHUNK_SECONDS each), each chunk starting from
        the last state with the Newton guess the driver itself would have used: bit-identical
        to one call. Between chunks Python can take Ctrl-C and move the progress bar."""
        with progress_bar(steps, verbose=verbose, desc=self.eqs.name, unit="step") as bar:
            return self._run_chunks(x0, zg0, U, p, h, steps, k, bar)

    def _run_chunks(self, x0, zg0, U, p, h, steps, k, bar) -> _Run:
        s = self._sizes
        nx, nz, nu, ninv = s["x"], s["z"], s["u"], s["inv"]
        chunk = min(steps, _FIRST_CHUNK)
        scratch_rows = min(steps, 1 << 16) if k > 1 else 0
        buf = self._allocate(steps, k, scratch_rows)
        m = steps // k
        (X, Z, R, TOL, INV, NIT), offs = self._layout(buf, m, nx, nz, ninv)
        if k > 1:
            (Xs, Zs, Rs, TOLs, INVs, NITs), offs = self._layout(buf, scratch_rows, nx, nz, ninv, offs[-1])
            R[:] = 0.0
        o = offs[-1]
        po = o + 2 * nx + nz + ninv                     # after cur, zg and post's (discarded) outputs
        cur, zg = buf[o:o + nx], buf[o + nx:o + nx + nz]
        cur[:] = x0
        zg[:] = zg0
        buf[po:po + len(p)] = p
        a = buf.ctypes.data
        ua = U.ctypes.data if nu else a                 # any valid address for an empty array
        pa = a + _F8 * po
        cur_a, zg_a, tmp_a = (a + _F8 * (o + i) for i in (0, nx, nx + nz))
        carry = np.zeros(carry_size(nz))                # what one step hands the next (zero: nothing yet)
        g, fail, reason = 0, -1, ""
        while g < steps:
            c = min(chunk, steps - g, scratch_rows if k > 1 else steps)
            if k == 1:
                ptrs = (a + _F8 * (offs[0] + g * nx), a + _F8 * (offs[1] + g * nz), a + _F8 * (offs[2] + g),
                        a + _F8 * (offs[4] + g * ninv), a + _F8 * (offs[5] + g), a + _F8 * (offs[3] + g))
            else:
                ptrs = (a + _F8 * offs[0], a + _F8 * offs[1], a + _F8 * offs[2], a + _F8 * offs[4],
                        a + _F8 * offs[5], a + _F8 * offs[3])
            t0 = time.perf_counter()
            rc = self._run_c(c, k, (-g) % k, cur_a, zg_a, ua + _F8 * g * nu, pa, h, self.tol,
                             self.functions.max_iter, *ptrs, carry.ctypes.data)
            elapsed = time.perf_counter() - t0
            if rc == -2:
                raise MemoryError(f"{self.eqs.name}: the compiled driver could not allocate its work arrays")
            Xc, Zc, Rc, TOLc, INVc, NITc = ((X[g:], Z[g:], R[g:], TOL[g:], INV[g:], NIT[g:]) if k == 1 else
                                            (Xs, Zs, Rs, TOLs, INVs, NITs))
            done = c if rc < 0 else int(rc) + 1
            region = Xc[1:done + 1], Zc[:done], Rc[:done]
            if k == 1 and g == 0 and done == steps:     # X|Z|R are contiguous: one reduction
                total = buf[offs[0]:offs[3]].sum()
            else:
                total = region[0].sum() + region[1].sum() + region[2].sum()
            bad = -1 if math.isfinite(total) else _first_bad(*region)
            if bad >= 0:
                fail, reason = g + bad, "nonfinite"
            elif rc >= 0:   # the driver's failure code is NIT[k] = -code (solvers._driver.FAILURES)
                code = -int(NITc[int(rc)]) if NITc[int(rc)] < 0 else 1
                fail, reason = g + int(rc), {1: "tol", 2: "singular"}.get(code, f"code{code}")
            last = (done - 1) if fail < 0 else (fail - g)
            if k > 1:
                self._keep(g, last + 1, k, (Xs, Zs, Rs, TOLs, INVs, NITs), (X, Z, R, TOL, INV, NIT))
            if fail >= 0:
                extra = self._extra(TOL, NIT, (fail // k) + 1)
                extra.update(_r=float(Rc[fail - g]), _tol=float(TOLc[fail - g]))
                return _Run(X[:(fail + 1) // k + 1], Z[:fail // k + 1], R[:fail // k + 1], INV[:fail // k + 1],
                            U[::k][:fail // k + 1], extra, fail, reason)
            g += c
            bar.update(c)
            if g < steps:   # the next chunk starts from the last state with the driver's own guess
                cur[:] = Xc[c]
                zin = (a + _F8 * (offs[1] + (c - 1) * nz)) if k > 1 else (a + _F8 * (offs[1] + (g - 1) * nz))
                xin = (a + _F8 * (offs[0] + (c - 1) * nx)) if k > 1 else (a + _F8 * (offs[0] + (g - 1) * nx))
                hb = ctypes.c_double(h)
                if self._post_c((zin, xin, ua + _F8 * (g - 1) * nu, pa, ctypes.addressof(hb)),
                                (None, None, zg_a)):
                    raise SolverError(f"{self.eqs.name}: evaluating the update failed at step {g - 1}")
                chunk = max(64, min(1 << 22, int(c * _CHUNK_SECONDS / max(elapsed, 1e-9))))
        return _Run(X, Z, R, INV, U[::k] if k > 1 else U, self._extra(TOL, NIT, m))

    @staticmethod
    def _extra(TOL, NIT, rows):
        return {"newton_iterations": NIT[:rows], "tolerance": TOL[:rows]}

    @staticmethod
    def _keep(g, c, k, src, dst):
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

    def _vm_chunk(self, n: int) -> ca.Function:
        """n steps of ``step`` in one mapaccum, with a residual norm that is NaN when any row is
        (CasADi's norm_inf skips NaN, which would pass a NaN row as converged)."""
        f = self._chunks.get(n)
        if f is None:
            F = self.functions
            st = F.step
            X, ZG, U, P, H = (ca.MX.sym(st.name_in(i), st.sparsity_in(i)) for i in range(5))
            xn, zgn, z, rn, inv = st(X, ZG, U, P, H)
            r = F.residual(z, X, U, P, H)
            rn = ca.if_else(ca.norm_1(r) <= np.inf, rn, np.nan) if r.numel() else rn
            step = ca.Function("dmech_step", [X, ZG, U, P, H], [xn, zgn, z, rn, inv])
            acc = step.mapaccum("acc", n, 2)
            x0, zg0 = ca.MX.sym("x0", st.size_in(0)), ca.MX.sym("zg0", st.size_in(1))
            Us = ca.MX.sym("U", st.size1_in(2), n)
            p, h = ca.MX.sym("p", st.size_in(3)), ca.MX.sym("h")
            out = acc(x0, zg0, Us, ca.repmat(p, 1, n), ca.repmat(h, 1, n))
            f = self._chunks[n] = ca.Function(f"{self.eqs.name}_vm{n}", [x0, zg0, Us, p, h], out)
        return f

    def _newton_matrices(self, n: int) -> ca.Function:
        f = self._jac_maps.get(n)
        if f is None:
            f = self._jac_maps[n] = self.functions.jacobian.map(n)
        return f

    def _run_vm(self, x0, zg0, U, p, h, steps, k, chunk: int = 1000, verbose: bool = False) -> _Run:
        with progress_bar(steps, verbose=verbose, desc=self.eqs.name, unit="step") as bar:
            return self._run_vm_chunks(x0, zg0, U, p, h, steps, k, chunk, bar)

    def _run_vm_chunks(self, x0, zg0, U, p, h, steps, k, chunk, bar) -> _Run:
        s = self._sizes
        nx, nz, nu, ninv = s["x"], s["z"], s["u"], s["inv"]
        m = steps // k
        buf = self._allocate(steps, 1 if k == 1 else k, 0)
        (X, Z, R, TOL, INV, NIT), _ = self._layout(buf, m, nx, nz, ninv)
        R[:] = 0.0
        TOL[:] = self.tol
        X[0] = x0
        x, zg, g = x0, zg0, 0
        while g < steps:
            c = min(chunk, steps - g)
            Uc = U[g:g + c].T.reshape(nu, c)
            Xc, ZGc, Zc, Rc, INVc = (np.asarray(o) for o in self._vm_chunk(c)(x, zg, Uc, p, h))
            Xn = Xc.T.reshape(c, nx)
            Zn, Rn, INVn = Zc.T.reshape(c, nz), Rc.reshape(c), INVc.T.reshape(c, ninv)
            Xprev = np.vstack([np.asarray(x, dtype=float).reshape(1, nx), Xn[:-1]])
            fail, reason = _first_bad(Xn, Zn, Rn), "nonfinite"
            tol_bad = ~(Rn <= self.tol)
            if tol_bad.any() and (fail < 0 or int(np.argmax(tol_bad)) < fail):
                fail, reason = int(np.argmax(tol_bad)), "tol"
            upto = c if fail < 0 else fail + 1
            J = np.asarray(self._newton_matrices(c)(Zn.T, Xprev.T, Uc, p, h)).reshape(nz, c, nz)
            sing = _singular(J.transpose(1, 0, 2)[:upto])
            if sing.any() and (fail < 0 or int(np.argmax(sing)) < fail):
                fail, reason = int(np.argmax(sing)), "singular"
                upto = fail + 1
            Xs = np.vstack([Xprev[:1], Xn])
            self._keep(g, upto, k, (Xs, Zn, Rn, np.full(c, self.tol), INVn, np.zeros(c, dtype=np.int64)),
                       (X, Z, R, TOL, INV, NIT))
            if fail >= 0:
                fa = g + fail
                return _Run(X[:(fa + 1) // k + 1], Z[:fa // k + 1], R[:fa // k + 1], INV[:fa // k + 1],
                            U[::k][:fa // k + 1], {"_r": float(Rn[fail]), "_tol": self.tol}, fa, reason)
            x, zg = Xn[-1], ZGc[:, -1]
            g += c
            bar.update(c)
        return _Run(X, Z, R, INV, U[::k] if k > 1 else U, {})

    def _trajectory(self, out: _Run, p, h, k, wall, t0: float = 0.0) -> Trajectory:
        X, Z, U, INV = out.X, out.Z, out.U, out.INV
        rows = len(out.R)
        if self._clock is None:
            t = t0 + h * (k * np.arange(len(X)))
        else:   # the times the compiled step used: t_0 + k h from the carried clock (t_0, k)
            t = X[:, self._clock] + X[:, self._clock + 1] * h
        inv = {}
        for name, a, b in self._inv_spans:
            inv[name] = INV[:rows, a] if b - a == 1 else INV[:rows, a:b]
        extra = {key: v for key, v in out.extra.items() if not key.startswith("_")}
        return Trajectory(
            t=t, h=h,
            states={name: X[:, a:b] for name, a, b in self._state_spans},
            unknowns={name: Z[:rows, a:b] for name, a, b in self._unknown_spans},
            inputs={name: U[:rows, a:b] for name, a, b in self._input_spans},
            residual=out.R, invariants=inv, params=dict(zip(self._binder.names, p.tolist())),
            tol=self.tol, backend=self.backend, wall_time=wall, extra=extra, store_every=k)

    # -- local analysis ------------------------------------------------------------------------
    def _step_args(self, x, u, params, h, zg):
        s = self._sizes
        p = self._binder.vector(params)
        x = _vector(x, s["x"], "x (the state)")
        if h is None:
            raise TypeError("the step size h is needed: pass h= (the step of the runs the result is for)")
        if s["u"] == 0:
            if u is not None and np.asarray(u).size:
                raise ValueError("u given but the equations have no inputs")
            u = np.zeros(0)
        else:
            if u is None:
                raise ValueError(f"the equations have {s['u']} inputs; pass u= with {s['u']} values")
            u = _vector(u, s["u"], "u")
        h = _positive_real(h, "h")
        zg = self._guess_from_state(x, p, h, from_data=False) if zg is None else \
            _vector(zg, s["z"], "zg (the Newton guess)")
        return x, u, p, h, zg

    def _solve_step(self, x, u, p, h, zg, what: str):
        xn, _, z, r, _ = self.functions.step(x, zg, u, p, h)
        xn, z = np.asarray(xn, dtype=float).reshape(-1), np.asarray(z, dtype=float).reshape(-1)
        res = np.asarray(self.functions.residual(z, x, u, p, h), dtype=float).reshape(-1)
        # the convergence measure of the step (in units of tol: |r_i| <= tol + rtol s_i), NaN-safe
        rn = float(r) if np.all(np.isfinite(res)) else float("nan")
        if not (rn <= self.tol) or not (np.all(np.isfinite(xn)) and np.all(np.isfinite(z))):
            raise SolverError(f"{what}: Newton residual {rn:.2e} above tol {self.tol:.1e} or not finite")
        J = np.asarray(self.functions.jacobian(z, x, u, p, h), dtype=float).reshape(1, z.size, z.size)
        if _singular(J)[0]:
            raise SolverError(f"{what}: the Newton matrix is singular at this state (the step has no unique "
                              "solution and its derivatives do not exist)")
        return xn, z

    def _named_state(self, x, state, where: str):
        """The flat state from ``x`` (flat vector or block name -> values) or ``state=`` (blocks)."""
        if state is not None:
            if x is not None:
                raise ValueError(f"{where}: give the state as x= or as state=, not both")
            x = state
        if x is None:
            raise TypeError(f"{where}() needs the state: state={{{', '.join(repr(n) + ': ...' for n in self.eqs.state.names)}}} "
                            "(block name -> values, as Trajectory blocks) or x=<flat state vector>")
        return self._state_vector(x, "state" if state is not None else "x") if isinstance(x, Mapping) else x

    def step_map(self, x=None, u=None, params=None, h=None, zg=None, *, state=None):
        """One step from the state (``state={"q": ..., "p": ...}`` by block, or a flat ``x``):
        returns (x_next, z)."""
        x = self._named_state(x, state, "step_map")
        x, u, p, h, zg = self._step_args(x, u, params, h, zg)
        return self._solve_step(x, u, p, h, zg, "step_map")

    def linearize(self, x=None, u=None, params=None, h=None, zg=None, *, state=None):
        """Jacobians A = dx_{k+1}/dx_k, B = dx_{k+1}/du_k of the step map at (x, u).

        The state is given by block like :meth:`run`'s ``state0`` (``state={"q": ..., "p": ...}``)
        or as the flat vector ``x`` (blocks concatenated in ``eqs.state`` order); ``u``, ``params``
        and ``h`` as for :meth:`run`. Computed by implicit differentiation of the residual (CasADi
        differentiates through the Newton solve with the implicit function theorem), not by finite
        differences. The arguments are validated as for :meth:`run`; a singular Newton matrix
        raises SolverError.
        """
        x = self._named_state(x, state, "linearize")
        if self._linearization is None:  # built once: constructing it costs milliseconds
            f = self.functions
            xs, us = ca.MX.sym("x", self._sizes["x"]), ca.MX.sym("u", self._sizes["u"])
            zs, ps, hs = ca.MX.sym("zg", self._sizes["z"]), ca.MX.sym("p", self._sizes["p"]), ca.MX.sym("h")
            xn = f.step(xs, zs, us, ps, hs)[0]
            self._linearization = ca.Function("lin", [xs, zs, us, ps, hs], [ca.jacobian(xn, xs), ca.jacobian(xn, us)])
        x, u, p, h, zg = self._step_args(x, u, params, h, zg)
        _, z = self._solve_step(x, u, p, h, zg, "linearize")
        A, B = (np.asarray(M, dtype=float) for M in self._linearization(x, z, u, p, h))
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise SolverError("linearize: the step's derivatives are not finite at this state")
        return A, B


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


_PHYSICAL_MEMORY = _physical_memory()


#: Flags that let the compiler assume no NaN or inf exists, which would delete the driver's checks.
_FINITE_MATH = ("-ffast-math", "-ffinite-math-only", "-Ofast")


#: Flags added to the default ones per generated function (by the suffix of its name, a trailing
#: block number ignored): the initial-data map runs once per ``run`` call, so it is compiled
#: without optimisation (a third of a second of gcc at -O2 for the 20-link chain). The Jacobian
#: blocks are two thirds of the generated operations but are evaluated only when Newton
#: refactorises: at ``-O1 -fira-region=one`` (one register-allocation region; gcc's allocator
#: is what grows fastest with function size) they take less than half the gcc time of -O2 (20-link
#: chain 6.0-7.5 -> 3.9-4.1 s of gcc CPU, 40-link 28-31 -> 13-14 s) with the same step time
#: (18.9/19.0 vs 18.8/19.2 us and 45.9/79.2 vs 44.4/77.3 us, pairs of builds timed interleaved in
#: one process, idle machine, 2026-12-16). The residual and the invariants, evaluated at every
#: iteration and step, stay at -O2: the whole library at -O1 made steps 7-17 % slower.
#: Where the driver keeps the Newton factors from step to step (StepFunctions.keep_jacobian) the
#: Jacobian is evaluated only every several steps and is compiled without optimisation
#: ("jacobian_kept"): gcc on the 20-link gauss3 Jacobian 8.8 s at -O1 -fira-region=one, 6.1 s at
#: -Og, 3.5 s at -O0 (216 s at -O2); steps of the 20-link gauss3 and 40-link midpoint chains
#: 0.89-1.12x those with the -O1 Jacobian over two interleaved runs (2026-12-24).
UNIT_FLAGS = {"init": ("-O0",), "jacobian": ("-O1", "-fira-region=one"), "jacobian_kept": ("-O0",),
              "residual_jacobian": ("-O1", "-fira-region=one")}


#: Below this many generated operations in all, the functions share one translation unit: each
#: unit costs gcc a fixed ~0.15 s (double pendulum: 0.72 s of gcc CPU as one unit, 1.05 s as
#: seven).
UNITS_MIN_OPS = 4000


def _unit_flags(functions: StepFunctions, cflags: Sequence[str]) -> dict[str, tuple[str, ...]] | None:
    """Per-function flags: :data:`UNIT_FLAGS` with the default cflags, none with a user's; None
    (one translation unit for all) for a small model."""
    if sum(f.n_instructions() for f in functions.c_functions()) < UNITS_MIN_OPS:
        return None
    if tuple(cflags) != tuple(DEFAULT_CFLAGS):
        return {}
    prefix = functions.eqs.name + "_"
    kinds = {f.name(): f.name()[len(prefix):].rstrip("0123456789") for f in functions.c_functions()}
    if functions.keep_jacobian:
        kinds = {name: "jacobian_kept" if kind == "jacobian" else kind for name, kind in kinds.items()}
    return {name: UNIT_FLAGS[kind] for name, kind in kinds.items() if kind in UNIT_FLAGS}


def _build(functions: StepFunctions, *, directory=None, cflags: Sequence[str] = DEFAULT_CFLAGS) -> Library:
    # the driver's own checks are bit-pattern tests that hold under -ffast-math; the flag below
    # keeps NaN/inf semantics for the generated code and the batch loop as well
    eqs = functions.eqs
    unit_flags = _unit_flags(functions, cflags)   # (units compile in parallel)
    if any(f in _FINITE_MATH for f in cflags):   # keep the rest of fast-math, but NaN/inf semantics
        cflags = (*cflags, "-fno-finite-math-only")
    return build_library(_exported(functions), eqs.name, unit_flags=unit_flags,
                         extra_sources={f"{eqs.name}_run.c": driver_source(eqs.name, functions.sizes, functions.rtol,
                                                                           functions.jacobian_columns,
                                                                           functions.keep_jacobian,
                                                                           functions.fuse_first),
                                        f"{eqs.name}_batch.c": batch_source(eqs.name, functions.sizes)},
                         manifest=manifest(eqs, functions), directory=directory, cflags=cflags)


def _check_t0(t0) -> float:
    if type(t0) is float and math.isfinite(t0):
        return t0
    if isinstance(t0, (str, bytes, bool)):
        raise ValueError(f"t0 must be a finite real start time, got {t0!r}")
    try:
        value = float(np.asarray(t0, dtype=float).reshape(()))
    except (TypeError, ValueError):
        raise ValueError(f"t0 must be a finite real start time, got {t0!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"t0 must be a finite real start time, got {t0!r}")
    return value


def compile(eqs: DiscreteEquations, *, backend: str = "c", tol: float = 1e-12, max_iter: int = 50,
            directory: str | Path | None = None, cflags: Sequence[str] = DEFAULT_CFLAGS,
            rtol: float = 4e-15) -> Simulator:
    """Compile discrete equations into a :class:`Simulator`.

    Parameters
    ----------
    eqs : DiscreteEquations
    backend : {'c', 'vm', 'auto'}
        'c' generates C through CasADi and compiles it (error if there is no compiler); 'vm' uses
        CasADi's virtual machine; 'auto' tries C and falls back to the VM with a warning when
        there is no compiler or it fails.
    tol, rtol : float
        A step is converged when every residual row satisfies |r_i| <= tol + rtol s_i, where
        s_i = sum_j |dr_i/dz_j| max(1, |z_j|) is the size of the row's terms: tol binds where it
        is meaningful; where round-off alone exceeds it (small h, large coordinates) rtol does,
        so the defaults work from h = 1e-6 to the stability limit. ``rtol=0`` is the absolute test
        max|r| <= tol; then, if tol is below round-off, the C driver accepts a step whose Newton
        iteration stagnates below the residual's round-off level and ``run`` warns.
        ``traj.residual`` is in units of tol (max_i |r_i| tol / (tol + rtol s_i)); the tolerance
        applied at each step is in ``traj.extra["tolerance"]``, the Newton iterations in
        ``traj.extra["newton_iterations"]``. See docs/core_pipeline.md, "Newton convergence".
    max_iter : int
        Newton iterations per step before the step is declared failed.
    directory : path, optional
        Where generated code and libraries go (default :func:`solvers.default_cache_dir`: ``$DMECH_CACHE`` or the per-user cache).
    cflags : sequence of str

    Examples
    --------
    >>> from dmech import derive, solvers
    >>> ex = derive.models.pendulum()
    >>> sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    >>> traj = sim.run(q0=[0.5], v0=[0.0], h=0.01, steps=100, params=ex.params)
    >>> traj["q"].shape
    (101, 1)
    """
    if backend not in ("c", "vm", "auto"):
        raise ValueError(f"backend must be 'c', 'vm' or 'auto', got {backend!r}")
    if not isinstance(eqs, DiscreteEquations):
        raise TypeError(f"compile() takes DiscreteEquations (from derive.euler_lagrange etc.), got {type(eqs).__name__}")
    tol = _positive_real(tol, "tol")
    max_iter = _positive_int(max_iter, "max_iter")
    if isinstance(cflags, (str, bytes)) or not all(isinstance(c, str) for c in cflags):
        raise TypeError(f"cflags must be a sequence of str (one flag each), got {cflags!r}")
    functions = build_functions(eqs, tol=tol, max_iter=max_iter, rtol=rtol)
    build = {"directory": None if directory is None else str(directory), "cflags": tuple(cflags)}
    if backend == "vm":
        return Simulator(functions, "vm", None, build)
    if backend == "auto" and find_compiler() is None:
        warn_fallback("no C compiler found")
        return Simulator(functions, "vm", None, build)
    try:
        lib = _build(functions, **build)
    except CompileError as e:
        if backend != "auto":
            raise
        warn_fallback(f"the C compiler failed ({str(e).splitlines()[0]})")
        return Simulator(functions, "vm", None, build)
    return Simulator(functions, "c", lib, build)


def _exported(f: StepFunctions) -> list[ca.Function]:
    return exported_functions(f)


def _first_output(f: ca.Function) -> ca.Function:
    """``f`` restricted to its first output (the compiled residual also returns the update)."""
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    return ca.Function(f.name(), ins, [f(*ins)[0]], [f.name_in(i) for i in range(f.n_in())], [f.name_out(0)])
