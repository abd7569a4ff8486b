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

import sympy as sp

from ._groups import MatrixGroup
from ._model import ModelError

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
    dtau_inv_matrix : Matrix
        dtau^{-1}_xi (d x d).
    reference : str

    Examples
    --------
    >>> from derive._groups import SO3, hat3
    >>> tau = cayley(SO3())
    >>> x = sp.Matrix(tau.xi)
    >>> sp.simplify(tau.dtau_inv(x) - (sp.eye(3) - hat3(x) / 2 + x * x.T / 4)) == sp.zeros(3, 3)
    True
    """

    group: MatrixGroup
    name: str
    xi: tuple[sp.Symbol, ...]
    tau_matrix: sp.Matrix
    dtau_inv_matrix: sp.Matrix
    reference: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

    def _at(self, M: sp.Matrix, x) -> sp.Matrix:
        x = list(x)
        if len(x) != self.group.dim:
            raise ValueError(f"{self.name}: expected {self.group.dim} algebra coordinates, got {len(x)}")
        return M.xreplace(dict(zip(self.xi, [sp.sympify(v) for v in x])))

    def __call__(self, x) -> sp.Matrix:
        """tau(x)."""
        return self._at(self.tau_matrix, x)

    def dtau_inv(self, x) -> sp.Matrix:
        """dtau^{-1}_x, the inverse of the right-trivialised tangent."""
        return self._at(self.dtau_inv_matrix, x)

    def dtau_inv_dual(self, x) -> sp.Matrix:
        """(dtau^{-1}_x)^*, the transpose in the basis of the algebra."""
        return self.dtau_inv(x).T

    def dtau(self, x) -> sp.Matrix:
        """dtau_x, derived from tau by differentiation (computed on first use)."""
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
    return sp.Piecewise((taylor, s < _CUT), (exact(sp.sqrt(sp.Max(s, _CUT))), True))


def _A(s):  # sin(t)/t
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 1) for k in range(_TERMS)], lambda t: sp.sin(t) / t, s)


def _B(s):  # (1 - cos t)/t^2
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 2) for k in range(_TERMS)], lambda t: (1 - sp.cos(t)) / t**2, s)


def _C(s):  # (t - sin t)/t^3
    return _safe([sp.Integer(-1)**k / sp.factorial(2 * k + 3) for k in range(_TERMS)], lambda t: (t - sp.sin(t)) / t**3, s)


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
        return sp.eye(3) + _A(s) * W + _B(s) * W * W
    if f == "SE2":
        w, v = xi[0], sp.Matrix(xi[1:])
        s = w**2
        R = sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]])
        J = sp.Matrix([[0, -1], [1, 0]])
        V = _A(s) * sp.eye(2) + _B(s) * w * J        # V = sin(w)/w I + (1 - cos w)/w J
        return sp.Matrix(sp.BlockMatrix([[R, V * v], [sp.zeros(1, 2), sp.eye(1)]]).as_explicit())
    if f == "SE3":
        from ._groups import hat3
        W, v = hat3(xi[:3]), sp.Matrix(xi[3:])
        s = G.rotation_angle_sq(xi)
        R = sp.eye(3) + _A(s) * W + _B(s) * W * W
        V = sp.eye(3) + _B(s) * W + _C(s) * W * W
        return sp.Matrix(sp.BlockMatrix([[R, V * v], [sp.zeros(1, 3), sp.eye(1)]]).as_explicit())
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
    out = sp.eye(G.dim) - ad / 2
    ad2 = ad * ad
    power = ad2
    for aj in a:
        out += aj * power
        power = power * ad2
    return out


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

def _is_zero(e: sp.Expr) -> bool:
    """Exact zero test for a number expression; high-precision fallback for transcendental ones."""
    e = sp.simplify(e)
    if e == 0:
        return True
    val = sp.N(e, 60)
    return val.is_number and abs(complex(val)) < 1e-45


def group_map(G: MatrixGroup, tau, xi: Sequence[sp.Symbol] | None = None, *, name: str = "user",
              points: int = 3, seed: int = 7) -> GroupMap:
    """A user-given group difference map, checked and differentiated by the toolkit.

    Parameters
    ----------
    G : MatrixGroup
    tau : callable or Matrix
        ``tau(xi)`` returning an n x n sympy Matrix for a column of d symbols, or a Matrix written
        in the symbols ``xi``.
    xi : sequence of Symbol, optional
        The symbols ``tau`` is written in (required when ``tau`` is a Matrix).
    points : int
        Random rational points at which tau(-xi) tau(xi) = e and tau(xi) in G are checked exactly
        (with a 60-digit fallback for transcendental entries). Symbolic simplification of
        tau(-xi) tau(xi) is tried first.

    Raises
    ------
    ModelError
        Wrong shape, tau(0) != e, tau(-xi) tau(xi) != e, tau(xi) not in G, dtau_0 singular.

    Examples
    --------
    >>> from derive._groups import SO2
    >>> w = sp.Symbol("w")
    >>> tau = group_map(SO2(), sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]]), [w])
    >>> tau.dtau_inv([w])
    Matrix([[1]])
    """
    what = f"group_map({G.name}, {name!r})"
    gen = _xi_symbols(G)
    if callable(tau) and not isinstance(tau, sp.MatrixBase):
        T = sp.Matrix(tau(sp.Matrix(gen)))
    else:
        if xi is None:
            raise ModelError(what, ["tau is a Matrix: pass xi=, the algebra symbols it is written in"])
        xi = list(xi)
        if len(xi) != G.dim:
            raise ModelError(what, [f"{len(xi)} algebra symbols given; {G.name} has dimension {G.dim}"])
        T = sp.Matrix(tau).xreplace(dict(zip(xi, gen)))
    problems = []
    if T.shape != (G.size, G.size):
        raise ModelError(what, [f"tau(xi) has shape {T.shape}; {G.name} elements are {G.size} x {G.size}"])
    extra = T.free_symbols - set(gen)
    if extra:
        raise ModelError(what, [f"tau uses symbols other than the algebra coordinates: {sorted(map(str, extra))}"])
    T0 = T.xreplace({x: 0 for x in gen})
    if not all(_is_zero(e) for e in T0 - G.identity):
        problems.append(f"tau(0) = {T0.tolist()} is not the identity e; a group difference map needs tau(0) = e")
    Tm = T.xreplace({x: -x for x in gen})
    prod = (Tm * T - G.identity)
    symbolic_ok = all(sp.simplify(e) == 0 for e in prod) if sum(sp.count_ops(e) for e in T) < 400 else False
    rng = random.Random(seed)
    if not symbolic_ok and not problems:
        for _ in range(points):
            pt = {x: sp.Rational(rng.randint(-9, 9), rng.randint(2, 9)) for x in gen}
            if not all(_is_zero(e) for e in prod.xreplace(pt)):
                problems.append(f"tau(-xi) tau(xi) != e at xi = {list(pt.values())}; a group difference map "
                                "needs tau(xi)^{-1} = tau(-xi)")
                break
    if not problems:
        pt = {x: sp.Rational(rng.randint(-9, 9), rng.randint(2, 9)) for x in gen}
        Tp = T.xreplace(pt)
        bad = [e for e in [*G.defect(Tp), *G.fixed_violation(Tp)] if not _is_zero(e)]
        if bad:
            problems.append(f"tau(xi) is not in {G.name} at xi = {list(pt.values())}")
        for j, x in enumerate(gen):
            R = G.in_algebra_residual((T.diff(x) * Tm).xreplace(pt))
            if not all(_is_zero(e) for e in R):
                problems.append(f"(d tau/d xi_{j + 1}) tau(-xi) is not in the Lie algebra: tau does not map into {G.name}")
                break
    if problems:
        raise ModelError(what, problems)
    dtau = derive_dtau(G, T, gen, inverse=Tm)
    d0 = dtau.xreplace({x: 0 for x in gen})
    if d0.det() == 0:
        raise ModelError(what, ["dtau at 0 is singular: tau is not a local diffeomorphism at 0"])
    dtau_inv = dtau.inv().applyfunc(sp.simplify)
    gm = GroupMap(G, name, gen, T, dtau_inv, "user-given; dtau derived by differentiation")
    gm._cache["dtau"] = dtau
    return gm
