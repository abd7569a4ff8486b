"""Periodically perturbed planar Hamiltonian systems (docs/melnikov.md): the symbolic model.

    x' = J grad H(x) + eps g(x, theta),  theta = nu t,  J = [[0, 1], [-1, 0]],

with g 2*pi-periodic in theta. :class:`PlanarHamiltonian` is plain data plus validation (every
problem reported at once in one :class:`ModelError`); :meth:`PlanarHamiltonian.fourier_modes`
expands g in Fourier modes of theta, symbolically when g is a trigonometric polynomial in theta.
The numerics (orbit family, period function, Melnikov functions, verdicts) live in
``dmech.solvers.planar_hamiltonian``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import sympy as sp

from ._errors import name_problem, no_strings
from ._model import ModelError

__all__ = ["PlanarHamiltonian", "FourierModes", "ThetaTail", "NON_ANALYTIC"]

#: sympy functions that make an expression non-analytic (hypothesis (M2) fails where they switch).
NON_ANALYTIC = (sp.Abs, sp.sign, sp.Piecewise, sp.floor, sp.ceiling, sp.Min, sp.Max, sp.Heaviside)


@dataclass(frozen=True)
class FourierModes:
    """g(x, theta) = sum_j g_j(x) e^{i j theta}, j = -K..K, with g_{-j} = conj(g_j) (g is real).

    Attributes
    ----------
    real, imag : dict j -> (expr, expr)
        Real and imaginary parts of the vector g_j(x) for j = 0..K (sympy, in x and params).
        Empty when ``exact`` is False.
    exact : bool
        True if g is a trigonometric polynomial in theta and the modes are its exact expansion;
        False if g must be expanded numerically (the solvers sample it in theta).
    reason : str
        Why the symbolic expansion was not possible (when ``exact`` is False).
    """

    real: dict[int, tuple[sp.Expr, sp.Expr]]
    imag: dict[int, tuple[sp.Expr, sp.Expr]]
    exact: bool
    reason: str = ""

    @property
    def orders(self) -> tuple[int, ...]:
        """The mode numbers j >= 0 present (exact expansion only)."""
        return tuple(sorted(self.real))


@dataclass(frozen=True)
class ThetaTail:
    """g(x, theta) = b(x, theta) + a(x) phi(theta) with b a trigonometric polynomial of degree
    ``degree`` in theta and phi a function of theta (and params) with infinitely many modes.

    For |j| > degree the modes of g are g_j(x) = a(x) phi_j (see :meth:`PlanarHamiltonian.theta_tail`).
    """

    a: tuple[sp.Expr, sp.Expr]
    phi: sp.Expr
    degree: int
    how: str


@dataclass(frozen=True, eq=False)
class PlanarHamiltonian:
    """A planar Hamiltonian system with a (periodic) perturbation, x' = J grad H + eps g(x, theta).

    Parameters
    ----------
    x : sequence of 2 Symbol
        Phase-space coordinates (x1, x2); x1' = dH/dx2, x2' = -dH/dx1.
    hamiltonian : sympy.Expr
        H(x; params), analytic.
    perturbation : sequence of 2 Expr, optional
        g(x, theta; params). Default zero (then only the period function is available).
    frequency : number or Symbol, optional
        nu > 0 with theta = nu t. Required when g depends on ``theta``. A Symbol must be in
        ``params`` and gets its (positive) value at run time.
    theta : Symbol, optional
        The phase symbol in g. Required when g depends on time.
    params : sequence of Symbol
        Every other symbol in H, g and nu.
    name : str
        A valid identifier (names the generated C).

    Raises
    ------
    ModelError
        Listing every problem: sizes, undeclared or duplicated symbols, nu <= 0, g not
        2*pi-periodic in theta, H independent of x.

    Examples
    --------
    >>> x1, x2, th = sp.symbols("x1 x2 theta", real=True)
    >>> gam, dl, nu = sp.symbols("gamma delta nu", positive=True)
    >>> duffing = PlanarHamiltonian((x1, x2), x2**2/2 - x1**2/2 + x1**4/4,
    ...     perturbation=(0, gam*sp.cos(th) - dl*x2), frequency=nu, theta=th, params=[gam, dl, nu])
    >>> duffing.fourier_modes().orders
    (0, 1)
    """

    x: Sequence[sp.Symbol]     # (x1, x2); any sequence in (the docs pass lists), stored as tuples
    hamiltonian: sp.Expr
    perturbation: Sequence[sp.Expr] = (sp.S.Zero, sp.S.Zero)
    frequency: sp.Expr | float | None = None
    theta: sp.Symbol | None = None
    params: Sequence[sp.Symbol] = ()
    name: str = "planar"
    _modes: list = field(init=False, default_factory=list, repr=False)

    def __post_init__(self):
        no_strings((self.x, self.hamiltonian, self.perturbation, self.frequency, self.theta, self.params),
                   f"PlanarHamiltonian {self.name!r}")
        problems: list[str] = []
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        set_("x", tuple(self.x) if not isinstance(self.x, sp.Basic) else (self.x,))
        set_("params", tuple(self.params))
        set_("hamiltonian", sp.sympify(self.hamiltonian))
        g = self.perturbation
        g = tuple(g) if isinstance(g, (list, tuple, sp.MatrixBase)) else (g,)
        set_("perturbation", tuple(sp.sympify(gi) for gi in g))
        if self.frequency is not None:
            set_("frequency", sp.sympify(self.frequency))

        if problem := name_problem(self.name):
            problems.append(problem)
        if len(self.x) != 2:
            problems.append(f"x must hold exactly 2 symbols (x1, x2) for a planar system, got {len(self.x)}")
        if len(self.perturbation) != 2:
            problems.append(f"perturbation must have 2 components (g1, g2), got {len(self.perturbation)}")
        roles = {"x": self.x, "params": self.params, "theta": (self.theta,) if self.theta is not None else ()}
        for key, syms in roles.items():
            bad = [s for s in syms if not isinstance(s, sp.Symbol)]
            if bad:
                problems.append(f"{key} must hold plain sympy Symbols; not symbols: {bad}")
        all_syms = [s for syms in roles.values() for s in syms]
        dup = sorted({str(s) for s in all_syms if all_syms.count(s) > 1})
        if dup:
            problems.append(f"symbols used in more than one role (x, params, theta): {dup}")

        xs, ps = set(self.x), set(self.params)
        th = {self.theta} if self.theta is not None else set()
        H = self.hamiltonian
        if extra := H.free_symbols - xs - ps:
            problems.append(f"the Hamiltonian uses undeclared symbols {sorted(map(str, extra))}; add them to params=")
        if not (H.free_symbols & xs):
            problems.append("the Hamiltonian does not depend on x; there is no unperturbed flow")
        for i, gi in enumerate(self.perturbation):
            if extra := gi.free_symbols - xs - ps - th:
                hint = ("pass the phase symbol as theta= (and nu as frequency=)" if self.theta is None
                        else "add them to params=")
                problems.append(f"perturbation[{i}] uses undeclared symbols {sorted(map(str, extra))}; {hint}")
        timedep = any(self.theta in gi.free_symbols for gi in self.perturbation) if self.theta else False
        nu = self.frequency
        if timedep and nu is None:
            problems.append("g depends on theta but no frequency nu was given; pass frequency=nu (> 0)")
        if nu is not None:
            if extra := nu.free_symbols - ps:
                problems.append(f"frequency uses undeclared symbols {sorted(map(str, extra))}; add them to params=")
            elif not nu.free_symbols:
                if not nu.is_real or not nu > 0:
                    problems.append(f"frequency nu = {nu} must be a real number > 0 (theta = nu t)")
            elif nu.is_positive is False:
                problems.append(f"frequency nu = {nu} cannot be positive; it must be > 0")
        if not problems and timedep:
            modes = self._expand()
            self._modes.append(modes)
            if not modes.exact:
                msg = self._check_periodic_numerically()
                if msg:
                    problems.append(msg)
            elif modes.reason:
                problems.append(modes.reason)
        if problems:
            raise ModelError(f"PlanarHamiltonian {self.name!r}", problems)

    # -- derived quantities ---------------------------------------------------------------------
    @property
    def is_autonomous(self) -> bool:
        """True if g does not depend on theta."""
        return self.theta is None or not any(self.theta in gi.free_symbols for gi in self.perturbation)

    def gradient(self) -> tuple[sp.Expr, sp.Expr]:
        """grad H = (dH/dx1, dH/dx2)."""
        return tuple(sp.diff(self.hamiltonian, xi) for xi in self.x)

    def vector_field(self) -> tuple[sp.Expr, sp.Expr]:
        """The unperturbed field J grad H = (dH/dx2, -dH/dx1)."""
        h1, h2 = self.gradient()
        return (h2, -h1)

    def divergence(self) -> sp.Expr:
        """div g (with respect to x; theta held fixed)."""
        return sp.diff(self.perturbation[0], self.x[0]) + sp.diff(self.perturbation[1], self.x[1])

    def melnikov_integrand(self) -> sp.Expr:
        """grad H . g (the integrand of every Melnikov function)."""
        h1, h2 = self.gradient()
        return h1 * self.perturbation[0] + h2 * self.perturbation[1]

    def non_analytic(self) -> list[str]:
        """Non-analytic pieces of H, g (Abs, sign, Piecewise, ...): hypothesis (M2) needs none."""
        out = []
        for label, e in (("H", self.hamiltonian), ("g1", self.perturbation[0]), ("g2", self.perturbation[1])):
            for f in NON_ANALYTIC:
                if e.has(f):
                    out.append(f"{label} contains {f.__name__}")
        return out

    def divergence_sign(self) -> int | None:
        """Sign of div g decided symbolically by sympy under the symbols' assumptions.

        Returns -1 (negative everywhere), +1 (positive everywhere), 0 (identically zero) or None
        (sympy cannot decide; the solvers then sample it and say so).
        """
        d = sp.simplify(self.divergence())
        if d == 0:
            return 0
        if d.is_negative:
            return -1
        if d.is_positive:
            return 1
        return None

    def fourier_modes(self) -> FourierModes:
        """Fourier modes of g in theta (exact for trigonometric polynomials in theta)."""
        if self.is_autonomous:
            g = self.perturbation
            return FourierModes({0: (g[0], g[1])}, {0: (sp.S.Zero, sp.S.Zero)}, True)
        return self._modes[0]

    def infinite_modes(self) -> tuple[bool | None, str]:
        """Does g have infinitely many non-zero Fourier modes in theta? (decided symbolically where sympy can)

        With z = e^{i theta}, g(x, -i log z) is a Laurent polynomial in z exactly when g is a
        trigonometric polynomial (finitely many modes). Otherwise, for each component: if it is a
        rational function of z, its denominator has a root z0 != 0 (a pole off 0 and infinity), so
        its Laurent series on |z| = 1 has infinitely many non-zero terms; if it is not rational in z
        (e.g. exp(z/2 + 1/(2z)) for e^{cos theta}), it is not a Laurent polynomial either.
        Returns (True/False, how) or (None, why sympy could not decide).
        """
        if self.is_autonomous:
            return False, "g does not depend on theta (one mode, j = 0)"
        fm = self.fourier_modes()
        if fm.exact:
            return False, f"g is a trigonometric polynomial in theta (modes {list(fm.orders)})"
        hows = []
        for i, gi in enumerate(self.perturbation):
            if self.theta not in gi.free_symbols:
                continue
            inf, how = self._infinite_in_z(gi, f"g{i + 1}")
            if inf is not True:
                return None, how
            hows.append(how)
        if hows:
            return True, "; ".join(hows) + ": infinitely many theta-modes of g are non-zero"
        return None, "no component of g could be decided"

    def theta_tail(self) -> tuple["ThetaTail | None", str]:
        """Split g(x, theta) = b(x, theta) + a(x) phi(theta), b a trigonometric polynomial in theta.

        Then for every mode j above the degree K of b, g_j(x) = a(x) phi_j: the coefficient of
        M^{m/l} at j = m factors into phi_m times one Fourier coefficient of grad H . a along the
        orbit, which is what the accumulation test of the verdict needs. Decided symbolically: each
        term of g is split into its theta-free factor and its theta factor; terms whose theta factor is
        a Laurent polynomial in z = e^{i theta} form b, the rest must be one theta-function phi times
        a vector a(x). Returns (ThetaTail, how) or (None, why not).
        """
        if self.is_autonomous:
            return None, "g does not depend on theta"
        fwd, back = self._real_dummies()
        th = self.theta
        rest, degree = [], 0
        for gi in self.perturbation:
            poly, other = sp.S.Zero, sp.S.Zero
            for term in sp.Add.make_args(sp.expand(sp.sympify(gi).subs(fwd))):
                indep, dep = term.as_independent(th, as_Add=False)
                if dep == 1:
                    poly += term
                    continue
                if dep.free_symbols & set(fwd.values()):
                    return None, (f"g does not separate into a(x) phi(theta) plus a trigonometric polynomial: the "
                                  f"term {term.subs(back)} mixes x and theta")
                k = self._laurent_degree(dep)
                if k is None:
                    other += term
                else:
                    poly, degree = poly + term, max(degree, k)
            rest.append(sp.factor(other))
        live = [r for r in rest if r != 0]
        if not live:
            return None, "g is a trigonometric polynomial in theta"
        phi = live[0].as_independent(th, as_Add=False)[1]
        a = tuple(sp.cancel(r / phi) for r in rest)
        if any(th in ai.free_symbols for ai in a):
            return None, (f"g does not separate: its non-polynomial theta-part ({', '.join(str(r.subs(back)) for r in rest)})"
                          f" is not one vector a(x) times one function phi(theta) (e.g. two different non-polynomial "
                          "functions of theta), so its modes g_j(x) are not proportional to one field a(x)")
        inf, how = self._infinite_in_z(phi.subs(back), "phi")
        if inf is not True:
            return None, f"phi(theta) = {phi.subs(back)}: {how}"
        a = tuple(ai.subs(back) for ai in a)
        return ThetaTail(a, phi.subs(back), degree, how), (
            f"g = b(x, theta) + a(x) phi(theta) with b a trigonometric polynomial of degree {degree} in theta, "
            f"a = ({a[0]}, {a[1]}), phi = {phi.subs(back)}; {how}: infinitely many phi_j != 0")

    def _z_form(self, e: sp.Expr) -> tuple[sp.Expr, sp.Dummy]:
        """e(x, -i log z): theta -> -i log z, e^{i k theta} -> z^k."""
        fwd, _ = self._real_dummies()
        z = sp.Dummy("z")
        e = sp.expand(sp.sympify(e).subs(fwd).rewrite(sp.exp), power_exp=True)
        return sp.powsimp(sp.expand(e.subs(self.theta, -sp.I * sp.log(z)), power_exp=True), force=True), z

    def _laurent_degree(self, e: sp.Expr) -> int | None:
        """max |k| if e(theta) is a Laurent polynomial in z = e^{i theta}, else None."""
        ez, z = self._z_form(e)
        ks = []
        for term in sp.Add.make_args(sp.expand(ez)):
            c, k = term.as_coeff_exponent(z)
            if c.has(z) or not k.is_integer:
                return None
            ks.append(abs(int(k)))
        return max(ks, default=0)

    def _infinite_in_z(self, e: sp.Expr, label: str) -> tuple[bool | None, str]:
        """True if e(., theta) has infinitely many non-zero modes (a non-Laurent-polynomial in z)."""
        ez, z = self._z_form(e)
        try:
            if ez.is_rational_function(z):
                num, den = sp.fraction(sp.cancel(sp.together(ez)))
                if len(sp.Poly(den, z).terms()) > 1:   # not a monomial: a pole at some z0 != 0
                    return True, f"{label}(x, -i log z) = ({num})/({den}) is rational in z with a pole off 0 and infinity"
                return None, f"{label} looks like a trigonometric polynomial after simplification"
            return True, f"{label}(x, -i log z) = {ez} is not a rational function of z, so not a Laurent polynomial"
        except (sp.PolynomialError, NotImplementedError, TypeError) as exc:
            return None, f"sympy could not decide for {label} ({exc})"

    # -- internals ------------------------------------------------------------------------------
    def _real_dummies(self):
        syms = [*self.x, *self.params]
        dummies = [sp.Dummy(str(s), real=True) for s in syms]
        return dict(zip(syms, dummies)), dict(zip(dummies, syms))

    def _expand(self) -> FourierModes:
        """Exact modes via theta -> -i log z, exp(i k theta) -> z^k; a Laurent polynomial in z."""
        fwd, back = self._real_dummies()
        z = sp.Dummy("z")
        per_comp: list[dict[int, sp.Expr]] = []
        for gi in self.perturbation:
            e = sp.expand(sp.sympify(gi).subs(fwd).rewrite(sp.exp), power_exp=True)
            e = sp.expand(sp.powsimp(e.subs(self.theta, -sp.I * sp.log(z)), force=True), power_exp=True)
            coeffs: dict[int, sp.Expr] = {}
            for term in sp.Add.make_args(e):
                c, k = term.as_coeff_exponent(z)
                if c.has(z) or not k.is_number:
                    return FourierModes({}, {}, False, f"g is not a trigonometric polynomial in theta ({gi})")
                if not k.is_integer:
                    return FourierModes({}, {}, True,
                                        f"g is not 2*pi-periodic in theta: {gi} has the frequency {k} "
                                        "(theta enters as sin/cos/exp of a non-integer multiple); rescale "
                                        "theta so that g has period 2*pi and adjust frequency=")
                coeffs[int(k)] = coeffs.get(int(k), sp.S.Zero) + c
            per_comp.append(coeffs)
        orders = sorted({abs(k) for c in per_comp for k in c} | {0})
        real, imag = {}, {}
        for j in orders:
            parts = [sp.expand_complex(c.get(j, sp.S.Zero)).as_real_imag() for c in per_comp]
            re = tuple(sp.simplify(p[0]).subs(back) for p in parts)
            im = tuple(sp.simplify(p[1]).subs(back) for p in parts)
            if j == 0 or any(r != 0 for r in re) or any(i != 0 for i in im):
                real[j], imag[j] = re, im
        return FourierModes(real, imag, True)

    def _check_periodic_numerically(self, samples: int = 6) -> str:
        """'' if g(x, theta + 2 pi) = g(x, theta) at random points, else a message."""
        syms = [*self.x, *self.params, self.theta]
        f = sp.lambdify(syms, list(self.perturbation), modules="numpy")
        rng = np.random.default_rng(7)
        for _ in range(samples):
            v = rng.uniform(0.2, 1.3, len(syms))
            a = np.asarray(f(*v), dtype=float)
            v2 = v.copy()
            v2[-1] += 2 * np.pi
            b = np.asarray(f(*v2), dtype=float)
            if not np.all(np.isfinite(a)) or np.max(np.abs(a - b)) > 1e-9 * (1 + np.max(np.abs(a))):
                return (f"g is not 2*pi-periodic in theta: g(x, theta + 2 pi) - g(x, theta) = "
                        f"{np.max(np.abs(a - b)):.3g} at a random point; rescale theta so that g has "
                        "period 2*pi and adjust frequency=")
        return ""

