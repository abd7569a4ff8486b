"""Non-autonomous example systems (``Model(..., time=t)``): periodically driven pendulums and a
knife edge whose blade is turned at a prescribed rate."""
from __future__ import annotations

import sympy as sp

from dmech.derive._model import Model, coordinates
from ._example import Example

__all__ = ["driven_pendulum", "kapitza_pendulum", "moving_pivot_pendulum", "turned_blade"]


def _time() -> sp.Symbol:
    return sp.Symbol("t", real=True)


def driven_pendulum() -> Example[Model]:
    """Pendulum with a periodic torque A cos(omega t) (time-dependent force).

    L = m l^2 theta_dot^2 / 2 + m g l cos(theta), F = A cos(omega t); continuous equation
    m l^2 theta'' = -m g l sin(theta) + A cos(omega t).
    """
    (th,), (w,) = coordinates("theta")
    t = _time()
    m, l, g, om = sp.symbols("m l g omega", positive=True)
    A = sp.Symbol("A", real=True)     # any torque amplitude, 0 included
    L = m * l**2 * w**2 / 2 + m * g * l * sp.cos(th)
    model = Model((th,), (w,), lagrangian=L, params=[m, l, g, A, om], forces=[A * sp.cos(om * t)], time=t,
                  name="driven_pendulum")
    return Example(model, {m: 1.0, l: 1.0, g: 9.81, A: 0.8, om: 3.0}, "pendulum with torque A cos(omega t)")


def kapitza_pendulum() -> Example[Model]:
    """Pendulum whose pivot oscillates vertically, y_p(t) = a cos(omega t) (time-dependent Lagrangian).

    The bob is at (l sin(theta), y_p(t) - l cos(theta)); L = T - V in the angle, explicitly
    time-dependent through y_p'(t). Continuous equation theta'' = -(g + y_p''(t)) sin(theta) / l:
    for a^2 omega^2 > 2 g l the inverted position is stable (Kapitza).
    """
    (th,), (w,) = coordinates("theta")
    t = _time()
    m, l, g, om = sp.symbols("m l g omega", positive=True)
    a = sp.Symbol("a", nonnegative=True)     # a = 0: the pivot at rest
    yp = a * sp.cos(om * t)
    vx = l * sp.cos(th) * w
    vy = sp.diff(yp, t) + l * sp.sin(th) * w
    L = m * (vx**2 + vy**2) / 2 - m * g * (yp - l * sp.cos(th))
    model = Model((th,), (w,), lagrangian=L, params=[m, l, g, a, om], time=t, name="kapitza_pendulum")
    return Example(model, {m: 1.0, l: 1.0, g: 9.81, a: 0.1, om: 3.0}, "pendulum with a vertically oscillating pivot")


def moving_pivot_pendulum() -> Example[Model]:
    """The pendulum of :func:`kapitza_pendulum` in Cartesian coordinates with the moving holonomic
    constraint x^2 + (y - a cos(omega t))^2 = l^2 (a rheonomic constraint)."""
    q, v = coordinates("x y")
    t = _time()
    m, l, g, a, om = sp.symbols("m l g a omega", positive=True)
    L = m * (v[0]**2 + v[1]**2) / 2 - m * g * q[1]
    phi = q[0]**2 + (q[1] - a * sp.cos(om * t))**2 - l**2
    model = Model(q, v, lagrangian=L, params=[m, l, g, a, om], holonomic=[phi], time=t, name="moving_pivot")
    return Example(model, {m: 1.0, l: 1.0, g: 9.81, a: 0.1, om: 3.0}, "pendulum on a moving pivot (Cartesian)")


def turned_blade() -> Example[Model]:
    """A particle on an inclined plane with a knife edge turned at the rate omega:
    sin(omega t) x' - cos(omega t) y' = 0 (a time-dependent nonholonomic constraint).

    L = m (x'^2 + y'^2)/2 - m g sin(alpha) x. The speed s along the blade obeys
    s' = -g sin(alpha) cos(omega t), which gives the trajectory in closed form.
    """
    q, v = coordinates("x y")
    t = _time()
    m, g, alpha, om = sp.symbols("m g alpha omega", positive=True)
    L = m * (v[0]**2 + v[1]**2) / 2 - m * g * sp.sin(alpha) * q[0]
    model = Model(q, v, lagrangian=L, params=[m, g, alpha, om],
                  nonholonomic=[sp.sin(om * t) * v[0] - sp.cos(om * t) * v[1]], time=t, name="turned_blade")
    return Example(model, {m: 1.0, g: 9.81, alpha: 0.3, om: 1.3}, "knife edge turned at a constant rate")
