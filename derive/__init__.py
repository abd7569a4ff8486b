"""dmech's symbolic layer: models, rules and derived discrete equations (sympy only).

Public API::

    coordinates, inputs, Model, ModelError
    from_mechanics    a Model from sympy.physics.mechanics (dynamicsymbols, frames, bodies, loads)
    Rule, get_rule, midpoint, trapezoid, left, right, gauss_legendre
    DiscreteEquations, Blocks
    euler_lagrange, lagrange_dalembert
    discrete_lagrangian
    SO2, SO3, SE2, SE3, Rn, product, representation, cayley, expmap, group_map   Lie groups
    ReducedModel, Advected, Shape, euler_poincare                                 discrete Euler–Poincaré
    lagrange_dirac, dirac_principle                                               (±) Lagrange–Dirac
    compose, triple_jump                                       symmetric composition (orders 4, 6)
    PlanarHamiltonian, FourierModes, ThetaTail                                    Melnikov analysis
    LinearRFDE, History, method_of_steps                                          delay equations
    models            ready-made example systems
"""
from ._errors import DmechError
from ._model import Model, ModelError, coordinates, from_mechanics, inputs
from ._rules import Rule, get_rule, midpoint, trapezoid, left, right, gauss_legendre, RULES
from ._equations import Blocks, DiscreteEquations
from ._discrete_lagrangian import discrete_lagrangian, DiscreteLagrangian
from ._euler_lagrange import euler_lagrange, lagrange_dalembert, DISCRETE_CONSTRAINTS
from ._dirac import lagrange_dirac, dirac_principle, DiracPrinciple
from ._melnikov import PlanarHamiltonian, FourierModes, ThetaTail
from ._rfde import LinearRFDE, History, StepsSolution, method_of_steps
from ._rfde import NonlinearRFDE
from ._groups import (MatrixGroup, Representation, representation, direct_sum, SO2, SO3, SE2, SE3, Rn,
                      product)
from ._group_maps import GroupMap, cayley, expmap, group_map
from ._euler_poincare import Advected, Shape, ReducedModel, euler_poincare, EP_RULES
from ._compose import compose, triple_jump, COMPOSITIONS
from . import _groups as groups, _group_maps as maps
from . import models

__all__ = [
    "DmechError", "Model", "ModelError", "coordinates", "inputs", "from_mechanics",
    "Rule", "get_rule", "midpoint", "trapezoid", "left", "right", "gauss_legendre", "RULES",
    "Blocks", "DiscreteEquations", "discrete_lagrangian", "DiscreteLagrangian",
    "euler_lagrange", "lagrange_dalembert", "DISCRETE_CONSTRAINTS", "models",
    "MatrixGroup", "Representation", "representation", "direct_sum", "SO2", "SO3", "SE2", "SE3", "Rn",
    "product", "GroupMap", "cayley", "expmap", "group_map", "Advected", "Shape", "ReducedModel",
    "euler_poincare", "EP_RULES", "groups", "maps", "compose", "triple_jump", "COMPOSITIONS",
    "lagrange_dirac", "dirac_principle", "DiracPrinciple",
    "PlanarHamiltonian", "FourierModes", "ThetaTail",
    "LinearRFDE", "History", "StepsSolution", "method_of_steps", "NonlinearRFDE",
]
