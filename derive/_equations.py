"""The narrow waist: :class:`DiscreteEquations`, plain sympy data every scheme produces.

One step of any scheme is

    residual(state_k, unknowns_k, inputs_k, params, h) = 0      (solved for unknowns_k)
    state_{k+1} = update(state_k, unknowns_k, inputs_k, params, h)

Solvers never special-case a scheme: they only read the blocks below.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Iterator, Mapping

import sympy as sp

from ._display import repr_latex
from ._errors import ModelError, no_strings

__all__ = ["Blocks", "DiscreteEquations", "NamedFunction", "step_key"]


@dataclass(frozen=True)
class NamedFunction:
    """A function used by name in the equations: ``Function(name)(*actual)`` means ``expr`` with
    ``args`` replaced by ``actual``. ``expr`` may hold unevaluated first ``Derivative`` nodes."""

    args: tuple[sp.Symbol, ...]
    expr: sp.Expr
    latex: str | None = None   # how calls are displayed, e.g. r"\partial_{\theta} L"

    def expand_at(self, actual) -> sp.Expr:
        """The explicit sympy value at ``actual`` (derivatives evaluated)."""
        return self.expr.doit().xreplace(dict(zip(self.args, actual)))


@dataclass(frozen=True)
class Blocks:
    """An ordered, named set of vectors of sympy objects (symbols or expressions).

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> b = Blocks.of(q=[x, y])
    >>> b["q"], b.names, b.size
    ((x, y), ('q',), 2)
    """

    items: tuple[tuple[str, tuple[sp.Basic, ...]], ...] = ()

    def __post_init__(self):
        # entries built directly (not by of/from_pairs) are sympified later: no strings
        no_strings([v for _, v in self.items], "Blocks entries")

    @classmethod
    def of(cls, **blocks) -> "Blocks":
        return cls.from_pairs(blocks.items())

    @classmethod
    def from_pairs(cls, pairs) -> "Blocks":
        pairs = [(k, tuple(v)) for k, v in pairs]
        no_strings([v for _, v in pairs], "Blocks entries")   # sympify would run a string as code
        return cls(tuple((k, tuple(sp.sympify(e) for e in v)) for k, v in pairs))

    def __getitem__(self, name: str) -> tuple[sp.Basic, ...]:
        for k, v in self.items:
            if k == name:
                return v
        raise KeyError(f"no block {name!r}; blocks are {list(self.names)}")

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def __iter__(self) -> Iterator[tuple[str, tuple[sp.Basic, ...]]]:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.items)

    @property
    def sizes(self) -> dict[str, int]:
        return {k: len(v) for k, v in self.items}

    @property
    def size(self) -> int:
        return sum(len(v) for _, v in self.items)

    def flat(self) -> tuple[sp.Basic, ...]:
        """All entries in block order."""
        return tuple(e for _, v in self.items for e in v)

    def xreplace(self, rule: Mapping) -> "Blocks":
        return Blocks(tuple((k, tuple(e.xreplace(rule) for e in v)) for k, v in self.items))


def _symbols_in(exprs) -> set:
    """The free symbols of ``exprs``, each distinct subexpression visited once (sympy's
    ``free_symbols`` walks a shared subtree again at every occurrence: the residual of a 40-link
    chain applies L's partials at the same node arguments 80 times). Arithmetic and functions
    are walked here; any other node (which may bind variables) answers for itself."""
    out, seen, stack = set(), set(), list(exprs)
    while stack:
        e = stack.pop()
        if e in seen:
            continue
        seen.add(e)
        if isinstance(e, sp.Symbol):
            out.add(e)
        elif isinstance(e, (sp.Add, sp.Mul, sp.Pow, sp.Function)):
            stack.extend(e.args)
        elif not e.is_Number:
            out |= e.free_symbols
    return out


def _free_symbols(e: sp.Basic, bases: dict) -> set:
    """``e.free_symbols``, with those of the expression under an unevaluated ``Derivative``
    memoised in ``bases`` (a named function's partials all differentiate the same L)."""
    if not isinstance(e, sp.Derivative):
        return _symbols_in([e])
    base = e.expr
    if base not in bases:
        bases[base] = _symbols_in([base])
    out = set(bases[base])
    for _, count in e.variable_count:
        out |= count.free_symbols
    return out


def step_key(scheme: str, rule: str) -> str:
    """``"<scheme>/<rule>"``: what :attr:`DiscreteEquations.adjoint` names a step by."""
    return f"{scheme}/{rule}"


@dataclass(frozen=True, kw_only=True, eq=False)
class DiscreteEquations:
    """Discrete equations of one scheme, ready for any solver.

    Attributes
    ----------
    name, scheme, reference : str
        ``name`` names generated code; ``scheme`` e.g. ``"euler_lagrange/midpoint"``.
    rule : str
        The discretisation rule; ``order`` its order of accuracy (None if unknown).
    h : Symbol
        Time step.
    state : Blocks of Symbol
        Carried from step k to k+1.
    unknowns : Blocks of Symbol
        Solved for at each step.
    inputs : Blocks of Symbol
        Controls u_k held over step k (may be empty).
    params : tuple of Symbol
    residual : Matrix
        One row per unknown; zero at the solution.
    update : Blocks of Expr
        The next state, block for block like ``state``.
    invariants : dict of str to Matrix
        Diagnostics evaluated at every step from (state_k, unknowns_k, inputs_k): energy,
        momenta, constraint violation.
    initial_data : Blocks of Symbol
        What a user gives to start (e.g. q, v).
    initial_state, initial_guess : Blocks of Expr
        The state at k = 0 and a Newton guess for the first unknowns, from ``initial_data``.
    warm_start : Blocks of Expr
        Newton guess for the unknowns of step k + 1 from (state_k, unknowns_k).
    consistency : dict of str to Matrix
        Expressions of ``initial_data`` that must vanish (constraints on the initial data).
    notes : tuple of str
        Human-readable derivation notes (principle, sign conventions).
    functions : dict of str to NamedFunction
        Named functions the expressions apply (e.g. ``L`` and ``dL_dtheta``), see
        :class:`NamedFunction`.
    time : Symbol or None
        The model's time symbol for non-autonomous equations (None otherwise). The state then has
        a block ``clock`` = (t_0, k) updated to (t_0, k + 1), and the initial data a block ``t``
        with t_0 (derive/_time.py).
    clock : Expr or None
        t_k as an expression of the state and h (t_0 + k h), for solvers that need the time of a
        node (running costs, ``Trajectory.t``).
    adjoint : str or None
        The step's adjoint Phi*_h = (Phi_{-h})^{-1}, derived from the same model, named by
        :func:`step_key` (scheme and rule), when the derivation knows it: the step's own key for a
        symmetric step (:attr:`symmetric`), e.g. ``lagrange_dirac[-]/midpoint`` for
        ``lagrange_dirac[+]/midpoint`` on a nonholonomic model. None if not known.
        :func:`derive.compose` proves a composition's order from it (docs/design.md, "Composition").
    forced : bool
        The model has generalised forces (or torques): the energy changes by their work even
        without inputs or explicit time, so the solvers do not test it for conservation.
    legendre : tuple (state block names, initial-data block names) or None
        The continuous Legendre map that turns the initial data into the state, e.g.
        ``(("p",), ("v",))``: p_0 = dL/dv(q_0, v_0). The solvers check at every run from initial
        data that d(those state blocks)/d(those data blocks) is non-singular (else the initial
        velocity would be lost). None where there is no such map (momenta given directly,
        degenerate Lagrangians, whose Legendre map is singular by design).

    Notes
    -----
    Derivatives of the Lagrangian stay unevaluated inside ``functions`` and are taken in CasADi at
    compile time, which scales to large systems. :meth:`explicit` expands everything in sympy.
    """

    name: str
    scheme: str
    reference: str
    rule: str
    order: int | None
    h: sp.Symbol
    state: Blocks
    unknowns: Blocks
    inputs: Blocks
    params: tuple[sp.Symbol, ...]
    residual: sp.Matrix
    update: Blocks
    invariants: dict[str, sp.Matrix] = field(default_factory=dict)
    initial_data: Blocks
    initial_state: Blocks
    initial_guess: Blocks
    warm_start: Blocks
    consistency: dict[str, sp.Matrix] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    functions: dict[str, NamedFunction] = field(default_factory=dict)
    time: sp.Symbol | None = None
    clock: sp.Expr | None = None
    adjoint: str | None = None
    legendre: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    forced: bool = False

    @property
    def key(self) -> str:
        """:func:`step_key` of this step (its scheme and rule)."""
        return step_key(self.scheme, self.rule)

    @property
    def symmetric(self) -> bool:
        """Whether the step is its own adjoint (Phi*_h = Phi_h), so its order is even and symmetric
        compositions of it raise the order (Hairer, Lubich & Wanner, §II.3-II.4)."""
        return self.adjoint == self.key

    def __post_init__(self):
        problems = []
        if (self.time is None) != (self.clock is None):
            problems.append("time and clock must be given together (non-autonomous equations) or not at all")
        elif self.clock is not None:
            if self.time not in self.initial_data.flat():
                problems.append(f"the time symbol {self.time} must be initial data (block 't')")
            if not self.clock.free_symbols <= {*self.state.flat(), self.h}:
                problems.append(f"clock {self.clock} must be an expression of the state and h only")
        if self.legendre is not None:
            rows, cols = self.legendre
            if not (set(rows) <= set(self.state.names) and set(cols) <= set(self.initial_data.names)):
                problems.append(f"legendre {self.legendre} must name state blocks and initial-data blocks")
        if self.residual.shape != (self.unknowns.size, 1):
            problems.append(f"residual has shape {self.residual.shape}, expected ({self.unknowns.size}, 1)")
        if self.update.sizes != self.state.sizes:
            problems.append(f"update blocks {self.update.sizes} do not match state blocks {self.state.sizes}")
        if self.initial_state.sizes != self.state.sizes:
            problems.append(f"initial_state blocks {self.initial_state.sizes} != state {self.state.sizes}")
        for label, b in (("initial_guess", self.initial_guess), ("warm_start", self.warm_start)):
            if b.sizes != self.unknowns.sizes:
                problems.append(f"{label} blocks {b.sizes} != unknowns {self.unknowns.sizes}")
        step_syms = {*self.state.flat(), *self.unknowns.flat(), *self.inputs.flat(), *self.params, self.h}
        extra = _symbols_in([*self.residual, *self.update.flat()]) - step_syms
        if extra:
            problems.append(f"step equations use symbols outside state/unknowns/inputs/params/h: {sorted(map(str, extra))}")
        bases: dict = {}   # the partials of one L share it: walk it once, not once per partial
        for fname, fdef in self.functions.items():
            extra = _free_symbols(fdef.expr, bases) - set(fdef.args) - set(self.params)
            if extra:
                problems.append(f"function {fname} uses symbols outside its arguments and params: {sorted(map(str, extra))}")
        if problems:
            raise ModelError(f"DiscreteEquations {self.name!r}", problems)

    # -- views -------------------------------------------------------------------------------
    def explicit(self) -> "DiscreteEquations":
        """The same equations with every derivative and substitution expanded by sympy.

        Slow for large systems (that is why the waist keeps them unevaluated); meant for
        display and for symbolic checks on small ones.
        """
        fns = self.functions

        def expand_call(call):
            return fns[call.func.__name__].expand_at(call.args)

        def is_call(e):
            return isinstance(e, sp.core.function.AppliedUndef) and e.func.__name__ in fns

        def ex(e):
            return sp.expand(e.replace(is_call, expand_call).doit()) if isinstance(e, sp.Basic) else e

        def blocks(b: Blocks) -> Blocks:
            return Blocks(tuple((k, tuple(ex(e) for e in v)) for k, v in b.items))

        return replace(
            self,
            residual=self.residual.applyfunc(ex),
            update=blocks(self.update),
            invariants={k: m.applyfunc(ex) for k, m in self.invariants.items()},
            initial_state=blocks(self.initial_state),
            consistency={k: m.applyfunc(ex) for k, m in self.consistency.items()},
            initial_guess=blocks(self.initial_guess),
            warm_start=blocks(self.warm_start),
            functions={},
        )

    def equations(self) -> list[sp.Eq]:
        """The step as a list of sympy equations (residual rows = 0, then the updates)."""
        eqs = [sp.Eq(r, 0) for r in self.residual]
        for (name, syms), (_, exprs) in zip(self.state, self.update):
            eqs += [sp.Eq(sp.Symbol(f"{s}'"), e) for s, e in zip(syms, exprs)]
        return eqs

    def _repr_latex_(self) -> str:
        return repr_latex(self)   # display names from the blocks, see derive/_display.py

    def __str__(self) -> str:
        lines = [f"{self.scheme} [{self.rule}, order {self.order}] for {self.name!r}",
                 f"  state    {dict(self.state.sizes)}",
                 f"  unknowns {dict(self.unknowns.sizes)}",
                 f"  inputs   {dict(self.inputs.sizes)}",
                 f"  params   {list(self.params)}",
                 "  residual (= 0):"]
        lines += [f"    {r}" for r in self.residual]
        lines.append("  update:")
        for (name, syms), (_, exprs) in zip(self.state, self.update):
            lines += [f"    {s}' = {e}" for s, e in zip(syms, exprs)]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"DiscreteEquations({self.name!r}, {self.scheme!r}, rule={self.rule!r}, "
                f"state={dict(self.state.sizes)}, unknowns={dict(self.unknowns.sizes)})")
