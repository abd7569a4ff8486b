"""Nonholonomic and degenerate example systems for the Lagrange–Dirac route.

Nonholonomic: Chaplygin sled, vertical rolling disk, nonholonomic particle (z_dot = y x_dot).
Degenerate (singular d2L/dv2, built with ``allow_degenerate=True``): LC circuits with Kirchhoff's
current law as the constraint distribution, and the Lotka–Volterra system as L = theta(q).q_dot - H(q).
"""
from __future__ import annotations

import sympy as sp

from dmech.derive._errors import no_strings
from dmech.derive._model import Model, coordinates
from ._example import Example

__all__ = ["chaplygin_sled", "rolling_disk", "nonholonomic_particle", "lc_circuit", "lc_two_loops",
           "lotka_volterra", "lotka_volterra_hamiltonian"]


def chaplygin_sled() -> Example[Model]:
    """Chaplygin sled (Bloch, Nonholonomic Mechanics §1.7): a rigid body on a knife edge.

    q = (x, y, theta): (x, y) the contact point, theta the heading; the centre of mass lies at
    distance a ahead of the contact point, m the mass, I the inertia about the centre of mass.
    L = m/2 [(x_dot - a sin(theta) theta_dot)^2 + (y_dot + a cos(theta) theta_dot)^2] + I/2 theta_dot^2,
    constraint -sin(theta) x_dot + cos(theta) y_dot = 0. Energy is conserved and, for a > 0, the
    angular velocity decays and the sled tends to a straight line.
    """
    q, v = coordinates("x y theta")
    m, I, a = sp.symbols("m I a", positive=True)
    th, xd, yd, w = q[2], v[0], v[1], v[2]
    L = m / 2 * ((xd - a * sp.sin(th) * w)**2 + (yd + a * sp.cos(th) * w)**2) + I / 2 * w**2
    model = Model(q, v, lagrangian=L, params=[m, I, a], nonholonomic=[-sp.sin(th) * xd + sp.cos(th) * yd],
                  name="chaplygin_sled")
    return Example(model, {m: 1.0, I: 0.2, a: 0.5}, "Chaplygin sled",
                   points=((q[0], q[1]), (q[0] + a * sp.cos(th), q[1] + a * sp.sin(th))))   # contact point, centre of mass


def rolling_disk() -> Example[Model]:
    """Vertical disk rolling without slipping on a plane (Bloch §1.4).

    q = (x, y, theta, phi): contact point, rolling angle, heading. L = m/2 (x_dot^2 + y_dot^2)
    + I/2 theta_dot^2 + J/2 phi_dot^2, constraints x_dot = R cos(phi) theta_dot,
    y_dot = R sin(phi) theta_dot. Exact motion: theta_dot = omega and phi_dot = Omega constant,
    x = x0 + R omega/Omega (sin phi - sin phi0), y = y0 - R omega/Omega (cos phi - cos phi0).
    """
    q, v = coordinates("x y theta phi")
    m, I, J, R = sp.symbols("m I J R", positive=True)
    L = m / 2 * (v[0]**2 + v[1]**2) + I / 2 * v[2]**2 + J / 2 * v[3]**2
    model = Model(q, v, lagrangian=L, params=[m, I, J, R],
                  nonholonomic=[v[0] - R * sp.cos(q[3]) * v[2], v[1] - R * sp.sin(q[3]) * v[2]],
                  name="rolling_disk")
    return Example(model, {m: 1.0, I: 0.125, J: 0.0625, R: 0.5}, "vertical rolling disk (I = mR^2/2, J = mR^2/4)")


def nonholonomic_particle() -> Example[Model]:
    """Particle in R^3 with the constraint z_dot = y x_dot in a harmonic potential (Bloch §1.3).

    L = m/2 (x_dot^2 + y_dot^2 + z_dot^2) - k/2 (x^2 + y^2).
    """
    q, v = coordinates("x y z")
    m, k = sp.symbols("m k", positive=True)
    L = m / 2 * sum(vi**2 for vi in v) - k / 2 * (q[0]**2 + q[1]**2)
    model = Model(q, v, lagrangian=L, params=[m, k], nonholonomic=[v[2] - q[1] * v[0]],
                  name="nonholonomic_particle")
    return Example(model, {m: 1.0, k: 1.0}, "nonholonomic particle z_dot = y x_dot")


def lc_circuit() -> Example[Model]:
    """Series LC loop with branch charges q = (qL, qC) (Yoshimura & Marsden 2006, §6).

    L = l/2 qL_dot^2 - qC^2/(2 C) is degenerate (no qC_dot term). Kirchhoff's current law for the
    series loop, qL_dot - qC_dot = 0, is the constraint distribution; the loop oscillates with
    omega = 1/sqrt(l C).
    """
    q, v = coordinates("qL qC")
    l, C = sp.symbols("l C", positive=True)
    L = l / 2 * v[0]**2 - q[1]**2 / (2 * C)
    model = Model(q, v, lagrangian=L, params=[l, C], nonholonomic=[v[0] - v[1]], name="lc_circuit",
                  allow_degenerate=True)
    return Example(model, {l: 1.0, C: 0.25}, "series LC circuit (degenerate Lagrangian, KCL constraint)")


def lc_two_loops() -> Example[Model]:
    """Two LC loops coupled through a shared capacitor Cc; branches (qL1, qC1, qL2, qC2, qCc).

    L = l1/2 qL1_dot^2 + l2/2 qL2_dot^2 - qC1^2/(2 C1) - qC2^2/(2 C2) - qCc^2/(2 Cc) (rank 2 of 5).
    Kirchhoff's current law: qL1_dot = qC1_dot, qL2_dot = qC2_dot (series), qCc_dot = qL1_dot - qL2_dot
    (the node where the loops meet). With loop charges Q = (Q1, Q2) the dynamics are
    diag(l1, l2) Q'' + K Q = const, K = [[1/C1 + 1/Cc, -1/Cc], [-1/Cc, 1/C2 + 1/Cc]].
    """
    q, v = coordinates("qL1 qC1 qL2 qC2 qCc")
    l1, l2, C1, C2, Cc = sp.symbols("l1 l2 C1 C2 Cc", positive=True)
    L = l1 / 2 * v[0]**2 + l2 / 2 * v[2]**2 - q[1]**2 / (2 * C1) - q[3]**2 / (2 * C2) - q[4]**2 / (2 * Cc)
    kcl = [v[0] - v[1], v[2] - v[3], v[4] - v[0] + v[2]]
    model = Model(q, v, lagrangian=L, params=[l1, l2, C1, C2, Cc], nonholonomic=kcl, name="lc_two_loops",
                  allow_degenerate=True)
    return Example(model, {l1: 1.0, l2: 0.5, C1: 1.0, C2: 0.5, Cc: 2.0},
                   "two LC loops coupled by a capacitor (degenerate, 3 KCL constraints)")


def lotka_volterra_hamiltonian(x, y, a, b, c, d):
    """H(x, y) = d x - c ln x + b y - a ln y, conserved by x' = x(a - b y), y' = y(d x - c)."""
    no_strings((x, y, a, b, c, d), "lotka_volterra_hamiltonian")   # sp.log would sympify a string
    return d * x - c * sp.log(x) + b * y - a * sp.log(y)


def lotka_volterra(log_coordinates: bool = True) -> Example[Model]:
    """Lotka–Volterra x' = x(a - b y), y' = y(d x - c) as a Lagrangian linear in velocities.

    L = theta(q).q_dot - H(q); its Euler–Lagrange equations Omega q_dot = -grad H with
    Omega = d theta are the Lotka–Volterra equations, and d2L/dv2 = 0 (degenerate).

    Parameters
    ----------
    log_coordinates : bool
        True (default): q = (u, w) = (ln x, ln y), theta = (-w/2, u/2), H = d e^u - c u + b e^w - a w.
        theta is linear, so the midpoint discrete Lagrangian gives a one-step (symplectic midpoint)
        map. False: q = (x, y), theta = (-ln(y)/(2x), ln(x)/(2y)); theta is nonlinear and the
        two-step variational recursion carries a parasitic mode that grows (Rowley & Marsden 2002;
        measured in docs/lagrange_dirac.md) -- kept to show that limitation.
    """
    a, b, c, d = sp.symbols("a b c d", positive=True)
    if log_coordinates:
        q, v = coordinates("u w")
        u, w = q
        theta = (-w / 2, u / 2)
        H = d * sp.exp(u) - c * u + b * sp.exp(w) - a * w
        name = "lotka_volterra"
    else:
        q, v = coordinates("x y")
        x, y = q
        theta = (-sp.log(y) / (2 * x), sp.log(x) / (2 * y))
        H = lotka_volterra_hamiltonian(x, y, a, b, c, d)
        name = "lotka_volterra_xy"
    L = theta[0] * v[0] + theta[1] * v[1] - H
    model = Model(q, v, lagrangian=L, params=[a, b, c, d], name=name, allow_degenerate=True)
    return Example(model, {a: 2 / 3, b: 4 / 3, c: 1.0, d: 1.0},
                   "Lotka–Volterra (L = theta.q_dot - H" + (", q = (ln x, ln y))" if log_coordinates else ", q = (x, y))"))
