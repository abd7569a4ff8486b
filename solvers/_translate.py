"""sympy -> CasADi SX translation, with derivatives taken in CasADi.

The waist applies *named functions* (``DiscreteEquations.functions``), e.g. ``dL_dq1(a, b)``,
whose definitions may hold unevaluated ``Derivative(f, x)`` (first order, x a Symbol).
Derivatives of one ``f`` are computed together by a single ``ca.jacobian``; all named functions
sharing an argument list are translated once, as one SX vector, and substituted at each distinct
call site in one ``ca.substitute``, so their shared subexpressions stay shared (one substitution
per entry would copy the graph n times). Every node is translated once (memo on the sympy node).
"""
from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Mapping

import casadi as ca
import sympy as sp
from dmech.derive._discrete_lagrangian import unevaluated_derivative
from dmech.derive._errors import DmechError, no_strings

__all__ = ["Translator", "TranslationError"]


class TranslationError(DmechError, ValueError):
    """A sympy expression uses something that cannot be compiled."""


_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.asin: ca.asin, sp.acos: ca.acos,
    sp.atan: ca.atan, sp.sinh: ca.sinh, sp.cosh: ca.cosh, sp.tanh: ca.tanh, sp.asinh: ca.asinh,
    sp.acosh: ca.acosh, sp.atanh: ca.atanh, sp.exp: ca.exp, sp.log: ca.log, sp.Abs: ca.fabs,
    sp.sign: ca.sign, sp.floor: ca.floor, sp.ceiling: ca.ceil, sp.erf: ca.erf,
}


class Translator:
    """Translate sympy expressions to SX given a binding of sympy Symbols to SX.

    Parameters
    ----------
    env : mapping Symbol -> SX scalar
        Bound symbols (the inputs of the function being built). Unbound symbols (the arguments
        of named functions) get fresh SX symbols; if one survives into an output, building the
        CasADi Function fails (that is a derivation bug, not a user error).
    functions : mapping name -> NamedFunction, optional
    """

    def __init__(self, env: Mapping[sp.Symbol, ca.SX], functions: Mapping | None = None, *,
                 calls_as_symbols: bool = False):
        self.calls_as_symbols = calls_as_symbols
        #: with ``calls_as_symbols``: one entry per distinct call site, (signature, SX arguments,
        #: SX symbols standing for the values of the signature's functions there)
        self.call_sites: dict[tuple, tuple[tuple, ca.SX, ca.SX]] = {}
        self.env: dict[sp.Basic, ca.SX] = dict(env)
        self.memo: dict[sp.Basic, ca.SX] = {}
        self.functions = dict(functions or {})
        self._deriv_vars: dict[sp.Basic, list[sp.Symbol]] = defaultdict(list)
        self.by_signature: dict[tuple, list[str]] = defaultdict(list)
        for name, f in self.functions.items():
            self.by_signature[f.args].append(name)
        self._signature_sx: dict[tuple, ca.SX] = {}
        self._calls: dict[tuple, ca.SX] = {}
        self._sums: list[tuple[frozenset, ca.SX]] = []   # translated sums (see _add)
        self._scan([f.expr for f in self.functions.values()])

    # -- public --------------------------------------------------------------------------------
    def __call__(self, exprs: Iterable[sp.Basic]) -> ca.SX:
        """Translate a sequence of scalar expressions into an SX column vector."""
        exprs = [sp.sympify(e) for e in no_strings(list(exprs), "an expression to compile")]   # no code
        self._scan(exprs)
        out = [self.sx(e) for e in exprs]
        # dense: a named function's value that is identically zero (a degenerate Lagrangian's
        # dL/dv_i) is a structural zero after substitution, and generated C writes only the
        # nonzeros of an output, packed, where the driver reads one entry per row
        return ca.densify(ca.vertcat(*out)) if out else ca.SX(0, 1)

    # -- internals -----------------------------------------------------------------------------
    def _scan(self, exprs):
        """Find Derivative and Subs nodes so they can be evaluated in groups."""
        seen = set()
        stack = list(exprs)
        while stack:
            e = stack.pop()
            if e in seen or not isinstance(e, sp.Basic):
                continue
            seen.add(e)
            if isinstance(e, sp.Derivative):
                f, *vs = e.args
                for v, cnt in vs:
                    if cnt != 1 or not isinstance(v, sp.Symbol) or len(vs) != 1:
                        raise TranslationError(f"only first derivatives by one symbol are supported: {e}")
                    if v not in self._deriv_vars[f]:
                        self._deriv_vars[f].append(v)
            stack.extend(e.args)

    def _symbol(self, s: sp.Symbol) -> ca.SX:
        if s not in self.env:
            self.env[s] = ca.SX.sym(str(s))
        return self.env[s]

    def sx(self, e: sp.Basic) -> ca.SX:
        """The SX of ``e``, memoised. The translators are generators that yield the
        sub-expressions they need; this loop feeds them from an explicit stack, so an expression
        of any depth translates without Python recursion (and without raising the process-wide
        recursion limit)."""
        memo = self.memo
        if e in memo:
            return memo[e]
        stack = [(e, self._translate(e))]
        value = None
        while stack:
            node, gen = stack[-1]
            try:
                need = gen.send(value)
            except StopIteration as done:
                memo[node] = value = done.value
                stack.pop()
                continue
            if need in memo:
                value = memo[need]
            else:
                stack.append((need, self._translate(need)))
                value = None
        return memo[e]

    def _translate(self, e: sp.Basic):
        """A generator: yields each sub-expression it needs, receives its SX (see :meth:`sx`),
        returns the SX of ``e``."""
        if isinstance(e, sp.Symbol):
            return self._symbol(e)
        if e.is_Number or isinstance(e, sp.NumberSymbol):
            if not e.is_real:
                raise TranslationError(f"non-real constant {e} cannot be compiled")
            return ca.SX(float(e))
        if isinstance(e, sp.Add):
            return (yield from self._add(e))
        if isinstance(e, sp.Mul):
            acc = (yield e.args[0])
            for a in e.args[1:]:
                acc = acc * (yield a)
            return acc
        if isinstance(e, sp.Pow):
            b, x = e.args
            tb = (yield b)
            if x == sp.S.Half:
                return ca.sqrt(tb)
            if x == -sp.S.Half:
                return 1 / ca.sqrt(tb)
            if x.is_Integer:
                k = int(x)
                if k == -1:
                    return 1 / tb
                if k == 2:
                    return tb * tb
                return ca.constpow(tb, k)
            return tb ** (yield x)
        if e.func in _UNARY:
            return _UNARY[e.func]((yield e.args[0]))
        if isinstance(e, sp.atan2):
            return ca.atan2((yield e.args[0]), (yield e.args[1]))
        if isinstance(e, (sp.Min, sp.Max)):
            op = ca.fmin if isinstance(e, sp.Min) else ca.fmax
            acc = (yield e.args[0])
            for a in e.args[1:]:
                acc = op(acc, (yield a))
            return acc
        if isinstance(e, sp.Piecewise):
            acc = None
            for expr, cond in reversed(e.args):
                val = (yield expr)
                acc = val if (cond == sp.true or acc is None) else ca.if_else((yield cond), val, acc)
            return acc
        if isinstance(e, sp.core.relational.Relational):
            a, b = (yield e.lhs), (yield e.rhs)
            ops = {sp.StrictLessThan: a < b, sp.LessThan: a <= b, sp.StrictGreaterThan: a > b,
                   sp.GreaterThan: a >= b}
            if type(e) in ops:
                return ops[type(e)]
        if isinstance(e, sp.Derivative):
            return (yield from self._derivative(e))
        if isinstance(e, sp.core.function.AppliedUndef) and e.func.__name__ in self.functions:
            return (yield from self._call(e))
        raise TranslationError(
            f"cannot compile {type(e).__name__} in {e}; supported: arithmetic, powers, elementary "
            "functions, atan2, Min/Max, Piecewise, first Derivative, named functions")

    #: How many earlier sums :meth:`_add` searches for one contained in the current one.
    _ADD_CANDIDATES = 256

    def _add(self, e: sp.Add):
        """A sum, built on the largest sum of a subset of its terms translated before.

        sympy flattens nested sums, so the partial sums of a chain, S_i = S_(i-1) + t_i, arrive
        as separate flat sums of i terms each: translated term by term they share nothing and
        their derivatives (by CasADi) repeat the accumulation per entry. Reusing S_(i-1) keeps
        the graph of such a Lagrangian O(n) and its Hessian smaller (20-link chain: generated
        operations 12.2k -> 9.7k); :meth:`_presort` translates sums smallest first."""
        terms = set(e.args)
        best = None
        if len(terms) >= 3:
            for key, val in reversed(self._sums[-self._ADD_CANDIDATES:]):
                if len(key) < len(terms) and (best is None or len(key) > len(best[0])) and key <= terms:
                    best = (key, val)
                    if len(key) == len(terms) - 1:
                        break
        if best is None:
            acc = (yield e.args[0])
            rest = e.args[1:]
        else:
            acc, rest = best[1], [a for a in e.args if a not in best[0]]
        for a in rest:
            acc = acc + (yield a)
        if len(terms) >= 2:
            self._sums.append((frozenset(terms), acc))
        return acc

    def _presort(self, exprs) -> None:
        """Translate the sums in ``exprs`` smallest first (so that :meth:`_add` finds the partial
        sums a larger one contains)."""
        sums, seen, stack = [], set(), list(exprs)
        while stack:
            x = stack.pop()
            if x in seen or not isinstance(x, sp.Basic) or x in self.memo:
                continue
            seen.add(x)
            if isinstance(x, sp.Add):
                sums.append(x)
            if isinstance(x, (sp.Add, sp.Mul, sp.Pow, sp.Function)):
                stack.extend(x.args)
        for x in sorted(sums, key=lambda a: len(a.args)):
            self.sx(x)

    def _derivative(self, e: sp.Derivative):
        f = e.args[0]
        vars_ = self._deriv_vars[f]
        fx = (yield f)
        xs = ca.vertcat(*[self._symbol(v) for v in vars_])
        grad = ca.jacobian(fx, xs)
        for i, v in enumerate(vars_):
            self.memo[unevaluated_derivative(f, v)] = grad[0, i]
        return self.memo[e]

    def signature_values(self, sig: tuple) -> ca.SX:
        """The SX vector of every named function with argument list ``sig``, in the signature's
        own symbols (``vertcat`` of ``self.signature_symbols(sig)``)."""
        if sig not in self._signature_sx:
            self._signature_sx[sig] = self._signature(sig)
        return self._signature_sx[sig]

    def _signature(self, sig: tuple) -> ca.SX:
        exprs = [self.functions[n].expr for n in self.by_signature[sig]]
        self._presort([x.expr if isinstance(x, sp.Derivative) else x for x in exprs])
        return ca.vertcat(*[self.sx(x) for x in exprs])

    def signature_symbols(self, sig: tuple) -> ca.SX:
        return ca.vertcat(*[self._symbol(a) for a in sig])

    def _call(self, e):
        key = (e.func.__name__, e.args)
        if key in self._calls:
            return self._calls[key]
        sig = self.functions[e.func.__name__].args
        names = self.by_signature[sig]
        if self.calls_as_symbols:  # the call's values stay symbols; the caller evaluates them
            site = (sig, e.args)
            if site not in self.call_sites:
                args = []
                for a in e.args:
                    args.append((yield a))
                args = ca.vertcat(*args)
                w = ca.SX.sym(f"w{len(self.call_sites)}", len(names))
                self.call_sites[site] = (sig, args, w)
            w = self.call_sites[site][2]
            for i, n in enumerate(names):
                self._calls[(n, e.args)] = w[i]
            return self._calls[key]
        if sig not in self._signature_sx:
            self._signature_sx[sig] = self._signature(sig)
        old = ca.vertcat(*[self._symbol(a) for a in sig])
        new = []
        for a in e.args:
            new.append((yield a))
        new = ca.vertcat(*new)
        out = ca.substitute(self._signature_sx[sig], old, new)
        for i, n in enumerate(names):
            self._calls[(n, e.args)] = out[i]
        return self._calls[key]
