"""Example systems with control inputs, for trajectory optimisation."""
from __future__ import annotations

from dataclasses import replace

import sympy as sp

from dmech.derive._euler_poincare import ReducedModel
from dmech.derive._groups import SO3
from dmech.derive._model import Model, coordinates, inputs
from ._example import Example
from .lie_groups import underwater_vehicle

__all__ = ["steered_knife_edge", "satellite", "thrusted_underwater_vehicle"]


def steered_knife_edge() -> Example[Model]:
    """Knife edge (or unicycle) on a horizontal plane, pushed along its blade and steered.

    q = (x, y, phi); L = m/2 (x_dot^2 + y_dot^2) + J/2 phi_dot^2; nonholonomic constraint
    sin(phi) x_dot - cos(phi) y_dot = 0 (no sideways slip, Bloch, Nonholonomic Mechanics §1.6);
    inputs: a force F along the blade, generalised force (F cos(phi), F sin(phi)) on (x, y), and a
    steering torque tau on phi. Parameters m [kg], J [kg m^2].
    """
    q, v = coordinates("x y phi")
    F, tau = inputs("F tau")
    m, J = sp.symbols("m J", positive=True)
    L = m * (v[0]**2 + v[1]**2) / 2 + J * v[2]**2 / 2
    model = Model(q, v, lagrangian=L, params=[m, J], inputs=[F, tau],
                  forces=[F * sp.cos(q[2]), F * sp.sin(q[2]), tau],
                  nonholonomic=[sp.sin(q[2]) * v[0] - sp.cos(q[2]) * v[1]], name="steered_knife_edge")
    return Example(model, {m: 1.0, J: 0.1}, "steered knife edge on a horizontal plane (nonholonomic)")


def satellite() -> Example[ReducedModel]:
    """Rigid satellite on SO(3) with body torques: l(omega) = 1/2 omega^T J omega,
    J = diag(J1, J2, J3) [kg m^2], inputs tau = (tau1, tau2, tau3) [N m] about the body axes.

    Example values J = (1, 2, 3) (the free rigid body's).
    """
    G = SO3()
    w = tuple(sp.symbols("omega1:4", real=True))
    J = tuple(sp.symbols("J1:4", positive=True))
    tau = inputs("tau1 tau2 tau3")
    ell = sum(Ji * wi**2 for Ji, wi in zip(J, w)) / 2
    model = ReducedModel(G, w, ell, params=J, torques=tau, inputs=tau, name="satellite", algebra_name="omega")
    return Example(model, dict(zip(J, (1.0, 2.0, 3.0))), "satellite with body torques on SO(3)")


def thrusted_underwater_vehicle() -> Example[ReducedModel]:
    """The underwater vehicle of :func:`derive.models.underwater_vehicle` with thrusters: body
    forces (F1, F2, F3) [N] on the position and body torques (tau1, tau2, tau3) [N m] as inputs.

    Same Lagrangian, parameters and example values as the uncontrolled model.
    """
    base = underwater_vehicle()
    F = inputs("F1 F2 F3")
    tau = inputs("tau1 tau2 tau3")
    model = replace(base.model, forces=F, torques=tau, inputs=(*F, *tau), name="thrusted_underwater_vehicle")
    return Example(model, dict(base.params), "underwater vehicle with body-frame thrust and torque inputs")
