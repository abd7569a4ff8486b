"""Linear retarded functional differential equations (RFDEs), symbolically.

    x'(t) = L x_t + f(t),   L phi = A0 phi(0) + sum_j A_j phi(-r_j) + sum_k int_{-w_k}^0 B_k(theta) phi(theta) dtheta

with initial data in M^p = K^n x L^p([-r, 0), K^n): a value at 0 given separately from an L^p
function (discontinuities allowed). See docs/delay_equations.md (Nishiguchi, EJQTDE 2023 No. 32).

This module is sympy only. It holds the model (:class:`LinearRFDE`), the initial data
(:class:`History`), the characteristic matrix, and an exact method-of-steps solver for point
delays with piecewise exponential-polynomial histories and forcing (:func:`method_of_steps`).
"""
from __future__ import annotations

import functools
import hashlib
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import sympy as sp

from ._errors import name_problem, no_strings
from ._model import ModelError

__all__ = ["LinearRFDE", "History", "StepsSolution", "method_of_steps", "breakpoints", "NonlinearRFDE"]


# -- small helpers ---------------------------------------------------------------------------------
def _matrix(value, what: str, problems: list[str]) -> sp.Matrix | None:
    """A sympy Matrix from a matrix, nested list, scalar or vector (a vector becomes a column)."""
    if value is None:
        return None
    try:
        if isinstance(value, sp.MatrixBase):
            return sp.Matrix(value)
        if isinstance(value, (sp.Basic, int, float)):
            return sp.Matrix([[sp.sympify(value)]])
        m = sp.Matrix(value)
        return m
    except (TypeError, ValueError, sp.SympifyError) as exc:
        problems.append(f"{what} is not a matrix of sympy expressions ({exc})")
        return None


def _rational(x):
    """Floats to exact rationals (the exact solver and breakpoint arithmetic need exact numbers)."""
    no_strings(x, "a number")   # sympify would run a string as code
    return sp.nsimplify(x, rational=True) if isinstance(x, (float, sp.Float)) else sp.sympify(x)


def _exact(e):
    return e.xreplace({f: sp.Rational(str(f)) for f in e.atoms(sp.Float)}) if isinstance(e, sp.Basic) else _rational(e)


def breakpoints(expr: sp.Basic, var: sp.Symbol) -> list[sp.Expr]:
    """Points where a Piecewise / Heaviside / sign / Abs expression in ``var`` may jump or kink.

    Collected from Piecewise conditions ``var < c`` (and <=, >, >=, Eq), ``Heaviside(var - c)``,
    ``sign`` and ``Abs`` of affine arguments. Returned sorted (numeric ones) and unique.
    """
    pts: set = set()
    for node in sp.preorder_traversal(sp.sympify(expr)):
        args = []
        if isinstance(node, sp.core.relational.Relational):
            args = [node.lhs - node.rhs]
        elif isinstance(node, (sp.Heaviside, sp.sign, sp.Abs)):
            args = [node.args[0]]
        for a in args:
            if var in a.free_symbols:
                sol = sp.solve(sp.Eq(a, 0), var)
                pts.update(s for s in sol if s.is_real is not False)
    num = sorted((p for p in pts if p.is_number), key=float)
    return num + [p for p in pts if not p.is_number]


def _branch(expr: sp.Basic, var: sp.Symbol, at) -> sp.Basic:
    """``expr`` with every Piecewise / Heaviside / sign / Abs resolved as it is near ``var = at``."""
    def rec(e):
        if not isinstance(e, sp.Basic) or var not in e.free_symbols:
            return e
        if isinstance(e, sp.Piecewise):
            for val, cond in e.args:
                c = cond.subs(var, at)
                if c == sp.true:
                    return rec(val)
                if c != sp.false:
                    raise ValueError(f"cannot decide the condition {cond} at {var} = {at}")
            raise ValueError(f"{e} is undefined at {var} = {at} (no condition holds)")
        if isinstance(e, (sp.Heaviside, sp.sign, sp.Abs)):
            arg = rec(e.args[0])
            sgn = sp.sign(arg.subs(var, at))
            if isinstance(e, sp.Heaviside):
                return sp.S.One if sgn > 0 else sp.S.Zero
            if isinstance(e, sp.sign):
                return sgn
            return sgn * arg
        return e.func(*[rec(a) for a in e.args]) if e.args else e
    return rec(sp.sympify(expr))


def split_pieces(exprs: sp.Matrix, var: sp.Symbol, lo, hi) -> list[tuple[sp.Expr, sp.Expr, sp.Matrix]]:
    """Pieces (a, b, smooth expressions) of a piecewise-defined column on [lo, hi)."""
    cuts = [lo, *[p for e in exprs for p in breakpoints(e, var) if p.is_number and lo < p < hi], hi]
    cuts = sorted(set(cuts), key=float)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        mid = (a + b) / 2
        out.append((a, b, exprs.applyfunc(lambda e: _branch(e, var, mid))))
    return out


def content_digest(*parts) -> str:
    """SHA-256 of the ``srepr`` of sympy objects: a cache key that is equal exactly when the content is
    (symbols with their assumptions), cheap to hash and compare, and the same in every process."""
    return hashlib.sha256(sp.srepr(parts).encode()).hexdigest()


# -- initial data in M^p ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class History:
    """Initial data in M^p = K^n x L^p([-r, 0), K^n): a value at 0 and an L^p function.

    The two parts are independent: ``value0`` need not equal the limit of ``segment`` at 0, and
    ``segment`` may jump (Piecewise or Heaviside in ``theta``).

    Parameters
    ----------
    value0 : sequence or Matrix, length n
        phi(0), the value at theta = 0. Required: an element of M^p is a pair.
    segment : sequence or Matrix of Expr in ``theta``, length n
        phi on [-r, 0). Constants are allowed. The numerical solvers need it bounded: each
        smooth piece real and finite on its closed interval (1/theta, finite at every node the
        solver uses but not integrable, is refused with ``solvers.RFDEError``).
    theta : Symbol
        The history variable.

    Examples
    --------
    >>> th = sp.Symbol("theta")
    >>> phi = History(value0=[1], segment=[sp.Piecewise((0, th < -sp.Rational(1, 2)), (1, True))], theta=th)
    >>> phi.value0.T, phi.breakpoints()
    (Matrix([[1]]), [-1/2])
    """

    value0: sp.Matrix
    segment: sp.Matrix
    theta: sp.Symbol

    def __post_init__(self):
        no_strings((self.value0, self.segment, self.theta), "History")
        problems: list[str] = []
        if self.value0 is None:
            problems.append("the value at 0 is missing: an element of M^p is a pair (phi(0), phi on [-r, 0)). "
                            "Pass value0= explicitly (for a continuous history use History.continuous(expr, theta))")
        v0 = _matrix(self.value0, "value0", problems)
        seg = _matrix(self.segment, "segment", problems)
        if not isinstance(self.theta, sp.Symbol):
            problems.append(f"theta must be a sympy Symbol, got {self.theta!r}")
        for m, nm in ((v0, "value0"), (seg, "segment")):
            if m is not None and m.shape[1] != 1:
                m2 = m.reshape(len(m), 1) if 1 in m.shape else None
                if m2 is None:
                    problems.append(f"{nm} must be a vector, got shape {m.shape}")
        if v0 is not None and 1 in v0.shape:
            v0 = v0.reshape(len(v0), 1)
        if seg is not None and 1 in seg.shape:
            seg = seg.reshape(len(seg), 1)
        if v0 is not None and seg is not None and v0.shape != seg.shape:
            problems.append(f"value0 has {len(v0)} entries but segment has {len(seg)}; both need n entries")
        if v0 is not None and isinstance(self.theta, sp.Symbol) and any(self.theta in e.free_symbols for e in v0):
            problems.append("value0 depends on theta; it is the single value phi(0)")
        if problems:
            raise ModelError("History", problems)
        object.__setattr__(self, "value0", v0.applyfunc(_exact))
        object.__setattr__(self, "segment", seg.applyfunc(_exact))

    @classmethod
    def continuous(cls, segment, theta: sp.Symbol) -> "History":
        """A history whose value at 0 is the segment's value at theta = 0 (a C([-r, 0]) history)."""
        no_strings((segment, theta), "History.continuous")   # before sp.Matrix, which would sympify them
        seg = sp.Matrix(segment) if not isinstance(segment, (sp.Basic, int, float)) else sp.Matrix([segment])
        return cls(value0=seg.subs(theta, 0), segment=seg, theta=theta)

    @property
    def n(self) -> int:
        return len(self.value0)

    def breakpoints(self) -> list[sp.Expr]:
        """Jump/kink candidates of the segment (numeric ones sorted)."""
        return sorted({p for e in self.segment for p in breakpoints(e, self.theta)}, key=lambda p: float(p) if p.is_number else 0)

    def pieces(self, r) -> list[tuple[sp.Expr, sp.Expr, sp.Matrix]]:
        """The segment as smooth pieces (a, b, expressions in theta) covering [-r, 0)."""
        return split_pieces(self.segment, self.theta, -_rational(r), sp.S.Zero)

    def free_symbols(self) -> set:
        return set().union(*[e.free_symbols for e in (*self.value0, *self.segment)]) - {self.theta}

    @functools.cached_property
    def content_key(self) -> str:
        """A digest of everything that defines this history: equal keys, equal histories.

        Caches of the numerical solvers are keyed by it (never by ``id``, which is reused once an
        object is garbage collected).
        """
        return content_digest("History", self.value0, self.segment, self.theta)


# -- the model -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LinearRFDE:
    """A linear autonomous RFDE x'(t) = L x_t + f(t) with point and distributed delays.

    Parameters
    ----------
    A0 : n x n matrix
        Coefficient of x(t).
    delays : sequence of (r_j, A_j)
        Point delays r_j > 0 (numbers or parameter symbols) with n x n coefficients A_j.
    distributed : sequence of (B, theta, w)
        Distributed delays int_{-w}^0 B(theta) x(t + theta) dtheta, B an n x n matrix of
        expressions in ``theta`` integrable on [-w, 0], w > 0.
    forcing : length-n vector of Expr in ``t``, optional
        f(t); zero if omitted. Piecewise (discontinuous) forcing is allowed.
    t : Symbol, optional
        The time symbol used in ``forcing``.
    params : sequence of Symbol
        Every other symbol in the model (values are given when solving).
    name : str
        A valid identifier; names the generated C.

    Raises
    ------
    ModelError
        Listing every problem: sizes, non-positive delays, non-integrable kernels, undeclared
        symbols, time-varying coefficients, no delay at all.

    Examples
    --------
    >>> a = sp.Symbol("a", real=True)
    >>> m = LinearRFDE(A0=[[0]], delays=[(1, [[-a]])], params=[a], name="neg_feedback")
    >>> m.characteristic_matrix(sp.Symbol("lam"))
    Matrix([[a*exp(-lam) + lam]])
    """

    A0: sp.Matrix
    delays: Sequence = ()        # any sequence in (the docs pass lists), stored as tuples
    distributed: Sequence = ()
    forcing: sp.Matrix | None = None
    t: sp.Symbol | None = None
    params: Sequence[sp.Symbol] = ()
    name: str = "rfde"
    n: int = field(init=False, default=0)

    def __post_init__(self):
        no_strings((self.A0, self.delays, self.distributed, self.forcing, self.t, self.params), f"LinearRFDE {self.name!r}")
        problems: list[str] = []
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        A0 = _matrix(self.A0, "A0", problems)
        if A0 is None or A0.shape[0] != A0.shape[1] or A0.shape[0] == 0:
            problems.append(f"A0 must be a square n x n matrix, got shape {None if A0 is None else A0.shape}")
            n = None
        else:
            n = A0.shape[0]
        params = tuple(self.params)
        bad = [p for p in params if not isinstance(p, sp.Symbol)]
        if bad:
            problems.append(f"params must be sympy Symbols; not symbols: {bad}")
        pset = set(params)
        if problem := name_problem(self.name):
            problems.append(problem)

        def check_const(M, what):
            extra = M.free_symbols - pset
            if self.t is not None and self.t in extra:
                problems.append(f"{what} depends on t; only constant coefficients are supported")
                extra -= {self.t}
            if extra:
                problems.append(f"{what} uses undeclared symbols {sorted(map(str, extra))}; add them to params=")

        def check_square(M, what):
            if M is not None and n is not None and M.shape != (n, n):
                problems.append(f"{what} has shape {M.shape}; expected ({n}, {n}) to match A0")

        if A0 is not None:
            check_const(A0, "A0")
        delays = []
        for j, item in enumerate(self.delays or ()):
            try:
                r, A = item
            except (TypeError, ValueError):
                problems.append(f"delays[{j}] must be a pair (r, A), got {item!r}")
                continue
            r = _exact(sp.sympify(r))
            Aj = _matrix(A, f"delays[{j}] matrix", problems)
            self._check_delay(r, f"delays[{j}] delay r", pset, problems)
            check_square(Aj, f"delays[{j}] matrix A_{j + 1}")
            if Aj is not None:
                check_const(Aj, f"delays[{j}] matrix A_{j + 1}")
                delays.append((r, Aj.applyfunc(_exact)))
        dist = []
        for k, item in enumerate(self.distributed or ()):
            try:
                B, th, w = item
            except (TypeError, ValueError):
                problems.append(f"distributed[{k}] must be a triple (B, theta, w), got {item!r}")
                continue
            Bk = _matrix(B, f"distributed[{k}] kernel", problems)
            w = _exact(sp.sympify(w))
            if not isinstance(th, sp.Symbol):
                problems.append(f"distributed[{k}]: theta must be a sympy Symbol, got {th!r}")
                continue
            self._check_delay(w, f"distributed[{k}] width w", pset, problems)
            check_square(Bk, f"distributed[{k}] kernel B")
            if Bk is None:
                continue
            extra = Bk.free_symbols - pset - {th}
            if extra:
                problems.append(f"distributed[{k}] kernel uses undeclared symbols {sorted(map(str, extra))}; "
                                "add them to params= (the kernel's variable is theta)")
            elif w.is_number and w > 0:
                for (i, jj), b in zip(((i, jj) for i in range(Bk.rows) for jj in range(Bk.cols)), Bk):
                    msg = integrability_problem(b, th, w)
                    if msg:
                        problems.append(f"distributed[{k}] kernel B[{i},{jj}] = {b} {msg}")
            dist.append((Bk.applyfunc(_exact), th, w))
        if not delays and not dist:
            problems.append("no delay given: with neither delays= nor distributed= this is an ODE, not an RFDE")
        f = _matrix(self.forcing, "forcing", problems) if self.forcing is not None else None
        if f is not None:
            if 1 in f.shape:
                f = f.reshape(len(f), 1)
            if n is not None and f.shape != (n, 1):
                problems.append(f"forcing has {len(f)} entries; expected {n} (one per state)")
            allowed = pset | ({self.t} if self.t is not None else set())
            extra = f.free_symbols - allowed
            if extra:
                hint = " (pass t= the time symbol)" if self.t is None else ""
                problems.append(f"forcing uses undeclared symbols {sorted(map(str, extra))}{hint}; add them to params=")
        if self.t is not None and not isinstance(self.t, sp.Symbol):
            problems.append(f"t must be a sympy Symbol, got {self.t!r}")
        if problems:
            raise ModelError(f"LinearRFDE {self.name!r}", problems)
        set_("A0", A0.applyfunc(_exact))
        set_("delays", tuple(delays))
        set_("distributed", tuple(dist))
        set_("forcing", (f if f is not None else sp.zeros(n, 1)).applyfunc(_exact))
        set_("t", self.t if self.t is not None else sp.Symbol("t", real=True))
        set_("params", params)
        set_("n", n)

    @staticmethod
    def _check_delay(r, what, pset, problems):
        extra = r.free_symbols - pset
        if extra:
            problems.append(f"{what} = {r} uses undeclared symbols {sorted(map(str, extra))}; add them to params=")
        elif r.is_number:
            if not r.is_real or r <= 0:
                problems.append(f"{what} = {r} must be a positive real number (a retarded equation needs r > 0)")
        elif r.is_positive is False:
            problems.append(f"{what} = {r} is not positive")

    # -- derived quantities -------------------------------------------------------------------
    @functools.cached_property
    def content_key(self) -> str:
        """A digest of everything that defines this model: equal keys, equal models.

        Caches of the numerical solvers (compiled solvers, characteristic functions) are keyed by
        it (never by ``id``, which is reused once an object is garbage collected).
        """
        return content_digest("LinearRFDE", self.name, self.A0, self.delays, self.distributed, self.forcing, self.t,
                              self.params)

    @property
    def has_forcing(self) -> bool:
        return any(e != 0 for e in self.forcing)

    def r(self, params: Mapping | None = None, *, values: Mapping | None = None) -> sp.Expr:
        """The maximal delay r (the history lives on [-r, 0]); ``params`` substitutes parameter values
        (``values=`` is its deprecated spelling)."""
        params = _params_alias(params, values, "LinearRFDE.r")
        rs = [d for d, _ in self.delays] + [w for _, _, w in self.distributed]
        if params:
            rs = [sp.sympify(x).subs(params) for x in rs]
        return sp.Max(*rs)

    def subs(self, values: Mapping) -> "LinearRFDE":
        """The same model with some parameters replaced by values (those leave params)."""
        no_strings(list(dict(values).values()), "values")
        vals = {(k if isinstance(k, sp.Symbol) else sp.Symbol(str(k))): _rational(v) for k, v in values.items()}
        byname = {str(k): v for k, v in vals.items()}
        rep = {p: byname[str(p)] for p in self.params if str(p) in byname}
        return LinearRFDE(A0=self.A0.subs(rep), delays=[(r.subs(rep), A.subs(rep)) for r, A in self.delays],
                          distributed=[(B.subs(rep), th, w.subs(rep)) for B, th, w in self.distributed],
                          forcing=self.forcing.subs(rep), t=self.t,
                          params=[p for p in self.params if p not in rep], name=self.name)

    def characteristic_matrix(self, lam: sp.Symbol, integrate: bool = True) -> sp.Matrix:
        """Delta(lambda) = lambda I - L(e^{lambda .}); det Delta(lambda) = 0 is the characteristic equation.

        With ``integrate=True`` the distributed terms int B(theta) e^{lambda theta} dtheta are
        integrated by sympy (left as Integral where it cannot).
        """
        D = lam * sp.eye(self.n) - self.A0
        for r, A in self.delays:
            D -= A * sp.exp(-lam * r)
        for B, th, w in self.distributed:
            def entry(b):
                I = sp.Integral(b * sp.exp(lam * th), (th, -w, 0))
                return sp.simplify(I.doit(conds="none")) if integrate else I
            D -= B.applyfunc(entry)
        return D

    def characteristic_equation(self, lam: sp.Symbol) -> sp.Expr:
        """det Delta(lambda)."""
        return sp.simplify(self.characteristic_matrix(lam).det())

    def check_history(self, history: History) -> None:
        """Raise ModelError if ``history`` does not fit this model (size, undeclared symbols)."""
        problems = []
        if not isinstance(history, History):
            raise ModelError(f"history for {self.name!r}", [
                f"expected a derive.History (value at 0 + L^p segment), got {type(history).__name__}; "
                "build one with History(value0=..., segment=..., theta=...)"])
        if history.n != self.n:
            problems.append(f"the history has {history.n} components but the model has n = {self.n}")
        extra = history.free_symbols() - set(self.params)
        if extra:
            problems.append(f"the history uses undeclared symbols {sorted(map(str, extra))}; "
                            "add them to the model's params= or substitute values")
        if problems:
            raise ModelError(f"history for {self.name!r}", problems)

    def __repr__(self) -> str:
        parts = [f"n={self.n}", f"delays={[str(r) for r, _ in self.delays]}"]
        if self.distributed:
            parts.append(f"distributed widths={[str(w) for *_, w in self.distributed]}")
        if self.has_forcing:
            parts.append("forced")
        return f"LinearRFDE({self.name!r}, {', '.join(parts)})"


def integrability_problem(b: sp.Expr, th: sp.Symbol, w) -> str | None:
    """None if b is integrable on [-w, 0] (as far as sympy can tell), else why not."""
    if not b.free_symbols <= {th}:
        return None  # depends on parameters: checked again at the values used (solvers' parameter binding)
    pieces = split_pieces(sp.Matrix([b]), th, -w, sp.S.Zero)
    for a, c, e in pieces:
        e = e[0]
        try:
            sing = sp.singularities(e, th, sp.Interval(a, c))
        except (NotImplementedError, ValueError, TypeError):
            sing = sp.EmptySet
        if sing is sp.EmptySet or sing == sp.S.EmptySet:
            continue
        try:
            val = sp.integrate(sp.Abs(e) if e.is_real is not None else e, (th, a, c))
        except (NotImplementedError, ValueError):
            val = sp.nan
        if val.has(sp.oo, -sp.oo, sp.zoo, sp.nan) or isinstance(val, sp.Integral):
            return (f"is not integrable on [{-w}, 0] (singular at theta in {sing}); a distributed kernel "
                    "must be in L^1")
    return None


# -- exact method of steps -------------------------------------------------------------------------
@dataclass(frozen=True)
class StepsSolution:
    """Exact piecewise solution from :func:`method_of_steps`.

    Attributes
    ----------
    t : Symbol
    pieces : tuple of (a, b, Matrix)
        x(t) = expressions on [a, b]; consecutive, from 0 to T.
    history : History
    """

    t: sp.Symbol
    pieces: tuple
    history: History

    def at(self, time) -> sp.Matrix:
        """x(time) exactly (time a number; the history for time < 0, value0 at 0)."""
        time = _rational(time)
        if time < 0:
            th = self.history.theta
            return self.history.segment.applyfunc(lambda e: _branch(e, th, time).subs(th, time))
        for a, b, e in self.pieces:
            if a <= time <= b:
                return e.subs(self.t, time)
        raise ValueError(f"t = {time} is outside [0, {self.pieces[-1][1]}]")

    def as_piecewise(self) -> sp.Matrix:
        """x(t) on [0, T] as one Piecewise per component."""
        n = self.pieces[0][2].rows
        return sp.Matrix([sp.Piecewise(*[(e[i], self.t <= b) for a, b, e in self.pieces]) for i in range(n)])

    def numeric(self, params: Mapping | None = None, *, values: Mapping | None = None):
        """A numpy function tt -> x(tt) (shape (len(tt), n)) for t in [0, T].

        ``params`` substitutes values for symbols left in the solution (``values=`` is its
        deprecated spelling)."""
        import numpy as np

        params = _params_alias(params, values, "StepsSolution.numeric")
        fs = [(float(a), float(b), sp.lambdify(self.t, e.subs(params or {}), "numpy")) for a, b, e in self.pieces]

        def f(tt):
            tt = np.atleast_1d(np.asarray(tt, dtype=float))
            out = np.full((tt.size, self.pieces[0][2].rows), np.nan)
            for a, b, g in fs:
                sel = (tt >= a) & (tt <= b)
                if sel.any():
                    out[sel] = np.broadcast_to(np.asarray(g(tt[sel]), dtype=float).reshape(-1, sel.sum()).T,
                                               (sel.sum(), out.shape[1]))
            return out
        return f


def _params_alias(params, values, where: str):
    """``params``, or the deprecated ``values=`` spelling of it (a DeprecationWarning; both given: TypeError);
    its values checked for strings (``.subs`` would sympify them, which runs them as code)."""
    if values is None:
        no_strings(list(dict(params or {}).values()), f"{where} params")
        return params
    warnings.warn(f"{where}(values=...) is deprecated; use params=, as everywhere in dmech", DeprecationWarning,
                  stacklevel=3)
    if params is not None:
        raise TypeError(f"{where}: give params= only (values= is its deprecated spelling)")
    no_strings(list(dict(values).values()), f"{where} values")
    return values


def method_of_steps(model: LinearRFDE, history: History, T, params: Mapping | None = None, *,
                    values: Mapping | None = None) -> StepsSolution:
    """Exact solution of a point-delay RFDE on [0, T] by the method of steps (sympy).

    On each interval between consecutive breaking points (history and forcing jumps shifted by
    sums of delays, and multiples of the delays) x' = A0 x + g(t), with g known from earlier
    pieces, is solved by variation of constants, x(t) = e^{A0 (t-a)} x(a) + int_a^t e^{A0 (t-s)} g(s) ds.

    Parameters
    ----------
    model : LinearRFDE
        Point delays only (numeric after ``params``); entries may stay symbolic.
    history : History
        Piecewise (exponential-)polynomial segment; value0 is x(0).
    T : number
        Final time.
    params : dict, optional
        Parameter values substituted first (delays must become numbers).
    values : dict, optional
        Deprecated spelling of ``params``.

    Returns
    -------
    StepsSolution

    Raises
    ------
    ModelError
        If the model has distributed delays or non-numeric delays, or T <= 0.
    """
    values = params = _params_alias(params, values, "method_of_steps")
    if values:
        no_strings(list(dict(values).values()), "params")
        model = model.subs(values)
        vals = {sp.Symbol(str(k)) if not isinstance(k, sp.Symbol) else k: _rational(v) for k, v in values.items()}
        history = History(value0=history.value0.subs(vals), segment=history.segment.subs(vals), theta=history.theta)
    problems = []
    if model.distributed:
        problems.append("the exact method of steps handles point delays only; use solvers.solve_rfde for distributed delays")
    if any(not r.is_number for r, _ in model.delays):
        problems.append(f"delays must be numbers; give params= for {[str(r) for r, _ in model.delays if not r.is_number]}")
    T = _rational(T)
    if not (T.is_number and T > 0):
        problems.append(f"T must be a positive number, got {T}")
    if problems:
        raise ModelError("method_of_steps", problems)
    model.check_history(history)
    t = model.t
    n = model.n
    r = max(rr for rr, _ in model.delays)
    th = history.theta
    hist = history.pieces(r)
    jumps = {a for a, _, _ in hist} | {sp.S.Zero}
    fcuts = [p for e in model.forcing for p in breakpoints(e, t) if p.is_number and 0 < p < T]
    # breaking points: history jumps and 0 shifted by sums of delays, forcing jumps shifted likewise
    pts = {p for p in jumps} | set(fcuts)
    frontier = set(pts)
    while frontier:
        new = set()
        for p in frontier:
            for rr, _ in model.delays:
                q = p + rr
                if q < T and q not in pts:
                    new.add(q)
        pts |= new
        frontier = new
    cuts = sorted({p for p in pts if 0 <= p < T} | {sp.S.Zero, T}, key=float)

    s = sp.Dummy("s", real=True)
    pieces: list = []

    def past(time_expr, at_mid):
        """x(time_expr) for time_expr in a region decided at the numeric point at_mid."""
        if at_mid < 0:
            for a, b, e in hist:
                if a <= at_mid < b:
                    return e.subs(th, time_expr)
            raise ValueError("history lookup outside [-r, 0)")
        for a, b, e in pieces:
            if a <= at_mid <= b:
                return e.subs(t, time_expr)
        raise ValueError("solution lookup outside the computed range")

    x_a = history.value0
    A0 = model.A0
    zero = A0.is_zero_matrix
    tau = sp.Dummy("tau", real=True)
    Etau = sp.Matrix([[sp.exp(A0[0, 0] * tau)]]) if n == 1 else (A0 * tau).exp()  # e^{A0 tau}, once
    E = lambda arg: Etau.subs(tau, arg)  # noqa: E731
    for a, b in zip(cuts[:-1], cuts[1:]):
        mid = (a + b) / 2
        g = model.forcing.applyfunc(lambda e: _branch(e, t, mid))
        for rr, A in model.delays:
            g = g + A * past(t - rr, mid - rr)
        if zero:
            x = x_a + g.applyfunc(lambda e: _integrate(e.subs(t, s), s, a, t))
        else:
            integrand = E(t - s) * g.subs(t, s)
            x = E(t - a) * x_a + integrand.applyfunc(lambda e: _integrate(e, s, a, t))
        x = x.applyfunc(lambda e: sp.expand(sp.powsimp(sp.expand(e))))
        pieces.append((a, b, x))
        x_a = x.subs(t, b)
    if any(e.has(sp.Integral) for _, _, x in pieces for e in x):
        raise ModelError("method_of_steps", ["sympy could not integrate a piece in closed form; the history "
                                             "and forcing must be piecewise exponential-polynomials"])
    return StepsSolution(t, tuple(pieces), history)


def _integrate(expr: sp.Expr, s: sp.Symbol, lo, hi) -> sp.Expr:
    """int_lo^hi expr ds for an exponential-polynomial in s, term by term in closed form:
    int s^k e^{mu s} = e^{mu s} sum_j (-1)^j k!/(k-j)! s^{k-j} / mu^{j+1} (mu != 0). Other terms go
    to sympy.integrate (much slower)."""
    total = sp.S.Zero
    for term in sp.Add.make_args(sp.expand(sp.powsimp(sp.expand(expr)))):
        coeff, rest = term.as_independent(s, as_Add=False)
        k, mu, ok = 0, sp.S.Zero, True
        for fac in sp.Mul.make_args(rest):
            base, ex = fac.as_base_exp()
            if base == s and ex.is_Integer and ex >= 0:
                k += int(ex)
            elif isinstance(fac, sp.exp) and sp.Poly(fac.args[0], s).degree() <= 1:
                c1, c0 = sp.Poly(fac.args[0], s).all_coeffs() if sp.Poly(fac.args[0], s).degree() == 1 \
                    else (sp.S.Zero, fac.args[0])
                mu += c1
                coeff *= sp.exp(c0)
            else:
                ok = False
        if not ok:
            total += sp.integrate(term, (s, lo, hi))
            continue
        if mu == 0:
            F = s ** (k + 1) / (k + 1)
        else:
            F = sp.exp(mu * s) * sum((-1) ** j * sp.factorial(k) / sp.factorial(k - j) * s ** (k - j) / mu ** (j + 1)
                                     for j in range(k + 1))
        total += coeff * (F.subs(s, hi) - F.subs(s, lo))
    return total


# -- nonlinear RFDEs with point delays: equilibria and the linearisation ---------------------------
@dataclass(frozen=True, eq=False)
class NonlinearRFDE:
    """x'(t) = F(x(t), x(t - r_1), ..., x(t - r_J)) with point delays, F given in sympy.

    Parameters
    ----------
    x : sequence of Symbol
        The state x(t) as it appears in ``rhs``.
    delays : sequence of (r_j, sequence of Symbol)
        Each delay r_j > 0 (number or parameter) with the symbols standing for x(t - r_j).
    rhs : sequence of Expr
        F, one entry per state; analytic in the state symbols (it is differentiated).
    params : sequence of Symbol
    name : str

    Examples
    --------
    Hutchinson's (delayed logistic) equation x' = r x (1 - x(t - tau)/K):

    >>> u, ud, r, tau, K = sp.symbols("u u_tau r tau K", positive=True)
    >>> m = NonlinearRFDE(x=[u], delays=[(tau, [ud])], rhs=[r*u*(1 - ud/K)], params=[r, tau, K], name="hutchinson")
    >>> m.linearisation([K]).delays[0][1]
    Matrix([[-r]])
    """

    x: Sequence                  # any sequence in (the docs pass lists), stored as tuples
    delays: Sequence
    rhs: Sequence
    params: Sequence[sp.Symbol] = ()
    name: str = "nonlinear_rfde"

    def __post_init__(self):
        no_strings((self.x, self.delays, self.rhs, self.params), f"NonlinearRFDE {self.name!r}")
        problems: list[str] = []
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        x = tuple(self.x) if not isinstance(self.x, sp.Basic) else (self.x,)
        rhs = tuple(sp.sympify(e) for e in (self.rhs if not isinstance(self.rhs, sp.Basic) else (self.rhs,)))
        params = tuple(self.params)
        n = len(x)
        if len(rhs) != n:
            problems.append(f"rhs has {len(rhs)} entries but x has {n}; give one F_i per state")
        delays = []
        for j, item in enumerate(self.delays or ()):
            try:
                r, syms = item
            except (TypeError, ValueError):
                problems.append(f"delays[{j}] must be a pair (r, [symbols for x(t - r)]), got {item!r}")
                continue
            syms = tuple(syms) if not isinstance(syms, sp.Basic) else (syms,)
            r = _exact(sp.sympify(r))
            if len(syms) != n:
                problems.append(f"delays[{j}] names {len(syms)} delayed symbols; expected {n} (one per state)")
            LinearRFDE._check_delay(r, f"delays[{j}] delay r", set(params), problems)
            delays.append((r, syms))
        if not delays:
            problems.append("no delay given: this is an ODE, not an RFDE")
        allsyms = list(x) + [s for _, ss in delays for s in ss] + list(params)
        bad = [s for s in allsyms if not isinstance(s, sp.Symbol)]
        if bad:
            problems.append(f"states, delayed states and params must be sympy Symbols; not symbols: {bad}")
        dup = sorted({str(s) for s in allsyms if allsyms.count(s) > 1})
        if dup:
            problems.append(f"symbols used in more than one role (state, delayed state, parameter): {dup}")
        extra = set().union(*[e.free_symbols for e in rhs]) - set(allsyms) if rhs else set()
        if extra:
            problems.append(f"rhs uses undeclared symbols {sorted(map(str, extra))}; add them to params=")
        if problem := name_problem(self.name):   # its linearisations are LinearRFDEs of this name
            problems.append(problem)
        if problems:
            raise ModelError(f"NonlinearRFDE {self.name!r}", problems)
        set_("x", x)
        set_("rhs", rhs)
        set_("delays", tuple(delays))
        set_("params", params)

    @property
    def n(self) -> int:
        return len(self.x)

    def steady_rhs(self) -> list[sp.Expr]:
        """F with every delayed copy set equal to x: its zeros are the equilibria."""
        rep = {s: xi for _, ss in self.delays for s, xi in zip(ss, self.x)}
        return [e.xreplace(rep) for e in self.rhs]

    def equilibria(self, params: Mapping | None = None, box: Sequence | None = None, *,
                   values: Mapping | None = None) -> list[sp.Matrix]:
        """The equilibria x* (F(x*, x*, ..., x*) = 0), symbolic where sympy solves the system.

        Parameters
        ----------
        params : dict, optional
            Parameter values substituted first (numbers make the box test possible).
        box : sequence of (lo, hi) per state, optional
            Keep only equilibria inside (needs numeric equilibria).
        values : dict, optional
            Deprecated spelling of ``params``.

        Raises
        ------
        ModelError
            If sympy finds no equilibrium (in the box), naming F and the box.
        """
        values = _params_alias(params, values, "NonlinearRFDE.equilibria")
        vals = {}
        if values:
            no_strings(list(dict(values).values()), "params")
            vals = {p: _rational(v) for p, v in ((p, dict((str(k), v) for k, v in values.items()).get(str(p)))
                                                 for p in self.params) if v is not None}
        eqs = [sp.simplify(e.subs(vals)) for e in self.steady_rhs()]
        sols = sp.solve(eqs, list(self.x), dict=True)
        out = []
        for s in sols:
            xs = sp.Matrix([sp.simplify(s.get(xi, xi)) for xi in self.x])
            if any(xi in e.free_symbols for e in xs for xi in self.x):
                continue  # a continuum of equilibria: not isolated, skipped
            if any(e.is_real is False for e in xs):
                continue
            out.append(xs)
        if box is not None:
            def inside(xs):
                if not all(e.is_number for e in xs):
                    raise ModelError(f"equilibria of {self.name!r}", [
                        f"the equilibrium {list(xs)} is symbolic; give params= for the parameters to test the box"])
                return all(float(lo) <= float(e) <= float(hi) for e, (lo, hi) in zip(xs, box))
            out = [xs for xs in out if inside(xs)]
        if not out:
            where = f" in the box {list(map(tuple, box))}" if box is not None else ""
            raise ModelError(f"equilibria of {self.name!r}", [
                f"F(x*, ..., x*) = {eqs} has no real isolated solution{where} (sympy.solve found {len(sols)} "
                "solution(s) in all); widen the box or check the model"])
        return out

    def linearisation(self, equilibrium, name: str | None = None, params: Mapping | None = None, *,
                      values: Mapping | None = None) -> LinearRFDE:
        """The linear RFDE y' = A0 y(t) + sum_j A_j y(t - r_j) with A0 = dF/dx, A_j = dF/dx(t - r_j) at x*.

        ``params`` substitutes parameter values first (those leave the linear model's params);
        ``values=`` is its deprecated spelling.
        """
        values = _params_alias(params, values, "NonlinearRFDE.linearisation")
        xs = list(equilibrium)
        no_strings(xs, "equilibrium")
        if values:
            no_strings(list(dict(values).values()), "params")
            by = {str(k): _rational(v) for k, v in dict(values).items()}
            rep = {p: by[str(p)] for p in self.params if str(p) in by}
            sub = NonlinearRFDE(x=self.x, delays=[(r.subs(rep), ss) for r, ss in self.delays],
                                rhs=[e.subs(rep) for e in self.rhs], params=[p for p in self.params if p not in rep],
                                name=self.name)
            return sub.linearisation([sp.sympify(v).subs(rep) for v in xs], name)
        if len(xs) != self.n:
            raise ModelError(f"linearisation of {self.name!r}", [f"the equilibrium has {len(xs)} entries; expected {self.n}"])
        at = {xi: v for xi, v in zip(self.x, xs)}
        at.update({s: v for _, ss in self.delays for s, v in zip(ss, xs)})
        F = sp.Matrix(self.rhs)
        A0 = F.jacobian(list(self.x)).subs(at).applyfunc(sp.simplify)
        dl = [(r, F.jacobian(list(ss)).subs(at).applyfunc(sp.simplify)) for r, ss in self.delays]
        res = F.subs(at).applyfunc(sp.simplify)
        if any(e != 0 and e.is_zero is not True for e in res):
            raise ModelError(f"linearisation of {self.name!r}", [f"{xs} is not an equilibrium: F = {list(res)} there"])
        used = A0.free_symbols.union(*[A.free_symbols | sp.sympify(r).free_symbols for r, A in dl])
        return LinearRFDE(A0=A0, delays=dl, params=[p for p in self.params if p in used],  # those that remain
                          name=name or f"{self.name}_lin")
