"""What the user asks for: horizon, costs, boundary conditions, bounds and path constraints.

All validation of a trajectory-optimisation problem happens here, in sympy and numpy only (no
CasADi): a transcription receives a checked :class:`ProblemSpec` and never re-validates.
The symbols each expression may use are declared by the transcription as a :class:`StepSymbols`
(the position-only DMOC takes velocities as finite differences, the Galerkin DMOC exactly at its
quadrature nodes), so the spec checks against what the chosen transcription can evaluate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from dmech.derive import DiscreteEquations
from dmech.derive._errors import no_strings
from dmech.derive._time import CLOCK_BLOCK, TIME_BLOCK

from dmech.solvers._cache import BoundedCache
from dmech.solvers._checks import positive_real, step_count
from dmech.solvers._params import real_array

__all__ = ["ProblemSpec", "StepSymbols", "WaistStructure", "waist_structure", "bounds_pair"]


@dataclass(frozen=True)
class WaistStructure:
    """How the waist's state blocks relate to its unknowns (read from ``update``)."""

    carried: dict[str, str]          # state block -> unknown block equal to its update
    eliminable: tuple[str, ...]      # other blocks whose update does not depend on the non-carried ones
    self_dependent: tuple[str, ...]  # blocks whose update depends on non-carried blocks (e.g. g_k on a group)
    obstacle: str | None             # why the position-only DMOC does not apply (None if it does)
    clock: str | None = None         # the clock (t_0, k) of non-autonomous equations: known at every node


#: Structures of the equations seen last, keyed by the blocks they are read from (content, not
#: identity: equal equations share an entry, and a collected object's id cannot alias another's).
_STRUCTURES: BoundedCache[WaistStructure] = BoundedCache(32)


def waist_structure(eqs: DiscreteEquations) -> WaistStructure:
    """The :class:`WaistStructure` of ``eqs``, computed once per content of its state, unknowns and
    updates: it walks the updates' free symbols (sympy, milliseconds), and the guesses of every
    solve ask for it."""
    key = (eqs.state, eqs.unknowns, eqs.update, eqs.time is not None)
    return _STRUCTURES.get(key, lambda: _waist_structure(eqs))


def _waist_structure(eqs: DiscreteEquations) -> WaistStructure:
    carried: dict[str, str] = {}
    rest = []
    clock = CLOCK_BLOCK if eqs.time is not None else None
    for name, exprs in eqs.update:
        if name == clock:   # (t_0, k) -> (t_0, k + 1): its value at node k is known, nothing to eliminate
            continue
        match = [b for b, syms in eqs.unknowns if tuple(syms) == tuple(exprs)]
        if match:
            carried[name] = match[0]
        else:
            rest.append(name)
    rest_syms = {s for n in rest for s in eqs.state[n]}
    bad = [n for n in rest if any(e.free_symbols & rest_syms for e in eqs.update[n])]
    obstacle = None
    if bad:
        obstacle = (f"the updates of state blocks {bad} depend on themselves (they are neither carried "
                    "as unknowns nor explicit in the carried blocks), so they cannot be eliminated")
    return WaistStructure(carried, tuple(n for n in rest if n not in bad), tuple(bad), obstacle, clock)


def velocity_pairs(eqs: DiscreteEquations, structure: WaistStructure) -> dict[sp.Symbol, tuple[sp.Symbol, sp.Symbol]]:
    """Initial-data symbols that are not step symbols, paired in order with the carried state
    blocks of the same size: v -> (q, q_next) for finite differences."""
    step_syms = {*eqs.state.flat(), *eqs.unknowns.flat(), *eqs.inputs.flat()}
    rate_blocks = [n for n, syms in eqs.initial_data if not set(syms) & step_syms and n != TIME_BLOCK]
    carried = [(s, b) for s, b in structure.carried.items()
               if set(eqs.state[s]) <= set(eqs.initial_data.flat())]
    out = {}
    for rb in rate_blocks:
        for i, (s, b) in enumerate(carried):
            if len(eqs.state[s]) == len(eqs.initial_data[rb]):
                out |= {r: (a, c) for r, a, c in zip(eqs.initial_data[rb], eqs.state[s], eqs.unknowns[b])}
                carried.pop(i)
                break
    return out


@dataclass(frozen=True)
class StepSymbols:
    """The symbols a transcription can evaluate on a step, declared by the transcription.

    ``state`` may be bounded at every node; ``unknowns`` and ``inputs`` at every step (or every
    quadrature node); ``velocities`` are bounded through path constraints. ``terminal`` is what a
    terminal cost may use. Costs and path constraints may use ``costs`` if given, else all of the
    above plus params and h, and ``time`` (the model's t, at the step midpoint t_k + h/2) for
    non-autonomous equations.
    """

    state: tuple
    unknowns: tuple
    inputs: tuple
    velocities: tuple
    params: tuple
    h: sp.Symbol
    terminal: frozenset
    costs: frozenset | None = None
    time: tuple = ()

    @property
    def step(self) -> set:
        if self.costs is not None:
            return set(self.costs)
        return {*self.state, *self.unknowns, *self.inputs, *self.velocities, *self.params, self.h, *self.time}


def bounds_pair(key, val) -> tuple[float, float]:
    try:
        lo, hi = val
        if any(isinstance(x, (str, bytes, bool, np.bool_)) for x in (lo, hi)):
            raise TypeError   # "-1" or True are not numbers here (float() would read them)
        lo = -math.inf if lo is None else float(lo)
        hi = math.inf if hi is None else float(hi)
    except (TypeError, ValueError):
        raise ValueError(f"bounds[{key}] must be a pair (lo, hi) of numbers or None, got {val!r}") from None
    if math.isnan(lo) or math.isnan(hi):
        raise ValueError(f"bounds[{key}] = ({lo}, {hi}) has a NaN; give numbers, or None for no bound")
    if lo > hi:
        raise ValueError(f"bounds[{key}] = ({lo}, {hi}) is empty: the lower bound exceeds the upper one; "
                         "need lo <= hi")
    if lo == math.inf or hi == -math.inf:
        raise ValueError(f"bounds[{key}] = ({lo}, {hi}) admits no finite value (a lower bound of +inf or an "
                         "upper bound of -inf); use None (or -inf for lo, +inf for hi) for no bound")
    return lo, hi


def _sympify(value, what: str) -> sp.Expr:
    no_strings(value, what)
    try:
        expr = sp.sympify(value)
    except (sp.SympifyError, TypeError) as err:
        raise ValueError(f"{what} must be a sympy expression or a number, got {value!r}") from err
    if not isinstance(expr, sp.Expr):      # None, lists, matrices, booleans
        raise ValueError(f"{what} must be a scalar sympy expression or a number, got {value!r}")
    return expr


@dataclass
class ProblemSpec:
    """A checked optimal-control problem on discrete equations (see :class:`TrajectoryProblem`).

    Attributes
    ----------
    eqs : DiscreteEquations
    N : int
    free_time : bool
    T_bounds : (float, float)
        (T, T) for a fixed final time.
    symbols : StepSymbols
    initial, final : ndarray
        Initial-data vectors, NaN where free.
    state_bounds, unknown_bounds, input_bounds : list of (lo, hi)
        Per entry of ``symbols.state``, ``.unknowns``, ``.inputs``.
    running_cost, terminal_cost : sympy expressions
    path : list of (expr, lo, hi)
        The user's path constraints, then velocity bounds as path constraints.
    """

    eqs: DiscreteEquations
    N: int
    free_time: bool
    T_bounds: tuple[float, float]
    symbols: StepSymbols
    initial: np.ndarray
    final: np.ndarray
    state_bounds: list
    unknown_bounds: list
    input_bounds: list
    running_cost: sp.Expr
    terminal_cost: sp.Expr
    path: list = field(default_factory=list)

    @classmethod
    def build(cls, eqs: DiscreteEquations, symbols: StepSymbols, *, N, T, running_cost=0, terminal_cost=0,
              initial: Mapping | None = None, final: Mapping | None = None, bounds: Mapping | None = None,
              path_constraints: Sequence = ()) -> "ProblemSpec":
        N = check_horizon(N)
        free_time, T_bounds = check_time(T)
        running = _sympify(running_cost, "running_cost")
        terminal = _sympify(terminal_cost, "terminal_cost")
        no_strings(path_constraints, "path_constraints")
        spec = cls(eqs, N, free_time, T_bounds, symbols, boundary(eqs, initial, "initial"),
                   boundary(eqs, final, "final"), [], [], [], running, terminal)
        spec._classify_bounds(dict(bounds or {}))
        spec.path = spec._check_path(path_constraints) + spec.path
        return spec

    @property
    def h_guess(self) -> float:
        return (self.T_bounds[0] + self.T_bounds[1]) / 2 / self.N

    def _classify_bounds(self, bounds: Mapping) -> None:
        s = self.symbols
        self.state_bounds = [(-math.inf, math.inf)] * len(s.state)
        self.unknown_bounds = [(-math.inf, math.inf)] * len(s.unknowns)
        self.input_bounds = [(-math.inf, math.inf)] * len(s.inputs)
        problems = []
        for key, val in bounds.items():
            pair = bounds_pair(key, val)
            if key in s.state:
                self.state_bounds[s.state.index(key)] = pair
            elif key in s.unknowns:
                self.unknown_bounds[s.unknowns.index(key)] = pair
            elif key in s.inputs:
                self.input_bounds[s.inputs.index(key)] = pair
            elif key in s.velocities:
                self.path.append((key, *pair))
            else:
                problems.append(key)
        if problems:
            known = {*s.state, *s.unknowns, *s.inputs, *s.velocities}
            raise ValueError(f"bounds: unknown symbols {[str(k) for k in problems]}; bounds apply to inputs "
                             f"{list(s.inputs)}, state symbols {list(s.state)}, unknowns {list(s.unknowns)} or "
                             f"velocities {list(s.velocities)}" + lookalike_hint(problems, known))

    def _check_path(self, constraints) -> list[tuple[sp.Expr, float, float]]:
        out = []
        for i, c in enumerate(constraints):
            try:
                expr, lo, hi = c
            except (TypeError, ValueError):
                raise ValueError(f"path_constraints[{i}] must be a triple (expr, lo, hi), got {c!r}") from None
            lo, hi = bounds_pair(f"path_constraints[{i}]", (lo, hi))
            out.append((_sympify(expr, f"path_constraints[{i}]"), lo, hi))
        allowed = self.symbols.step
        for expr, _, _ in out + self.path:
            check_symbols(expr, f"path constraint {expr}", allowed)
        check_symbols(self.running_cost, "running_cost", allowed)
        check_symbols(self.terminal_cost, "terminal_cost", set(self.symbols.terminal))
        return out

    def set_boundary(self, initial: Mapping | None = None, final: Mapping | None = None) -> None:
        """Replace the boundary conditions (same NLP: they are bounds)."""
        if initial is not None:
            self.initial = boundary(self.eqs, initial, "initial")
        if final is not None:
            self.final = boundary(self.eqs, final, "final")


def check_horizon(N) -> int:
    """The number of steps N: a positive integer."""
    return step_count(N, "N (the number of steps)")


def check_time(T) -> tuple[bool, tuple[float, float]]:
    """A fixed final time T, or bounds (T_min, T_max) of a free one: (free, (T_min, T_max))."""
    if isinstance(T, (tuple, list, np.ndarray)) and np.ndim(T) == 1:
        T_bounds = bounds_pair("T", T)
        if not T_bounds[0] > 0:
            raise ValueError(f"free final time bounds {T} must have T_min > 0")
        if not math.isfinite(T_bounds[1]):
            raise ValueError(f"free final time bounds {T}: T_max must be finite (the midpoint of the bounds is "
                             "the first guess of T); give a generous finite T_max, e.g. a few times the T you expect")
        return True, T_bounds
    return False, (positive_real(T, "T (the final time, or a pair (T_min, T_max) for a free final time)"),) * 2


def boundary(eqs: DiscreteEquations, given: Mapping | None, which: str) -> np.ndarray:
    """Initial data vector with NaN for free entries.

    Non-autonomous equations have the start time as initial data (block ``t``): it defaults to 0
    in the initial conditions; at the end it is t_0 + T, set by ``T``, not by a final condition.
    """
    blocks = eqs.initial_data
    given = dict(given or {})
    if eqs.time is not None:
        if which == "final" and given.get(TIME_BLOCK) is not None:
            raise ValueError("final conditions: the final time is t_0 + T; give it through T= (a number, or "
                             "bounds (T_min, T_max) for a free final time), not final={'t': ...}")
        if which == "initial" and given.get(TIME_BLOCK) is None:
            given[TIME_BLOCK] = [0.0]
    unknown = [k for k in given if k not in blocks.names]
    if unknown:
        raise ValueError(f"{which} conditions: unknown blocks {unknown}; the initial data blocks are "
                         f"{list(blocks.names)} (sizes {blocks.sizes})")
    parts = []
    for name, size in blocks.sizes.items():
        if name not in given or given[name] is None:
            parts.append(np.full(size, np.nan))
            continue
        try:
            a = real_array(given[name], f"{which} condition {name!r}").reshape(-1)
        except TypeError as e:   # strings, booleans, complex values
            raise ValueError(str(e)) from None
        if a.size != size:
            raise ValueError(f"{which} condition {name!r} has {a.size} entries, expected {size}")
        if np.any(np.isinf(a)):
            raise ValueError(f"{which} condition {name!r} is infinite: {a} (use NaN for a free entry)")
        parts.append(a)
    return np.concatenate(parts) if parts else np.zeros(0)


def lookalike_hint(extra, allowed) -> str:
    """For symbols that print like an allowed one but are other objects (a user's Symbol('h') is
    not the equations' step size, an internal symbol no user symbol can alias; Symbol('x') without
    the model's assumptions is not its x): say which, and where the right object is."""
    names = {str(a): a for a in allowed}
    same = sorted({str(e) for e in extra if str(e) in names})
    if not same:
        return ""
    return (f". {', '.join(map(repr, same))}: same name as the problem's, but another sympy object; use the "
            "problem's own symbols (the step size is problem.eqs.h; coordinates, velocities and inputs are "
            "model.q, model.v, model.inputs or eqs.state / eqs.inputs), not new symbols of the same name")


def check_symbols(expr: sp.Expr, where: str, allowed: set) -> None:
    extra = expr.free_symbols - allowed
    if extra:
        raise ValueError(f"{where} uses symbols {sorted(map(str, extra))} that are not available there; "
                         f"allowed: {sorted(map(str, allowed))}" + lookalike_hint(extra, allowed))
