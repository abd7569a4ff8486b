"""Example systems on Lie groups (reduced models for :func:`derive.euler_poincare`).

Body-frame conventions throughout: g_k maps body to space, xi = body velocity (g^{-1} g_dot),
advected parameters are body-frame images a = g^{-1} . a_spatial.
"""
from __future__ import annotations

from functools import partial

import sympy as sp

from dmech.derive._euler_poincare import Advected, ReducedModel, Shape
from dmech.derive._groups import SE2, SE3, SO3, hat3, representation
from ._example import Example

__all__ = ["free_rigid_body", "heavy_top", "underwater_vehicle", "planar_body_in_fluid", "rigid_body_se3"]


def _syms(names: str) -> tuple[sp.Symbol, ...]:
    return tuple(sp.symbols(names, real=True))


def _sym_matrix(prefix: str) -> tuple[sp.Matrix, list[sp.Symbol]]:
    """A symmetric 3 x 3 matrix of symbols prefix11, prefix12, ... (6 parameters)."""
    s = {}
    for i in range(3):
        for j in range(i, 3):
            s[(i, j)] = sp.Symbol(f"{prefix}{i + 1}{j + 1}", real=True)
    M = sp.Matrix(3, 3, lambda i, j: s[(min(i, j), max(i, j))])
    return M, list(s.values())


def _inverse_transpose(G, g: sp.Matrix) -> sp.Matrix:
    """rho(g) = g^{-T}; a module-level function, not a lambda, so that the model pickles."""
    return G.inverse(g).T


def free_rigid_body() -> Example[ReducedModel]:
    """Free rigid body on SO(3): l(omega) = 1/2 omega^T J omega, J = diag(J1, J2, J3) [kg m^2].

    Example values J = (1, 2, 3): the intermediate axis is unstable (the tennis-racket effect).
    The spatial angular momentum is conserved.
    """
    G = SO3()
    w = _syms("omega1:4")
    J = _syms("J1:4")
    ell = sum(Ji * wi**2 for Ji, wi in zip(J, w)) / 2
    model = ReducedModel(G, w, ell, params=J, name="free_rigid_body", algebra_name="omega")
    return Example(model, dict(zip(J, (1.0, 2.0, 3.0))), "free rigid body on SO(3)")


def heavy_top() -> Example[ReducedModel]:
    """Heavy top on SO(3) with advected Gamma = R^T e_3 (z up), fixed point at the origin.

    l(omega, Gamma) = 1/2 omega^T J omega - m g <c, Gamma>; J = diag(J1, J2, J3) [kg m^2] about
    the fixed point, c = (c1, c2, c3) centre of mass in the body frame [m], m [kg], g [m/s^2].
    |Gamma| and the vertical spatial angular momentum e_3 . (R Pi) are conserved.
    """
    G = SO3()
    w = _syms("omega1:4")
    Gam = _syms("Gamma1:4")
    J = _syms("J1:4")
    c = _syms("c1:4")
    m, g = sp.symbols("m g", positive=True)
    ell = sum(Ji * wi**2 for Ji, wi in zip(J, w)) / 2 - m * g * sum(ci * Gi for ci, Gi in zip(c, Gam))
    model = ReducedModel(G, w, ell, params=[*J, *c, m, g],
                         advected=[Advected("Gamma", Gam, G.standard(), (0, 0, 1))],
                         name="heavy_top", algebra_name="omega")
    values = dict(zip(J, (1.0, 1.4, 2.0))) | dict(zip(c, (0.1, 0.0, 0.3))) | {m: 1.0, g: 9.81}
    return Example(model, values, "heavy top (asymmetric) on SO(3)",
                   points=((sp.S.Zero, sp.S.Zero, sp.S.Zero), c))   # fixed point, centre of mass (body frame)


def underwater_vehicle(diagonal: bool = True) -> Example[ReducedModel]:
    """The underwater vehicle of Ono, Fiori & Peng (arXiv:2501.12940).

    G = SO(3) acting by rotation on Q = R^3 (body position eta = R^T q, body velocity
    nu = R^T q_dot) and on the advected direction of gravity a = R^T e_3 (z points down):

        l = 1/2 <nu, M nu> + 1/2 <omega, J omega> + (m g - rhoV g) <eta, a> - rhoV g <r, a>

    Example values: m = 1, rhoV = 0.9 (slightly heavy, it sinks), M = diag(1.2, 1.8, 2.5)
    (elongated along x), J = diag(0.2, 0.4, 0.5), r = (0, 0, -0.1) (buoyancy above gravity:
    upright is stable). With rhoV = m and r = 0 the vehicle is neutral and shows the Munk moment.

    Parameters
    ----------
    diagonal : bool
        Diagonal M and J (default) or general symmetric ones (12 parameters; used to check the
        derived equations symbolically).

    Returns
    -------
    Example
        The model and the example values of its parameters, all in SI units:

        m
            vehicle mass [kg]
        rhoV
            rho |V|, the mass of displaced fluid [kg]
        g
            gravitational acceleration [m/s^2]
        M
            mass matrix including added mass [kg]: diag(m1, m2, m3), or symmetric M11..M33
        J
            inertia including added inertia [kg m^2]: diag(J1, J2, J3), or symmetric J11..J33
        r = (r1, r2, r3)
            centre of buoyancy relative to the centre of gravity, in the body frame [m]
    """
    G = SO3()
    w, eta, nu, a = _syms("omega1:4"), _syms("eta1:4"), _syms("nu1:4"), _syms("a1:4")
    m, rhoV, g = sp.symbols("m rhoV g", positive=True)
    r = _syms("r1:4")
    if diagonal:
        Mp, Jp = _syms("m1:4"), _syms("J1:4")
        M, J = sp.diag(*Mp), sp.diag(*Jp)
        Mp, Jp = list(Mp), list(Jp)
    else:
        (M, Mp), (J, Jp) = _sym_matrix("M"), _sym_matrix("J")
    nuv, wv, etav, av, rv = (sp.Matrix(x) for x in (nu, w, eta, a, r))
    ell = (nuv.T * M * nuv)[0] / 2 + (wv.T * J * wv)[0] / 2 + (m * g - rhoV * g) * (etav.T * av)[0] \
        - rhoV * g * (rv.T * av)[0]
    model = ReducedModel(G, w, ell, params=[m, rhoV, g, *Mp, *Jp, *r],
                         advected=[Advected("a", a, G.standard(), (0, 0, 1))],
                         shape=Shape(eta, nu, G.standard()),
                         name="underwater_vehicle" if diagonal else "underwater_vehicle_full",
                         algebra_name="omega")
    values = {m: 1.0, rhoV: 0.9, g: 9.81} | dict(zip(r, (0.0, 0.0, -0.1)))
    if diagonal:
        values |= dict(zip(Mp, (1.2, 1.8, 2.5))) | dict(zip(Jp, (0.2, 0.4, 0.5)))
    else:
        Mv = sp.Matrix([[1.2, 0.05, 0.0], [0.05, 1.8, 0.02], [0.0, 0.02, 2.5]])
        Jv = sp.Matrix([[0.2, 0.01, 0.0], [0.01, 0.4, 0.0], [0.0, 0.0, 0.5]])
        values |= {s: float(Mv[int(str(s)[1]) - 1, int(str(s)[2]) - 1]) for s in Mp}
        values |= {s: float(Jv[int(str(s)[1]) - 1, int(str(s)[2]) - 1]) for s in Jp}
    return Example(model, values, "underwater vehicle with added mass, gravity and buoyancy")


def planar_body_in_fluid() -> Example[ReducedModel]:
    """A planar rigid body in an ideal fluid on SE(2) (planar Kirchhoff equations).

    xi = (omega, v1, v2) body velocities, l = 1/2 (J omega^2 + m1 v1^2 + m2 v2^2) with
    J [kg m^2] and m1, m2 [kg] including added mass. With m1 != m2 the Munk moment
    (m1 - m2) v1 v2 turns the body broadside to its motion. Example: J = 0.5, m1 = 1, m2 = 2.
    """
    G = SE2()
    xi = _syms("omega v1 v2")
    J, m1, m2 = sp.symbols("J m1 m2", positive=True)
    ell = (J * xi[0]**2 + m1 * xi[1]**2 + m2 * xi[2]**2) / 2
    model = ReducedModel(G, xi, ell, params=[J, m1, m2], name="planar_body")
    return Example(model, {J: 0.5, m1: 1.0, m2: 2.0}, "planar rigid body in an ideal fluid (SE(2))")


def rigid_body_se3(gravity: bool = True) -> Example[ReducedModel]:
    """A free rigid body in space on SE(3), with its centre of mass off the body origin, under gravity.

    g = (R, p) maps body to space, xi = (omega, v) the body velocity. The kinetic energy of a body
    whose centre of mass sits at c in the body frame couples rotation and translation:

        l = 1/2 m |v + omega x c|^2 + 1/2 omega^T J_c omega - m g <a, (c, 1)>,

    with J_c the inertia about the centre of mass [kg m^2], m [kg], g [m/s^2], and the advected
    covector a = g^T (e_3, 0) = (R^T e_3, e_3 . p) in the representation rho(g) = g^{-T} on R^4,
    so that m g <a, (c, 1)> = m g e_3 . (R c + p) is the height of the centre of mass (z up).
    Example: m = 2, J_c = diag(0.3, 0.5, 0.7), c = (0.2, 0.1, -0.15). Conserved: energy, the
    spatial momentum about and along e_3 (angular e_3 . L) and the horizontal linear momentum;
    without gravity the full spatial momentum (angular and linear). Kelvin–Noether map
    ``vertical``: K(a) = (0, a_1, a_2, a_3), whose quantity <K(a_k), mu_k> is the vertical linear
    momentum; its discrete balance law loses exactly h m g per step.
    """
    G = SE3()
    w, v = _syms("omega1:4"), _syms("v1:4")
    a = _syms("a1:5")
    J = _syms("J1:4")
    c = _syms("c1:4")
    m, g = sp.symbols("m g", positive=True)
    wv, vv, cv = sp.Matrix(w), sp.Matrix(v), sp.Matrix(c)
    u = vv + hat3(wv) * cv
    ell = m * (u.T * u)[0] / 2 + sum(Ji * wi**2 for Ji, wi in zip(J, w)) / 2
    params = [*J, *c, m]
    advected, kelvin = [], {}
    if gravity:
        ell -= m * g * (sum(ai * ci for ai, ci in zip(a[:3], c)) + a[3])
        params.append(g)
        covector = representation(G, partial(_inverse_transpose, G), name="SE3 on covectors (g^-T)")
        advected = [Advected("a", a, covector, (0, 0, 1, 0))]
        # K(a) = (0, n): translation along the plane normal n = R^T e_3 is equivariant
        # (Ad_g (0, n) = (0, R n)); its Kelvin–Noether quantity is the vertical linear momentum.
        kelvin = {"vertical": (0, 0, 0, *a[:3])}
    model = ReducedModel(G, (*w, *v), ell, params=params, advected=advected, kelvin_noether=kelvin,
                         name="rigid_body_se3" if gravity else "rigid_body_se3_free", algebra_name="xi")
    values = dict(zip(J, (0.3, 0.5, 0.7))) | dict(zip(c, (0.2, 0.1, -0.15))) | {m: 2.0}
    if gravity:
        values[g] = 9.81
    return Example(model, values, "rigid body on SE(3) with offset centre of mass" + (" under gravity" if gravity else ""))
