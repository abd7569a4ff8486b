"""The results of the Melnikov analysis (docs/melnikov.md): plain data, the error, the zeros of M(tau).

The foot of the subpackage: every other module imports from here and this module imports none of
them. :class:`Check` and :class:`Verdict` carry a decided hypothesis and a conclusion;
:class:`FamilyEnd`, :class:`Resonance`, :class:`SubharmonicMelnikov`, :class:`PeriodicOrbit`,
:class:`HomoclinicMelnikov`, :class:`ManifoldSplitting` and :class:`FirstIntegralObstruction` are
what the queries of :class:`~dmech.solvers.planar_hamiltonian.MelnikovAnalysis` return.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmech.derive._errors import DmechError
from dmech.solvers._params import real_array

__all__ = ["MelnikovError", "Check", "Verdict", "FamilyEnd", "Resonance", "SubharmonicMelnikov", "PeriodicOrbit",
           "FirstIntegralObstruction", "HomoclinicMelnikov", "ManifoldSplitting", "trig_zeros"]


class MelnikovError(DmechError, ValueError):
    """The analysis cannot proceed (no centre, empty family, shooting failed, ...)."""


@dataclass(frozen=True)
class Check:
    """One verified (or failed) hypothesis: ``ok`` True/False, and how it was decided.

    Examples
    --------
    >>> print(Check(False, "T' = 0 on the family"))
    FAILS: T' = 0 on the family
    """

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
        """M(tau) at the phases ``tau`` (a number or an array)."""
        tau = real_array(tau, "tau")
        out = np.full(tau.shape, self.coefficients.get(0, 0).real)
        for j, c in self.coefficients.items():
            if j > 0:
                out = out + 2 * np.real(c * np.exp(1j * j * tau))
        return out

    def derivative(self, tau) -> np.ndarray:
        """M'(tau) at the phases ``tau``."""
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
    """The conclusion of the theorem (docs/melnikov.md, "The theorem"), with the hypotheses and the evidence.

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
        """M(tau) at the phases ``tau`` (a number or an array)."""
        return SubharmonicMelnikov.__call__(self, tau)

    def derivative(self, tau) -> np.ndarray:
        """M'(tau) at the phases ``tau``."""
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


def trig_zeros(coeffs: dict[int, complex], nz: dict[int, complex]) -> tuple[np.ndarray, np.ndarray]:
    """The zeros in [0, 2 pi) of M(tau) = c_0 + 2 Re sum_{j >= 1} c_j e^{i j tau}, and M'(tau) there.

    Parameters
    ----------
    coeffs : dict j -> complex
        The coefficients c_j, j >= 0.
    nz : dict j -> complex
        The harmonics j >= 1 above the resolution (non-empty); the degree is their largest j.

    Returns
    -------
    zeros, slopes : ndarray
        The roots of the degree-2K polynomial z^K M on |z| = 1, polished by Newton on the real
        function, sorted, duplicates removed; and M' at them.

    Examples
    --------
    M(tau) = 1/2 + sin(tau) (c_1 = -i/2) vanishes at 7 pi/6 and 11 pi/6, where M' = cos(tau):

    >>> zeros, slopes = trig_zeros({0: 0.5 + 0j, 1: -0.5j}, {1: -0.5j})
    >>> bool(np.allclose(zeros, [7 * np.pi / 6, 11 * np.pi / 6])), bool(np.allclose(slopes, np.cos(zeros)))
    (True, True)
    """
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
