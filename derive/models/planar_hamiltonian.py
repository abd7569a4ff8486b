"""Periodically perturbed planar Hamiltonian systems for the Melnikov analysis (docs/melnikov.md).

Each function returns a :class:`MelnikovExample`: the model, example parameter values, a centre
guess and (where the family has no separatrix) the range of energies to analyse. Nothing here is a
silent default inside the toolkit.
"""
from __future__ import annotations

from typing import NamedTuple

import sympy as sp

from dmech.derive._melnikov import PlanarHamiltonian

__all__ = ["MelnikovExample", "duffing_well", "forced_pendulum", "damped_potential", "harmonic_oscillator",
           "hamiltonian_perturbation"]


class MelnikovExample(NamedTuple):
    """A ready planar model, example parameter values, a centre guess and an optional energy range."""

    model: PlanarHamiltonian
    params: dict[sp.Symbol, float]
    centre: tuple[float, float]
    alpha_range: tuple[float, float] | None = None
    description: str = ""


def _xs():
    return sp.symbols("x1 x2", real=True)


def duffing_well() -> MelnikovExample:
    """Forced, damped Duffing oscillator in its right well (Guckenheimer & Holmes §4.6).

    x1' = x2, x2' = x1 - x1^3 + eps (gamma cos(nu t) - delta x2); H = x2^2/2 - x1^2/2 + x1^4/4,
    centre (1, 0), saddle (0, 0) at H = 0 (the homoclinic loop ends the family).
    """
    x1, x2 = _xs()
    th = sp.Symbol("theta", real=True)
    gam, dl, nu = sp.symbols("gamma delta nu", positive=True)
    H = x2**2 / 2 - x1**2 / 2 + x1**4 / 4
    model = PlanarHamiltonian((x1, x2), H, perturbation=(0, gam * sp.cos(th) - dl * x2), frequency=nu,
                              theta=th, params=[gam, dl, nu], name="duffing_well")
    return MelnikovExample(model, {gam: 0.1, dl: 0.01, nu: 2.0}, (1.0, 0.0), None,
                           "forced damped Duffing oscillator, right well")


def forced_pendulum() -> MelnikovExample:
    """Damped, forced pendulum: x1' = x2, x2' = -sin x1 + eps (gamma cos(nu t) - delta x2).

    H = x2^2/2 - cos x1, centre (0, 0), saddles (+-pi, 0) at H = 1.
    """
    x1, x2 = _xs()
    th = sp.Symbol("theta", real=True)
    gam, dl, nu = sp.symbols("gamma delta nu", positive=True)
    model = PlanarHamiltonian((x1, x2), x2**2 / 2 - sp.cos(x1), perturbation=(0, gam * sp.cos(th) - dl * x2),
                              frequency=nu, theta=th, params=[gam, dl, nu], name="forced_pendulum")
    return MelnikovExample(model, {gam: 0.1, dl: 0.02, nu: 1.5}, (0.0, 0.0), None, "damped forced pendulum")


def damped_potential(V: sp.Expr | None = None, x1: sp.Symbol | None = None) -> MelnikovExample:
    """H = x2^2/2 + V(x1) with the autonomous damping g = (0, -x2).

    Default V = x1^2/2 + x1^4/4 (hardening; no separatrix, so an energy range is given).
    div g = -1 < 0: by Green's theorem M(alpha) = -(area enclosed) != 0 on every orbit.
    """
    if V is None:
        x1, x2 = _xs()
        V = x1**2 / 2 + x1**4 / 4
    else:
        if x1 is None:
            raise ValueError("damped_potential(V, x1): name the coordinate symbol V depends on")
        x2 = sp.Symbol("x2", real=True)
    model = PlanarHamiltonian((x1, x2), x2**2 / 2 + V, perturbation=(0, -x2), name="damped_potential")
    return MelnikovExample(model, {}, (0.0, 0.0), (0.01, 2.0), "H = x2^2/2 + V(x1), linear damping")


def harmonic_oscillator() -> MelnikovExample:
    """Forced, damped harmonic oscillator: H = (x1^2 + x2^2)/2, g = (0, gamma cos theta - delta x2).

    An isochronous centre (T = 2 pi for every orbit): (M3) fails and the theorem does not apply.
    """
    x1, x2 = _xs()
    th = sp.Symbol("theta", real=True)
    gam, dl, nu = sp.symbols("gamma delta nu", positive=True)
    model = PlanarHamiltonian((x1, x2), (x1**2 + x2**2) / 2, perturbation=(0, gam * sp.cos(th) - dl * x2),
                              frequency=nu, theta=th, params=[gam, dl, nu], name="harmonic_oscillator")
    return MelnikovExample(model, {gam: 0.1, dl: 0.01, nu: 1.0}, (0.0, 0.0), (0.01, 2.0),
                           "harmonic oscillator (isochronous)")


def hamiltonian_perturbation() -> MelnikovExample:
    """Duffing well with the Hamiltonian perturbation g = J grad G, G = x1^3 x2 + x2^2/2 (autonomous).

    The perturbed system is Hamiltonian (H + eps G), M(alpha) = -oint dG = 0: the theorem does not apply.
    """
    x1, x2 = _xs()
    G = x1**3 * x2 + x2**2 / 2
    g = (sp.diff(G, x2), -sp.diff(G, x1))
    model = PlanarHamiltonian((x1, x2), x2**2 / 2 - x1**2 / 2 + x1**4 / 4, perturbation=g,
                              name="hamiltonian_perturbation")
    return MelnikovExample(model, {}, (1.0, 0.0), None, "Duffing well, Hamiltonian perturbation J grad G")
