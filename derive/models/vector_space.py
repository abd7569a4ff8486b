"""Example systems on R^n (pendulums, knife edge, cart-pole)."""
from __future__ import annotations

import sympy as sp

from dmech.derive._model import Model, coordinates, inputs
from ._example import Example

__all__ = ["pendulum", "double_pendulum", "pendulum_chain", "spherical_pendulum", "knife_edge", "cart_pole"]


def pendulum() -> Example[Model]:
    """Planar pendulum, angle theta from the downward vertical.

    L = m l^2 theta_dot^2 / 2 + m g l cos(theta); parameters m [kg], l [m], g [m/s^2].
    """
    (th,), (w,) = coordinates("theta")
    m, l, g = sp.symbols("m l g", positive=True)
    L = m * l**2 * w**2 / 2 + m * g * l * sp.cos(th)
    return Example(Model((th,), (w,), lagrangian=L, params=[m, l, g], name="pendulum"),
                   {m: 1.0, l: 1.0, g: 9.81}, "planar pendulum",
                   points=((sp.S.Zero, sp.S.Zero), (l * sp.sin(th), -l * sp.cos(th))))


def pendulum_chain(n: int, name: str | None = None) -> Example[Model]:
    """Planar chain of n point masses on massless rods (absolute angles from the vertical).

    Link i has mass m_i and length l_i; gravity g. ``pendulum_chain(2)`` is the double pendulum.
    """
    if n < 1:
        raise ValueError("pendulum_chain(n) needs n >= 1")
    q, v = coordinates(" ".join(f"theta{i + 1}" for i in range(n)))
    m = sp.symbols(f"m1:{n + 1}", positive=True)
    l = sp.symbols(f"l1:{n + 1}", positive=True)
    g = sp.Symbol("g", positive=True)
    y, xd, yd = [], [], []   # partial sums; T and V are summed once (adding term by term re-sorted them n times)
    T, V = [], []
    for i in range(n):
        y.append(-l[i] * sp.cos(q[i]))
        xd.append(l[i] * sp.cos(q[i]) * v[i])
        yd.append(l[i] * sp.sin(q[i]) * v[i])
        T.append(m[i] * (sp.Add(*xd)**2 + sp.Add(*yd)**2) / 2)
        V.append(m[i] * g * sp.Add(*y))
    T, V = sp.Add(*T), sp.Add(*V)
    params = [*m, *l, g]
    values = {s: 1.0 for s in (*m, *l)} | {g: 9.81}
    model = Model(q, v, lagrangian=T - V, params=params, name=name or f"chain{n}")
    xs = [sp.Add(*(l[j] * sp.sin(q[j]) for j in range(i + 1))) for i in range(n)]
    points = ((sp.S.Zero, sp.S.Zero), *((x_, sp.Add(*y[:i + 1])) for i, x_ in enumerate(xs)))   # pivot, bobs
    return Example(model, values, f"{n}-link planar pendulum chain", points=points)


def double_pendulum() -> Example[Model]:
    """Double pendulum (point masses m1, m2 on rods l1, l2; absolute angles)."""
    return pendulum_chain(2, name="double_pendulum")


def spherical_pendulum() -> Example[Model]:
    """Point mass in R^3 on a rod of length l: holonomic constraint |q|^2 - l^2 = 0, z up."""
    q, v = coordinates("x y z")
    m, l, g = sp.symbols("m l g", positive=True)
    L = m * sum(vi**2 for vi in v) / 2 - m * g * q[2]
    model = Model(q, v, lagrangian=L, params=[m, l, g],
                  holonomic=[sum(qi**2 for qi in q) - l**2], name="spherical_pendulum")
    return Example(model, {m: 1.0, l: 1.0, g: 9.81}, "spherical pendulum (holonomic)")


def knife_edge() -> Example[Model]:
    """Knife edge on a plane inclined at angle alpha (Bloch, Nonholonomic Mechanics §1.6).

    L = m/2 (x_dot^2 + y_dot^2) + J/2 phi_dot^2 + m g sin(alpha) x, constraint
    sin(phi) x_dot - cos(phi) y_dot = 0. From rest at the origin with phi_dot = omega the exact
    motion is x = g sin(alpha)/(2 omega^2) sin^2(omega t),
    y = g sin(alpha)/(2 omega^2) (omega t - sin(2 omega t)/2), phi = omega t.
    """
    q, v = coordinates("x y phi")
    m, J, g, alpha = sp.symbols("m J g alpha", positive=True)
    L = m * (v[0]**2 + v[1]**2) / 2 + J * v[2]**2 / 2 + m * g * sp.sin(alpha) * q[0]
    model = Model(q, v, lagrangian=L, params=[m, J, g, alpha],
                  nonholonomic=[sp.sin(q[2]) * v[0] - sp.cos(q[2]) * v[1]], name="knife_edge")
    return Example(model, {m: 1.0, J: 1.0, g: 9.81, alpha: 0.3}, "knife edge on an inclined plane")


def acrobot() -> Example[Model]:
    """Acrobot: a double pendulum actuated at the elbow only (Spong, IEEE Control Systems 15(1),
    1995), with point masses m1, m2 at the ends of massless links l1, l2.

    q = (theta1, theta2): theta1 the shoulder angle from the downward vertical, theta2 the elbow
    angle relative to link 1; the input u is the elbow torque (generalised forces (0, u)). Hanging
    at rest is q = (0, 0), balanced upright q = (pi, 0).
    """
    q, v = coordinates("theta1 theta2")
    (u,) = inputs("u")
    m1, m2, l1, l2, g = sp.symbols("m1 m2 l1 l2 g", positive=True)
    th1, th2 = q
    elbow = (l1 * sp.sin(th1), -l1 * sp.cos(th1))
    tip = (elbow[0] + l2 * sp.sin(th1 + th2), elbow[1] - l2 * sp.cos(th1 + th2))
    w1, w12 = v[0], v[0] + v[1]
    T = m1 * l1**2 * w1**2 / 2 + m2 * ((l1 * sp.cos(th1) * w1 + l2 * sp.cos(th1 + th2) * w12)**2
                                       + (l1 * sp.sin(th1) * w1 + l2 * sp.sin(th1 + th2) * w12)**2) / 2
    V = m1 * g * elbow[1] + m2 * g * tip[1]
    model = Model(q, v, lagrangian=T - V, params=[m1, m2, l1, l2, g], forces=[0, u], inputs=[u], name="acrobot")
    return Example(model, {m1: 1.0, m2: 1.0, l1: 1.0, l2: 1.0, g: 9.81}, "acrobot (Spong 1995)",
                   points=((sp.S.Zero, sp.S.Zero), elbow, tip))   # shoulder, elbow, tip


def cart_pole() -> Example[Model]:
    """Cart-pole (Kelly, SIAM Review 59(4) 2017, §6 and Appendix E), horizontal force u on the cart.

    q = (x, theta), theta = 0 hanging down; cart mass m1, pole point mass m2 at length l.
    Kelly's values: m1 = 1 kg, m2 = 0.3 kg, l = 0.5 m, g = 9.81 m/s^2.
    """
    q, v = coordinates("x theta")
    (u,) = inputs("u")
    m1, m2, l, g = sp.symbols("m1 m2 l g", positive=True)
    x, th = q
    xd, thd = v
    px_d = xd + l * sp.cos(th) * thd
    py_d = l * sp.sin(th) * thd
    T = m1 * xd**2 / 2 + m2 * (px_d**2 + py_d**2) / 2
    V = -m2 * g * l * sp.cos(th)
    model = Model(q, v, lagrangian=T - V, params=[m1, m2, l, g], forces=[u, 0], inputs=[u], name="cart_pole")
    return Example(model, {m1: 1.0, m2: 0.3, l: 0.5, g: 9.81}, "cart-pole (Kelly 2017)",
                   points=((x, sp.S.Zero), (x + l * sp.sin(th), -l * sp.cos(th))))   # cart, pole tip
