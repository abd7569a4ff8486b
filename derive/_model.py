"""Mechanical models on vector spaces: coordinates, Lagrangian, constraints, forces.

A :class:`Model` is plain data plus validation. Every problem found is collected and reported
together in one :class:`ModelError`, with counts, so a user fixes a model in one pass.
"""
from __future__ import annotations

import functools
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef

from ._errors import ModelError, name_problem, no_strings
from ._mechanics_bridge import mechanics_arguments
from ._symbols import velocity_name

__all__ = ["ModelError", "Model", "coordinates", "inputs", "velocity_name", "from_mechanics", "scalar_lagrangian",
           "narrowing_problem", "velocity_hessian_singular"]


def coordinates(names: str | Iterable[str], **assumptions) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    """Configuration symbols and their matching velocity symbols.

    Parameters
    ----------
    names : str or iterable of str
        Space- or comma-separated names, as for :func:`sympy.symbols`.
    **assumptions
        Passed to :func:`sympy.Symbol` (``real=True`` is the default). Assumptions narrower than
        real (``positive``, ``integer``, ...) are refused: coordinates range over all reals.

    Returns
    -------
    q, v : tuple of Symbol
        ``v[i]`` is named ``<q[i]>_dot``.

    Examples
    --------
    >>> q, v = coordinates("x theta")
    >>> q, v
    ((x, theta), (x_dot, theta_dot))
    """
    if isinstance(names, str):
        names = [n for n in names.replace(",", " ").split() if n]
    names = list(names)
    if not names:
        raise ModelError("coordinates()", ["no coordinate names given; pass e.g. 'x y theta'"])
    assumptions.setdefault("real", True)
    q = tuple(sp.Symbol(n, **assumptions) for n in names)
    v = tuple(sp.Symbol(velocity_name(n), **assumptions) for n in names)
    if problem := narrowing_problem(q, "coordinates", "derive.coordinates"):
        raise ModelError("coordinates()", [problem])
    return q, v


def inputs(names: str | Iterable[str]) -> tuple[sp.Symbol, ...]:
    """Control-input symbols (real), e.g. ``u = inputs("F tau")``."""
    if isinstance(names, str):
        names = [n for n in names.replace(",", " ").split() if n]
    return tuple(sp.Symbol(n, real=True) for n in names)


def _as_tuple(xs, name: str, problems: list[str]) -> tuple:
    if xs is None:
        return ()
    if isinstance(xs, sp.MatrixBase):
        return tuple(xs)
    if isinstance(xs, sp.Basic):
        return (xs,)
    try:
        out = tuple(sp.sympify(x) for x in xs)
    except (TypeError, sp.SympifyError):
        problems.append(f"{name} must be a sequence of sympy expressions, got {type(xs).__name__}")
        return ()
    bad = [x for x in out if not isinstance(x, sp.Expr)]
    if bad:
        problems.append(f"{name} must hold sympy expressions; not expressions: {bad}")
        return tuple(x for x in out if isinstance(x, sp.Expr))
    return out


@dataclass(frozen=True, eq=False)
class Model:
    """A Lagrangian mechanical system on R^n.

    Parameters
    ----------
    q, v : sequence of Symbol
        Configuration coordinates and their velocities (same length), e.g. from
        :func:`coordinates`: real, with no sign or integer assumptions (sympy would simplify L
        with them, e.g. ``sqrt(x**2)`` to ``x``, although a run lets them take any real value).
    lagrangian : sympy.Expr
        L(q, v; params).
    params : sequence of Symbol
        Every symbol of the model that is neither q, v nor an input. Values are given at run time.
    holonomic : sequence of Expr, optional
        Constraints phi(q) = 0.
    nonholonomic : sequence of Expr, optional
        Constraints A(q) v = 0, each an expression linear (homogeneous) in v.
    forces : sequence of Expr, optional
        Generalised forces F(q, v, u), one per coordinate (virtual work F . dq).
    inputs : sequence of Symbol, optional
        Control inputs u appearing in ``forces`` (real, as from :func:`inputs`).
    name : str
        Used for generated function and file names, so it follows CasADi's rule: an ASCII letter
        first, then ASCII letters, digits and single underscores, no trailing underscore, not
        ``null``, ``jac`` or ``hess``, at most 64 characters.
    allow_degenerate : bool
        Accept a singular velocity Hessian (for the Lagrange–Dirac route).
    time : Symbol, optional
        The time symbol t of a non-autonomous system: the Lagrangian, forces and constraints may
        then depend on t explicitly (e.g. a periodic force ``A*sp.cos(w*t)``). The discrete
        equations evaluate them at the rule's quadrature times t_k + c_i h and carry the time
        in the state (see docs/core_pipeline.md, "Time-dependent systems").

    Raises
    ------
    ModelError
        Listing every problem found.
    """

    # any sequence in (the docs pass lists), stored as tuples by __post_init__
    q: Sequence[sp.Symbol]
    v: Sequence[sp.Symbol]
    lagrangian: sp.Expr
    params: Sequence[sp.Symbol] = ()
    holonomic: Sequence[sp.Expr] = ()
    nonholonomic: Sequence[sp.Expr] = ()
    forces: Sequence[sp.Expr] = ()
    inputs: Sequence[sp.Symbol] = ()
    name: str = "model"
    allow_degenerate: bool = False
    time: sp.Symbol | None = None
    degenerate: bool = field(init=False, default=False)

    def __post_init__(self):
        problems: list[str] = []
        set_ = lambda k, val: object.__setattr__(self, k, val)  # noqa: E731  (frozen dataclass)
        for key in ("q", "v", "lagrangian", "params", "holonomic", "nonholonomic", "forces", "inputs"):
            no_strings(getattr(self, key), f"Model {key}=")   # sympify would run a string as code
        if not isinstance(self.name, str):
            raise TypeError(f"Model name= must be a str, got {type(self.name).__name__}")
        for key in ("q", "v", "params", "holonomic", "nonholonomic", "forces", "inputs"):
            set_(key, _as_tuple(getattr(self, key), key, problems))
        L, problem = scalar_lagrangian(self.lagrangian, "L(q, v; params)")
        if problem:
            raise ModelError(f"Model {self.name!r}", [*problems, problem])
        set_("lagrangian", L)
        if problem := name_problem(self.name):
            problems.append(problem)
        lagrangian_unevaluable = _unevaluable(L, "the Lagrangian")
        problems += lagrangian_unevaluable

        q, v = self.q, self.v
        if not q:
            problems.append("no coordinates q given")
        if len(q) != len(v):
            problems.append(f"q has {len(q)} symbols but v has {len(v)}; give one velocity per coordinate")
        for key in ("q", "v", "params", "inputs"):
            bad = [s for s in getattr(self, key) if not isinstance(s, sp.Symbol)]
            if bad:
                problems.append(f"{key} must hold plain sympy Symbols; not symbols: {bad}")
        for key, what, maker in (("q", "coordinates", "derive.coordinates"), ("v", "velocities", None),
                                 ("inputs", "inputs", "derive.inputs")):
            if problem := narrowing_problem(getattr(self, key), what, maker):
                problems.append(problem)
        tset = _check_time(self.time, problems)
        all_syms = [*q, *v, *self.params, *self.inputs, *tset]
        counts = Counter(all_syms)   # (list.count per symbol was quadratic: 0.7 s for 40 links)
        dup = sorted({str(s) for s in all_syms if counts[s] > 1})
        if dup:
            problems.append(f"symbols used in more than one role (q, v, params, inputs, time): {dup}")

        qset, vset, uset = set(q), set(v), set(self.inputs)

        def undeclared(expr, where, allowed):
            extra = expr.free_symbols - allowed - tset
            if extra:
                problems.append(
                    f"{where} uses undeclared symbols {sorted(map(str, extra))}; "
                    "add them to params= (or q/v/inputs)" + _time_hint(extra, self.time))

        pset = set(self.params)
        undeclared(self.lagrangian, "the Lagrangian", qset | vset | pset)
        if self.inputs and not self.forces:
            problems.append("inputs given but no forces; inputs enter only through forces=")
        if self.forces:
            if len(self.forces) != len(q):
                problems.append(
                    f"forces has {len(self.forces)} entries but there are {len(q)} coordinates; "
                    "give one generalised force per coordinate")
            for i, f in enumerate(self.forces):
                problems += _unevaluable(f, f"forces[{i}]")
                undeclared(f, f"forces[{i}]", qset | vset | uset | pset)
        for i, c in enumerate(self.holonomic):
            if bad := _unevaluable(c, f"holonomic[{i}]"):
                problems += bad
                continue
            undeclared(c, f"holonomic[{i}]", qset | pset)
            if c.free_symbols & vset:
                problems.append(f"holonomic[{i}] depends on velocities; give it as nonholonomic= instead")
            elif not c.free_symbols & qset:   # its multiplier would make every step's Newton matrix singular
                problems.append(
                    f"holonomic[{i}] = {c} does not depend on the coordinates q "
                    f"({'it is identically zero' if c == 0 else 'only on parameters or time'}), so it "
                    "constrains no motion; remove it (a holonomic constraint is phi(q) = 0)")
        for i, c in enumerate(self.nonholonomic):
            if bad := _unevaluable(c, f"nonholonomic[{i}]"):
                problems += bad
                continue
            undeclared(c, f"nonholonomic[{i}]", qset | vset | pset)
            if c == 0:
                problems.append(f"nonholonomic[{i}] is identically zero, so it constrains nothing; remove it")
            elif not c.free_symbols & vset:
                problems.append(
                    f"nonholonomic[{i}] = {c} does not depend on the velocities v; a constraint on q alone "
                    "is holonomic: give it as holonomic= (a nonholonomic constraint is A(q) v = 0)")
            elif not _linear_homogeneous_in(c, v):
                problems.append(
                    f"nonholonomic[{i}] = {c} is not linear and homogeneous in the velocities "
                    "(A(q) v = 0 is required); affine or nonlinear velocity constraints are not supported")

        if q and not lagrangian_unevaluable and not (self.lagrangian.free_symbols & vset):
            problems.append("the Lagrangian does not depend on the velocities v; there is no dynamics to derive")
        elif len(q) == len(v) and not problems:
            if velocity_hessian_singular(self.lagrangian, q, v, (*self.params, *tset)):
                if self.allow_degenerate:
                    set_("degenerate", True)
                else:
                    problems.append(
                        "the velocity Hessian d2L/dv2 is singular (degenerate Lagrangian): the Legendre map "
                        "is not invertible, so the Euler–Lagrange route cannot step it. Use "
                        "derive.lagrange_dirac(...) and build the model with allow_degenerate=True")
        if problems:
            raise ModelError(f"Model {self.name!r}", problems)

    @classmethod
    def from_mechanics(cls, lagrangian, q=None, **kwargs) -> "Model":
        """A model from sympy.physics.mechanics objects; see :func:`derive.from_mechanics`."""
        return cls(**mechanics_arguments(lagrangian, q, **kwargs))

    # -- derived quantities (small sympy work only) ---------------------------------------------
    @property
    def n(self) -> int:
        """Number of coordinates."""
        return len(self.q)

    def constraint_matrix(self) -> sp.Matrix:
        """A(q) with the nonholonomic constraints A(q) v = 0 (one row per constraint)."""
        if not self.nonholonomic:
            return sp.zeros(0, self.n)
        return sp.Matrix(self.nonholonomic).jacobian(self.v)

    def energy(self) -> sp.Expr:
        """E(q, v) = <dL/dv, v> - L, with derivatives left unevaluated (see derive._equations)."""
        p = [sp.Derivative(self.lagrangian, vi) for vi in self.v]
        return sum((pi * vi for pi, vi in zip(p, self.v)), sp.S.Zero) - self.lagrangian


def from_mechanics(lagrangian, q: Sequence | None = None, *, forces: Iterable = (), frame=None,
                   holonomic: Sequence = (), nonholonomic: Sequence = (), inputs: Sequence = (),
                   params: Sequence[sp.Symbol] | None = None, name: str = "model",
                   allow_degenerate: bool = False) -> Model:
    """A dmech :class:`Model` from a sympy.physics.mechanics description.

    The conversion (coordinates, loads by virtual work, constraints) is in derive/_mechanics_bridge.py;
    docs/from_sympy_mechanics.md is the guide.

    Parameters
    ----------
    lagrangian : sympy.Expr or sympy.physics.mechanics.LagrangesMethod
        L(q(t), q'(t)), e.g. ``Lagrangian(N, P1, P2)``; or a ``LagrangesMethod``, whose
        Lagrangian, coordinates, loads, inertial frame and constraints are used (arguments given
        here as well are added to them).
    q : sequence of dynamicsymbols, optional
        The generalised coordinates q(t) (taken from a ``LagrangesMethod`` if omitted).
    forces : iterable of (Point, Vector) or (ReferenceFrame, Vector)
        Non-conservative loads: forces at points and torques on frames.
    frame : ReferenceFrame
        The inertial frame, required with ``forces``.
    holonomic : sequence of Expr
        Constraints phi(q(t)) = 0.
    nonholonomic : sequence of Expr
        Constraints A(q(t)) q'(t) = 0.
    inputs : sequence of Symbol or dynamicsymbols
        Control inputs appearing in the loads (they become plain symbols of the same name).
    params : sequence of Symbol, optional
        The parameters in the order you want them; default: every other free symbol, by name.
    name, allow_degenerate
        As for :class:`Model`.

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Listing every problem (higher derivatives of q, explicit time dependence, a load that is
        not a (Point | ReferenceFrame, Vector) pair, loads without the inertial frame, ...); also
        for a first argument that is neither an expression nor a ``LagrangesMethod`` (e.g. a
        ``KanesMethod``) and for a q that is not a list of dynamicsymbols (e.g. a single one).

    Examples
    --------
    >>> import sympy as sp
    >>> from sympy.physics.mechanics import dynamicsymbols, ReferenceFrame, Point, Particle, Lagrangian
    >>> theta = dynamicsymbols("theta")
    >>> m, l, g = sp.symbols("m l g", positive=True)
    >>> N = ReferenceFrame("N"); A = N.orientnew("A", "Axis", [theta, N.z])
    >>> O = Point("O"); O.set_vel(N, 0)
    >>> P = O.locatenew("P", -l * A.y); _ = P.v2pt_theory(O, N, A)
    >>> bob = Particle("bob", P, m); bob.potential_energy = -m * g * l * sp.cos(theta)
    >>> model = from_mechanics(Lagrangian(N, bob), [theta], params=[m, l, g], name="pendulum")
    >>> model.q, model.v, sp.simplify(model.lagrangian - (m*l**2*model.v[0]**2/2 + m*g*l*sp.cos(model.q[0])))
    ((theta,), (theta_dot,), 0)
    """
    return Model(**mechanics_arguments(lagrangian, q, forces=forces, frame=frame, holonomic=holonomic,
                                       nonholonomic=nonholonomic, inputs=inputs, params=params, name=name,
                                       allow_degenerate=allow_degenerate))


def scalar_lagrangian(value, form: str) -> tuple[sp.Expr | None, str | None]:
    """(the sympified Lagrangian, None), or (None, the problem) if ``value`` is not one scalar
    sympy expression: a Matrix (sympify makes it an ImmutableMatrix, which sympy counts as an
    ``Expr``), a relation, a tuple or anything sympify refuses. ``form`` shows the expected
    arguments, e.g. ``"L(q, v; params)"``."""
    try:
        L = sp.sympify(value)
    except (TypeError, sp.SympifyError):
        L = None
    if isinstance(L, (sp.MatrixBase, sp.MatrixExpr)) or isinstance(value, sp.MatrixBase):
        shape = getattr(L, "shape", getattr(value, "shape", "?"))
        hint = ("; for a 1 x 1 Matrix M pass M[0, 0]" if tuple(shape) == (1, 1)
                else "; a Lagrangian is a number-valued function, e.g. the sum v.T M v / 2 - V(q), not a matrix")
        return None, (f"the lagrangian must be a scalar sympy expression {form}, got a {shape[0]} x {shape[1]} "
                      f"Matrix{hint}")
    if not isinstance(L, sp.Expr):
        return None, f"the lagrangian must be a scalar sympy expression {form}, got {type(value).__name__}"
    return L, None


def _check_time(time, problems: list[str]) -> set:
    """The time symbol as a set ({} for an autonomous model), recording a problem if malformed."""
    if time is None:
        return set()
    if not isinstance(time, sp.Symbol):
        problems.append(f"time must be a plain sympy Symbol (e.g. t = sp.Symbol('t', real=True)), "
                        f"got {type(time).__name__} {time!r}")
        return set()
    if problem := narrowing_problem([time], "the time", None):   # runs may start at any t0
        problems.append(problem)
    return {time}


def _time_hint(extra: set, time) -> str:
    """Point a user who wrote an explicit time dependence at ``time=``."""
    if time is not None:
        return ""
    named_t = sorted(str(s) for s in extra if str(s) in ("t", "time", "tau"))
    if not named_t:
        return "; if one of them is the time, declare it once with Model(..., time=t)"
    return (f"; if {named_t[0]!r} is the time, declare it with Model(..., time={named_t[0]}) "
            "(as a parameter it would be a constant)")


def _linear_homogeneous_in(expr: sp.Expr, v: Sequence[sp.Symbol]) -> bool:
    """True if expr = sum_i a_i(q) v_i exactly."""
    try:
        poly = sp.Poly(sp.expand(expr), *v)
    except sp.PolynomialError:
        return False
    return all(sum(m) == 1 for m in poly.monoms()) if poly.monoms() else True


_REAL_FACTS = sp.Symbol("x", real=True).assumptions0


def _narrowing_assumptions(s: sp.Symbol) -> dict:
    """The assumptions of ``s`` narrower than real=True (positive, integer, nonzero, ...), as declared."""
    if all(_REAL_FACTS.get(k) == val for k, val in s.assumptions0.items()):
        return {}
    declared = getattr(s, "_assumptions_orig", None) or s.assumptions0   # what the user wrote, if known
    return {k: val for k, val in declared.items() if _REAL_FACTS.get(k) != val} or dict(s.assumptions0)


def narrowing_problem(syms, what: str, maker: str | None) -> str | None:
    """The problem for coordinates, velocities or inputs declared positive, integer, ...; or None.

    ``maker`` is the dmech function that makes such symbols real (``derive.coordinates``), if any."""
    bad = [(s, _narrowing_assumptions(s)) for s in syms if isinstance(s, sp.Symbol)]
    bad = [(s, a) for s, a in bad if a]
    if not bad:
        return None
    listed = ", ".join(f"{s} ({', '.join(f'{k}={val}' for k, val in sorted(a.items()))})" for s, a in bad)
    example = f"sp.Symbol({str(bad[0][0])!r}, real=True)"
    if maker:
        example = f"{maker}({' '.join(str(s) for s, _ in bad)!r}) or {example}"
    return (f"{what} must be declared real, with no sign or integer assumptions, but {listed}: sympy "
            "simplifies with such assumptions as if the value could never leave that set (sqrt(x**2) "
            f"becomes x for a positive x), while a run lets {what} take any real value, so it would silently "
            f"use a different Lagrangian. Declare them with real=True only, e.g. {example} (parameters may "
            "keep positive=True)")


def _unevaluable(expr: sp.Expr, where: str) -> list[str]:
    """Problems that make ``expr`` impossible to evaluate: non-finite constants, undefined functions."""
    out = []
    bad = sorted({str(a) for a in expr.atoms() if a.is_number and a.is_finite is not True})   # nan, oo, zoo
    if bad:
        out.append(f"{where} contains the non-finite constant{'s' * (len(bad) > 1)} {', '.join(bad)} "
                   "(nan, oo or zoo = complex infinity, e.g. from sp.S(1)/0 or a float('nan')), so it "
                   "cannot be evaluated; build it from finite numbers")
    funcs = sorted({str(f.func) for f in expr.atoms(AppliedUndef)})
    if funcs:
        out.append(f"{where} uses the undefined function{'s' * (len(funcs) > 1)} {', '.join(funcs)} "
                   "(sp.Function(...) applied to arguments), which cannot be compiled; write it out as an "
                   "explicit expression (e.g. k*x**2 instead of f(x)); sympy.physics.mechanics "
                   "dynamicsymbols are converted by derive.from_mechanics")
    return out


_HESSIAN_RANK_TOL = 1e-10   # sigma_min/sigma_max at or below: singular (the jets are exact to round-off)
_HESSIAN_ZERO_TOL = 1e-12   # |d2L/dv2| at or below this times the size of its terms: zero (L affine in v)
# (scale, signed) of the sample points, tried in turn until enough give a finite Hessian: the
# domain of L may need larger or smaller values (sqrt(x - 2), exp(1000 x) v**2) or negative ones
_SAMPLE_PLAN = ((1, False), (3, False), (0.1, False), (10, False), (1, True), (0.01, False),
                (0.1, True), (10, True), (100, False), (30, True))


def velocity_hessian_singular(L: sp.Expr, q, v, params, samples: int = 2) -> bool:
    """Is d2L/dv2 singular for generic (q, v, params)? Exact derivatives at random points.

    The terms of L that depend on v are differentiated by second-order Taylor jets along e_i and
    e_i + e_j, which is exact up to round-off whatever the scale of L: a constant 1e7 in L, a
    potential exp(30 x) or a mass ratio of 1e-7 change nothing (central differences of L had an
    error of eps |L| / step^2). The Hessian is singular when sigma_min <= 1e-10 sigma_max, or when
    it is zero against the size of its terms. Sample values respect each symbol's assumptions
    (integer parameters get integers, positive ones positive values) and points where L or the
    Hessian is not finite (sqrt(x - 2) at x < 2) are skipped. If no point decides, or the v terms
    hold a function the jets do not differentiate (Piecewise, Max, ...), the Hessian is taken as
    regular: a singular one then shows as a singular Newton matrix when stepping, never as a wrong
    answer. (sympy's symbolic Hessian of a 20-link chain takes seconds.)
    """
    n = len(v)
    if n == 0:
        return False
    terms = sp.Add.make_args(L.as_independent(*v, as_Add=True)[1])   # terms free of v do not count
    consts = [*q, *params]
    jets = _jet_evaluator(terms, consts, v)
    if jets is None:
        return False
    pairs = [(i, i) for i in range(n)] + [(i, j) for i in range(n) for j in range(i + 1, n)]
    U = np.zeros((n, len(pairs)))
    for k, (i, j) in enumerate(pairs):
        U[i, k] = U[j, k] = 1.0
    rng = np.random.default_rng(12345)
    singular = 0
    for scale, signed in _SAMPLE_PLAN:
        at = [_sample(s, rng, scale, signed) for s in consts]
        v0 = np.array([_sample(s, rng, scale, signed) for s in v])
        c = jets(at, v0, U)            # t**2 coefficient of each term along v0 + t U[:, k]: u^T H u / 2
        total, size = c.sum(axis=0), np.abs(c).sum(axis=0)
        if not np.all(np.isfinite(size)):
            continue
        half = total[:n]               # H_ii / 2
        H = np.diag(2 * half)
        for k, (i, j) in enumerate(pairs[n:], n):
            H[i, j] = H[j, i] = total[k] - half[i] - half[j]
        sv = np.linalg.svd(H, compute_uv=False)
        if sv[0] > _HESSIAN_ZERO_TOL * 2 * size.max() and sv[-1] > _HESSIAN_RANK_TOL * sv[0]:
            return False
        singular += 1
        if singular == samples:
            return True
    return singular > 0


def _sample(sym: sp.Symbol, rng, scale: float, signed: bool) -> float:
    """A random value of ``sym`` of magnitude about ``scale`` that satisfies its assumptions."""
    tries = ([sp.Integer(int(k)) for k in rng.permutation(np.arange(1, 9))] if sym.is_integer
             else [sp.Float(rng.uniform(0.3, 1.7) * scale)])
    tries = [-x for x in tries] + tries if signed and rng.random() < 0.5 else tries + [-x for x in tries]
    facts = sym.assumptions0
    for x in (*tries, sp.S.Zero):
        if all(getattr(x, f"is_{k}") in (None, val) for k, val in facts.items()):
            return float(x)
    return float(tries[0])


# numpy f, f', f'' of the functions the jets differentiate
_UNARY = {
    sp.sin: (np.sin, np.cos, lambda a: -np.sin(a)),
    sp.cos: (np.cos, lambda a: -np.sin(a), lambda a: -np.cos(a)),
    sp.tan: (np.tan, lambda a: 1 + np.tan(a)**2, lambda a: 2 * np.tan(a) * (1 + np.tan(a)**2)),
    sp.exp: (np.exp, np.exp, np.exp),
    sp.log: (np.log, lambda a: 1 / a, lambda a: -1 / a**2),
    sp.sinh: (np.sinh, np.cosh, np.sinh),
    sp.cosh: (np.cosh, np.sinh, np.cosh),
    sp.tanh: (np.tanh, lambda a: 1 - np.tanh(a)**2, lambda a: -2 * np.tanh(a) * (1 - np.tanh(a)**2)),
    sp.asin: (np.arcsin, lambda a: 1 / np.sqrt(1 - a**2), lambda a: a / (1 - a**2)**1.5),
    sp.acos: (np.arccos, lambda a: -1 / np.sqrt(1 - a**2), lambda a: -a / (1 - a**2)**1.5),
    sp.atan: (np.arctan, lambda a: 1 / (1 + a**2), lambda a: -2 * a / (1 + a**2)**2),
    sp.Abs: (np.abs, np.sign, np.zeros_like),
}


def _jet_evaluator(terms, consts, v):
    """``f(at, v0, U)``: the t**2 Taylor coefficient of each of ``terms`` along v = v0 + t U[:, k],
    for every column k of U, with ``consts`` = ``at``; or None if a term holds a function of v that
    the jets do not differentiate.

    A jet (a, b, c) is a + b t + c t^2, one entry per column; a subexpression free of v is a plain
    number (so f'(a) is never needed there, e.g. sqrt at 0). One walk over the distinct
    subexpressions, without printing L as Python source as lambdify does (0.5–3 s for the
    Lagrangian of a 20- to 40-link chain)."""
    vindex = {s: i for i, s in enumerate(v)}
    cindex = {s: i for i, s in enumerate(consts)}
    vset = set(v)
    values = {}   # v-free nodes the jets do not know: their value, lambdified
    order, seen, stack = [], set(), [(t, False) for t in terms]
    while stack:                                   # post-order over distinct nodes
        e, done = stack.pop()
        if done:
            order.append(e)
            continue
        if e in seen:
            continue
        seen.add(e)
        if isinstance(e, (sp.Add, sp.Mul, sp.Pow, sp.atan2)) or type(e) in _UNARY:
            stack.append((e, True))
            stack.extend((a, False) for a in e.args)
            continue
        if isinstance(e, sp.Symbol):
            if e not in vindex and e not in cindex:
                return None
        elif not (e.is_Number or isinstance(e, sp.NumberSymbol)):
            if e.free_symbols & vset:
                return None
            values[e] = _value_function(e, consts)
        order.append(e)

    def f(at, v0, U):
        m = U.shape[1]
        val = {}
        with np.errstate(all="ignore"):
            for e in order:
                if e in values:
                    r = values[e](at)
                elif isinstance(e, sp.Symbol):
                    i = vindex.get(e)
                    r = np.float64(at[cindex[e]]) if i is None else (np.full(m, v0[i]), U[i], np.zeros(m))
                elif e.is_Number or isinstance(e, sp.NumberSymbol):
                    r = _float(e)
                elif isinstance(e, sp.Add):
                    r = functools.reduce(_jet_add, (val[a] for a in e.args))
                elif isinstance(e, sp.Mul):
                    r = functools.reduce(_jet_mul, (val[a] for a in e.args))
                elif isinstance(e, sp.Pow):
                    r = _jet_pow(val[e.args[0]], val[e.args[1]])
                elif isinstance(e, sp.atan2):
                    y, x = val[e.args[0]], val[e.args[1]]   # atan2 = atan(y/x) + a constant branch
                    r = _jet_unary(_UNARY[sp.atan], _jet_mul(y, _jet_pow(x, np.float64(-1))))
                    r = (np.arctan2(_value(y), _value(x)), r[1], r[2]) if isinstance(r, tuple) else np.arctan2(y, x)
                else:
                    r = _jet_unary(_UNARY[type(e)], val[e.args[0]])
                val[e] = r
        out = np.zeros((len(terms), m))
        for i, t in enumerate(terms):
            if isinstance(val[t], tuple):
                out[i] = val[t][2]
        return out

    return f


def _float(x) -> np.float64:
    try:
        return np.float64(float(x))
    except (TypeError, ValueError, OverflowError):   # complex, zoo, ...: not a real number
        return np.float64(np.nan)


def _value_function(e: sp.Expr, consts):
    """``g(at)``: the value of a subexpression free of v that the jets do not know (Piecewise, erf, ...)."""
    try:
        g = sp.lambdify(consts, e, modules=["numpy", "scipy"])
    except Exception:   # noqa: BLE001  (not printable: the point just counts as not finite)
        return lambda at: np.float64(np.nan)

    def value(at):
        try:
            return _float(g(*at))
        except Exception:   # noqa: BLE001
            return np.float64(np.nan)

    return value


# Second-order jets: (a, b, c) stands for a + b t + c t^2 (arrays, one entry per direction); a
# plain number is a subexpression free of v (free of t).
def _value(x):
    return x[0] if isinstance(x, tuple) else x


def _jet_add(x, y):
    if not isinstance(x, tuple) and not isinstance(y, tuple):
        return x + y
    if not isinstance(x, tuple):
        x, y = y, x
    return (x[0] + y, x[1], x[2]) if not isinstance(y, tuple) else (x[0] + y[0], x[1] + y[1], x[2] + y[2])


def _jet_mul(x, y):
    if not isinstance(x, tuple) and not isinstance(y, tuple):
        return x * y
    if not isinstance(x, tuple):
        x, y = y, x
    if not isinstance(y, tuple):
        return (x[0] * y, x[1] * y, x[2] * y)
    return (x[0] * y[0], x[0] * y[1] + x[1] * y[0], x[0] * y[2] + x[1] * y[1] + x[2] * y[0])


def _jet_unary(fns, x):
    f, f1, f2 = fns
    if not isinstance(x, tuple):
        return f(x)
    a, b, c = x
    d1 = f1(a)
    return (f(a), d1 * b, d1 * c + f2(a) * b * b / 2)


def _jet_pow(x, y):
    if not isinstance(y, tuple):
        if not isinstance(x, tuple):
            return np.power(x, y)
        a, b, c = x
        d1 = y * np.power(a, y - 1)
        return (np.power(a, y), d1 * b, d1 * c + y * (y - 1) / 2 * np.power(a, y - 2) * b * b)
    # a v-dependent exponent: x**y = exp(y log x)
    return _jet_unary(_UNARY[sp.exp], _jet_mul(y, _jet_unary(_UNARY[sp.log], x)))
