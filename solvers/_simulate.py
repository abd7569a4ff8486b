"""compile() and the Simulator: the N-step loop runs in compiled C (or CasADi's VM).

The C backend compiles CasADi's code for the residual, its Jacobian and the update together
with the stepping driver (``solvers/native/templates/run_driver.c``), which loops over the steps
with Newton's method and stops at the first step whose residual is above the tolerance or not
finite. Python calls it through the :class:`~dmech.solvers._kernel.Kernel` once per trajectory
(or per chunk of a long one), so no per-step work crosses into Python. The VM backend runs the
same equations through CasADi's ``fast_newton`` inside ``mapaccum`` (``solvers/_vm.py``).
Layers (docs/architecture.md): results and checks at the foot, then the layout and the kernel,
then this module; ``run_batch`` (``solvers/_batch.py``) uses the same layout and kernel.
"""
from __future__ import annotations

import ctypes
import os
import time
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from dmech.derive import DiscreteEquations

from . import _batch
from ._checks import finite, positive_int, positive_real, start_time, vector
from ._functions import StepFunctions, build_functions
from ._kernel import FIRST_CHUNK, Kernel, RunResult, singular
from ._layout import RunLayout, SingularLegendre, legendre_message, unresolved_message
from ._params import real_array
from ._progress import AccuracyWarning, progress_bar, warn_once
from ._trajectory import BatchTrajectory, SolverError, Trajectory, lazy_trajectory
from ._vm import VMKernel
from .native._abi import (CONSISTENCY_TOL, HEADER, SLOT_E_JUMP, SLOT_E_MAX, SLOT_E_MIN, SLOT_ENERGY, SLOT_NEWTON,
                          failure_kind, failure_reason)
from .native._batch_driver import batch_source
from .native._codegen import (DEFAULT_CFLAGS, CompileError, Library, build_library, build_sources, find_compiler,
                              library_sources, open_library, warn_fallback)
from .native._driver import driver_source
from .native._export import export_c, exported_functions, manifest

__all__ = ["compile", "export_c", "Simulator", "Trajectory", "SolverError", "driver_source"]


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
        f = self.functions
        #: how the blocks lie in the flat arrays of a run (shared with run_batch)
        self.layout = RunLayout(self.eqs, f.sizes, f.invariant_sizes, f.consistency_sizes)
        #: the compiled library's entry points (None for the VM backend)
        self.kernel = None if self.library is None else Kernel(self.library, self.eqs.name, f.sizes, self.tol,
                                                                 f.max_iter)
        #: the VM's chunk Functions (also the C backend's: step_map, linearize)
        self.vm = VMKernel(f)
        self._linearization: ca.Function | None = None
        self._data_solver: ca.Function | None = None
        lib = self.library
        if lib is not None:
            name = self.eqs.name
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
        info = None
        if lib is not None:
            try:    # the C texts, so that a process without the entry rebuilds the same bytes quickly
                sources = library_sources(lib)
            except OSError:   # the cache entry was removed since: the receiver regenerates the C text
                sources = None
            info = {"folder": str(lib.folder), "hash": lib.manifest.get("hash"), "sources": sources}
        return {"functions": self.functions, "backend": self.backend, "build": self._build, "library": info}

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
            if self.library is None:   # not on this machine (or altered): build the same C here, once
                directory = self._build.get("directory")
                if directory is not None and not _writable_folder(directory):
                    directory = None   # the sender's folder is not ours: this process's cache instead
                if info["sources"] is not None:
                    src = dict(info["sources"])
                    self.library = build_sources(src.pop("name"), src.pop("source"), src.pop("header"),
                                                 directory=directory, **src)
                else:
                    self.library = _build(self.functions, directory=directory,
                                          cflags=self._build.get("cflags", DEFAULT_CFLAGS))
        self._prepare()

    def __repr__(self) -> str:
        where = f", library={self.library.path}" if self.library else ""
        return f"Simulator({self.eqs.name!r}, {self.eqs.scheme}/{self.eqs.rule}, backend={self.backend!r}{where})"

    # -- argument handling ---------------------------------------------------------------------
    def param_vector(self, params: Mapping | None) -> np.ndarray:
        """Parameter values in the equations' order; keys are Symbols or their names."""
        return self.layout.binder.vector(params)

    def _init_values(self, parts, p: np.ndarray, h: float):
        """(x0, zg0, consistency) from the initial-data blocks ``parts``: the generated C
        directly, else CasADi."""
        data = np.concatenate(parts) if parts else np.zeros(0)
        if not finite(data):
            n, a = next((n, a) for (n, _), a in zip(self.layout.data_blocks, parts) if not np.isfinite(a).all())
            raise ValueError(f"initial data {n}0 is not finite: {a}")
        if self.kernel is None:
            return tuple(np.asarray(o, dtype=float).reshape(-1) for o in self.init(data, p, h))
        return self.kernel.init_values(data, p, h)


    def _initial(self, initial: Mapping[str, object], p: np.ndarray, h: float, check: bool):
        parts = self.layout.data_parts(initial)
        x0, zg0, cons = self._init_values(parts, p, h)
        singular_map = None
        if check:
            try:
                self.layout.check_consistency(cons, np.concatenate(parts) if parts else None)
                self._check_legendre(parts, p, h)
            except SingularLegendre as e:
                singular_map = e
        if not finite(x0):
            raise ValueError(f"the initial state {x0} computed from the initial data is not finite "
                             "(check the parameters: e.g. a zero mass or length)")
        if singular_map is not None:
            singular_map.start = (x0, zg0)
            raise singular_map
        return x0, zg0

    def _check_legendre(self, parts, p, h) -> None:
        """The Legendre map's test for large maps (``functions.legendre``; small ones are tested
        by the generated init, in its consistency entries): singular as the VM's Newton matrices."""
        f = self.functions.legendre
        if f is None:
            return
        data = np.concatenate(parts)
        H = np.asarray(f(data, p, h), dtype=float)
        if np.all(np.isfinite(H)) and singular(H[None])[0]:
            raise SingularLegendre(legendre_message(self.eqs, self.layout.data_text(data)))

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
        x0 = self.layout.state_vector(state0)
        return x0, self._guess_from_state(x0, p, h)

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
        h = positive_real(h, "h")
        steps = positive_int(steps, "steps")
        k = positive_int(store_every, "store_every")
        if steps % k:
            raise ValueError(f"steps = {steps} must be a multiple of store_every = {k}")
        if self.kernel is not None and k == 1 and steps <= FIRST_CHUNK and not verbose:
            p = self.layout.binder.values(params)
            return self._run_packed(p, h, steps, u, start_time(t0), check_initial, state0, initial)
        p = self.layout.binder.vector(params)
        t0 = start_time(t0)
        try:
            x0, zg0 = self.initial_state(p, h, state0=state0, check_initial=check_initial, t0=t0, **initial)
            singular_map = None
        except SingularLegendre as e:   # run from it all the same: a run that fails reports its failure
            if e.start is None:
                raise
            singular_map, (x0, zg0) = e, e.start
        U = self.layout.inputs(u, steps)
        if steps >= LINEARIZE_STEPS:
            self._check_step_angle(x0, zg0, U[0] if U.size else None, p, h)
        tic = time.perf_counter()
        with progress_bar(steps, verbose=verbose, desc=self.eqs.name, unit="step") as bar:
            out = (self.kernel or self.vm).run_chunks(x0, zg0, U, p, h, steps, k, bar)
        out = out.marked()
        traj = self.layout.trajectory(out, p, h, k, time.perf_counter() - tic, t0, self.tol, self.backend)
        if out.fail >= 0:
            err = self._failure(out, traj, h, t0)
            if singular_map is not None:
                err.add_note(f"At the initial data: {singular_map}")
            raise err
        if singular_map is not None:   # it ran, from another motion than the one asked for
            raise singular_map
        applied = out.extra.get("tolerance")
        if applied is not None and applied.size and float(applied.max()) > self.tol:
            self._warn_tolerance(applied)
        what = self.layout.unresolved_energy(out.INV, out.X, h, k, out.Z)
        if what is not None:
            warnings.warn(unresolved_message(self.eqs.name, h, what), AccuracyWarning, stacklevel=2)
        elif steps < LINEARIZE_STEPS and out.extra.get("newton_iterations", np.zeros(1)).mean() > NEWTON_SIGN:
            self._check_step_angle(x0, zg0, U[0] if U.size else None, p, h)
        return traj

    def _check_step_angle(self, x0, zg0, u0, p, h) -> None:
        """Before a long run: warn when the linearised step at the initial state turns a mode by
        more than STEP_ANGLE per step (|log lambda| of the eigenvalues of dx_{k+1}/dx_k: h omega
        for a resolved oscillation, h sigma for growth), i.e. fewer than 4 steps per period.
        Only for equations with a Legendre map (``eqs.legendre``): the state of a degenerate
        Lagrangian's Dirac step holds directions off its primary constraint p = dL/dv(q), in
        which the midpoint step has the eigenvalue -1 (Lotka-Volterra), and they are not motion."""
        if self.eqs.legendre is None:
            return
        try:   # one call: the Newton step from the run's own first guess and its derivative
            A = np.asarray(self._linearization_function()(x0, zg0, np.zeros(0) if u0 is None else u0, p, h)[0],
                           dtype=float)
            lam = np.linalg.eigvals(A) if np.isfinite(A).all() else np.zeros(0)
        except (RuntimeError, ValueError, np.linalg.LinAlgError):
            return   # the run itself reports a step that cannot be solved
        # strongly contracting directions (the constraints' projection: |lambda| ~ 1e-8, dissipation)
        # are not motion, and a symplectic step's growing mode comes with a contracting partner
        lam = lam[np.abs(lam) >= 0.5].astype(complex)
        if not lam.size:
            return
        angle = float(np.hypot(np.maximum(np.log(np.abs(lam)), 0.0), np.abs(np.angle(lam))).max())
        if angle > STEP_ANGLE:
            warnings.warn(unresolved_message(
                self.eqs.name, h, f"the linearised step at the initial state turns or stretches a mode by "
                f"|log lambda| = {angle:.3g} per step (more than {STEP_ANGLE:.3g}: fewer than 4 steps per period "
                "of its fastest motion)"), AccuracyWarning, stacklevel=3)

    def _warn_tolerance(self, applied: np.ndarray) -> None:
        worst = float(applied.max())
        warn_once(  # once per simulator: a loop of runs reports it once
            self, "tol below round-off",
            f"{self.eqs.name}: tol = {self.tol:.1e} is below the round-off level of the residual at "
            f"{int((applied > self.tol).sum())} of {len(applied)} stored steps; they were accepted where "
            f"Newton stagnated, at residuals up to {worst:.1e} (per step: traj.extra['tolerance']). "
            "Compile with a tol above that level to silence this (shown once per simulator).",
            AccuracyWarning, stacklevel=3)

    def _run_packed(self, p, h, n, u, t0, check, state0, initial) -> Trajectory:
        """A short run as one call of ``<name>_simulate_packed``: initial state, steps and the
        checks of the outputs all in C, on one buffer that the Trajectory's arrays view."""
        s = self._sizes
        npar, nd, nx, nz = s["p"], s["d"], s["x"], s["z"]
        arr = (ctypes.c_double * (self.layout.base + (n + 1) * nx + n * self.layout.per_step))()
        buf = np.frombuffer(arr)
        o = HEADER + npar
        arr[HEADER:o] = p
        singular_map = None
        if state0 is None:
            self.layout.fill_data(arr, buf, o, initial, t0)
            arr[4] = 1.0 if check else 0.0
            if check and self.functions.legendre is not None:
                try:
                    self._check_legendre([buf[o:o + nd]], np.array(p), h)
                except SingularLegendre as e:
                    singular_map = e
        else:
            x0, zg0 = self.initial_state(np.array(p), h, state0=state0, check_initial=check, t0=t0, **initial)
            buf[o + nd:o + nd + nx] = x0
            buf[o + nd + nx:o + nd + nx + nz] = zg0
            arr[4] = 2.0
        U = self.layout.inputs(u, n)
        arr[0], arr[1], arr[2], arr[3] = h, self.tol, float(self.functions.max_iter), CONSISTENCY_TOL
        col = self.layout.energy[0]
        arr[SLOT_ENERGY] = -1.0 if col is None else float(col)   # its range comes back from C
        tic = time.perf_counter()
        rc = self.kernel.simulate_packed(n, ctypes.addressof(arr), U.ctypes.data if s["u"] else None)
        wall = time.perf_counter() - tic
        if rc == -4 and state0 is None:
            c0 = o + nd + nx + nz
            try:   # the constraints raise here; a singular Legendre map alone is decided by the run
                self.layout.check_consistency(buf[c0:c0 + s["cons"]].copy(), buf[o:o + nd].copy())
            except SingularLegendre as e:
                singular_map = e
                arr[4] = 0.0   # the same run without the test of the initial data
                rc = self.kernel.simulate_packed(n, ctypes.addressof(arr), U.ctypes.data if s["u"] else None)
        if rc == -1 and singular_map is not None:   # it ran, from another motion than the one asked for
            raise singular_map
        if singular_map is not None:
            try:
                return self._packed_failure(int(rc), buf, n, U, p, h, t0, wall, initial)
            except SolverError as err:
                err.add_note(f"At the initial data: {singular_map}")
                raise
        if rc == -1:
            traj = lazy_trajectory(buf, n, U, p, t0, h, self.tol, wall, self.layout.packed)
            if arr[6]:
                self._warn_tolerance(traj.extra["tolerance"])
            base, ninv = self.layout.base, s["inv"]
            o4 = base + (n + 1) * nx + n * nz + 2 * n
            if col is not None and n > 1 and self.layout.energy_change_of(
                    arr[SLOT_E_MIN], arr[SLOT_E_MAX], arr[SLOT_E_JUMP]) is not None:
                o1 = base + (n + 1) * nx   # a closer look, on views of the buffer (no copy)
                what = self.layout.unresolved_energy(buf[o4:o4 + n * ninv].reshape(n, ninv),
                                                     buf[base:o1].reshape(n + 1, nx), h, 1,
                                                     buf[o1:o1 + n * nz].reshape(n, nz))
                if what is not None:
                    warnings.warn(unresolved_message(self.eqs.name, h, what), AccuracyWarning, stacklevel=3)
                    return traj
            if arr[SLOT_NEWTON] > NEWTON_SIGN * n:   # many Newton iterations per step: look closer
                x0 = buf[o + nd:o + nd + nx].copy()
                self._check_step_angle(x0, buf[o + nd + nx:o + nd + nx + nz].copy(), U[0] if U.size else None,
                                       np.array(p), h)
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
            for bn, size in self.layout.data_blocks:
                a = buf[o + i:o + i + size]
                if not np.isfinite(a).all():
                    raise ValueError(f"initial data {bn}0 is not finite: {a.copy()}")
                i += size
        x0 = buf[o + nd:o + nd + nx].copy()
        if rc == -4:
            c0 = o + nd + nx + nz
            self.layout.check_consistency(buf[c0:c0 + s["cons"]], buf[o:o + nd].copy())
        if rc == -5 or rc < 0:
            raise ValueError(f"the initial state {x0} computed from the initial data is not finite "
                             "(check the parameters: e.g. a zero mass or length)")
        w = self.layout.packed
        o1 = w.base + (n + 1) * nx
        o2 = o1 + n * nz
        o3, o4 = o2 + n, o2 + 2 * n
        o5 = o4 + n * s["inv"]
        X, Z, R = buf[w.base:o1].reshape(n + 1, nx), buf[o1:o2].reshape(n, nz), buf[o2:o3]
        TOL, INV, NIT = buf[o3:o4], buf[o4:o5].reshape(n, s["inv"]), buf[o5:o5 + n].view(np.int64)
        if buf[5]:
            reason = "nonfinite"
        else:   # the driver's failure code is NIT[k] = -code
            reason = failure_kind(int(NIT[rc]))
        f1 = rc + 1
        out = RunResult(X[:f1 + 1], Z[:f1], R[:f1], INV[:f1], U[:f1],
                        {"newton_iterations": NIT[:f1], "tolerance": TOL[:f1]}, rc, reason, float(R[rc]), float(TOL[rc]))
        out = out.marked()
        raise self._failure(out, self.layout.trajectory(out, p, h, 1, wall, t0, self.tol, self.backend), h, t0)

    def _failure(self, out: RunResult, traj: Trajectory, h: float, t0: float = 0.0) -> SolverError:
        f, name = out.fail, self.eqs.name
        if out.reason == "singular":
            what = ("Newton matrix (the residual's Jacobian in the unknowns) is singular: the step has no "
                    "unique solution (e.g. a zero mass, dependent or degenerate constraints, a singular "
                    "mass matrix)")
        elif out.reason.startswith("code"):
            what = f"step failed: {failure_reason(int(out.reason[4:]))}"
        elif out.reason == "nonfinite":
            what = ("residual, unknowns, next state or invariants are not finite: the Newton system is singular (e.g. "
                    "dependent or degenerate constraints, a singular mass matrix) or the dynamics overflowed")
        else:
            what = (f"residual {out.residual:.3e} is above tol = {out.tol:.1e} after "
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
        Implemented in ``solvers/_batch.py`` over the same layout and kernel.
        """
        return _batch.run_batch(self, h=h, steps=steps, params=params, u=u, state0=state0, check_initial=check_initial,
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
            d0 = self.layout.blocks_by_name(self.eqs.initial_data, self.eqs.state, x0)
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
        zg = np.zeros(self.layout.sizes["z"])
        if from_data:
            d0 = self.layout.blocks_by_name(self.eqs.initial_data, self.eqs.state, x0)
            zg = np.nan_to_num(np.asarray(init(d0, p, h)[1], dtype=float).reshape(-1), nan=0.0, posinf=0.0, neginf=0.0)
        st, un = self.eqs.state, self.eqs.unknowns
        if "q" in st.names and "q_next" in un.names:
            i, j, nq = self.layout.offset(st, "q"), self.layout.offset(un, "q_next"), len(st["q"])
            zg[j:j + nq] = x0[i:i + nq]
        return zg

    # -- local analysis ------------------------------------------------------------------------
    def _step_args(self, x, u, params, h, zg):
        s = self._sizes
        p = self.layout.binder.vector(params)
        x = vector(real_array(x, "x (the state)"), s["x"], "x (the state)")
        if h is None:
            raise TypeError("the step size h is needed: pass h= (the step of the runs the result is for)")
        if s["u"] == 0:
            if u is not None and np.asarray(u).size:
                raise ValueError("u given but the equations have no inputs")
            u = np.zeros(0)
        else:
            if u is None:
                raise ValueError(f"the equations have {s['u']} inputs; pass u= with {s['u']} values")
            u = vector(real_array(u, "u"), s["u"], "u")
        h = positive_real(h, "h")
        zg = self._guess_from_state(x, p, h, from_data=False) if zg is None else \
            vector(real_array(zg, "zg (the Newton guess)"), s["z"], "zg (the Newton guess)")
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
        if singular(J)[0]:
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
        return self.layout.state_vector(x, "state" if state is not None else "x") if isinstance(x, Mapping) else x

    def step_map(self, x=None, u=None, params=None, h=None, zg=None, *, state=None):
        """One step from the state (``state={"q": ..., "p": ...}`` by block, or a flat ``x``):
        returns (x_next, z)."""
        x = self._named_state(x, state, "step_map")
        x, u, p, h, zg = self._step_args(x, u, params, h, zg)
        return self._solve_step(x, u, p, h, zg, "step_map")

    def _linearization_function(self) -> ca.Function:
        """``lin(x, zg, u, p, h) -> (dx_next/dx, dx_next/du)`` through the Newton step, built once
        (constructing it costs milliseconds)."""
        if self._linearization is None:
            f = self.functions
            xs, us = ca.MX.sym("x", self._sizes["x"]), ca.MX.sym("u", self._sizes["u"])
            zs, ps, hs = ca.MX.sym("zg", self._sizes["z"]), ca.MX.sym("p", self._sizes["p"]), ca.MX.sym("h")
            xn = f.step(xs, zs, us, ps, hs)[0]
            self._linearization = ca.Function("lin", [xs, zs, us, ps, hs], [ca.jacobian(xn, xs), ca.jacobian(xn, us)])
        return self._linearization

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
        lin = self._linearization_function()
        x, u, p, h, zg = self._step_args(x, u, params, h, zg)
        _, z = self._solve_step(x, u, p, h, zg, "linearize")
        A, B = (np.asarray(M, dtype=float) for M in lin(x, z, u, p, h))
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise SolverError("linearize: the step's derivatives are not finite at this state")
        return A, B




#: Runs of at least this many steps linearise the step at their initial state first (0.63 ms
#: for the pendulum: 6 % of its 10^5-step run, ~10 ms; shorter runs are linearised after the
#: run only when their Newton counts point to unresolved steps, NEWTON_SIGN)
LINEARIZE_STEPS = 100_000
#: |log lambda| per step of the linearised step beyond which a mode is not resolved (pi/2: fewer
#: than 4 steps per period; the midpoint rule turns an oscillation of frequency omega by
#: 2 atan(h omega / 2), so this is h omega = 2)
STEP_ANGLE = float(np.pi / 2)
#: A short run whose steps took more Newton iterations than this on average is linearised after
#: it (resolved steps take 1-3: the double pendulum at h = 0.01 1.33; the pendulum at h = 100 8-10)
NEWTON_SIGN = 4.0


def _writable_folder(folder) -> bool:
    """``folder`` exists (or can be made) and this process may write in it."""
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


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
    tol = positive_real(tol, "tol")
    max_iter = positive_int(max_iter, "max_iter")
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
