"""dmech: derive the discrete equations of mechanics in sympy, generate C through CasADi, solve them.

Two layers, imported as subpackages::

    from dmech import derive, solvers     # the symbolic layer (sympy) and the numeric layer (CasADi, numpy)

The names most scripts use are also here: ``dmech.Model``, ``dmech.euler_lagrange``,
``dmech.compile``, ``dmech.TrajectoryProblem``, ... (the same objects as in the subpackages).
Migrating from the old top-level names is one line: ``import derive, solvers`` becomes
``from dmech import derive, solvers``.
"""
from . import derive, solvers
from .derive import (DiscreteEquations, DmechError, Model, ModelError, compose, coordinates, euler_lagrange,
                     euler_poincare, inputs, lagrange_dalembert, lagrange_dirac, models, triple_jump)
from .solvers import (BatchTrajectory, CompileError, Simulator, SolverError, Trajectory, TrajectoryProblem, compile,
                      export_c, sweep)

__version__ = "0.1.0"

__all__ = ["derive", "solvers", "models", "DmechError", "Model", "ModelError", "coordinates", "inputs",
           "DiscreteEquations", "euler_lagrange", "lagrange_dalembert", "lagrange_dirac", "euler_poincare", "compose",
           "triple_jump", "compile", "Simulator", "Trajectory", "BatchTrajectory", "SolverError", "CompileError",
           "export_c", "sweep", "TrajectoryProblem", "__version__"]
