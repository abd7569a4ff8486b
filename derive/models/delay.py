"""Example linear delay equations (RFDEs) with documented example parameter values.

Each function returns a :class:`DelayExample`: the model, example parameter values, an initial
history in M^p and a description. Nothing here is a default inside the toolkit.
"""
from __future__ import annotations

from typing import NamedTuple

import sympy as sp

from dmech.derive._rfde import History, LinearRFDE, NonlinearRFDE

__all__ = ["DelayExample", "negative_feedback", "hayes", "delayed_oscillator", "step_history", "NonlinearExample",
           "hutchinson"]


class NonlinearExample(NamedTuple):
    """A nonlinear RFDE (derive.NonlinearRFDE) with example parameter values."""

    model: NonlinearRFDE
    params: dict
    description: str = ""


class DelayExample(NamedTuple):
    """A ready RFDE, example parameter values, an initial history and a description."""

    model: LinearRFDE
    params: dict
    history: History
    description: str = ""


THETA = sp.Symbol("theta", real=True)
T = sp.Symbol("t", real=True)


def negative_feedback(forced: bool = False) -> DelayExample:
    """x'(t) = -a x(t - 1) (+ F sin(w t) if ``forced``).

    The zero solution is asymptotically stable iff 0 < a < pi/2: the rightmost roots of
    lambda + a e^{-lambda} = 0 are lambda = W_0(-a) (Lambert W), a pair crossing the imaginary
    axis at +- i pi/2 when a = pi/2; at a = 1/e the rightmost root -1 is double.
    History: constant 1 (so the exact solution is piecewise polynomial: 1 - a t on [0, 1], ...).
    """
    a = sp.Symbol("a", real=True)
    params, values = [a], {a: 1.2}
    f = None
    if forced:
        F, w = sp.symbols("F omega", real=True)
        f, params, values = [F * sp.sin(w * T)], [a, F, w], {a: 1.2, F: 0.5, w: 2.0}
    model = LinearRFDE(A0=[[0]], delays=[(1, [[-a]])], forcing=f, t=T, params=params,
                       name="neg_feedback_f" if forced else "neg_feedback")
    return DelayExample(model, values, History.continuous([1], THETA),
                        "x' = -a x(t-1): stable iff a < pi/2")


def hayes(forced: bool = False) -> DelayExample:
    """Hayes' equation x'(t) = a x(t) + b x(t - 1) (+ a piecewise-constant forcing if ``forced``).

    Stable iff a < 1 and a < -b < sqrt(a^2 + w^2), w in (0, pi) solving w = a tan(w) (w = pi/2 at
    a = 0): the boundary is the line b = -a (a real root through 0) and the curve
    a = w cot(w), b = -w / sin(w) (a pair through +- i w). Roots: lambda = a + W_k(b e^{-a}).
    The example history jumps (see :func:`step_history`); the forcing, if any, is 1 on [0, 3/2)
    and 0 after.
    """
    a, b = sp.symbols("a b", real=True)
    f = [sp.Piecewise((1, T < sp.Rational(3, 2)), (0, True))] if forced else None
    model = LinearRFDE(A0=[[a]], delays=[(1, [[b]])], forcing=f, t=T, params=[a, b],
                       name="hayes_f" if forced else "hayes")
    return DelayExample(model, {a: -0.5, b: -1.0}, step_history(),
                        "Hayes equation x' = a x + b x(t-1)")


def step_history() -> History:
    """A discontinuous scalar history in M^p: phi(0) = 1, phi = -1 on [-1, -1/2), 1/2 on [-1/2, 0).

    The value at 0 differs from the limit of the L^p part (an element of M^p, not of C).
    """
    seg = sp.Piecewise((-1, THETA < -sp.Rational(1, 2)), (sp.Rational(1, 2), True))
    return History(value0=[1], segment=[seg], theta=THETA)


def delayed_oscillator(forced: bool = False) -> DelayExample:
    """A damped oscillator with distributed delayed feedback (two-dimensional, q = x, v = x'):

        x' = v,   v' = -x - c v - k int_{-1}^0 e^{theta} x(t + theta) dtheta  (+ F cos(t) if forced).

    Parameters c (damping) and k (feedback gain through an exponentially fading memory of
    length 1). History (M^p data, jumps at theta = -1/2 and at 0): phi(0) = (1, 0),
    phi(theta) = (1 + theta, 1) on [-1, -1/2), (1/2, -1) on [-1/2, 0).
    """
    c, k = sp.symbols("c k", real=True)
    A0 = [[0, 1], [-1, -c]]
    B = sp.Matrix([[0, 0], [-k * sp.exp(THETA), 0]])
    params, values = [c, k], {c: 0.3, k: 1.5}
    f = None
    if forced:
        F = sp.Symbol("F", real=True)
        f, params, values = [0, F * sp.cos(T)], [c, k, F], {c: 0.3, k: 1.5, F: 0.4}
    hist = History(value0=[1, 0],
                   segment=[sp.Piecewise((1 + THETA, THETA < -sp.Rational(1, 2)), (sp.Rational(1, 2), True)),
                            sp.Piecewise((1, THETA < -sp.Rational(1, 2)), (-1, True))],
                   theta=THETA)
    model = LinearRFDE(A0=A0, distributed=[(B, THETA, 1)], forcing=f, t=T, params=params,
                       name="delayed_osc_f" if forced else "delayed_osc")
    return DelayExample(model, values, hist, "oscillator with distributed delayed feedback")


def hutchinson() -> NonlinearExample:
    """Hutchinson's delayed logistic equation x' = r x(t) (1 - x(t - tau)/K).

    Equilibria 0 (unstable: lambda = r) and K; the linearisation at K is y' = -r y(t - tau),
    asymptotically stable iff r tau < pi/2 (a Hopf bifurcation at r tau = pi/2).
    """
    u, ud = sp.symbols("u u_tau", real=True)
    r, tau, K = sp.symbols("r tau K", positive=True)
    model = NonlinearRFDE(x=[u], delays=[(tau, [ud])], rhs=[r * u * (1 - ud / K)], params=[r, tau, K], name="hutchinson")
    return NonlinearExample(model, {r: 1.0, tau: 1.0, K: 2.0}, "Hutchinson x' = r x (1 - x(t - tau)/K)")
