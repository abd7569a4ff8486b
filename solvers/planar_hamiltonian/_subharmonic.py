"""The Melnikov functions of the periodic orbits, and shooting for the perturbed ones (docs/melnikov.md).

At a resonance T(alpha) = 2 pi l / (m nu), with x^alpha(0) the orbit's point on the section ray,

    M^{m/l}(tau) = int_0^{2 pi l / nu} grad H(x^alpha(t)) . g(x^alpha(t), nu t + tau) dt
                 = sum_j c_j e^{i j tau},  c_j = m [m | j] int_0^T grad H . g_j(x^alpha) e^{i j nu t} dt

(over l forcing periods = m orbit periods, only modes j divisible by m survive, as gcd(l, m) = 1).
A simple zero tau* predicts a 2 pi l / nu-periodic orbit of the perturbed system through
x^alpha(-tau*/nu) + O(eps) at t = 0; :func:`shoot` finds it. For autonomous g the Melnikov
function is M(alpha) = int_0^T grad H . g dt (:func:`autonomous`), checked by Green's theorem
(:func:`green`).
"""
from __future__ import annotations

import math

import numpy as np

from ._family import OrbitFamily
from ._results import MelnikovError, PeriodicOrbit, Resonance, SubharmonicMelnikov, trig_zeros

__all__ = ["subharmonic", "autonomous", "green", "shoot"]


def subharmonic(family: OrbitFamily, resonance: Resonance | tuple[int, int], tol: float = 1e-10) -> SubharmonicMelnikov:
    """M^{m/l}(tau) at a resonance: Fourier coefficients, constancy, simple zeros.

    Parameters
    ----------
    family : OrbitFamily
    resonance : Resonance or (l, m)
    tol : float
        The harmonics c_j (j >= 1) count as non-zero above ``tol`` times the scale
        m int |grad H| sum_j |g_j| dt.

    Returns
    -------
    SubharmonicMelnikov
    """
    if family.autonomous:
        raise MelnikovError("g does not depend on theta: use autonomous() for M(alpha)")
    z = resonance if isinstance(resonance, Resonance) else family.resonance(*resonance)
    y = family.orbits(np.array([z.r]))[:, 0]
    m = z.m
    coeffs = {}
    for k, j in enumerate(family.f.orders):
        c = complex(y[9 + 2 * k], y[10 + 2 * k])
        if j == 0 or j % m == 0:
            coeffs[j] = m * c
    coeffs[0] = complex(coeffs.get(0, 0).real, 0.0)
    scale = m * float(y[7])
    nz = {j: c for j, c in coeffs.items() if j > 0 and abs(c) > tol * scale}
    is_const = not nz
    is_zero = is_const and abs(coeffs[0]) <= tol * scale
    zeros, slopes = trig_zeros(coeffs, nz) if not is_const else (np.array([]), np.array([]))
    sub = SubharmonicMelnikov(z, family.nu, coeffs, scale, is_const, is_zero, zeros, slopes, np.array([]))
    amp = sum(j * abs(c) for j, c in nz.items())
    sub.simple = np.abs(slopes) > 1e-6 * amp if len(slopes) else np.array([], dtype=bool)
    return sub


def autonomous(family: OrbitFamily, alpha) -> np.ndarray:
    """M(alpha) = int_0^T grad H . g dt (g autonomous), at orbits alpha in the resolved interval."""
    if not family.autonomous:
        raise MelnikovError("g depends on theta: use subharmonic() for M^{m/l}(tau)")
    return family.orbits(family.resolved_r(alpha))[9]


def green(family: OrbitFamily, alpha) -> tuple[np.ndarray, np.ndarray]:
    """(M(alpha), -sigma * double integral of div g_0 over the region enclosed by the orbit).

    Green's theorem: int grad H . g dt = oint g2 dx1 - g1 dx2 = -sigma iint div g (sigma = +1
    counter-clockwise). The area integral is computed independently (Gauss–Legendre along rays
    from the centre), so agreement checks both. For periodic g it uses the mode j = 0.
    """
    Y = family.orbits(family.resolved_r(alpha))
    return Y[9], -family.sigma * Y[8]


def shoot(family: OrbitFamily, sub: SubharmonicMelnikov, tau: float, eps: float, tol: float = 1e-11,
          max_iter: int = 30) -> PeriodicOrbit:
    """Find the 2 pi l / nu-periodic orbit of x' = J grad H + eps g(x, nu t) near a zero tau of M^{m/l}.

    Newton on Phi(x0) - x0 = 0 (Phi the compiled RK8 flow over 2 pi l / nu, its Jacobian by
    CasADi AD), started at the prediction x^alpha(-tau/nu).
    """
    f, p, nu = family.f, family.p, family.nu
    z = sub.resonance
    L = 2 * math.pi * z.l / nu
    xs = family.centre + z.r * family.e
    t_back = (-tau / nu) % z.period
    guess = np.array(f.flow(xs, t_back, 0.0, p, nu)[0]).ravel()
    x = guess.copy()
    res = np.inf
    for it in range(1, max_iter + 1):
        xL, J = f.flow(x, L, eps, p, nu)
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
    F = family.maps.setdefault(("flow", n), f.flow.map(n))
    Xe = np.array(F(x, ts[None, :], eps, p, nu)[0])
    X0 = np.array(F(guess, ts[None, :], 0.0, p, nu)[0])
    dist = float(np.max(np.linalg.norm(Xe - X0, axis=0)))
    _, g, _ = f.ham(guess, p)
    g = np.array(g).ravel()
    fvec = np.array([g[1], -g[0]])
    ds = float((x - guess) @ fvec / (fvec @ fvec))            # x0 ~ x^alpha(-tau/nu + ds)
    return PeriodicOrbit(eps, x, guess, float(tau), dist, -nu * ds, res, it)
