"""Melnikov analysis of x' = J grad H(x) + eps g(x, nu t) (docs/melnikov.md): the public face.

:func:`melnikov` finds the centre, the family of periodic orbits around it (its end: a saddle
level, the separatrix, where T -> infinity), and returns a :class:`MelnikovAnalysis` with the
period function T(alpha) and T'(alpha) (variational equations), the resonances
T(alpha) = 2 pi l / (m nu), the subharmonic Melnikov functions M^{m/l}(tau) (Fourier
coefficients, constancy, simple zeros), the autonomous M(alpha) with the Green's-theorem check,
the divergence-sign test, shooting for the perturbed subharmonic orbit, the homoclinic Melnikov
function and the verdicts.

:class:`MelnikovAnalysis` is a facade: the work is done in

- ``_family`` -- the orbit family (:class:`~._family.OrbitFamily`: centre, end, T, T', resonances),
- ``_subharmonic`` -- M^{m/l}(tau), M(alpha), Green, shooting,
- ``_homoclinic`` -- M(tau) along the separatrix, manifold splitting,
- ``_integrability`` -- (M1)-(M3), the Bogoyavlenskij verdict, the first-integral obstruction,
  the homoclinic verdict (``_tail``: the accumulation condition for non-polynomial g),
- ``_results`` -- the result types and :class:`MelnikovError`.

Phase convention: x^alpha(0) is the point of the orbit on the section ray xc + r e (r > 0), and

    M^{m/l}(tau) = int_0^{2 pi l / nu} grad H(x^alpha(t)) . g(x^alpha(t), nu t + tau) dt
                 = sum_j c_j e^{i j tau},  c_j = m [m | j] int_0^T grad H . g_j(x^alpha) e^{i j nu t} dt

(over l forcing periods = m orbit periods, only modes j divisible by m survive, as gcd(l, m) = 1).
A simple zero tau* predicts a 2 pi l / nu-periodic orbit of the perturbed system through
x^alpha(-tau*/nu) + O(eps) at t = 0.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import sympy as sp

from dmech.derive._melnikov import PlanarHamiltonian

from . import _homoclinic, _integrability, _subharmonic
from ._compile import MelnikovFunctions
from ._family import OrbitFamily
from ._results import (Check, FamilyEnd, FirstIntegralObstruction, HomoclinicMelnikov, ManifoldSplitting, MelnikovError,
                       PeriodicOrbit, Resonance, SubharmonicMelnikov, Verdict)
from ._tail import tail_coefficient

__all__ = ["melnikov", "MelnikovAnalysis", "Resonance", "SubharmonicMelnikov", "PeriodicOrbit",
           "Verdict", "Check", "FamilyEnd", "MelnikovError", "FirstIntegralObstruction", "HomoclinicMelnikov",
           "ManifoldSplitting"]


def melnikov(model: PlanarHamiltonian, params: Mapping[sp.Symbol, float] | None = None, centre=(0.0, 0.0), *,
             direction=(1.0, 0.0), parameter: str = "energy", alpha_range: tuple[float, float] | None = None,
             radius: float = 10.0, steps: int = 800, shoot_steps: int = 1600,
             backend: str = "c") -> "MelnikovAnalysis":
    """Set up the Melnikov analysis of ``model`` around the centre nearest ``centre``.

    Parameters
    ----------
    model : derive.PlanarHamiltonian
    params : dict Symbol -> float
        A finite value for every parameter of the model.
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
        Missing, non-finite or non-positive parameter values, nu <= 0.
    MelnikovError
        centre or direction not a 2-vector, steps not an integer >= 16, no centre near the guess,
        alpha_range outside the closed level sets or where ``steps`` do not resolve the orbits.
    """
    return MelnikovAnalysis(model, dict(params or {}), centre, direction=direction, parameter=parameter,
                            alpha_range=alpha_range, radius=radius, steps=steps, shoot_steps=shoot_steps,
                            backend=backend)


def _rebuild_analysis(model, params, centre, kw) -> "MelnikovAnalysis":
    return melnikov(model, params, centre, **kw)


class MelnikovAnalysis:
    """The periodic-orbit family of a planar Hamiltonian system and its Melnikov functions.

    Build it with :func:`melnikov`. Attributes: ``centre``, ``h_centre``, ``sigma`` (+1 if the
    orbits run counter-clockwise), ``end`` (:class:`FamilyEnd`), ``alpha_range``, ``nu``.
    Safe to query from several threads (the lazy resolution check is extended by one at a time);
    a pickle rebuilds the analysis, re-opening its C library from the cache by content hash.
    """

    def __init__(self, model, params, centre, *, direction, parameter, alpha_range, radius, steps,
                 shoot_steps, backend):
        self._family = OrbitFamily(model, params, centre, direction=direction, parameter=parameter,
                                   alpha_range=alpha_range, radius=radius, steps=steps, shoot_steps=shoot_steps,
                                   backend=backend)
        self._args = (model, params, centre, dict(direction=direction, parameter=parameter,
                                                   alpha_range=alpha_range, radius=radius, steps=steps,
                                                   shoot_steps=shoot_steps, backend=backend))

    def __reduce__(self):  # rebuilt in the other process: the C library is re-opened from the cache by hash
        model, params, centre, kw = self._args
        return (_rebuild_analysis, (model, params, centre, kw))

    # -- what the analysis was built with and found -------------------------------------------------
    @property
    def model(self) -> PlanarHamiltonian:
        """The model analysed."""
        return self._family.model

    @property
    def params(self) -> dict:
        """The parameter values (Symbol -> value)."""
        return self._family.params

    @property
    def parameter(self) -> str:
        """What alpha is: 'energy' (H on the orbit) or 'amplitude' (r on the section ray)."""
        return self._family.parameter

    @property
    def p(self) -> np.ndarray:
        """The parameter values in the order of ``model.params``."""
        return self._family.p

    @property
    def nu(self) -> float:
        """The forcing frequency (0.0 for autonomous g)."""
        return self._family.nu

    @property
    def e(self) -> np.ndarray:
        """The unit direction of the section ray centre + r e."""
        return self._family.e

    @property
    def f(self) -> MelnikovFunctions:
        """The compiled functions behind the analysis."""
        return self._family.f

    @property
    def centre(self) -> np.ndarray:
        """The centre (Newton-polished critical point of H with a definite Hessian)."""
        return self._family.centre

    @property
    def h_centre(self) -> float:
        """H at the centre."""
        return self._family.h_centre

    @property
    def s_h(self) -> float:
        """+1 if the centre is a minimum of H, -1 for a maximum."""
        return self._family.s_h

    @property
    def sigma(self) -> float:
        """+1 if the orbits run counter-clockwise, -1 clockwise."""
        return self._family.sigma

    @property
    def end(self) -> FamilyEnd:
        """The outer end of the family (a separatrix or the search radius)."""
        return self._family.end

    @property
    def r_end(self) -> float:
        """Where the family's end crosses the section ray (distance from the centre)."""
        return self._family.r_end

    @property
    def alpha_range(self) -> tuple[float, float]:
        """The part of the family analysed."""
        return self._family.alpha_range

    # -- the family ---------------------------------------------------------------------------------
    def family_interval(self) -> tuple[float, float]:
        """The values of the parameter (energy or amplitude) of the closed orbits around the centre:
        from the centre to the family's end (a separatrix, or the search radius)."""
        return self._family.family_interval()

    def resolved_interval(self) -> tuple[float, float]:
        """The part of :meth:`family_interval` where ``steps`` resolve the orbits: the queries
        (:meth:`period`, :meth:`period_derivative`, :meth:`orbit`, :meth:`autonomous`, :meth:`green`)
        accept alpha there and raise :class:`MelnikovError` outside.

        Near a separatrix dt/dpsi is sharply peaked about the saddle, with a width that shrinks to 0.
        Once an RK8 step is wider than the peak, T_N and T_2N are both wrong by orders of magnitude and
        |T_N - T_2N|/T is no error bound (Duffing well, 800 steps: T(-1e-12) = 123483 against the exact
        30.40, estimate 3). So the estimate is checked at the distances 10^(-k/4) of the family's
        width, k = 1, 2, ..., from the centre side outwards, and the interval ends at the last one
        before the first where it exceeds ``PERIOD_TOL`` = 1e-8 (Duffing well, 800 steps:
        H <= -7.9e-5 of (-0.25, 0), where T is within 1.3e-9 of the exact period). Raise ``steps``
        to come closer.
        """
        return self._family.resolved_interval()

    def r_of_alpha(self, alpha) -> np.ndarray:
        """Where the orbit alpha crosses the section ray (distance from the centre).

        Raises MelnikovError for a non-finite alpha or one outside the open :meth:`family_interval`
        (no closed orbit of the family there: the root search on the ray stopped at its end and the
        "period" of that point was meaningless, e.g. -2.4e8 above the Duffing well's separatrix),
        or for alpha that is not a number or a 1-D sequence.
        """
        return self._family.r_of_alpha(alpha)

    def alpha_of_r(self, r) -> tuple[np.ndarray, np.ndarray]:
        """alpha(r) and d alpha / dr."""
        return self._family.alpha_of_r(r)

    def period(self, alpha) -> np.ndarray:
        """T(alpha) (RK8, ``steps`` steps in the flow angle), shape (len(alpha),).

        alpha must lie in :meth:`resolved_interval` (MelnikovError otherwise: near a separatrix
        the fixed steps do not resolve the orbit and T would be wrong by orders of magnitude).
        """
        return self._family.period(alpha)

    def period_derivative(self, alpha) -> np.ndarray:
        """T'(alpha) from the variational equations (dt(2 pi) for dx(0) = e), / (d alpha / dr).

        alpha must lie in :meth:`resolved_interval`.
        """
        return self._family.period_derivative(alpha)

    def period_error(self, alpha) -> np.ndarray:
        """|T_N - T_2N| / T: the integration error estimate of :meth:`period`.

        Computed for any alpha in :meth:`family_interval`, but an error estimate only inside
        :meth:`resolved_interval`: beyond it both T_N and T_2N are unresolved and it stays O(1)
        while T is off by orders of magnitude.
        """
        return self._family.period_error(alpha)

    def orbit(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) along the orbit alpha (one value, in :meth:`resolved_interval`), at the ``steps + 1``
        RK8 nodes of the flow angle."""
        return self._family.orbit(alpha)

    # -- resonances and Melnikov functions ----------------------------------------------------------
    def resonances(self, l_max: int = 20, m_max: int = 20, nu: float | None = None, grid: int = 64, *,
                   pairs=None, verbose: bool = False) -> list[Resonance]:
        """All alpha in ``alpha_range`` with T(alpha) = 2 pi l / (m nu), gcd(l, m) = 1, l <= l_max, m <= m_max.

        T is sampled on a grid; every bracketed root is refined by safeguarded Newton with T' from
        the variational equations, all roots at once (one compiled call per iteration).
        ``pairs``: only these (l, m) (coprime), instead of all up to the bounds. ``verbose=True``
        shows a progress bar over the Newton iterations (tqdm, if installed); silent by default.
        """
        return self._family.resonances(l_max, m_max, nu, grid, pairs=pairs, verbose=verbose)

    def resonance(self, l: int, m: int) -> Resonance:
        """The resonance l/m (the one of lowest alpha if T is not monotone)."""
        return self._family.resonance(l, m)

    def subharmonic(self, resonance: Resonance | tuple[int, int], tol: float = 1e-10) -> SubharmonicMelnikov:
        """M^{m/l}(tau) at a resonance: Fourier coefficients, constancy, simple zeros."""
        return _subharmonic.subharmonic(self._family, resonance, tol)

    def autonomous(self, alpha) -> np.ndarray:
        """M(alpha) = int_0^T grad H . g dt (g autonomous)."""
        return _subharmonic.autonomous(self._family, alpha)

    def green(self, alpha) -> tuple[np.ndarray, np.ndarray]:
        """(M(alpha), -sigma * double integral of div g over the region enclosed by the orbit).

        Green's theorem: int grad H . g dt = oint g2 dx1 - g1 dx2 = -sigma iint div g (sigma = +1
        counter-clockwise). The area integral is computed independently (Gauss–Legendre along
        rays from the centre), so agreement checks both. For periodic g it uses the mode j = 0.
        """
        return _subharmonic.green(self._family, alpha)

    def divergence_test(self, samples: int = 64) -> tuple[int | None, str]:
        """Sign of div g (mode 0): symbolic if sympy decides it, else sampled over the family's region.

        Returns (sign or None, how). sign = -1/+1 means one-signed: then M(alpha) != 0 for every
        orbit (Green), so the verdict extends to every periodic orbit of the family. sign = 0: div g
        vanishes identically (symbolic) or at every sample, and Green gives M(alpha) = 0, no conclusion.
        """
        return _integrability.divergence_test(self._family, samples)

    def tail_coefficient(self, resonance: Resonance | tuple[int, int], k: int = 1) -> tuple[complex, float]:
        """The coefficient c_{km} of M^{m/l}(tau) for g = b(x, theta) + a(x) phi(theta), k m above the degree of b.

        c_{km} = k m phi_{km} P_{kl}, computed as the product of the Fourier coefficient phi_{km} of
        phi (40-digit trapezoid rule) and the Fourier coefficient P_{kl} of grad H . a along the
        orbit (trapezoid rule on the compiled orbit), so it is resolved far below the round-off of
        the direct expansion used by :meth:`subharmonic`. Returns (c_{km}, error estimate).
        """
        z = resonance if isinstance(resonance, Resonance) else self.resonance(*resonance)
        return tail_coefficient(self._family, z, k)

    # -- the dynamics check -------------------------------------------------------------------------
    def shoot(self, sub: SubharmonicMelnikov, tau: float, eps: float, tol: float = 1e-11,
              max_iter: int = 30) -> PeriodicOrbit:
        """Find the 2 pi l / nu-periodic orbit of x' = J grad H + eps g(x, nu t) near a zero tau of M^{m/l}.

        Newton on Phi(x0) - x0 = 0 (Phi the compiled RK8 flow over 2 pi l / nu, its Jacobian by
        CasADi AD), started at the prediction x^alpha(-tau/nu).
        """
        return _subharmonic.shoot(self._family, sub, tau, eps, tol, max_iter)

    # -- the separatrix: homoclinic Melnikov function -----------------------------------------------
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
        return _homoclinic.homoclinic(self._family, direction, rho, tol)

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
        return _homoclinic.manifold_splitting(self._family, hm, tau, eps, delta, max_iter)

    # -- hypotheses and verdicts --------------------------------------------------------------------
    def hypotheses(self, samples: int = 16) -> dict[str, Check]:
        """(M1)-(M3) on ``alpha_range``, each with how it was decided."""
        return _integrability.hypotheses(self._family, samples)

    def homoclinic_verdict(self, hm: HomoclinicMelnikov | None = None) -> Verdict:
        """Yagasaki (arXiv:2205.04803): not real-meromorphically integrable near the homo/heteroclinic orbit
        if M(tau) is not constant; needs g with a finite Fourier series in theta (and H, g analytic).

        Harmonics of M(tau) that are computed non-zero but fall below the resolution of
        :meth:`homoclinic` (``tol`` x scale) are said to be so ("inconclusive"), not taken for a
        constant M.
        """
        return _integrability.homoclinic_verdict(self._family, hm)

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
          one sign decided by sympy; fails, proved, when div g_0 = 0 identically), else sampled at
          ``samples`` orbits (then "sampled").

        Then M^{m/l} is not identically zero on a dense set of resonances in an open set of orbits.
        With c_0 = 0 (e.g. no damping) only finitely many progressions of resonances have
        non-zero M^{m/l}; they are not dense and the result does not apply.
        """
        return _integrability.first_integral_test(self._family, samples, tol)

    def verdict(self, l_max: int = 20, m_max: int = 20, tol: float = 1e-10, accumulation_m: int = 12,
                verbose: bool = False) -> Verdict:
        """The Bogoyavlenskij verdict (see :meth:`bogoyavlenskij_verdict`) with the separate
        first-integral statement of Motonaga & Yagasaki attached (:meth:`first_integral_test`).
        ``verbose=True`` shows progress of the resonance scan (tqdm, if installed)."""
        return _integrability.verdict(self._family, l_max, m_max, tol, accumulation_m, verbose=verbose)

    def bogoyavlenskij_verdict(self, l_max: int = 20, m_max: int = 20, tol: float = 1e-10,
                               accumulation_m: int = 12, verbose: bool = False) -> Verdict:
        """Apply the theorem (docs/melnikov.md, "The theorem") and say what was verified and how.

        Periodic g: the theorem needs an alpha* in the family that is an accumulation point of
        resonances on which M^{m/l} is not constant ("not constant in tau on the resonances near
        alpha*"). One resonance with non-constant M^{m/l} is not enough: every
        resonant alpha with T' != 0 is an accumulation point of the whole resonance set, but the
        resonances accumulating there have large m. When g is a trigonometric polynomial of degree
        K in theta, M^{m/l} is constant for every m that divides no mode j (all m > K), so the
        resonances with non-constant M^{m/l} have T = 2 pi l/(m nu) on finitely many arithmetic
        progressions and accumulate only where T -> infinity (the separatrix, outside the family):
        the verdict is "does not apply". When g has infinitely many theta-modes (decided
        symbolically) and separates as b(x, theta) + a(x) phi(theta) (b a trigonometric polynomial),
        the coefficient c_m = m phi_m P_l of M^{m/l} is computed as a product of two separately
        resolved Fourier coefficients at the resonances l/m nearest alpha* for m up to
        ``accumulation_m`` (docs/melnikov.md, "Non-polynomial g"): "not integrable" when they are
        certified non-zero for at least 3 consecutive m (the extrapolation to m -> infinity is said
        to be one), "does not apply" when grad H . a = 0, else "inconclusive" with the reason.
        Autonomous g: M(alpha*) != 0 at an alpha* with T'(alpha*) != 0 (M is analytic, so it is
        then non-zero near alpha*).
        """
        return _integrability.bogoyavlenskij_verdict(self._family, l_max, m_max, tol, accumulation_m,
                                                     verbose=verbose)
