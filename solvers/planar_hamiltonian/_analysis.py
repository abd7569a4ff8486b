"""Melnikov analysis of x' = J grad H(x) + eps g(x, nu t) (DESIGN.md section 1.4).

:func:`melnikov` finds the centre, the family of periodic orbits around it (its end: a saddle
level, the separatrix, where T -> infinity), and returns a :class:`MelnikovAnalysis` with the
period function T(alpha) and T'(alpha) (variational equations), the resonances
T(alpha) = 2 pi l / (m nu), the subharmonic Melnikov functions M^{m/l}(tau) (Fourier
coefficients, constancy, simple zeros), the autonomous M(alpha) with the Green's-theorem check,
the divergence-sign test, shooting for the perturbed subharmonic orbit and the verdict.

Every orbit integral runs in compiled code (``solvers._melnikov_compile``); Python only drives
root finding on a handful of numbers per orbit.

Phase convention: x^alpha(0) is the point of the orbit on the section ray xc + r e (r > 0), and

    M^{m/l}(tau) = int_0^{2 pi l / nu} grad H(x^alpha(t)) . g(x^alpha(t), nu t + tau) dt
                 = sum_j c_j e^{i j tau},  c_j = m [m | j] int_0^T grad H . g_j(x^alpha) e^{i j nu t} dt

(over l forcing periods = m orbit periods, only modes j divisible by m survive, as gcd(l, m) = 1).
A simple zero tau* predicts a 2 pi l / nu-periodic orbit of the perturbed system through
x^alpha(-tau*/nu) + O(eps) at t = 0.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import sympy as sp

from dmech.derive import ModelError
from dmech.derive._melnikov import PlanarHamiltonian

from ._compile import MelnikovFunctions, build_melnikov_functions
from ._tail import accumulation_verdict, tail_coefficient
from dmech.solvers._params import real_array
from dmech.solvers._progress import progress
from dmech.derive._errors import DmechError, no_strings

__all__ = ["melnikov", "MelnikovAnalysis", "Resonance", "SubharmonicMelnikov", "PeriodicOrbit",
           "Verdict", "Check", "FamilyEnd", "MelnikovError", "FirstIntegralObstruction", "HomoclinicMelnikov",
           "ManifoldSplitting"]


class MelnikovError(DmechError, ValueError):
    """The analysis cannot proceed (no centre, empty family, shooting failed, ...)."""


#: The largest N-vs-2N period error estimate |T_N - T_2N| / T accepted for a query near the family's end.
PERIOD_TOL = 1e-8
#: Distances to the family's end (fractions of the family's width) where the estimate is checked, in order.
_DELTAS = 10.0 ** (-np.arange(1, 65) / 4)
_MIN_STEPS = 16   # the fewest RK8 steps per orbit accepted; whether they resolve the orbits is checked


@dataclass(frozen=True)
class Check:
    """One verified (or failed) hypothesis: ``ok`` True/False, and how it was decided."""

    ok: bool
    how: str

    def __str__(self) -> str:
        return f"{'holds' if self.ok else 'FAILS'}: {self.how}"


@dataclass(frozen=True)
class FamilyEnd:
    """The outer end of the family: a saddle level (separatrix) or the search radius."""

    alpha: float
    kind: str                     # "separatrix" or "radius"
    saddle: np.ndarray | None     # the saddle point (separatrix only)
    note: str


@dataclass(frozen=True)
class Resonance:
    """An orbit with T(alpha) = 2 pi l / (m nu): l forcing periods = m orbit periods."""

    l: int
    m: int
    alpha: float
    r: float
    period: float
    dperiod: float                # T'(alpha)
    residual: float               # |T - 2 pi l/(m nu)| / T reached


@dataclass
class SubharmonicMelnikov:
    """M^{m/l}(tau) = c_0 + 2 Re sum_{j >= 1} c_j e^{i j tau}.

    Attributes
    ----------
    resonance : Resonance
    coefficients : dict j -> complex (j >= 0; c_{-j} = conj(c_j))
    scale : float
        m int |grad H| sum_j |g_j| dt: "constant" / "zero" are decided relative to it.
    is_constant, is_zero : bool
    zeros, slopes : ndarray
        Zeros tau in [0, 2 pi) and M'(tau) there; ``simple`` marks |M'| above round-off.
    """

    resonance: Resonance
    nu: float
    coefficients: dict[int, complex]
    scale: float
    is_constant: bool
    is_zero: bool
    zeros: np.ndarray
    slopes: np.ndarray
    simple: np.ndarray

    def __call__(self, tau) -> np.ndarray:
        tau = real_array(tau, "tau")
        out = np.full(tau.shape, self.coefficients.get(0, 0).real)
        for j, c in self.coefficients.items():
            if j > 0:
                out = out + 2 * np.real(c * np.exp(1j * j * tau))
        return out

    def derivative(self, tau) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        out = np.zeros(tau.shape)
        for j, c in self.coefficients.items():
            if j > 0:
                out = out + 2 * np.real(1j * j * c * np.exp(1j * j * tau))
        return out

    def __repr__(self) -> str:
        r = self.resonance
        cs = ", ".join(f"c{j}={c.real:.6g}{c.imag:+.6g}i" for j, c in sorted(self.coefficients.items()))
        return (f"M^{r.m}/{r.l}(tau) at alpha={r.alpha:.12g}: {cs}; "
                f"{'constant' if self.is_constant else f'{self.simple.sum()} simple zeros'}")


@dataclass(frozen=True)
class PeriodicOrbit:
    """A 2 pi l / nu-periodic orbit of the perturbed system found by shooting."""

    eps: float
    x0: np.ndarray
    guess: np.ndarray              # x^alpha(-tau*/nu), the Melnikov prediction
    tau: float                     # the zero tau*
    distance: float                # max_t |x_eps(t) - x^alpha(t - tau*/nu)| over the period
    phase_shift: float             # tau_eps - tau* (tangential offset of x0, in tau units)
    residual: float                # |Phi(x0) - x0| reached
    iterations: int


@dataclass(frozen=True)
class FirstIntegralObstruction:
    """The persistence result of Motonaga & Yagasaki (arXiv:2108.08026) for first integrals.

    A statement separate from the Bogoyavlenskij verdict: it concerns first integrals F_eps of the
    perturbed (autonomised) system that depend analytically on eps and tend to a function of H as
    eps -> 0; it says nothing about commuting vector fields.
    """

    status: str                    # "no such first integral" | "does not apply"
    statement: str
    hypotheses: dict[str, Check]
    interval: tuple[float, float] | None   # the alpha interval the statement covers

    def __str__(self) -> str:
        return "\n".join([self.statement] + [f"  ({k}) {v}" for k, v in self.hypotheses.items()])


@dataclass(frozen=True)
class Verdict:
    """The conclusion of the theorem of DESIGN.md 1.4, with the hypotheses and the evidence.

    ``first_integral`` is the separate statement of Motonaga & Yagasaki on first integrals
    analytic in eps (see :meth:`MelnikovAnalysis.first_integral_test`).
    """

    status: str                    # "not integrable" | "does not apply" | "inconclusive"
    statement: str
    hypotheses: dict[str, Check]
    evidence: tuple[str, ...]
    first_integral: FirstIntegralObstruction | None = None

    def __str__(self) -> str:
        lines = [self.statement] + [f"  ({k}) {v}" for k, v in self.hypotheses.items()]
        lines += [f"  - {e}" for e in self.evidence]
        if self.first_integral is not None:
            lines += ["First integrals (Motonaga & Yagasaki, arXiv:2108.08026): " + str(self.first_integral)]
        return "\n".join(lines)


def melnikov(model: PlanarHamiltonian, params: Mapping[sp.Symbol, float] | None = None, centre=(0.0, 0.0), *,
             direction=(1.0, 0.0), parameter: str = "energy", alpha_range: tuple[float, float] | None = None,
             radius: float = 10.0, steps: int = 800, shoot_steps: int = 1600,
             backend: str = "c") -> "MelnikovAnalysis":
    """Set up the Melnikov analysis of ``model`` around the centre nearest ``centre``.

    Parameters
    ----------
    model : derive.PlanarHamiltonian
    params : dict Symbol -> float
        A value for every parameter of the model.
    centre : pair of float
        A guess; Newton on grad H = 0 polishes it. It must be a centre (definite Hessian).
    direction : pair of float
        The Poincare section is the ray centre + r * direction, r > 0.
    parameter : {'energy', 'amplitude'}
        alpha = H on the orbit, or alpha = r where the orbit crosses the section.
    alpha_range : (float, float), optional
        The part of the family to analyse. Default: from the centre to the separatrix (minus
        1e-3 of the range, more if needed to keep the period error estimate below 1e-12, the
        accuracy the resonances are solved to);
        required when no saddle level is found within ``radius``.
    radius : float
        How far from the centre to look for the end of the family (positive).
    steps : int
        RK8 steps per orbit (in the flow angle), at least 16; the accuracy check uses twice as
        many. Queries are accepted where the steps resolve the orbits (see
        :meth:`MelnikovAnalysis.resolved_interval`).
    shoot_steps : int
        RK8 steps in time over the shooting interval (positive).
    backend : {'c', 'vm'}

    Raises
    ------
    ModelError
        Missing or non-positive parameter values, nu <= 0.
    MelnikovError
        centre or direction not a 2-vector, steps not an integer >= 16, no centre near the guess,
        alpha_range outside the closed level sets or where ``steps`` do not resolve the orbits.
    """
    return MelnikovAnalysis(model, dict(params or {}), centre, direction=direction, parameter=parameter,
                            alpha_range=alpha_range, radius=radius, steps=steps, shoot_steps=shoot_steps,
                            backend=backend)


@dataclass
class HomoclinicMelnikov:
    """M(tau) = int_{-inf}^{inf} grad H(q0(t)) . g(q0(t), nu t + tau) dt along the separatrix q0.

    q0(0) = ``x0``, the separatrix's point on the ray ``centre + r * direction``; q0(t) -> saddles[0]
    as t -> -inf and saddles[1] as t -> +inf (the same point for a homoclinic orbit).
    M(tau) = c_0 + 2 Re sum_{j >= 1} c_j e^{i j tau}, c_j = int grad H . g_j(q0(t)) e^{i j nu t} dt.
    A simple zero tau* gives transverse intersections of the stable and unstable manifolds of the
    perturbed saddle cycle(s) near q0(-tau*/nu) in the time-0 section (G&H 4.5).
    """

    kind: str                      # "homoclinic" | "heteroclinic"
    saddles: tuple                 # (alpha-limit, omega-limit) saddle points
    x0: np.ndarray
    h_s: float                     # the separatrix level H
    nu: float
    coefficients: dict[int, complex]
    scale: float
    is_constant: bool
    zeros: np.ndarray
    slopes: np.ndarray
    simple: np.ndarray
    t: np.ndarray                  # times along the computed orbit (both halves, increasing)
    x: np.ndarray                  # (2, len(t))
    tail: float                    # size of the analytic tail corrections (beyond |q0 - saddle| = rho)
    exact_modes: bool

    def __call__(self, tau) -> np.ndarray:
        return SubharmonicMelnikov.__call__(self, tau)

    def derivative(self, tau) -> np.ndarray:
        return SubharmonicMelnikov.derivative(self, tau)


@dataclass(frozen=True)
class ManifoldSplitting:
    """Signed distance between the perturbed stable and unstable manifolds (time-0 section) along the
    normal n = grad H/|grad H| at q0(-tau/nu), for each tau, and the first-order prediction eps M(tau)/|grad H|."""

    eps: float
    tau: np.ndarray
    distance: np.ndarray
    predicted: np.ndarray
    saddle_cycle: np.ndarray       # the perturbed saddle's fixed point of the time-2 pi/nu map


def _rebuild_analysis(model, params, centre, kw) -> "MelnikovAnalysis":
    return melnikov(model, params, centre, **kw)


class MelnikovAnalysis:
    """The periodic-orbit family of a planar Hamiltonian system and its Melnikov functions.

    Build it with :func:`melnikov`. Attributes: ``centre``, ``h_centre``, ``sigma`` (+1 if the
    orbits run counter-clockwise), ``end`` (:class:`FamilyEnd`), ``alpha_range``, ``nu``.
    """

    def __init__(self, model, params, centre, *, direction, parameter, alpha_range, radius, steps,
                 shoot_steps, backend):
        if not isinstance(model, PlanarHamiltonian):
            raise TypeError(f"model must be a derive.PlanarHamiltonian, got {type(model).__name__}")
        no_strings(list(params.values()), "parameter values")
        problems = [f"no value for parameter {s}" for s in model.params if s not in params]
        problems += [f"parameter {k} = {v!r}: values must be real numbers, not booleans"
                     for k, v in params.items() if isinstance(v, (bool, np.bool_))]
        extra = [str(k) for k in params if k not in model.params]
        if extra:
            problems.append(f"values given for symbols that are not parameters of the model: {extra}")
        if parameter not in ("energy", "amplitude"):
            problems.append(f"parameter must be 'energy' or 'amplitude', got {parameter!r}")
        nu = None
        if not problems and model.frequency is not None:
            nu = float(model.frequency.subs(params))
            if not nu > 0:
                problems.append(f"frequency nu = {model.frequency} = {nu} must be > 0; give a positive value")
        if problems:
            raise ModelError(f"melnikov({model.name!r})", problems)
        self.model, self.params, self.parameter = model, params, parameter
        self._autonomous = model.is_autonomous  # a sympy scan: once, not in every query
        self._args = (model, params, centre, dict(direction=direction, parameter=parameter, alpha_range=alpha_range,
                                                   radius=radius, steps=steps, shoot_steps=shoot_steps, backend=backend))
        self.p = np.array([float(params[s]) for s in model.params], dtype=float)
        self.nu = nu if nu is not None else 0.0
        e = real_array(direction, "direction")
        if e.shape != (2,) or not np.linalg.norm(e) > 0:
            raise MelnikovError(f"direction must be a non-zero 2-vector, got {direction!r}")
        self.e = e / np.linalg.norm(e)
        c = real_array(centre, "centre")
        if c.shape != (2,):
            raise MelnikovError(f"centre must be a 2-vector (a guess (x1, x2) of the centre), got shape {c.shape}: "
                                f"{centre!r}")
        for name, v, least in (("steps", steps, _MIN_STEPS), ("shoot_steps", shoot_steps, 1)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
                raise MelnikovError(f"{name} must be an integer >= {least} (RK8 steps per "
                                    f"{'orbit' if name == 'steps' else 'shooting interval'}), got {v!r}")
        rad = real_array(radius, "radius")
        if rad.ndim != 0 or not 0 < rad < np.inf:
            raise MelnikovError(f"radius must be a positive finite number (how far from the centre to look for the "
                                f"end of the family), got {radius!r}")
        self.f: MelnikovFunctions = build_melnikov_functions(model, steps=int(steps), shoot_steps=int(shoot_steps),
                                                             backend=backend)
        self._maps: dict = {}
        self._checked, self._failed = 0, None   # the resolution check on _DELTAS (see _check_resolved)
        # one thread extends the check at a time: two advancing _checked past the same chunk would
        # count points as verified that were not
        self._check_lock = threading.Lock()
        self.centre, self.h_centre, self.s_h = self._find_centre(c)
        self.sigma = -self.s_h   # minimum of H: clockwise (x1' = H_x2), maximum: counter-clockwise
        self.end = self._find_end(float(rad))
        self.r_end = self._r_of_h(np.array([self.end.alpha]), 0.0, self._ray_limit)[0] if self.end.kind == "separatrix" \
            else self._ray_limit
        self.alpha_range = self._set_range(alpha_range)

    def __reduce__(self):  # rebuilt in the other process: the C library is re-opened from the cache by hash
        model, params, centre, kw = self._args
        return (_rebuild_analysis, (model, params, centre, kw))

    # -- family -------------------------------------------------------------------------------
    def _ham(self, X: np.ndarray):
        n = X.shape[1]
        if n == 0:   # CasADi cannot map over zero points
            return np.zeros(0), np.zeros((2, 0)), np.zeros((2, 0))
        F = self._maps.setdefault(("ham", n), self.f.ham.map(n))
        H, g, h = F(X, self.p)
        return np.array(H).ravel(), np.array(g), np.array(h)   # h: 2 x 2n (Hessians side by side)

    def _find_centre(self, guess: np.ndarray):
        x = guess.copy()
        for _ in range(50):
            _, g, h = self.f.ham(x, self.p)
            g, h = np.array(g).ravel(), np.array(h)
            try:
                dx = np.linalg.solve(h, g)
            except np.linalg.LinAlgError:
                break
            x = x - dx
            if np.linalg.norm(dx) <= 1e-15 * (1 + np.linalg.norm(x)):
                break
        H, g, h = self.f.ham(x, self.p)
        g, h = np.array(g).ravel(), np.array(h)
        if not np.all(np.isfinite(x)) or np.linalg.norm(g) > 1e-10 * (1 + abs(float(H))):
            raise MelnikovError(f"no critical point of H found near {guess.tolist()} (Newton on grad H = 0 "
                                f"ended at {x.tolist()} with |grad H| = {np.linalg.norm(g):.3g}); give a better "
                                "centre= guess")
        det = np.linalg.det(h)
        if not det > 1e-12 * max(1.0, np.abs(h).max()) ** 2:
            kind = "a saddle" if det < 0 else "degenerate"
            raise MelnikovError(f"H has no centre near {guess.tolist()}: the critical point {x.tolist()} is {kind} "
                                f"(det Hessian = {det:.3g}); periodic orbits surround a centre (det > 0). Give "
                                "centre= near a minimum or maximum of H")
        return x, float(H), 1.0 if h[0, 0] > 0 else -1.0

    def _find_end(self, radius: float) -> FamilyEnd:
        """Lowest level (in s_h H) at which a ray from the centre stops climbing: the separatrix."""
        nd, nr = 96, 2000
        ang = np.linspace(0, 2 * np.pi, nd, endpoint=False)
        rs = np.linspace(0, radius, nr + 1)[1:]
        D = np.stack([np.cos(ang), np.sin(ang)])
        X = (self.centre[:, None, None] + D[:, :, None] * rs[None, None, :]).reshape(2, -1)
        Hs = self.s_h * (self._ham(X)[0].reshape(nd, nr) - self.h_centre)
        Hs = np.where(np.isfinite(Hs), Hs, -np.inf)
        drop = np.diff(Hs, axis=1) <= 0
        first = np.where(drop.any(axis=1), drop.argmax(axis=1), nr - 1)
        peaks = Hs[np.arange(nd), first]
        i = int(np.argmin(peaks))
        # along the section ray: how far H keeps climbing (bounds the root search for r(alpha))
        Xe = self.centre[:, None] + self.e[:, None] * rs[None, :]
        He = self.s_h * (self._ham(Xe)[0] - self.h_centre)
        de = np.diff(He) <= 0
        self._ray_limit = float(rs[de.argmax()] if de.any() else rs[-1])
        if not drop[i].any():
            return FamilyEnd(self.h_centre + self.s_h * float(peaks.min()), "radius", None,
                             f"no saddle level found within radius {radius}; the family was followed up to it")
        x = self.centre + D[:, i] * rs[first[i]]
        for _ in range(60):   # polish the saddle
            _, g, h = self.f.ham(x, self.p)
            g, h = np.array(g).ravel(), np.array(h)
            dx = np.linalg.lstsq(h, g, rcond=None)[0]
            x = x - dx
            if np.linalg.norm(dx) < 1e-15 * (1 + np.linalg.norm(x)):
                break
        H, g, h = self.f.ham(x, self.p)
        if np.linalg.norm(np.array(g)) < 1e-9 and np.linalg.det(np.array(h)) < 0:
            return FamilyEnd(float(H), "separatrix", x, f"saddle at {np.round(x, 12).tolist()}, H = {float(H):.12g}")
        return FamilyEnd(self.h_centre + self.s_h * float(peaks[i]), "radius", None,
                         "the level sets stop being closed (ray maximum) but no saddle was found there")

    def _r_of_h(self, h: np.ndarray, lo: float, hi: float) -> np.ndarray:
        """r with H(centre + r e) = h on the section ray (vectorised safeguarded Newton)."""
        target = self.s_h * (np.asarray(h, dtype=float) - self.h_centre)
        a, b = np.full(target.shape, lo), np.full(target.shape, hi)
        r = (a + b) / 2
        for _ in range(200):
            X = self.centre[:, None] + self.e[:, None] * r[None, :]
            H, g, _ = self._ham(X)
            F = self.s_h * (H - self.h_centre) - target
            dF = self.s_h * (self.e @ g)
            a, b = np.where(F < 0, r, a), np.where(F >= 0, r, b)
            rn = r - F / np.where(dF != 0, dF, np.inf)
            rn = np.where((rn > a) & (rn < b), rn, (a + b) / 2)
            if np.all(np.abs(rn - r) <= 4e-16 * np.abs(r)):
                return rn
            r = rn
        return r

    def _set_range(self, alpha_range):
        full = self.family_interval()
        if alpha_range is None:
            if self.end.kind != "separatrix":
                raise MelnikovError(f"{self.end.note}; give alpha_range=(a1, a2) inside {full} "
                                    f"({self.parameter} of closed orbits around the centre)")
            # stop short of the separatrix where T -> infinity: back off until the period error
            # estimate (N vs 2N steps) is below 1e-12 (the resonances are
            # solved to 1e-12 relative in T, issue 6 point 3); at most half-way, so that lo < hi
            d = full[1] - full[0]
            for k in range(10):
                if self.s_h > 0 or self.parameter == "amplitude":
                    lo, hi = full[0] + 1e-4 * d, full[1] - 1e-3 * 2**k * d
                    edge = hi
                else:   # maximum centre, energy: the family runs downwards from h_centre
                    lo, hi = full[0] + 1e-3 * 2**k * d, full[1] - 1e-4 * d
                    edge = lo
                if self._estimates(np.array([edge]))[0] <= 1e-12:
                    return (lo, hi)
            raise MelnikovError(f"with steps={self.f.steps} RK8 steps per orbit the period error estimate "
                                f"|T_N - T_2N|/T stays above 1e-12 (the accuracy the resonances are solved to) from "
                                f"1e-3 to 0.5 of the family's width away from its end ({self.end.note}), down to "
                                f"{self.parameter} = {edge:.6g}: raise steps= (now {self.f.steps}) or give "
                                "alpha_range=(a1, a2)")
        a1, a2 = map(float, alpha_range)
        if not (full[0] < a1 < a2 < full[1]):
            raise MelnikovError(f"alpha_range {alpha_range} is not inside the closed level sets around the centre "
                                f"{np.round(self.centre, 12).tolist()}: {self.parameter} must lie in the open interval "
                                f"{full} ({self.end.note}); H has no centre family there")
        self._check_resolved(np.array([a1, a2]), "alpha_range")
        return (a1, a2)

    def family_interval(self) -> tuple[float, float]:
        """The values of the parameter (energy or amplitude) of the closed orbits around the centre:
        from the centre to the family's end (a separatrix, or the search radius)."""
        if self.parameter == "energy":
            return tuple(sorted((self.h_centre, self.end.alpha)))
        return (0.0, self.r_end)

    def resolved_interval(self) -> tuple[float, float]:
        """The part of :meth:`family_interval` where ``steps`` resolve the orbits: the queries
        (:meth:`period`, :meth:`period_derivative`, :meth:`orbit`, :meth:`autonomous`, :meth:`green`)
        accept alpha there and raise :class:`MelnikovError` outside.

        Near a separatrix dt/dpsi is sharply peaked about the saddle, with a width that shrinks to 0.
        Once an RK8 step is wider than the peak, T_N and T_2N are both wrong by orders of magnitude and
        |T_N - T_2N|/T is no error bound (Duffing well, 800 steps: T(-1e-12) = 123483 against the exact
        30.40, estimate 3). So the estimate is checked at the distances ``_DELTAS`` (10^(-k/4) of the
        family's width, k = 1, 2, ...) from the centre side outwards, and the interval ends at the
        last one before the first where it exceeds ``PERIOD_TOL`` = 1e-8 (Duffing well, 800 steps:
        H <= -7.9e-5 of (-0.25, 0), where T is within 1.3e-9 of the exact period). Raise ``steps``
        to come closer.
        """
        self._verify_to(0.0)
        a_c, a_e = self._centre_end()
        if self._checked == 0:
            raise self._unresolved(np.array([]), "")
        if self._checked == _DELTAS.size:
            return self.family_interval()
        limit = float(a_e + (a_c - a_e) * _DELTAS[self._checked - 1])
        return tuple(sorted((a_c, limit)))

    def _centre_end(self) -> tuple[float, float]:
        """(alpha at the centre, alpha at the family's end)."""
        lo, hi = self.family_interval()
        c = self.h_centre if self.parameter == "energy" else 0.0
        return (lo, hi) if c == lo else (hi, lo)

    def _estimates(self, alpha: np.ndarray) -> np.ndarray:
        """|T_N - T_2N| / T at each alpha; inf where it cannot be computed (outside the open family
        interval, or an orbit that is not finite / not star-shaped)."""
        lo, hi = self.family_interval()
        inside = (alpha > lo) & (alpha < hi)
        est = np.full(alpha.shape, np.inf)
        if inside.any():
            r = self.r_of_alpha(alpha[inside])
            Y, Y2 = self._orbit_ends(r), self._orbit_ends(r, check=True)
            ok = np.isfinite(Y[2]) & np.isfinite(Y2[2]) & (Y[6] > 0) & (Y2[6] > 0)
            est[inside] = np.where(ok, np.abs(Y[2] - Y2[2]) / np.abs(Y2[2]), np.inf)
        return est

    def _verify_to(self, delta: float) -> None:
        """Extend the checked part of ``_DELTAS`` (in chunks, from the centre side) until it reaches
        ``delta`` or a point fails; records the first failure (alpha, estimate) in ``_failed``."""
        with self._check_lock:
            self._verify_to_locked(delta)

    def _verify_to_locked(self, delta: float) -> None:
        a_c, a_e = self._centre_end()
        while self._failed is None and self._checked < _DELTAS.size and \
                (self._checked == 0 or _DELTAS[self._checked - 1] > delta):
            d = _DELTAS[self._checked:self._checked + 8]
            al = a_e + (a_c - a_e) * d
            est = self._estimates(al)
            bad = np.nonzero(~(est <= PERIOD_TOL))[0]
            if bad.size:   # (failure first: a reader that sees the new count also sees why it stops)
                self._failed = (float(al[bad[0]]), float(est[bad[0]]))
                self._checked += int(bad[0])
            else:
                self._checked += d.size

    def _check_resolved(self, alpha: np.ndarray, what: str = "alpha") -> None:
        """MelnikovError unless every alpha (inside the family interval) is at least as far from the
        family's end as a checked point of ``_DELTAS`` with every point before it resolved."""
        if alpha.size == 0:
            return
        a_c, a_e = self._centre_end()
        dist = np.abs(alpha - a_e) / abs(a_e - a_c)
        self._verify_to(float(dist.min()))
        ok = dist >= (_DELTAS[self._checked - 1] if self._checked else np.inf)
        if self._checked < _DELTAS.size and not ok.all():
            raise self._unresolved(alpha[~ok], what)

    def _unresolved(self, alpha: np.ndarray, what: str) -> MelnikovError:
        """The error for alpha beyond the resolved part of the family (after a failed check)."""
        a_c, a_e = self._centre_end()
        fa, fe = self._failed
        if self._checked == 0:
            return MelnikovError(f"steps={self.f.steps} RK8 steps per orbit do not resolve the family: the period error "
                                 f"estimate |T_N - T_2N|/T is {fe:.2g} (> {PERIOD_TOL:g}) already at {self.parameter} = "
                                 f"{fa:.6g}; raise steps=")
        limit = float(a_e + (a_c - a_e) * _DELTAS[self._checked - 1])
        return MelnikovError(f"{what} = {alpha[:3].tolist()} is too close to the end of the family ({self.end.note}) "
                             f"for steps={self.f.steps} RK8 steps per orbit: the period error estimate |T_N - T_2N|/T "
                             f"was checked to be <= {PERIOD_TOL:g} from the centre out to {self.parameter} = "
                             f"{limit:.6g}, and is {fe:.2g} at {fa:.6g}. Near a separatrix dt/dpsi is sharply peaked; "
                             "once a step is wider than the peak, T is wrong by orders of magnitude and the estimate "
                             f"means nothing. Stay inside resolved_interval() = {tuple(sorted((a_c, limit)))}, or "
                             "raise steps=")

    def _alphas(self, alpha) -> np.ndarray:
        """alpha as a 1-D float array (a number or a 1-D sequence)."""
        a = np.atleast_1d(real_array(alpha, "alpha"))
        if a.ndim != 1:
            raise MelnikovError(f"alpha must be a number or a 1-D sequence of numbers, got shape {a.shape}")
        return a

    def r_of_alpha(self, alpha) -> np.ndarray:
        """Where the orbit alpha crosses the section ray (distance from the centre).

        Raises MelnikovError for a non-finite alpha or one outside the open :meth:`family_interval`
        (no closed orbit of the family there: the root search on the ray stopped at its end and the
        "period" of that point was meaningless, e.g. -2.4e8 above the Duffing well's separatrix),
        or for alpha that is not a number or a 1-D sequence.
        """
        alpha = self._alphas(alpha)
        lo, hi = self.family_interval()
        bad = ~((alpha > lo) & (alpha < hi))     # the centre itself and the family's end excluded
        if bad.any():
            raise MelnikovError(f"alpha = {alpha[bad][:3].tolist()} is not the {self.parameter} of a closed orbit of "
                                f"the family around the centre {np.round(self.centre, 12).tolist()}: it must lie in "
                                f"{(lo, hi)} ({self.end.note}); alpha_range = {getattr(self, 'alpha_range', None)}")
        if self.parameter == "amplitude":
            return alpha.copy()
        return self._r_of_h(alpha, 0.0, self.r_end)

    def _resolved_r(self, alpha) -> np.ndarray:
        """:meth:`r_of_alpha` for a query that integrates the orbits: alpha must be resolved."""
        alpha = self._alphas(alpha)
        r = self.r_of_alpha(alpha)
        self._check_resolved(alpha)
        return r

    def alpha_of_r(self, r) -> tuple[np.ndarray, np.ndarray]:
        """alpha(r) and d alpha / dr."""
        r = np.atleast_1d(np.asarray(r, dtype=float))
        if self.parameter == "amplitude":
            return r.copy(), np.ones_like(r)
        H, g, _ = self._ham(self.centre[:, None] + self.e[:, None] * r[None, :])
        return H, self.e @ g

    def _orbit_ends(self, r: np.ndarray, check: bool = False) -> np.ndarray:
        """Final states y(2 pi) (ny x n) of the orbits through centre + r e, in one compiled call (unchecked)."""
        fn = self.f.orbit_check if check else self.f.orbit_end
        n = r.size
        if n == 0:   # CasADi cannot map over zero orbits
            return np.zeros((self.f.ny, 0))
        F = self._maps.setdefault((fn.name(), n), fn.map(n))
        return np.array(F(r[None, :], self.centre, self.e, self.sigma, self.p, self.nu))

    def _orbits(self, r: np.ndarray, check: bool = False) -> np.ndarray:
        """Final states y(2 pi) (ny x n) of the orbits through centre + r e; MelnikovError for a bad orbit."""
        Y = self._orbit_ends(r, check)
        if not np.all(np.isfinite(Y[:9])) or np.any(Y[6] <= 0):
            bad = r[~np.isfinite(Y[2]) | (Y[6] <= 0)]
            raise MelnikovError(f"orbits crossing the section at r = {bad[:3].tolist()} are not star-shaped about "
                                "the centre (the flow angle stops increasing): not closed level sets of one "
                                "family, or too close to the separatrix; narrow alpha_range")
        return Y

    def period(self, alpha) -> np.ndarray:
        """T(alpha) (RK8, ``steps`` steps in the flow angle), shape (len(alpha),).

        alpha must lie in :meth:`resolved_interval` (MelnikovError otherwise: near a separatrix
        the fixed steps do not resolve the orbit and T would be wrong by orders of magnitude).
        """
        return self._orbits(self._resolved_r(alpha))[2]

    def period_derivative(self, alpha) -> np.ndarray:
        """T'(alpha) from the variational equations (dt(2 pi) for dx(0) = e), / (d alpha / dr).

        alpha must lie in :meth:`resolved_interval`.
        """
        r = self._resolved_r(alpha)
        return self._orbits(r)[5] / self.alpha_of_r(r)[1]

    def period_error(self, alpha) -> np.ndarray:
        """|T_N - T_2N| / T: the integration error estimate of :meth:`period`.

        Computed for any alpha in :meth:`family_interval`, but an error estimate only inside
        :meth:`resolved_interval`: beyond it both T_N and T_2N are unresolved and it stays O(1)
        while T is off by orders of magnitude.
        """
        r = self.r_of_alpha(alpha)
        a, b = self._orbits(r)[2], self._orbits(r, check=True)[2]
        return np.abs(a - b) / np.abs(b)

    def orbit(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) along the orbit alpha (one value, in :meth:`resolved_interval`), at the ``steps + 1``
        RK8 nodes of the flow angle."""
        if self._alphas(alpha).size != 1:
            raise MelnikovError(f"orbit() takes one alpha, got {np.size(alpha)} values")
        r = float(self._resolved_r(alpha)[0])
        Y = np.array(self.f.orbit_path(r, self.centre, self.e, self.sigma, self.p, self.nu))
        return Y[2], Y[0:2]

    # -- resonances and Melnikov functions ----------------------------------------------------
    def resonances(self, l_max: int = 20, m_max: int = 20, nu: float | None = None, grid: int = 64, *,
                   pairs=None, verbose: bool = False) -> list[Resonance]:
        """All alpha in ``alpha_range`` with T(alpha) = 2 pi l / (m nu), gcd(l, m) = 1, l <= l_max, m <= m_max.

        T is sampled on a grid; every bracketed root is refined by safeguarded Newton with T' from
        the variational equations, all roots at once (one compiled call per iteration).
        ``pairs``: only these (l, m) (coprime), instead of all up to the bounds. ``verbose=True``
        shows a progress bar over the Newton iterations (tqdm, if installed); silent by default.
        """
        nu = self.nu if nu is None else float(nu)
        if not nu > 0:
            raise ModelError("resonances()", [f"nu = {nu} must be > 0 (the forcing frequency)"])
        r1, r2 = np.sort(self.r_of_alpha(np.array(self.alpha_range)))
        s = (1 - np.cos(np.linspace(0, np.pi, grid))) / 2        # clustered at both ends
        rg = r1 + (r2 - r1) * s
        Tg = self._orbits(rg)[2]
        pairs = [(l, m) for l in range(1, l_max + 1) for m in range(1, m_max + 1) if math.gcd(l, m) == 1] \
            if pairs is None else [(int(l), int(m)) for l, m in pairs if math.gcd(int(l), int(m)) == 1]
        targets, lo, hi, who = [], [], [], []
        for l, m in pairs:
            T = 2 * math.pi * l / (m * nu)
            d = Tg - T
            for i in np.nonzero(np.sign(d[:-1]) * np.sign(d[1:]) <= 0)[0]:
                if d[i] == 0 and i > 0:
                    continue
                targets.append(T); lo.append(rg[i]); hi.append(rg[i + 1]); who.append((l, m))
        if not targets:
            return []
        T_t, a, b = np.array(targets), np.array(lo), np.array(hi)
        sa = np.sign(np.interp(a, rg, Tg) - T_t)
        r = (a + b) / 2
        Y = self._orbits(r)
        for _ in progress(range(60), verbose=verbose, desc=f"resonances ({len(T_t)} roots, Newton)"):
            F, dF = Y[2] - T_t, Y[5]
            todo = np.abs(F) > 1e-14 * T_t      # a few ulps of T; Newton with exact T' gets there in ~4 steps
            if not todo.any():
                break
            left = np.sign(F) == sa
            a, b = np.where(left, r, a), np.where(left, b, r)
            rn = r - F / np.where(dF != 0, dF, np.inf)
            rn = np.where((rn > np.minimum(a, b)) & (rn < np.maximum(a, b)), rn, (a + b) / 2)
            todo &= np.abs(rn - r) > 4e-16 * np.abs(r)   # r stuck at round-off: T is resolved no better there
            if not todo.any():
                break
            idx = np.nonzero(todo)[0]
            r = np.where(todo, rn, r)
            Y[:, idx] = self._orbits(r[idx])
        alpha, dadr = self.alpha_of_r(r)
        out = [Resonance(l, m, float(al), float(ri), float(T), float(dT / da), float(abs(T - Tt) / Tt))
               for (l, m), al, ri, T, dT, da, Tt in zip(who, alpha, r, Y[2], Y[5], dadr, T_t)]
        return sorted(out, key=lambda z: (z.alpha, z.l, z.m))

    def resonance(self, l: int, m: int) -> Resonance:
        """The resonance l/m (the one of lowest alpha if T is not monotone)."""
        if math.gcd(l, m) != 1 or l < 1 or m < 1:
            raise ValueError(f"l = {l}, m = {m} must be positive and coprime")
        found = [z for z in self.resonances(l, m) if (z.l, z.m) == (l, m)]
        if not found:
            T = 2 * math.pi * l / (m * self.nu)
            raise MelnikovError(f"no orbit with T = 2 pi l/(m nu) = {T:.6g} in alpha_range {self.alpha_range}")
        return found[0]

    def subharmonic(self, resonance: Resonance | tuple[int, int], tol: float = 1e-10) -> SubharmonicMelnikov:
        """M^{m/l}(tau) at a resonance: Fourier coefficients, constancy, simple zeros."""
        if self._autonomous:
            raise MelnikovError("g does not depend on theta: use autonomous() for M(alpha)")
        z = resonance if isinstance(resonance, Resonance) else self.resonance(*resonance)
        y = self._orbits(np.array([z.r]))[:, 0]
        m = z.m
        coeffs = {}
        for k, j in enumerate(self.f.orders):
            c = complex(y[9 + 2 * k], y[10 + 2 * k])
            if j == 0 or j % m == 0:
                coeffs[j] = m * c
        coeffs[0] = complex(coeffs.get(0, 0).real, 0.0)
        scale = m * float(y[7])
        nz = {j: c for j, c in coeffs.items() if j > 0 and abs(c) > tol * scale}
        is_const = not nz
        is_zero = is_const and abs(coeffs[0]) <= tol * scale
        zeros, slopes = self._trig_zeros(coeffs, nz) if not is_const else (np.array([]), np.array([]))
        sub = SubharmonicMelnikov(z, self.nu, coeffs, scale, is_const, is_zero, zeros, slopes, np.array([]))
        amp = sum(j * abs(c) for j, c in nz.items())
        sub.simple = np.abs(slopes) > 1e-6 * amp if len(slopes) else np.array([], dtype=bool)
        return sub

    @staticmethod
    def _trig_zeros(coeffs, nz):
        K = max(nz)
        c = [coeffs.get(j, 0) for j in range(K + 1)]
        full = [np.conj(c[j]) for j in range(K, 0, -1)] + c      # c_{-K} .. c_K
        roots = np.roots(full[::-1])                             # highest power (c_K) first
        taus = np.sort(np.mod(np.angle(roots[np.abs(np.abs(roots) - 1) < 1e-6]), 2 * np.pi))
        sub = SubharmonicMelnikov(None, 0.0, coeffs, 1.0, False, False, np.array([]), np.array([]), np.array([]))
        for _ in range(4):   # polish on the real function
            d = sub.derivative(taus)
            taus = taus - sub(taus) / np.where(d != 0, d, np.inf)
        taus = np.sort(np.mod(taus, 2 * np.pi))
        if taus.size > 1:
            keep = np.concatenate([[True], np.diff(taus) > 1e-9])
            taus = taus[keep]
        return taus, sub.derivative(taus)

    def autonomous(self, alpha) -> np.ndarray:
        """M(alpha) = int_0^T grad H . g dt (g autonomous)."""
        if not self._autonomous:
            raise MelnikovError("g depends on theta: use subharmonic() for M^{m/l}(tau)")
        return self._orbits(self._resolved_r(alpha))[9]

    def green(self, alpha) -> tuple[np.ndarray, np.ndarray]:
        """(M(alpha), -sigma * double integral of div g over the region enclosed by the orbit).

        Green's theorem: int grad H . g dt = oint g2 dx1 - g1 dx2 = -sigma iint div g (sigma = +1
        counter-clockwise). The area integral is computed independently (Gauss–Legendre along
        rays from the centre), so agreement checks both. For periodic g it uses the mode j = 0.
        """
        Y = self._orbits(self._resolved_r(alpha))
        return Y[9], -self.sigma * Y[8]

    def divergence_test(self, samples: int = 64) -> tuple[int | None, str]:
        """Sign of div g (mode 0): symbolic if sympy decides it, else sampled over the family's region.

        Returns (sign or None, how). sign = -1/+1 means one-signed: then M(alpha) != 0 for every
        orbit (Green), so the verdict extends to every periodic orbit of the family.
        """
        s = self.model.divergence_sign() if self._autonomous else None
        if s is not None:
            return s, f"symbolic: div g = {sp.simplify(self.model.divergence())} (sympy decides its sign: {s:+d})"
        t, X = self.orbit(self.alpha_range[1])
        fr = np.linspace(0, 1, samples + 1)[1:]
        pts = (self.centre[:, None, None] + (X - self.centre[:, None])[:, :, None] * fr[None, None, :]).reshape(2, -1)
        F = self._maps.setdefault(("divg", pts.shape[1]), self.f.divg.map(pts.shape[1]))
        d = np.array(F(pts, self.p)).ravel()
        lo, hi = float(d.min()), float(d.max())
        sign = -1 if hi < 0 else (1 if lo > 0 else (0 if lo == hi == 0 else None))
        return sign, (f"sampled (not proved) at {d.size} points of the region enclosed by the outermost orbit: "
                      f"div g in [{lo:.6g}, {hi:.6g}]")

    # -- the dynamics check -------------------------------------------------------------------
    def shoot(self, sub: SubharmonicMelnikov, tau: float, eps: float, tol: float = 1e-11,
              max_iter: int = 30) -> PeriodicOrbit:
        """Find the 2 pi l / nu-periodic orbit of x' = J grad H + eps g(x, nu t) near a zero tau of M^{m/l}.

        Newton on Phi(x0) - x0 = 0 (Phi the compiled RK8 flow over 2 pi l / nu, its Jacobian by
        CasADi AD), started at the prediction x^alpha(-tau/nu).
        """
        z = sub.resonance
        L = 2 * math.pi * z.l / self.nu
        xs = self.centre + z.r * self.e
        t_back = (-tau / self.nu) % z.period
        guess = np.array(self.f.flow(xs, t_back, 0.0, self.p, self.nu)[0]).ravel()
        x = guess.copy()
        res = np.inf
        for it in range(1, max_iter + 1):
            xL, J = self.f.flow(x, L, eps, self.p, self.nu)
            G = np.array(xL).ravel() - x
            res = float(np.linalg.norm(G))
            if res <= tol * (1 + np.linalg.norm(x)):
                break
            x = x - np.linalg.solve(np.array(J) - np.eye(2), G)
        else:
            raise MelnikovError(f"shooting for the {z.l}/{z.m} orbit at eps = {eps} did not converge "
                                f"(|Phi(x0) - x0| = {res:.3g} after {max_iter} Newton steps); try a smaller eps")
        ts = np.linspace(0, L, 65)
        n = ts.size
        F = self._maps.setdefault(("flow", n), self.f.flow.map(n))
        Xe = np.array(F(x, ts[None, :], eps, self.p, self.nu)[0])
        X0 = np.array(F(guess, ts[None, :], 0.0, self.p, self.nu)[0])
        dist = float(np.max(np.linalg.norm(Xe - X0, axis=0)))
        _, g, _ = self.f.ham(guess, self.p)
        g = np.array(g).ravel()
        fvec = np.array([g[1], -g[0]])
        ds = float((x - guess) @ fvec / (fvec @ fvec))            # x0 ~ x^alpha(-tau/nu + ds)
        return PeriodicOrbit(eps, x, guess, float(tau), dist, -self.nu * ds, res, it)

    # -- hypotheses and verdict ---------------------------------------------------------------
    def hypotheses(self, samples: int = 16) -> dict[str, Check]:
        """(M1)-(M3) on ``alpha_range``, each with how it was decided."""
        a1, a2 = self.alpha_range
        al = np.linspace(a1, a2, samples)
        r = self.r_of_alpha(al)
        Y = self._orbits(r)
        X0 = self.centre[:, None] + self.e[:, None] * r[None, :]
        close = float(np.max(np.linalg.norm(Y[0:2] - X0, axis=0) / r))
        H1 = self._ham(Y[0:2])[0]
        drift = float(np.max(np.abs(H1 - self._ham(X0)[0])) / max(abs(self.end.alpha - self.h_centre), 1e-300))
        err = float(np.max(self.period_error(al[[0, -1]])))
        m1 = Check(bool(close < 1e-8 and np.all(Y[6] > 0)),
                   f"centre {np.round(self.centre, 12).tolist()} (definite Hessian); {samples} orbits over "
                   f"{self.parameter} in [{a1:.6g}, {a2:.6g}] integrated (RK8, {self.f.steps} steps) close on the "
                   f"section to {close:.1e} (relative), energy drift {drift:.1e}, period error estimate {err:.1e}; "
                   f"family end: {self.end.note}")
        na = self.model.non_analytic()
        m2 = Check(not na, "H and g are built from analytic functions only (symbolic scan)" if not na
                   else "non-analytic pieces: " + "; ".join(na))
        T, dT = Y[2], Y[5] / self.alpha_of_r(r)[1]
        rel = np.abs(dT) * abs(a2 - a1) / T
        i = int(np.argmax(rel))
        m3 = Check(bool(rel.max() > 1e-8),
                   f"T'(alpha) from the variational equations at {samples} orbits: max |T'| (a2 - a1)/T = "
                   f"{rel.max():.3g} at alpha = {al[i]:.6g}" + ("" if rel.max() > 1e-8 else
                   " -- T is constant to round-off: an isochronous centre"))
        self._alpha_star = float(al[i])
        return {"M1": m1, "M2": m2, "M3": m3}

    # -- the separatrix: homoclinic Melnikov function -------------------------------------------
    def homoclinic(self, direction=None, rho: float = 1e-6, tol: float = 1e-10) -> HomoclinicMelnikov:
        """The homoclinic (or heteroclinic) Melnikov function along the separatrix ending the family.

        The separatrix is the level H = h_s of the saddle found at the family's end; q0(0) is its
        point on the ray centre + r d (d = ``direction``, default the section direction). Each half
        (t > 0 and t < 0) is integrated in time from q0(0) by the compiled RK8 (projected onto
        H = h_s after every step) until |q0 - saddle| < ``rho``; the rest of the integral is the
        linearised tail rho (Hess(p) v . g_j(p)) e^{i j nu t1} / (|mu| -+ i j nu), error O(rho^2).

        Raises
        ------
        MelnikovError
            If the family does not end at a saddle (no separatrix), or the ray meets the saddle itself.
        """
        if self.end.kind != "separatrix":
            raise MelnikovError(f"the family of periodic orbits does not end at a saddle ({self.end.note}): there is "
                                "no homoclinic or heteroclinic orbit to compute. The homoclinic Melnikov function "
                                "needs H with a saddle whose level bounds the family (e.g. the Duffing well or the "
                                "pendulum); check centre= and radius=")
        d = self.e if direction is None else np.asarray(direction, dtype=float)
        if d.shape != (2,) or not np.linalg.norm(d) > 0:
            raise MelnikovError(f"direction must be a non-zero 2-vector, got {direction!r}")
        d = d / np.linalg.norm(d)
        hs = float(self.f.ham(self.end.saddle, self.p)[0])
        x0 = self._level_on_ray(d, hs)
        gx = np.array(self.f.ham(x0, self.p)[1]).ravel()
        if np.linalg.norm(gx) < 1e-6:
            raise MelnikovError(f"the ray from the centre in direction {d.tolist()} meets the separatrix at the saddle "
                                f"{np.round(x0, 10).tolist()}; give direction= pointing between saddles (e.g. (0, 1) "
                                "for the pendulum)")
        orders = self.f.orders
        halves, tails, ends = [], 0.0, []
        for sign in (-1.0, 1.0):
            Z, p_end, tail = self._separatrix_half(x0, hs, sign, rho)
            halves.append(Z)
            ends.append(p_end)
            tails = max(tails, float(np.max(np.abs(tail))))
            Z[3:, -1] += tail
        # c_j = int_{-inf}^{inf}: forward half Q(+inf) minus backward half Q(-inf) = -int_{-inf}^0
        Qf, Qb = halves[1][3:, -1], halves[0][3:, -1]
        coeffs = {j: complex(Qf[2 * k] - Qb[2 * k], Qf[2 * k + 1] - Qb[2 * k + 1]) for k, j in enumerate(orders)}
        coeffs[0] = complex(coeffs.get(0, 0).real, 0.0)
        # scale for "constant": int |grad H| sum_j |g_j| dt along the orbit (trapezoid on the path)
        tt = np.concatenate([halves[0][2, ::-1], halves[1][2, 1:]])
        xx = np.concatenate([halves[0][0:2, ::-1], halves[1][0:2, 1:]], axis=1)
        _, gH, _ = self._ham(xx)
        G = self._gmodes(xx)
        amp = np.linalg.norm(gH, axis=0) * np.sum(np.linalg.norm(G, axis=0), axis=1)
        scale = float(np.sum((amp[1:] + amp[:-1]) * np.diff(tt)) / 2)
        nz = {j: c for j, c in coeffs.items() if j > 0 and abs(c) > tol * scale}
        zeros, slopes = self._trig_zeros(coeffs, nz) if nz else (np.array([]), np.array([]))
        ampl = sum(j * abs(c) for j, c in nz.items())
        simple = np.abs(slopes) > 1e-6 * ampl if len(slopes) else np.array([], dtype=bool)
        same = np.linalg.norm(ends[0] - ends[1]) < 1e-6 * (1 + np.linalg.norm(ends[0]))
        return HomoclinicMelnikov("homoclinic" if same else "heteroclinic", (ends[0], ends[1]), x0, hs, self.nu,
                                  coeffs, scale, not nz, zeros, slopes, simple, tt, xx, tails, self.f.exact_modes)

    def _gmodes(self, X: np.ndarray) -> np.ndarray:
        """Re/Im g_j at the columns of X: shape (2, n, 2K)."""
        n = X.shape[1]
        F = self._maps.setdefault(("gmodes", n), self.f.gmodes.map(n))
        G = np.array(F(X, self.p))                     # 2 x (2K n), blocks per point
        return G.reshape(2, n, -1)

    def _level_on_ray(self, d: np.ndarray, hs: float) -> np.ndarray:
        """The first point of the ray centre + r d where s_h (H - h_c) reaches s_h (h_s - h_c)."""
        target = self.s_h * (hs - self.h_centre)
        rs = np.linspace(0, 2 * self.r_end + 1.0, 4001)[1:]
        X = self.centre[:, None] + d[:, None] * rs[None, :]
        Hs = self.s_h * (self._ham(X)[0] - self.h_centre) - target
        idx = np.nonzero(Hs >= 0)[0]
        if not idx.size:
            raise MelnikovError(f"the ray from the centre in direction {d.tolist()} does not cross the separatrix "
                                f"level H = {hs:.12g} (its maximum there is {Hs.max() + target:.3g} above the centre"
                                f"{', it touches the level at the saddle' if Hs.max() > -1e-4 * max(1, abs(target)) else ''}); "
                                "give direction= pointing at a regular point of the separatrix (e.g. (0, 1) for the pendulum)")
        a, b = (rs[idx[0] - 1] if idx[0] > 0 else 0.0), rs[idx[0]]
        for _ in range(200):   # bisection: robust at a saddle, where the derivative vanishes
            m = (a + b) / 2
            Fm = self.s_h * (float(self.f.ham(self.centre + m * d, self.p)[0]) - self.h_centre) - target
            a, b = (m, b) if Fm < 0 else (a, m)
            if b - a <= 4e-16 * b:
                break
        return self.centre + (a + b) / 2 * d

    def _separatrix_half(self, x0: np.ndarray, hs: float, sign: float, rho: float):
        """Integrate q0 from x0 forwards (sign = +1) or backwards in time until |q0 - saddle| < rho.

        Returns the path Z (cut there), the saddle approached and the linearised tail of the Q_j."""
        from ._compile import H_STEPS
        # time scale: the saddle's eigenvalue; integrate long enough to get within rho
        sad = self.end.saddle
        _, _, Hh = self.f.ham(sad, self.p)
        Jf = np.array([[0, 1], [-1, 0]]) @ np.array(Hh)
        lam = float(np.max(np.abs(np.linalg.eigvals(Jf).real)))
        L = sign * (np.log(max(np.linalg.norm(x0 - sad), 1.0) / rho) + 12.0) / lam
        Z = np.array(self.f.hpath(x0, L, hs, self.p, self.nu))
        # the saddle approached: Newton on grad H = 0 from the closest point
        p_end = Z[0:2, -1].copy()
        for _ in range(30):
            _, g, h = self.f.ham(p_end, self.p)
            dx = np.linalg.solve(np.array(h), np.array(g).ravel())
            p_end = p_end - dx
            if np.linalg.norm(dx) < 1e-15:
                break
        dist = np.linalg.norm(Z[0:2] - p_end[:, None], axis=0)
        inside = np.nonzero(dist < rho)[0]
        if not inside.size:
            raise MelnikovError(f"the separatrix half (sign {sign:+.0f}) did not come within {rho:g} of a saddle in "
                                f"time {abs(L):.3g} (closest {dist.min():.3g}); H_STEPS = {H_STEPS}")
        k = int(inside[0])
        Z = Z[:, :k + 1]
        # linearised tail: q0 - p ~ (x1 - p) e^{mu (t - t1)}, mu = the eigenvalue of Df(p) it decays along
        _, _, Hp = self.f.ham(p_end, self.p)
        Hp = np.array(Hp)
        Jp = np.array([[0, 1], [-1, 0]]) @ Hp
        w, V = np.linalg.eig(Jp)
        mu = float(np.real(w[np.argmin(w.real)] if sign > 0 else w[np.argmax(w.real)]))
        x1, t1 = Z[0:2, -1], float(Z[2, -1])
        G = self._gmodes(p_end[:, None])[:, 0, :]      # (2, 2K)
        hv = Hp @ (x1 - p_end)
        tail = np.zeros(Z.shape[0] - 3)
        for kk, j in enumerate(self.f.orders):
            gj = G[:, 2 * kk] + 1j * G[:, 2 * kk + 1]
            val = (hv @ gj) * np.exp(1j * j * self.nu * t1) / (-(mu + 1j * j * self.nu))
            # forward: int_{t1}^{inf}; backward: Q accumulates int_0^{t} = -int_{t}^{0}, so subtract int_{-inf}^{t1}
            tail[2 * kk], tail[2 * kk + 1] = val.real, val.imag
        return Z, p_end, tail  # backward: Q(t1) = -int_{t1}^0, and -int_{-inf}^{t1} = +tail as computed

    def manifold_splitting(self, hm: HomoclinicMelnikov, tau, eps: float, delta: float = 1e-7,
                           max_iter: int = 40) -> ManifoldSplitting:
        """Stable and unstable manifolds of the perturbed saddle cycle by the compiled flow, their signed distance.

        The saddle's fixed point x* of the time-2 pi/nu map P (Newton on P(x) = x from the saddle),
        the eigenvectors of DP(x*); the unstable manifold is P^k(x* + a w_u), the stable one
        P^{-k}(x* + a w_s), each with a in one fundamental domain [delta, delta mu) chosen so that
        the point lies on the normal line through q0(s), s = -tau/nu (a found by bisection on the
        tangential coordinate). The distance is (x_u - x_s) . grad H/|grad H|; to first order it is
        eps M(tau)/|grad H(q0(s))| (Guckenheimer & Holmes 4.5).
        """
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        P = 2 * math.pi / self.nu
        if hm.kind != "homoclinic":
            raise MelnikovError("manifold_splitting handles homoclinic loops (one saddle); for a heteroclinic orbit "
                                "the two saddles' cycles would be needed")
        x = hm.saddles[0].copy()
        for it in range(max_iter):
            xL, J = self.f.flow(x, P, eps, self.p, self.nu)
            G = np.array(xL).ravel() - x
            if np.linalg.norm(G) < 1e-14:
                break
            x = x - np.linalg.solve(np.array(J) - np.eye(2), G)
        _, J = self.f.flow(x, P, eps, self.p, self.nu)
        w, V = np.linalg.eig(np.array(J))
        w, V = w.real, V.real
        iu, is_ = int(np.argmax(np.abs(w))), int(np.argmin(np.abs(w)))
        out = []
        for tk in tau:
            s = -tk / self.nu
            q = np.array(self.f.flow(hm.x0, s, 0.0, self.p, self.nu)[0]).ravel() if s != 0 else hm.x0.copy()
            g = np.array(self.f.ham(q, self.p)[1]).ravel()
            n = g / np.linalg.norm(g)
            tvec = np.array([n[1], -n[0]])
            pts = []
            for idx, back in ((iu, False), (is_, True)):
                v = V[:, idx] * np.sign(V[:, idx] @ (q - x))      # the branch towards q
                mult = abs(w[idx]) if not back else 1 / abs(w[idx])
                pts.append(self._manifold_point(x, v, mult, delta, P * (-1 if back else 1), eps, q, tvec))
            out.append(((pts[0] - pts[1]) @ n, float(eps * hm(np.array([tk]))[0] / np.linalg.norm(g))))
        dist = np.array([o[0] for o in out])
        pred = np.array([o[1] for o in out])
        return ManifoldSplitting(eps, tau, dist, pred, x)

    def _manifold_point(self, xs, v, mult, delta, step, eps, q, tvec):
        """The point of the manifold branch x* + a v (a in [delta, delta mult], one fundamental domain),
        carried k periods by the compiled flow (one call of length k * step), on the normal line through q."""
        from scipy.optimize import brentq

        def image(a, k):
            return np.array(self.f.flow(xs + a * v, k * step, eps, self.p, self.nu)[0]).ravel()

        def tang(la, k):
            return float((image(np.exp(la), k) - q) @ tvec)

        k0 = max(1, int(np.ceil(np.log(np.linalg.norm(q - xs) / delta) / np.log(mult))))
        lo, hi = np.log(delta), np.log(delta * mult)
        grid = np.linspace(lo, hi, 7)
        for k in sorted({max(1, k0 + dk) for dk in (0, -1, 1, -2, 2, 3)}, key=lambda kk: abs(kk - k0)):
            vals = np.array([tang(la, k) for la in grid])
            ch = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
            for c in ch:
                y = image(np.exp(brentq(tang, grid[c], grid[c + 1], args=(k,), xtol=1e-14, rtol=1e-14)), k)
                if np.linalg.norm(y - q) < 0.1 * np.linalg.norm(q - xs):   # the crossing near q, not a far one
                    return y
        raise MelnikovError("could not locate the manifold's crossing of the normal line at q0(-tau/nu); try a "
                            "smaller eps or delta")

    def homoclinic_verdict(self, hm: HomoclinicMelnikov | None = None) -> Verdict:
        """Yagasaki (arXiv:2205.04803): not real-meromorphically integrable near the homo/heteroclinic orbit
        if M(tau) is not constant; needs g with a finite Fourier series in theta (and H, g analytic)."""
        hm = hm or self.homoclinic()
        na = self.model.non_analytic()
        hyp = {"H1": Check(True, f"{hm.kind} orbit to the hyperbolic saddle(s) "
                                 f"{[np.round(p, 10).tolist() for p in hm.saddles]} at H = {hm.h_s:.12g}, computed "
                                 f"from q0(0) = {np.round(hm.x0, 12).tolist()} (both halves to |q0 - saddle| < 1e-6, "
                                 f"linearised tails {hm.tail:.1e})"),
               "H2": Check(not na, "H and g analytic (symbolic scan)" if not na else "; ".join(na)),
               "H3": Check(hm.exact_modes, "g is a trigonometric polynomial in theta (finite Fourier series, exact "
                                           f"modes {list(self.f.orders)})" if hm.exact_modes else
                           "g is not a trigonometric polynomial in theta (modes computed numerically): the theorem "
                           "assumes a finite Fourier series")}
        amp = max((abs(c) for j, c in hm.coefficients.items() if j > 0), default=0.0)
        ev = (f"M(tau) = c0 + 2 Re sum c_j e^(i j tau): c0 = {hm.coefficients[0].real:.10g}, max_j>=1 |c_j| = {amp:.6g} "
              f"(scale {hm.scale:.3g})",
              f"{int(hm.simple.sum())} simple zeros in [0, 2 pi): {np.round(hm.zeros, 10).tolist()}" +
              (" -- transverse homoclinic points: Smale-Birkhoff horseshoes (chaos) for small eps != 0"
               if hm.simple.any() else ""))
        if not (hyp["H2"].ok and hyp["H3"].ok):
            failed = [k for k in ("H2", "H3") if not hyp[k].ok]
            return Verdict("inconclusive" if hyp["H2"].ok else "does not apply",
                           "Yagasaki's theorem (arXiv:2205.04803) does not apply as stated: " +
                           "; ".join(f"({k}) fails" for k in failed) + ".", hyp, ev)
        if hm.is_constant:
            return Verdict("does not apply", f"Yagasaki's theorem does not apply: M(tau) is constant "
                           f"(= {hm.coefficients[0].real:.6g}).", hyp, ev)
        return Verdict("not integrable", f"Not real-meromorphically integrable (Bogoyavlenskij sense, first integrals "
                       f"and commuting fields meromorphic in eps too) near the {hm.kind} orbit: M(tau) is not constant "
                       "(Yagasaki, arXiv:2205.04803).", hyp, ev)

    def first_integral_test(self, samples: int = 16, tol: float = 1e-10) -> FirstIntegralObstruction:
        """Motonaga & Yagasaki (arXiv:2108.08026): no first integral analytic in eps tending to a function of H.

        Their result: such a first integral does not exist near the unperturbed periodic orbits if
        the subharmonic Melnikov functions are not identically zero there (on connected open
        sets). Checked on the whole ``alpha_range``:

        - (F1) (M1)-(M3) hold (a verified analytic family with T' != 0);
        - (F2) T' has one sign at ``samples`` orbits (T strictly monotone), so the resonances
          T = 2 pi l/(m nu) are dense in the range: every orbit is a limit of resonant ones
          (g autonomous: not needed, M(alpha) is defined on every orbit);
        - (F3) the mean c_0 = m int_0^T grad H . g_0 dt of every M^{m/l} (g_0 the theta-mean of g)
          is non-zero on the range: proved by Green (c_0 = -sigma m iint div g_0, div g_0 of
          one sign decided by sympy), else sampled at ``samples`` orbits (then "sampled").

        Then M^{m/l} is not identically zero on a dense set of resonances in an open set of orbits.
        With c_0 = 0 (e.g. no damping) only finitely many progressions of resonances have
        non-zero M^{m/l}; they are not dense and the result does not apply.
        """
        hyp = self.hypotheses(samples)
        a1, a2 = self.alpha_range
        checks = {"F1": Check(all(c.ok for c in hyp.values()), "(M1)-(M3): " + "; ".join(
            f"({k}) {'holds' if c.ok else 'FAILS'}" for k, c in hyp.items()))}
        al = np.linspace(a1, a2, samples)
        r = self.r_of_alpha(al)
        Y = self._orbits(r)
        if self._autonomous:
            checks["F2"] = Check(True, "not needed: g is autonomous, M(alpha) is defined on every orbit")
        else:
            dT = Y[5] / self.alpha_of_r(r)[1]
            one = bool(np.all(dT > 0) or np.all(dT < 0))
            checks["F2"] = Check(one, f"T'(alpha) at {samples} orbits in [{a1:.6g}, {a2:.6g}] lies in "
                                      f"[{dT.min():.3g}, {dT.max():.3g}]" + (": T is strictly monotone, the resonances "
                                      "2 pi l/(m nu) are dense" if one else ": T' changes sign (or vanishes)"))
        k0 = 9 + 2 * self.f.orders.index(0) if 0 in self.f.orders else None
        Q0 = Y[k0] if k0 is not None else np.zeros(samples)
        scale = np.abs(Y[7])
        sign, how = self._mean_divergence_sign()
        nonzero = bool(np.all(np.abs(Q0) > tol * scale)) and (np.all(Q0 > 0) or np.all(Q0 < 0))
        if sign in (-1, 1):
            checks["F3"] = Check(True, f"proved: c_0/m = int grad H . g_0 dt = -sigma iint div g_0 != 0 with {how}; "
                                       f"at {samples} orbits c_0/m in [{Q0.min():.6g}, {Q0.max():.6g}]")
        else:
            checks["F3"] = Check(nonzero, f"sampled (not proved): c_0/m = int grad H . g_0 dt at {samples} orbits in "
                                          f"[{Q0.min():.6g}, {Q0.max():.6g}] (scale {scale.max():.3g}); {how}")
        if all(c.ok for c in checks.values()):
            proved = "" if sign in (-1, 1) else " (the sign of c_0 was sampled, not proved)"
            what = "M(alpha)" if self._autonomous else "the mean c_0 = m int grad H . g_0 dt of every M^(m/l)(tau)"
            return FirstIntegralObstruction(
                "no such first integral",
                f"No first integral of the perturbed system that depends analytically on eps and tends to a function "
                f"of H as eps -> 0 exists near the periodic orbits with {self.parameter} in ({a1:.6g}, {a2:.6g}): "
                f"{what} is non-zero there{'' if self._autonomous else ' on the dense set of resonances'}{proved}.",
                checks, (a1, a2))
        failed = ", ".join(f"({k})" for k, c in checks.items() if not c.ok)
        return FirstIntegralObstruction("does not apply", f"The first-integral result does not apply on "
                                        f"({a1:.6g}, {a2:.6g}): {failed} fails.", checks, None)

    def _mean_divergence_sign(self) -> tuple[int | None, str]:
        """Sign of div g_0 (g_0 the theta-mean of g) decided by sympy, or (None, why not)."""
        fm = self.model.fourier_modes()
        if not fm.exact or 0 not in fm.real:
            return None, "g_0 was expanded numerically, its divergence sign is not decided symbolically"
        g0 = fm.real[0]
        x1, x2 = self.model.x
        d = sp.simplify(sp.diff(g0[0], x1) + sp.diff(g0[1], x2)).subs(self.params)  # at the values used
        s = 0 if d == 0 else (-1 if d.is_negative else (1 if d.is_positive else None))
        if s in (-1, 1):
            return s, f"div g_0 = {d} ({'negative' if s < 0 else 'positive'} under the symbols' assumptions)"
        return None, f"sympy cannot decide the sign of div g_0 = {d}"

    def verdict(self, l_max: int = 20, m_max: int = 20, tol: float = 1e-10, accumulation_m: int = 12,
                verbose: bool = False) -> Verdict:
        """The Bogoyavlenskij verdict (see :meth:`bogoyavlenskij_verdict`) with the separate
        first-integral statement of Motonaga & Yagasaki attached (:meth:`first_integral_test`).
        ``verbose=True`` shows progress of the resonance scan (tqdm, if installed)."""
        v = self.bogoyavlenskij_verdict(l_max, m_max, tol, accumulation_m, verbose=verbose)
        return Verdict(v.status, v.statement, v.hypotheses, v.evidence, self.first_integral_test(tol=tol))

    def tail_coefficient(self, resonance: Resonance | tuple[int, int], k: int = 1) -> tuple[complex, float]:
        """The coefficient c_{km} of M^{m/l}(tau) for g = b(x, theta) + a(x) phi(theta), k m above the degree of b.

        c_{km} = k m phi_{km} P_{kl}, computed as the product of the Fourier coefficient phi_{km} of
        phi (40-digit trapezoid rule) and the Fourier coefficient P_{kl} of grad H . a along the
        orbit (trapezoid rule on the compiled orbit), so it is resolved far below the round-off of
        the direct expansion used by :meth:`subharmonic`. Returns (c_{km}, error estimate).
        """
        z = resonance if isinstance(resonance, Resonance) else self.resonance(*resonance)
        return tail_coefficient(self, z, k)

    def bogoyavlenskij_verdict(self, l_max: int = 20, m_max: int = 20, tol: float = 1e-10,
                               accumulation_m: int = 12, verbose: bool = False) -> Verdict:
        """Apply the theorem of DESIGN.md 1.4 and say what was verified and how.

        Periodic g: the theorem needs an alpha* in the family that is an accumulation point of
        resonances on which M^{m/l} is not constant (DESIGN.md 1.4: "not constant in tau on the
        resonances near alpha*"). One resonance with non-constant M^{m/l} is not enough: every
        resonant alpha with T' != 0 is an accumulation point of the whole resonance set, but the
        resonances accumulating there have large m. When g is a trigonometric polynomial of degree
        K in theta, M^{m/l} is constant for every m that divides no mode j (all m > K), so the
        resonances with non-constant M^{m/l} have T = 2 pi l/(m nu) on finitely many arithmetic
        progressions and accumulate only where T -> infinity (the separatrix, outside the family):
        the verdict is "does not apply". When g has infinitely many theta-modes (decided
        symbolically) and separates as b(x, theta) + a(x) phi(theta) (b a trigonometric polynomial),
        the coefficient c_m = m phi_m P_l of M^{m/l} is computed as a product of two separately
        resolved Fourier coefficients at the resonances l/m nearest alpha* for m up to
        ``accumulation_m`` (see ``solvers._melnikov_tail``): "not integrable" when they are certified
        non-zero for at least 3 consecutive m (the extrapolation to m -> infinity is said to be one),
        "does not apply" when grad H . a = 0, else "inconclusive" with the reason. Autonomous g: M(alpha*) != 0 at an
        alpha* with T'(alpha*) != 0 (M is analytic, so it is then non-zero near alpha*).
        """
        hyp = self.hypotheses()
        ev: list[str] = []
        failed = [k for k, c in hyp.items() if not c.ok]
        if failed:
            why = {"M1": "there is no verified family of periodic orbits", "M2": "H or g is not analytic",
                   "M3": "T'(alpha) = 0 on the family (an isochronous centre)"}
            return Verdict("does not apply", "The theorem does not apply, because " +
                           "; ".join(f"({k}) fails: {why[k]}" for k in failed) + ".", hyp, tuple(ev))
        if self._autonomous:
            al = np.linspace(*self.alpha_range, 16)
            M = self.autonomous(al)
            scale = np.abs(self._orbits(self.r_of_alpha(al))[7])
            ev.append(f"M(alpha) at 16 orbits: range [{M.min():.6g}, {M.max():.6g}] (scale {scale.max():.3g})")
            if np.all(np.abs(M) <= tol * scale):
                return Verdict("does not apply", "The theorem does not apply, because M(alpha) = 0 on the "
                               f"whole family (|M| <= {tol:g} x scale at 16 orbits; e.g. g = J grad G).", hyp, tuple(ev))
            a_star = float(al[np.argmax(np.abs(M) * (np.abs(self.period_derivative(al)) > 0))])
            s, how = self.divergence_test()
            ev.append(f"divergence test: {how}")
            where = f"near x^alpha* (alpha* = {a_star:.6g})"
            if s in (-1, 1):
                where = "near every periodic orbit of the family where T' != 0 (div g has one sign, so by Green " \
                        f"M(alpha) != 0 for all alpha; the sign was {'proved' if how.startswith('symbolic') else 'sampled'})"
            return Verdict("not integrable", f"Not Bogoyavlenskij-integrable {where}, because (M1)-(M3) hold and "
                           f"M(alpha*) = {float(self.autonomous(a_star)[0]):.6g} != 0.", hyp, tuple(ev))
        res = self.resonances(l_max, m_max, verbose=verbose)
        ev.append(f"{len(res)} resonances with l <= {l_max}, m <= {m_max} in alpha_range")
        worst = max((z.residual for z in res), default=0.0)
        ev.append(f"resonances solved to |T - 2 pi l/(m nu)|/T <= {worst:.1e}")
        nonconst, zero = [], 0
        for z in progress(res, verbose=verbose, desc="subharmonic Melnikov functions"):
            sm = self.subharmonic(z, tol)
            if not sm.is_constant and abs(z.dperiod) > 0:
                nonconst.append(sm)
            zero += sm.is_zero
        inf, how_inf = (None, "") if self.f.exact_modes else self.model.infinite_modes()
        if inf:
            # Infinitely many theta-modes: the scan up to (l_max, m_max) decides nothing about large m. Near
            # alpha* (T' != 0) the resonances l/m have m -> infinity and M^{m/l} is non-constant iff some
            # c_{km} != 0; decided in solvers._melnikov_tail.
            ev.append(f"M^(m/l)(tau) is not constant in tau at {len(nonconst)} of them (modes 0..15 expanded numerically)")
            ev.append(f"theta-modes of g: {how_inf}")
            return accumulation_verdict(self, hyp, ev, how_inf, m_max=accumulation_m, verbose=verbose)
        if not res:
            return Verdict("inconclusive", f"Inconclusive: no resonance T = 2 pi l/(m nu) with l <= {l_max}, "
                           f"m <= {m_max} lies in alpha_range {self.alpha_range}; raise the bounds or widen the "
                           "range.", hyp, tuple(ev))
        if not nonconst:
            what = "identically zero" if zero == len(res) else "constant in tau"
            return Verdict("does not apply",
                           f"The theorem does not apply, because M^(m/l)(tau) is {what} on every resonance found "
                           f"(l <= {l_max}, m <= {m_max}).", hyp, tuple(ev))
        names = ", ".join(f"{s.resonance.l}/{s.resonance.m} (alpha = {s.resonance.alpha:.10g})" for s in nonconst[:6])
        more = f" and {len(nonconst) - 6} more" if len(nonconst) > 6 else ""
        best = nonconst[0]
        amp = max(abs(c) for j, c in best.coefficients.items() if j > 0)
        ev.append(f"M^(m/l)(tau) is not constant in tau at l/m = {names}{more} (e.g. max_j>=1 |c_j| = {amp:.6g} at "
                  f"{best.resonance.l}/{best.resonance.m}); its simple zeros give subharmonic orbits for small eps")
        if self.f.exact_modes:
            js = [j for j in self.f.orders if j > 0]
            K = max(js)
            ms = sorted({m for m in range(1, K + 1) if any(j % m == 0 for j in js)})
            return Verdict("does not apply",
                           "The theorem does not apply, because no alpha* in the family is an accumulation point of "
                           f"resonances with non-constant M^(m/l): g is a trigonometric polynomial of degree {K} in "
                           f"theta (modes {list(self.f.orders)}), so M^(m/l) is constant for every m dividing no "
                           f"mode (all m > {K}); non-constant M^(m/l) needs m in {ms}, and those resonances "
                           "(T = 2 pi l/(m nu)) can accumulate only where T -> infinity (at most at the end of the "
                           f"family, e.g. a separatrix), not inside it. M^(m/l) is non-constant at l/m = {names}{more}: its simple zeros give "
                           "subharmonic orbits, but that does not show non-integrability.", hyp, tuple(ev))
        if inf is None:
            ev.append(f"theta-modes of g: {how_inf}")
        return Verdict("inconclusive",
                       f"Inconclusive: M^(m/l) is not constant at l/m = {names}{more}, but the theorem needs an alpha* "
                       "that is an accumulation point of resonances with non-constant M^(m/l), i.e. non-constant "
                       "M^(m/l) for arbitrarily large m near alpha*; g was expanded numerically in theta "
                       f"(modes {self.f.orders[0]}..{self.f.orders[-1]} only), which cannot show that.", hyp, tuple(ev))
