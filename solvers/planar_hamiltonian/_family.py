"""The family of periodic orbits around a centre: T(alpha), T'(alpha), resonances (docs/melnikov.md).

:class:`OrbitFamily` validates the inputs of :func:`~dmech.solvers.planar_hamiltonian.melnikov`,
compiles the orbit integrals (:mod:`._compile`), finds the centre and the family's end (a saddle
level, the separatrix, where T -> infinity), chooses the analysed range and answers the orbit
queries: the period function T(alpha) and T'(alpha) (variational equations), the N-vs-2N error
estimate, the resolved part of the family (checked lazily, one thread at a time) and the
resonances T(alpha) = 2 pi l / (m nu). The Melnikov functions (:mod:`._subharmonic`,
:mod:`._homoclinic`) and the verdicts (:mod:`._integrability`, :mod:`._tail`) are computed on it.

Every orbit integral runs in compiled code; Python only drives root finding on a handful of
numbers per orbit. Phase convention: x^alpha(0) is the point of the orbit on the section ray
xc + r e (r > 0).
"""
from __future__ import annotations

import math
import threading
from typing import Mapping

import numpy as np
import sympy as sp

from dmech.derive import ModelError
from dmech.derive._errors import no_strings
from dmech.derive._melnikov import PlanarHamiltonian
from dmech.solvers._params import real_array
from dmech.solvers._progress import progress

from ._compile import MelnikovFunctions, build_melnikov_functions
from ._results import FamilyEnd, MelnikovError, Resonance

__all__ = ["OrbitFamily", "PERIOD_TOL", "MIN_STEPS"]

#: The largest N-vs-2N period error estimate |T_N - T_2N| / T accepted for a query near the family's end.
PERIOD_TOL = 1e-8
#: Distances to the family's end (fractions of the family's width) where the estimate is checked, in order.
_DELTAS = 10.0 ** (-np.arange(1, 65) / 4)
#: The fewest RK8 steps per orbit accepted; whether they resolve the orbits is checked.
MIN_STEPS = 16


def _not_finite(value) -> bool:
    """True for a number that is NaN or infinite (values that are not numbers are judged elsewhere)."""
    try:
        return not math.isfinite(float(value))
    except OverflowError:   # an integer beyond the float range
        return True
    except (TypeError, ValueError):
        return False


class OrbitFamily:
    """The periodic orbits around the centre nearest ``centre`` and their period function.

    Parameters
    ----------
    model : derive.PlanarHamiltonian
    params : dict Symbol -> float
        A finite value for every parameter of the model.
    centre : pair of float
        A guess; Newton on grad H = 0 polishes it.
    direction, parameter, alpha_range, radius, steps, shoot_steps, backend
        As for :func:`~dmech.solvers.planar_hamiltonian.melnikov`.

    Attributes
    ----------
    model, params, parameter : the inputs
    autonomous : bool
        g does not depend on theta (decided once, by sympy).
    p : ndarray
        The parameter values in the order of ``model.params``.
    nu : float
        The forcing frequency (0 for autonomous g).
    e : ndarray
        The unit section direction.
    f : MelnikovFunctions
        The compiled functions.
    maps : dict
        CasADi maps of ``f`` over n points, built once per n (shared by the analyses on this family).
    centre, h_centre, s_h, sigma, end, r_end, alpha_range
        The centre, H there, +1 for a minimum of H, +1 for counter-clockwise orbits, the family's
        end (:class:`FamilyEnd`), its distance on the section ray, the analysed range.
    """

    def __init__(self, model: PlanarHamiltonian, params: Mapping[sp.Symbol, float], centre=(0.0, 0.0), *,
                 direction=(1.0, 0.0), parameter: str = "energy", alpha_range: tuple[float, float] | None = None,
                 radius: float = 10.0, steps: int = 800, shoot_steps: int = 1600, backend: str = "c"):
        if not isinstance(model, PlanarHamiltonian):
            raise TypeError(f"model must be a derive.PlanarHamiltonian, got {type(model).__name__}")
        no_strings(list(params.values()), "parameter values")
        problems = [f"no value for parameter {s}" for s in model.params if s not in params]
        problems += [f"parameter {k} = {v!r}: values must be real numbers, not booleans"
                     for k, v in params.items() if isinstance(v, (bool, np.bool_))]
        problems += [f"parameter {k} = {v!r} is not a finite number; give every parameter a finite real value"
                     for k, v in params.items() if _not_finite(v)]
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
        self.autonomous = model.is_autonomous  # a sympy scan: once, not in every query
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
        for name, v, least in (("steps", steps, MIN_STEPS), ("shoot_steps", shoot_steps, 1)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
                raise MelnikovError(f"{name} must be an integer >= {least} (RK8 steps per "
                                    f"{'orbit' if name == 'steps' else 'shooting interval'}), got {v!r}")
        rad = real_array(radius, "radius")
        if rad.ndim != 0 or not 0 < rad < np.inf:
            raise MelnikovError(f"radius must be a positive finite number (how far from the centre to look for the "
                                f"end of the family), got {radius!r}")
        self.f: MelnikovFunctions = build_melnikov_functions(model, steps=int(steps), shoot_steps=int(shoot_steps),
                                                             backend=backend)
        self.maps: dict = {}
        self._checked, self._failed = 0, None   # the resolution check on _DELTAS (see check_resolved)
        # one thread extends the check at a time: two advancing _checked past the same chunk would
        # count points as verified that were not
        self._check_lock = threading.Lock()
        self.centre, self.h_centre, self.s_h = self._find_centre(c)
        self.sigma = -self.s_h   # minimum of H: clockwise (x1' = H_x2), maximum: counter-clockwise
        self.end = self._find_end(float(rad))
        self.r_end = self.r_of_h(np.array([self.end.alpha]), 0.0, self._ray_limit)[0] if self.end.kind == "separatrix" \
            else self._ray_limit
        self.alpha_range = self._set_range(alpha_range)

    # -- the family ---------------------------------------------------------------------------
    def ham(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """H, grad H (2 x n) and the Hessians (2 x 2n, side by side) at the columns of X (one compiled call)."""
        n = X.shape[1]
        if n == 0:   # CasADi cannot map over zero points
            return np.zeros(0), np.zeros((2, 0)), np.zeros((2, 0))
        F = self.maps.setdefault(("ham", n), self.f.ham.map(n))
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
        Hs = self.s_h * (self.ham(X)[0].reshape(nd, nr) - self.h_centre)
        Hs = np.where(np.isfinite(Hs), Hs, -np.inf)
        drop = np.diff(Hs, axis=1) <= 0
        first = np.where(drop.any(axis=1), drop.argmax(axis=1), nr - 1)
        peaks = Hs[np.arange(nd), first]
        i = int(np.argmin(peaks))
        # along the section ray: how far H keeps climbing (bounds the root search for r(alpha))
        Xe = self.centre[:, None] + self.e[:, None] * rs[None, :]
        He = self.s_h * (self.ham(Xe)[0] - self.h_centre)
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

    def r_of_h(self, h: np.ndarray, lo: float, hi: float) -> np.ndarray:
        """r with H(centre + r e) = h on the section ray (vectorised safeguarded Newton)."""
        target = self.s_h * (np.asarray(h, dtype=float) - self.h_centre)
        a, b = np.full(target.shape, lo), np.full(target.shape, hi)
        r = (a + b) / 2
        for _ in range(200):
            X = self.centre[:, None] + self.e[:, None] * r[None, :]
            H, g, _ = self.ham(X)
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
            # solved to 1e-12 relative in T); at most half-way, so that lo < hi
            d = full[1] - full[0]
            for k in range(10):
                if self.s_h > 0 or self.parameter == "amplitude":
                    lo, hi = full[0] + 1e-4 * d, full[1] - 1e-3 * 2**k * d
                    edge = hi
                else:   # maximum centre, energy: the family runs downwards from h_centre
                    lo, hi = full[0] + 1e-3 * 2**k * d, full[1] - 1e-4 * d
                    edge = lo
                if self.estimates(np.array([edge]))[0] <= 1e-12:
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
        self.check_resolved(np.array([a1, a2]), "alpha_range")
        return (a1, a2)

    def family_interval(self) -> tuple[float, float]:
        """The values of the parameter (energy or amplitude) of the closed orbits around the centre:
        from the centre to the family's end (a separatrix, or the search radius)."""
        if self.parameter == "energy":
            return tuple(sorted((self.h_centre, self.end.alpha)))
        return (0.0, self.r_end)

    def resolved_interval(self) -> tuple[float, float]:
        """The part of :meth:`family_interval` where ``steps`` resolve the orbits.

        Documented at :meth:`MelnikovAnalysis.resolved_interval`, which calls it.
        """
        self._verify_to(0.0)
        a_c, a_e = self.centre_end()
        if self._checked == 0:
            raise self._unresolved(np.array([]), "")
        if self._checked == _DELTAS.size:
            return self.family_interval()
        limit = float(a_e + (a_c - a_e) * _DELTAS[self._checked - 1])
        return tuple(sorted((a_c, limit)))

    def centre_end(self) -> tuple[float, float]:
        """(alpha at the centre, alpha at the family's end)."""
        lo, hi = self.family_interval()
        c = self.h_centre if self.parameter == "energy" else 0.0
        return (lo, hi) if c == lo else (hi, lo)

    def estimates(self, alpha: np.ndarray) -> np.ndarray:
        """|T_N - T_2N| / T at each alpha; inf where it cannot be computed (outside the open family
        interval, or an orbit that is not finite / not star-shaped)."""
        lo, hi = self.family_interval()
        inside = (alpha > lo) & (alpha < hi)
        est = np.full(alpha.shape, np.inf)
        if inside.any():
            r = self.r_of_alpha(alpha[inside])
            Y, Y2 = self.orbit_ends(r), self.orbit_ends(r, check=True)
            ok = np.isfinite(Y[2]) & np.isfinite(Y2[2]) & (Y[6] > 0) & (Y2[6] > 0)
            est[inside] = np.where(ok, np.abs(Y[2] - Y2[2]) / np.abs(Y2[2]), np.inf)
        return est

    def _verify_to(self, delta: float) -> None:
        """Extend the checked part of ``_DELTAS`` (in chunks, from the centre side) until it reaches
        ``delta`` or a point fails; records the first failure (alpha, estimate) in ``_failed``."""
        with self._check_lock:
            self._verify_to_locked(delta)

    def _verify_to_locked(self, delta: float) -> None:
        a_c, a_e = self.centre_end()
        while self._failed is None and self._checked < _DELTAS.size and \
                (self._checked == 0 or _DELTAS[self._checked - 1] > delta):
            d = _DELTAS[self._checked:self._checked + 8]
            al = a_e + (a_c - a_e) * d
            est = self.estimates(al)
            bad = np.nonzero(~(est <= PERIOD_TOL))[0]
            if bad.size:   # (failure first: a reader that sees the new count also sees why it stops)
                self._failed = (float(al[bad[0]]), float(est[bad[0]]))
                self._checked += int(bad[0])
            else:
                self._checked += d.size

    def check_resolved(self, alpha: np.ndarray, what: str = "alpha") -> None:
        """MelnikovError unless every alpha (inside the family interval) is at least as far from the
        family's end as a checked point of ``_DELTAS`` with every point before it resolved."""
        if alpha.size == 0:
            return
        a_c, a_e = self.centre_end()
        dist = np.abs(alpha - a_e) / abs(a_e - a_c)
        self._verify_to(float(dist.min()))
        ok = dist >= (_DELTAS[self._checked - 1] if self._checked else np.inf)
        if self._checked < _DELTAS.size and not ok.all():
            raise self._unresolved(alpha[~ok], what)

    def _unresolved(self, alpha: np.ndarray, what: str) -> MelnikovError:
        """The error for alpha beyond the resolved part of the family (after a failed check)."""
        a_c, a_e = self.centre_end()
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

    def alphas(self, alpha) -> np.ndarray:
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
        alpha = self.alphas(alpha)
        lo, hi = self.family_interval()
        bad = ~((alpha > lo) & (alpha < hi))     # the centre itself and the family's end excluded
        if bad.any():
            raise MelnikovError(f"alpha = {alpha[bad][:3].tolist()} is not the {self.parameter} of a closed orbit of "
                                f"the family around the centre {np.round(self.centre, 12).tolist()}: it must lie in "
                                f"{(lo, hi)} ({self.end.note}); alpha_range = {getattr(self, 'alpha_range', None)}")
        if self.parameter == "amplitude":
            return alpha.copy()
        return self.r_of_h(alpha, 0.0, self.r_end)

    def resolved_r(self, alpha) -> np.ndarray:
        """:meth:`r_of_alpha` for a query that integrates the orbits: alpha must be resolved."""
        alpha = self.alphas(alpha)
        r = self.r_of_alpha(alpha)
        self.check_resolved(alpha)
        return r

    def alpha_of_r(self, r) -> tuple[np.ndarray, np.ndarray]:
        """alpha(r) and d alpha / dr."""
        r = np.atleast_1d(np.asarray(r, dtype=float))
        if self.parameter == "amplitude":
            return r.copy(), np.ones_like(r)
        H, g, _ = self.ham(self.centre[:, None] + self.e[:, None] * r[None, :])
        return H, self.e @ g

    def orbit_ends(self, r: np.ndarray, check: bool = False) -> np.ndarray:
        """Final states y(2 pi) (ny x n) of the orbits through centre + r e, in one compiled call (unchecked)."""
        fn = self.f.orbit_check if check else self.f.orbit_end
        n = r.size
        if n == 0:   # CasADi cannot map over zero orbits
            return np.zeros((self.f.ny, 0))
        F = self.maps.setdefault((fn.name(), n), fn.map(n))
        return np.array(F(r[None, :], self.centre, self.e, self.sigma, self.p, self.nu))

    def orbits(self, r: np.ndarray, check: bool = False) -> np.ndarray:
        """Final states y(2 pi) (ny x n) of the orbits through centre + r e; MelnikovError for a bad orbit."""
        Y = self.orbit_ends(r, check)
        if not np.all(np.isfinite(Y[:9])) or np.any(Y[6] <= 0):
            star = np.isfinite(Y[0:3]).all(axis=0) & (Y[6] > 0)
            if not star.all():
                raise MelnikovError(f"orbits crossing the section at r = {r[~star][:3].tolist()} are not star-shaped "
                                    "about the centre (the flow angle stops increasing): not closed level sets of one "
                                    "family, or too close to the separatrix; narrow alpha_range")
            bad = r[~np.isfinite(Y[:9]).all(axis=0)]
            raise MelnikovError(f"the integrals of g along the orbits crossing the section at r = {bad[:3].tolist()} "
                                "are not finite (the scale int |grad H| sum_j |g_j| dt, the area integral of div g_0 "
                                "or the variational equations): g is NaN or infinite on them; check g and the "
                                "parameter values")
        return Y

    def period(self, alpha) -> np.ndarray:
        """T(alpha) (RK8, ``steps`` steps in the flow angle), shape (len(alpha),).

        alpha must lie in :meth:`resolved_interval` (MelnikovError otherwise: near a separatrix
        the fixed steps do not resolve the orbit and T would be wrong by orders of magnitude).
        """
        return self.orbits(self.resolved_r(alpha))[2]

    def period_derivative(self, alpha) -> np.ndarray:
        """T'(alpha) from the variational equations (dt(2 pi) for dx(0) = e), / (d alpha / dr).

        alpha must lie in :meth:`resolved_interval`.
        """
        r = self.resolved_r(alpha)
        return self.orbits(r)[5] / self.alpha_of_r(r)[1]

    def period_error(self, alpha) -> np.ndarray:
        """|T_N - T_2N| / T: the integration error estimate of :meth:`period`.

        Computed for any alpha in :meth:`family_interval`, but an error estimate only inside
        :meth:`resolved_interval`: beyond it both T_N and T_2N are unresolved and it stays O(1)
        while T is off by orders of magnitude.
        """
        r = self.r_of_alpha(alpha)
        a, b = self.orbits(r)[2], self.orbits(r, check=True)[2]
        return np.abs(a - b) / np.abs(b)

    def orbit(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) along the orbit alpha (one value, in :meth:`resolved_interval`), at the ``steps + 1``
        RK8 nodes of the flow angle."""
        if self.alphas(alpha).size != 1:
            raise MelnikovError(f"orbit() takes one alpha, got {np.size(alpha)} values")
        r = float(self.resolved_r(alpha)[0])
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
        Tg = self.orbits(rg)[2]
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
        Y = self.orbits(r)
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
            Y[:, idx] = self.orbits(r[idx])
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

