"""Group difference maps tau : g -> G and their right-trivialised tangents (sympy only).

A group difference map is a local diffeomorphism with tau(0) = e and tau(-xi) tau(xi) = e.
Its right-trivialised tangent is defined by D tau(xi) . delta = dtau_xi(delta) tau(xi), i.e.

    column j of dtau_xi = vee( (d tau / d xi_j) tau(-xi) ),

and the discrete Euler–Poincaré equations need dtau^{-1}_xi and its dual (the transpose).

* :func:`cayley` — tau(xi) = (e - hat(xi)/2)^{-1} (e + hat(xi)/2) for any matrix group, with
  dtau^{-1}_xi(eta) = vee((e - hat(xi)/2) hat(eta) (e + hat(xi)/2)) (Kobilarov & Marsden 2011,
  computed from the group's hat/vee; checked against the generic derivation in the tests).
* :func:`expmap` — closed forms (Rodrigues and its SE(2)/SE(3) versions) with
  dtau^{-1}_xi = f(ad_xi), f(z) = z / (e^z - 1), evaluated exactly on the spectrum of ad_xi.
  Every coefficient with a removable singularity at xi = 0 is a Piecewise: a Taylor polynomial in
  theta^2 for theta^2 < 1 and the closed form evaluated at max(theta^2, 1) otherwise, so generated
  code never divides by zero (CasADi computes both branches of if_else).
* :func:`group_map` — a user-given tau(xi): checked (tau(0) = e, tau(-xi) tau(xi) = e, tau(xi) in
  G, dtau_0 invertible) and differentiated by the toolkit.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Callable, Sequence

import mpmath
import sympy as sp

from ._equations import NamedFunction
from ._errors import ModelError, name_problem, no_strings
from ._groups import MatrixGroup, as_matrix, hat3, se_basis, so3_basis

__all__ = ["GroupMap", "cayley", "expmap", "group_map", "derive_dtau"]

_CUT = sp.S.One          # theta^2 below which Taylor branches are used
_TERMS = 14              # Taylor terms in theta^2: truncation error < 1e-19 for theta^2 < 1


@dataclass(frozen=True, eq=False)
class GroupMap:
    """A group difference map with its derived tangents, as sympy matrices in generic symbols.

    Attributes
    ----------
    group : MatrixGroup
    name : str
    xi : tuple of Symbol
        Generic algebra coordinates the matrices below are written in.
    tau_matrix : Matrix
        tau(xi).
    dtau_inv_matrix : Matrix or None
        dtau^{-1}_xi (d x d) in closed form (Cayley, exp); None for user maps, whose
        ``dtau_functions`` give dtau_xi as named functions differentiated by CasADi's AD.
    reference : str
    dtau_functions : (Matrix, dict) or None
        dtau_xi as applications of named functions of xi, and their definitions.

    Examples
    --------
    >>> from dmech.derive._groups import SO3, hat3
    >>> tau = cayley(SO3())
    >>> x = sp.Matrix(tau.xi)
    >>> sp.simplify(tau.dtau_inv(x) - (sp.eye(3) - hat3(x) / 2 + x * x.T / 4)) == sp.zeros(3, 3)
    True
    """

    group: MatrixGroup
    name: str
    xi: tuple[sp.Symbol, ...]
    tau_matrix: sp.Matrix
    dtau_inv_matrix: sp.Matrix | None
    reference: str = ""
    dtau_functions: tuple | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def _at(self, M: sp.Matrix, x) -> sp.Matrix:
        x = list(no_strings(x, f"{self.name}(x)"))   # sympify would run a string as code
        if len(x) != self.group.dim:
            raise ValueError(f"{self.name}: expected {self.group.dim} algebra coordinates, got {len(x)}")
        return M.xreplace(dict(zip(self.xi, [sp.sympify(v) for v in x])))

    def __call__(self, x) -> sp.Matrix:
        """tau(x)."""
        return self._at(self.tau_matrix, x)

    def _functions(self) -> tuple[dict, dict]:
        """Named functions of tau's entries and of dtau^{-1} (closed forms) or dtau (user maps):
        {kind: matrix of FunctionClass or constant entries}, {name: NamedFunction}."""
        if "named" not in self._cache:
            kinds, defs = {}, {}

            def named(M, args, prefix, sym):
                out = {}
                for i in range(M.rows):
                    for j in range(M.cols):
                        e = M[i, j]
                        if not e.is_Number:     # (free_symbols walks every Piecewise: slow)
                            name = f"{prefix}_{i + 1}_{j + 1}"
                            defs[name] = NamedFunction(tuple(args), e, rf"{sym}_{{{i + 1}{j + 1}}}")
                            out[i, j] = sp.Function(name, real=True)
                        else:
                            out[i, j] = e
                return M.shape, out

            if self.dtau_functions is None:
                kinds["tau"] = named(self.tau_matrix, self.xi, f"tau_{self.name}", r"\tau")
                kinds["dtau_inv"] = named(self.dtau_inv_matrix, self.xi, f"dtauinv_{self.name}", r"d\tau^{-1}")
            else:
                fn, user_defs = self.dtau_functions
                defs.update(user_defs)
                n = self.group.size
                kinds["tau"] = ((n, n), {(a, b): (sp.Function(f"dtau_{self.name}_tau_{a + 1}_{b + 1}", real=True)
                                                  if f"dtau_{self.name}_tau_{a + 1}_{b + 1}" in user_defs
                                                  else self.tau_matrix[a, b]) for a in range(n) for b in range(n)})
                kinds["dtau"] = (fn.shape, {(i, j): (fn[i, j].func if fn[i, j] != 0 else sp.S.Zero)
                                            for i in range(fn.rows) for j in range(fn.cols)})
            self._cache["named"] = (kinds, defs)
        return self._cache["named"]

    def applied(self, kind: str, x) -> sp.Matrix:
        """tau(x), dtau^{-1}_x ('dtau_inv', closed forms) or dtau_x ('dtau', user maps) as a matrix of
        named-function applications (definitions in :attr:`functions`): what the equations use, so
        no sympy work is repeated per point (the Piecewise entries of exp made that take seconds)."""
        kinds, _ = self._functions()
        if kind not in kinds:
            raise ValueError(f"{self.name}: no {kind!r} form; available: {sorted(kinds)}")
        x = [sp.sympify(v) for v in no_strings(x, f"{self.name}.applied(x)")]
        (r, c), entries = kinds[kind]
        return sp.Matrix(r, c, lambda i, j: entries[i, j](*x) if isinstance(entries[i, j], sp.FunctionClass)
                         else entries[i, j])

    def dtau_inv(self, x) -> sp.Matrix:
        """dtau^{-1}_x, the inverse of the right-trivialised tangent.

        For user maps this inverts dtau_x at a point given by numbers (the equations never use it:
        euler_poincare works with dtau itself).

        Raises
        ------
        ModelError
            For a user map at a point holding symbols: the symbolic inverse of a user's dtau is a
            sympy ``inv``/``expand`` of unbounded size (minutes for a Rodrigues-type map), so it is
            refused instead of started.
        """
        if self.dtau_inv_matrix is None:
            x = [sp.sympify(v) for v in no_strings(x, f"{self.name}.dtau_inv(x)")]
            if symbolic := sorted({str(a) for v in x for a in v.free_symbols}):
                raise ModelError(f"{self.name}.dtau_inv(x)", [
                    f"x holds the symbols {symbolic}: the inverse of a user-given map's dtau is computed "
                    "for numbers only (a symbolic inverse is unbounded sympy work); pass numbers, e.g. "
                    f"tau.dtau_inv([0.1] * {self.group.dim}), or use derive.cayley / derive.expmap, whose "
                    "dtau^{-1} is in closed form"])
            return self.dtau(x).inv()
        return self._at(self.dtau_inv_matrix, x)

    def dtau_inv_dual(self, x) -> sp.Matrix:
        """(dtau^{-1}_x)^*, the transpose in the basis of the algebra."""
        return self.dtau_inv(x).T

    @property
    def functions(self) -> dict:
        """Definitions of the named functions used by :meth:`applied`."""
        return dict(self._functions()[1])

    def dtau(self, x) -> sp.Matrix:
        """dtau_x, derived from tau by differentiation (explicit sympy; computed on first use)."""
        if self.dtau_functions is not None:   # user map: differentiate at the point, no simplification
            x = [sp.sympify(v) for v in no_strings(x, f"{self.name}.dtau(x)")]
            return derive_dtau(self.group, self.tau_matrix, self.xi, at=dict(zip(self.xi, x)))
        if "dtau" not in self._cache:
            self._cache["dtau"] = derive_dtau(self.group, self.tau_matrix, self.xi)
        return self._at(self._cache["dtau"], x)

    def __repr__(self) -> str:
        return f"GroupMap({self.name} on {self.group.name})"


def _xi_symbols(G: MatrixGroup) -> tuple[sp.Symbol, ...]:
    return tuple(sp.Symbol(f"xi_{i + 1}", real=True) for i in range(G.dim))


def derive_dtau(G: MatrixGroup, tau: sp.Matrix, xi: Sequence[sp.Symbol], inverse: sp.Matrix | None = None,
                at: dict | None = None) -> sp.Matrix:
    """Right-trivialised tangent: column j = vee((d tau / d xi_j) tau(-xi)).

    Symbolic and simplified, or, with ``at`` (a point {xi_j: value}), its exact value there.
    """
    xi = list(xi)
    tinv = tau.xreplace({x: -x for x in xi}) if inverse is None else inverse
    if at is not None:
        tinv = tinv.xreplace(at)
        return sp.Matrix.hstack(*[G.vee(tau.diff(x).xreplace(at) * tinv) for x in xi])
    return sp.Matrix.hstack(*[G.vee(tau.diff(x) * tinv).applyfunc(sp.simplify) for x in xi])


# -- Cayley ------------------------------------------------------------------------------------

def _cayley_tau(G: MatrixGroup, xi) -> sp.Matrix:
    if G.family == "product":
        return sp.diag(*[_cayley_tau(F, x) for F, x in zip(G.factors, G.split(xi))])
    X = G.hat(xi)
    I = G.identity
    if G.family in ("SO3", "SE3") and G.basis == (so3_basis() if G.family == "SO3" else se_basis(3)):
        # closed form (hat(w)^3 = -|w|^2 hat(w)): (I - W/2)^{-1} = I + c/2 (W + W^2/2) and
        # cay(w) = I + c (W + W^2/2), c = 4 / (4 + |w|^2); one shared denominator instead of nine
        # factored fractions makes every step function that uses tau smaller
        W = X[:3, :3]
        c = 4 / (4 + G.rotation_angle_sq(xi))
        S = W + W * W / 2
        R = sp.eye(3) + c * S
        if G.family == "SO3":
            return R
        v = sp.Matrix(list(xi)[3:])
        return sp.Matrix.vstack(sp.Matrix.hstack(R, v + c / 2 * S * v), sp.Matrix([[0, 0, 0, 1]]))
    return ((I - X / 2).inv() * (I + X / 2)).applyfunc(sp.factor)


def cayley(G: MatrixGroup) -> GroupMap:
    """The Cayley map tau(xi) = (e - hat(xi)/2)^{-1} (e + hat(xi)/2) of any matrix group.

    dtau^{-1}_xi(eta) = vee((e - hat(xi)/2) hat(eta) (e + hat(xi)/2)); for SO(3) this is
    I - hat(xi)/2 + xi xi^T / 4. Valid where e - hat(xi)/2 is invertible (always for SO(3), SE(3)).
    """
    xi = _xi_symbols(G)
    X, I = G.hat(xi), G.identity
    cols = [G.vee((I - X / 2) * E * (I + X / 2)) for E in G.basis]
    return GroupMap(G, "cayley", xi, _cayley_tau(G, xi), sp.Matrix.hstack(*cols),
                    "Kobilarov & Marsden, Discrete geometric optimal control on Lie groups, IEEE T-RO 27 (2011)")


# -- exponential -------------------------------------------------------------------------------

def _safe(series: Sequence[sp.Expr], exact: Callable[[sp.Expr], sp.Expr], s: sp.Expr) -> sp.Expr:
    """f(s) for s = theta^2 >= 0: Taylor sum_k series[k] s^k for s < 1, else exact(theta) with
    theta = sqrt(max(s, 1)) (the max keeps the unused branch finite)."""
    taylor = sum((c * s**k for k, c in enumerate(series)), sp.S.Zero)
    return sp.Piecewise((taylor, s < _CUT), (exact(sp.sqrt(sp.Max(s, _CUT, evaluate=False))), True))


def _A(s):  # sin(t)/t
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 1) for k in range(_TERMS)], lambda t: sp.sin(t) / t, s)


def _B(s):  # (1 - cos t)/t^2
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 2) for k in range(_TERMS)], lambda t: (1 - sp.cos(t)) / t**2, s)


def _C(s):  # (t - sin t)/t^3
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 3) for k in range(_TERMS)], lambda t: (t - sp.sin(t)) / t**3, s)


def _with_coefficients(build, coefficients):
    """Matrices built with placeholder symbols for the Piecewise coefficients, which are put in
    last: multiplying matrices whose entries hold Piecewise/Max trees re-sorts and re-hashes them
    at every product (most of expmap(SE3)'s derivation time)."""
    marks = [sp.Dummy(f"c{i}") for i in range(len(coefficients))]
    return build(*marks).xreplace(dict(zip(marks, coefficients)))


def _exp_tau(G: MatrixGroup, xi) -> sp.Matrix:
    f, xi = G.family, list(xi)
    if f == "product":
        return sp.diag(*[_exp_tau(F, x) for F, x in zip(G.factors, G.split(xi))])
    if f == "R":
        return sp.eye(G.size) + G.hat(xi)
    if f == "SO2":
        return sp.Matrix([[sp.cos(xi[0]), -sp.sin(xi[0])], [sp.sin(xi[0]), sp.cos(xi[0])]])
    if f == "SO3":
        W = G.hat(xi)
        s = G.rotation_angle_sq(xi)
        return _with_coefficients(lambda A, B: sp.eye(3) + A * W + B * W * W, [_A(s), _B(s)])
    if f == "SE2":
        w, v = xi[0], sp.Matrix(xi[1:])
        s = w**2
        R = sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]])
        J = sp.Matrix([[0, -1], [1, 0]])
        # V = sin(w)/w I + (1 - cos w)/w J
        return _with_coefficients(lambda A, B: sp.Matrix.vstack(
            sp.Matrix.hstack(R, (A * sp.eye(2) + B * w * J) * v), sp.Matrix([[0, 0, 1]])), [_A(s), _B(s)])
    if f == "SE3":
        W, v = hat3(xi[:3]), sp.Matrix(xi[3:])
        s = G.rotation_angle_sq(xi)
        W2 = W * W

        def build(A, B, C):
            R = sp.eye(3) + A * W + B * W2
            V = sp.eye(3) + B * W + C * W2
            return sp.Matrix.vstack(sp.Matrix.hstack(R, V * v), sp.Matrix([[0, 0, 0, 1]]))
        return _with_coefficients(build, [_A(s), _B(s), _C(s)])
    raise ValueError(f"no closed-form exponential for {G.name}; give tau with derive.group_map(G, tau)")


def _dexp_inv_coefficients(m: int, s: sp.Expr) -> list[sp.Expr]:
    """Coefficients a_1..a_m of F(ad^2) = I + sum_j a_j ad^{2j}, the even part of
    f(z) = z/(e^z - 1), by Hermite interpolation of F(w) = sum_k F_k w^k (F_k = B_{2k}/(2k)!) at
    w = 0 (once) and w = -theta^2 (m times); s = theta^2."""
    F = [sp.bernoulli(2 * k) / sp.factorial(2 * k) for k in range(_TERMS + 3)]
    t = sp.Symbol("theta", positive=True)
    phi = t / 2 * sp.cos(t / 2) / sp.sin(t / 2)      # F(-theta^2) = (theta/2) cot(theta/2)
    if m == 1:   # a1 = (F(w) - 1)/w
        series = [F[k] * (-1)**(k - 1) for k in range(1, _TERMS + 1)]
        return [_safe(series, lambda th: ((1 - phi) / t**2).subs(t, th), s)]
    if m == 2:   # a2 = (w F' - F + 1)/w^2,  a1 = F' - 2 a2 w
        dF = -sp.diff(phi, t) / (2 * t)               # dF/dw at w = -theta^2
        a2_exact = (-t**2 * dF - phi + 1) / t**4
        a1_exact = dF + 2 * a2_exact * t**2
        a2_series = [(k - 1) * F[k] * (-1)**(k - 2) for k in range(2, _TERMS + 2)]
        a1_series = [F[1]] + [(2 - k) * F[k] * (-1)**(k - 1) for k in range(2, _TERMS + 1)]
        return [_safe(a1_series, lambda th: a1_exact.subs(t, th), s),
                _safe(a2_series, lambda th: a2_exact.subs(t, th), s)]
    raise ValueError(m)


def _exp_dtau_inv(G: MatrixGroup, xi) -> sp.Matrix:
    f, xi = G.family, list(xi)
    if f == "product":
        return sp.diag(*[_exp_dtau_inv(F, x) for F, x in zip(G.factors, G.split(xi))])
    if f in ("R", "SO2"):
        return sp.eye(G.dim)                          # abelian: ad = 0
    ad = G.ad(xi)
    m = {"SO3": 1, "SE2": 1, "SE3": 2}[f]              # W = ad^2 satisfies W (W + theta^2)^m = 0
    a = _dexp_inv_coefficients(m, G.rotation_angle_sq(xi))

    def build(*marks):
        out = sp.eye(G.dim) - ad / 2
        ad2 = ad * ad
        power = ad2
        for aj in marks:
            out += aj * power
            power = power * ad2
        return out
    return _with_coefficients(build, a)


def expmap(G: MatrixGroup) -> GroupMap:
    """The exponential map in closed form for SO(2), SO(3), SE(2), SE(3), R^n and their products.

    dtau^{-1}_xi = f(ad_xi) with f(z) = z/(e^z - 1) (right trivialisation), written as
    I - ad/2 + a_1(theta^2) ad^2 (+ a_2(theta^2) ad^4 for SE(3)); removable singularities at
    theta = 0 are Piecewise with Taylor branches (see the module docstring).
    """
    xi = _xi_symbols(G)
    return GroupMap(G, "exp", xi, _exp_tau(G, xi), _exp_dtau_inv(G, xi),
                    "Bullo & Murray, Proportional derivative control on the Euclidean group (1995); "
                    "Iserles, Munthe-Kaas, Norsett & Zanna, Acta Numerica 9 (2000) §2.3")


# -- user-given maps ----------------------------------------------------------------------------
#
# Nothing here simplifies or inverts symbolically (both hung for sinc- and Pade-type maps): the
# checks are numerical (mpmath, 30 digits, central differences for the derivatives), dtau is left
# to CasADi's AD through named functions, and dtau^{-1} is never formed (euler_poincare uses the
# inverse-free form Xi = dtau^T y, see derive._euler_poincare).

_DPS = 30                 # digits of the numerical checks
_TOL = 1e-20              # tolerance of the identities checked at _DPS digits
_SERIES_ORDER = 30        # Taylor order in |xi| of the removable-singularity branch (|xi| < 1)


def _numeric(T: sp.Matrix, gen, what: str):
    """tau as an mpmath function of the algebra coordinates, or a clear error."""
    undefined = sorted({str(a.func) for a in T.atoms(sp.core.function.AppliedUndef)})
    if undefined or T.atoms(sp.Integral, sp.Sum, sp.Derivative, sp.Limit):
        raise ModelError(what, [f"tau cannot be evaluated: it holds undefined functions {undefined} or unevaluated "
                                "integrals, sums, derivatives or limits; write it with elementary functions"])
    try:
        f = sp.lambdify(gen, T, modules="mpmath")
    except Exception as exc:  # noqa: BLE001 - any failure means sympy cannot evaluate tau
        raise ModelError(what, [f"tau cannot be evaluated numerically ({type(exc).__name__}: {exc}); write it with "
                                "elementary functions of the algebra coordinates"]) from None

    def call(x):
        with mpmath.workdps(max(_DPS, mpmath.mp.dps)):
            try:
                return mpmath.matrix(f(*[mpmath.mpf(v) for v in x]))
            except (ZeroDivisionError, ValueError, TypeError, NameError) as exc:
                raise ArithmeticError(str(exc)) from None
    return call


def _value_at_zero(f, regular: sp.Matrix | None, gen) -> "mpmath.matrix":
    """tau(0): ``f`` at 0, or, for a removable singularity at 0 (``regular`` = tau with its Taylor
    branch, see :func:`_regularise`), that branch at 0 (the series' constant terms: the exact limit
    to _DPS digits). Evaluating tau near 0 instead is off by O(|xi|): exp(c xi) written as Rodrigues
    differs from e by c 1e-20 at xi = 1e-20, more than the tolerance for c > 1."""
    if regular is not None:
        at0 = regular.xreplace({x: 0 for x in gen})
        with mpmath.workdps(max(_DPS, mpmath.mp.dps)):
            try:
                return mpmath.matrix([[mpmath.mpf(sp.N(at0[i, j], _DPS)) for j in range(at0.cols)]
                                      for i in range(at0.rows)])
            except TypeError as exc:   # a symbol or complex number left: not a finite real limit
                raise ArithmeticError(f"tau(0) = {at0.tolist()} is not a finite real matrix") from exc
    T0 = f([0] * len(gen))
    if not all(mpmath.isfinite(v) for v in T0):
        raise ArithmeticError("tau(0) is not finite")
    return T0


def _maxabs(M) -> float:
    return float(max((abs(v) for v in M), default=mpmath.mpf(0)))


def _norm_base(T: sp.Matrix, gen) -> sp.Expr | None:
    """The base b of the square roots sqrt(b) in tau that vanish at 0 (b = |xi|^2 typically)."""
    zero = {x: 0 for x in gen}
    bases = {a.base for a in T.atoms(sp.Pow) if not a.exp.is_integer and a.base.free_symbols
             and a.base.xreplace(zero) == 0}
    if len(bases) > 1:
        return sp.nan
    return bases.pop() if bases else None


def _regularise(T: sp.Matrix, gen, what: str) -> tuple[sp.Matrix, bool]:
    """tau with its removable singularity at 0 (functions of t = sqrt(b), b = |xi|^2) resolved.

    Every factor or term that depends on xi only through t is replaced, for b < 1, by its Taylor
    polynomial in b (a univariate series, cheap), and evaluated at t = sqrt(max(b, 1)) otherwise, so
    that generated code (which evaluates both branches) and its derivatives stay finite at 0.
    """
    T = T.replace(sp.sinc, lambda z: sp.sin(z) / z)
    zero = {x: 0 for x in gen}
    b = _norm_base(T, gen)
    at0 = T.xreplace(zero)
    finite = all(e.is_finite is not False and not e.has(sp.nan, sp.zoo, sp.oo, -sp.oo) for e in at0)
    if b is None and finite:
        return T, False
    if b is None or b is sp.nan:
        raise ModelError(what, ["tau(xi) is singular at xi = 0 in a way the toolkit cannot resolve (only removable "
                                "singularities in |xi| = sqrt(xi . xi), as in sin(|xi|)/|xi|, are handled); write "
                                "tau without it, or use derive.expmap / derive.cayley"])
    t = sp.Dummy("t", positive=True)
    Tt = T.xreplace({b: t**2}).replace(lambda e: isinstance(e, sp.Pow) and e.base == b,
                                       lambda e: t**(2 * e.exp))
    cache: dict = {}
    big = sp.sqrt(sp.Max(b, 1, evaluate=False))   # unevaluated: Max.__new__ runs costly assumption queries
    powers = [sp.S.One, b]

    def bpow(k):
        while len(powers) <= k:
            powers.append(powers[-1] * b)
        return powers[k]

    def series(e):
        """Taylor polynomial in b = t^2 of a function of t alone, from its values on the circle
        |t| = 1 (discrete Cauchy integral, 30 digits): bounded work, no symbolic series."""
        if e not in cache:
            f = sp.lambdify(t, e, modules="mpmath")
            N = 2 * _SERIES_ORDER + 4
            with mpmath.workdps(_DPS):
                w = [mpmath.expjpi(2 * mpmath.mpf(j) / N) for j in range(N)]
                vals = [f(x) for x in w]
                coef = [mpmath.fsum(vals[j] * w[(-j * k) % N] for j in range(N)) / N for k in range(_SERIES_ORDER + 1)]
            scale = max(1.0, float(abs(coef[0])))
            if any(abs(complex(c)) > 1e-20 * scale for c in coef[1::2]) or \
                    any(abs(float(mpmath.im(c))) > 1e-20 * scale for c in coef):
                raise ModelError(what, [f"{e.xreplace({t: sp.sqrt(b)})} is not an even real-analytic function of |xi| "
                                        "near 0: tau is not smooth at 0"])
            cache[e] = sp.Add(*[sp.Float(mpmath.re(c), 25) * bpow(k // 2) for k, c in enumerate(coef) if k % 2 == 0
                                and abs(c) > 1e-40])
        return cache[e]

    def split(e, small: bool):
        if not e.has(t):
            return e
        if e.free_symbols == {t}:
            return series(e) if small else e.xreplace({t: big})
        if isinstance(e, (sp.Mul, sp.Add)):
            only = [a for a in e.args if a.free_symbols == {t}]
            rest = [split(a, small) for a in e.args if a.free_symbols != {t}]
            return e.func(split(e.func(*only), small), *rest) if only else e.func(*rest)
        return e.func(*[split(a, small) for a in e.args])

    small = Tt.applyfunc(lambda e: split(e, True))
    large = Tt.applyfunc(lambda e: split(e, False))
    if small.has(t) or large.has(t):
        raise ModelError(what, ["tau depends on |xi| in a form the toolkit cannot expand at 0; write tau without it"])
    return sp.Matrix(T.rows, T.cols, lambda i, j: sp.Piecewise((small[i, j], b < 1), (large[i, j], True))), True


def _dtau_functions(G: MatrixGroup, T: sp.Matrix, gen, prefix: str) -> tuple[sp.Matrix, dict]:
    """dtau_xi as named functions of xi: column j = vee((d tau / d xi_j) tau(-xi)).

    The entries of tau are named functions too (``{prefix}_tau_a_b``, own arguments), so dtau's
    definitions stay small: unevaluated derivatives of tau's entries times tau(-xi)'s entries,
    differentiated by CasADi's AD when compiled; nothing is expanded or simplified here."""
    z = tuple(sp.Dummy(f"z{i + 1}", real=True) for i in range(len(gen)))
    defs, tau_fn = {}, {}
    for a in range(G.size):
        for b in range(G.size):
            e = T[a, b]
            if e.free_symbols:
                name = f"{prefix}_tau_{a + 1}_{b + 1}"
                # formal arguments are gen itself: renaming them would rebuild (and re-evaluate) every
                # Piecewise/Max of a regularised tau; dtau's functions below take z (small to rename)
                # so that the two families have different signatures
                defs[name] = NamedFunction(tuple(gen), e, rf"\tau_{{{a + 1}{b + 1}}}")
                tau_fn[a, b] = sp.Function(name, real=True)
            else:
                tau_fn[a, b] = e

    def entry(a, b, x):
        f = tau_fn[a, b]
        return f(*x) if isinstance(f, sp.FunctionClass) else f

    # vee(D tau(-xi)) on placeholder symbols (bilinear, tiny), then the named functions put in.
    n = G.size
    dsym = sp.Matrix(n, n, lambda a, b: sp.Dummy(f"d{a}{b}"))
    msym = sp.Matrix(n, n, lambda a, b: sp.Dummy(f"m{a}{b}"))
    generic = G.vee(dsym * msym)
    Tm = {msym[a, b]: entry(a, b, [-x for x in gen]) for a in range(n) for b in range(n)}
    cols = []
    for x in gen:
        D = {dsym[a, b]: (sp.Derivative(entry(a, b, gen), x) if T[a, b].has(x) else sp.S.Zero)
             for a in range(n) for b in range(n)}
        cols.append(generic.xreplace(D).xreplace(Tm))
    M = sp.Matrix.hstack(*cols)
    fn = sp.zeros(G.dim, G.dim)
    for i in range(G.dim):
        for j in range(G.dim):
            if M[i, j] == 0:
                continue
            name = f"{prefix}_{i + 1}_{j + 1}"
            defs[name] = NamedFunction(z, M[i, j].xreplace(dict(zip(gen, z))), rf"d\tau_{{{i + 1}{j + 1}}}")
            fn[i, j] = sp.Function(name, real=True)(*gen)
    return fn, defs


def group_map(G: MatrixGroup, tau, xi: Sequence[sp.Symbol] | None = None, *, name: str = "user",
              points: int = 3, seed: int = 7) -> GroupMap:
    """A user-given group difference map, checked numerically and differentiated by CasADi's AD.

    Parameters
    ----------
    G : MatrixGroup
    tau : callable or Matrix
        ``tau(xi)`` returning an n x n sympy Matrix for a column of d symbols, or a Matrix written
        in the symbols ``xi``. Removable singularities at 0 in |xi| (``sin(t)/t``, ``sp.sinc(t)``,
        ``(1 - cos t)/t**2`` with ``t = sqrt(xi . xi)``) are resolved by a Taylor branch.
    xi : sequence of Symbol, optional
        The symbols ``tau`` is written in (required when ``tau`` is a Matrix).
    name : str
        Names the map (an identifier: it prefixes the named functions of dtau).
    points : int
        Random points at which tau(-xi) tau(xi) = e, tau(xi) in G and (d tau/d xi_j) tau(-xi) in
        the algebra are checked (30-digit arithmetic, no symbolic simplification).

    Raises
    ------
    ModelError
        Wrong shape, tau(0) != e, tau(-xi) tau(xi) != e, tau(xi) not in G, dtau_0 singular, a
        singularity at 0 that is not removable in |xi|, or tau that cannot be evaluated.

    Examples
    --------
    >>> from dmech.derive._groups import SO2
    >>> w = sp.Symbol("w")
    >>> tau = group_map(SO2(), sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]]), [w])
    >>> tau.dtau([0.3])
    Matrix([[1.0]])
    """
    what = f"group_map({G.name}, {name!r})"
    if problem := name_problem(name):   # it names generated functions: the model-name rule
        raise ModelError(what, [problem])
    gen = _xi_symbols(G)
    if callable(tau) and not isinstance(tau, sp.MatrixBase):
        T = as_matrix(tau(sp.Matrix(gen)), "tau(xi) returned by the callable")
    else:
        if xi is None:
            raise ModelError(what, ["tau is a Matrix: pass xi=, the algebra symbols it is written in"])
        xi = list(xi)
        if len(xi) != G.dim:
            raise ModelError(what, [f"{len(xi)} algebra symbols given; {G.name} has dimension {G.dim}"])
        T = as_matrix(tau, what).xreplace(dict(zip(xi, gen)))
    if T.shape != (G.size, G.size):
        raise ModelError(what, [f"tau(xi) has shape {T.shape}; {G.name} elements are {G.size} x {G.size}"])
    extra = T.free_symbols - set(gen)
    if extra:
        raise ModelError(what, [f"tau uses symbols other than the algebra coordinates: {sorted(map(str, extra))}"])
    f = _numeric(T, gen, what)
    T, regularised = _regularise(T, gen, what)
    rng = random.Random(seed)
    d, e = G.dim, G.identity
    E = mpmath.matrix(e.tolist())
    problems = []
    try:
        T0 = _value_at_zero(f, T if regularised else None, gen)
        if _maxabs(T0 - E) > _TOL * max(1.0, _maxabs(T0)):
            problems.append(f"tau(0) = {[[float(T0[i, j]) for j in range(G.size)] for i in range(G.size)]} is not the "
                            "identity e; a group difference map needs tau(0) = e")
        pts = [[rng.uniform(-0.9, 0.9) for _ in range(d)] for _ in range(points)]
        pts += [[rng.uniform(-2.0, 2.0) for _ in range(d)]]
        for x in pts if not problems else []:
            Tp, Tn = f(x), f([-v for v in x])
            if _maxabs(Tn * Tp - E) > 1e-18 * max(1.0, _maxabs(Tp)) ** 2:
                problems.append(f"tau(-xi) tau(xi) != e at xi = {[round(v, 3) for v in x]}; a group difference map "
                                "needs tau(xi)^{-1} = tau(-xi)")
                break
            Ts = sp.Matrix(G.size, G.size, lambda i, j: sp.Float(Tp[i, j], _DPS))
            if max((abs(float(v)) for v in [*G.defect(Ts), *G.fixed_violation(Ts)]), default=0.0) > 1e-18:
                problems.append(f"tau(xi) is not in {G.name} at xi = {[round(v, 3) for v in x]}")
                break
        dtau0 = None
        for x in ([[0.0] * d] + pts[:1]) if not problems else []:
            with mpmath.workdps(50):
                eps = mpmath.mpf(10) ** -15
                cols = []
                for j in range(d):
                    xp, xm = list(x), list(x)
                    xp[j] += eps
                    xm[j] -= eps
                    Dj = (f(xp) - f(xm)) / (2 * eps) * (T0 if not any(x) else f([-v for v in x]))
                    Ds = sp.Matrix(G.size, G.size, lambda a, c: sp.Float(Dj[a, c], _DPS))
                    if max(abs(float(v)) for v in G.in_algebra_residual(Ds)) > 1e-12:
                        problems.append(f"(d tau/d xi_{j + 1}) tau(-xi) is not in the Lie algebra: tau does not map "
                                        f"into {G.name}")
                        break
                    cols.append(G.vee(Ds))
                if problems:
                    break
                if dtau0 is None:
                    dtau0 = sp.Matrix.hstack(*cols)
        if not problems and dtau0 is not None and abs(float(sp.Matrix(dtau0).det())) < 1e-8:
            problems.append("dtau at 0 is singular: tau is not a local diffeomorphism at 0")
    except ArithmeticError as exc:
        problems.append(f"tau cannot be evaluated at a test point ({exc}); it must be finite near 0")
    if problems:
        raise ModelError(what, problems)
    dtau_fn, defs = _dtau_functions(G, T, gen, f"dtau_{name}")
    ref = "user-given; checked numerically, dtau by automatic differentiation when compiled"
    if regularised:
        ref += "; removable singularity at 0 resolved by a Taylor branch in |xi|^2 < 1"
    return GroupMap(G, name, gen, T, None, ref, dtau_functions=(dtau_fn, defs))
