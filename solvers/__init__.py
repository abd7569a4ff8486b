"""dmech's numeric layer: compile DiscreteEquations to CasADi/C and solve them.

Public API::

    compile(eqs, backend='c'|'vm'|'auto', tol=1e-12) -> Simulator
    export_c(eqs, directory)          standalone C sources + manifest
    Simulator.run(..), .run_batch(..), .linearize(..), .step_map(..)
    Trajectory, SolverError, CompileError
    build_functions, StepFunctions    the CasADi Functions behind a Simulator
    Translator                        sympy -> CasADi SX
    build_library, generate_c         C generation and the compile cache
"""
from ._codegen import CompileError, Library, build_library, default_cache_dir, find_compiler, generate_c
from ._functions import StepFunctions, build_functions
from ._simulate import Simulator, SolverError, Trajectory, compile, driver_source, export_c
from ._translate import TranslationError, Translator

__all__ = [
    "compile", "export_c", "Simulator", "Trajectory", "SolverError", "CompileError", "TranslationError",
    "build_functions", "StepFunctions", "Translator", "build_library", "generate_c", "Library",
    "default_cache_dir", "find_compiler", "driver_source",
]
