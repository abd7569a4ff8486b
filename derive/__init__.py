"""dmech's symbolic layer: models, rules and derived discrete equations (sympy only).

Public API::

    coordinates, inputs, Model, ModelError
    Rule, get_rule, midpoint, trapezoid, left, right, gauss_legendre
    DiscreteEquations, Blocks
    euler_lagrange, lagrange_dalembert
    discrete_lagrangian
    models            ready-made example systems
"""
from ._model import Model, ModelError, coordinates, inputs
from ._rules import Rule, get_rule, midpoint, trapezoid, left, right, gauss_legendre, RULES
from ._equations import Blocks, DiscreteEquations
from ._discrete_lagrangian import discrete_lagrangian, DiscreteLagrangian
from ._euler_lagrange import euler_lagrange, lagrange_dalembert, DISCRETE_CONSTRAINTS
from . import models

__all__ = [
    "Model", "ModelError", "coordinates", "inputs",
    "Rule", "get_rule", "midpoint", "trapezoid", "left", "right", "gauss_legendre", "RULES",
    "Blocks", "DiscreteEquations", "discrete_lagrangian", "DiscreteLagrangian",
    "euler_lagrange", "lagrange_dalembert", "DISCRETE_CONSTRAINTS", "models",
]
