from __future__ import annotations

from typing import Generic, NamedTuple, TypeVar

import sympy as sp

M = TypeVar("M")   # the model's class: Model, or ReducedModel for the Lie-group examples


class Example(NamedTuple, Generic[M]):
    """A ready model and example parameter values (keys are the model's parameter symbols).

    ``points``, when given, is what an animation draws (``solvers.animate(traj, example)``): for a
    model on R^n, planar points (x, y) as sympy expressions of the coordinates ``model.q`` and the
    parameters, joined in order (a chain's pivot and bobs, a cart and its pole's tip); for a model
    on SO(3), points (x, y, z) of the body in its own frame (expressions of the parameters), drawn
    rotated by g_k with the body axes.
    """

    model: M
    params: dict[sp.Symbol, float]
    description: str = ""
    points: tuple[tuple[sp.Expr, ...], ...] | None = None
