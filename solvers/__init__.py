"""dmech's numeric layer: compile DiscreteEquations to CasADi/C and solve them.

Public API::

    compile(eqs, backend='c'|'vm'|'auto', tol=1e-12) -> Simulator
    export_c(eqs, directory)          standalone C sources + manifest
    Simulator.run(..), .run_batch(..), .linearize(..), .step_map(..)
    Trajectory, BatchTrajectory, SolverError, CompileError
    Trajectory.plot(), animate(traj, points), animate_rigid_body(traj)   figures and animations ([plot] extra)
    sweep(target, grid=|points=, client=)   studies on every core or a Dask cluster -> xarray.Dataset
    DmechWarning, AccuracyWarning, FallbackWarning   warning categories to filter
    build_functions, StepFunctions    the CasADi Functions behind a Simulator
    Translator                        sympy -> CasADi SX
    build_library, generate_c         C generation and the compile cache
    TrajectoryProblem, tracking_lqr   DMOC trajectory optimisation (Ipopt; package solvers.ocp) and LQR tracking
    DEFAULT_IPOPT_OPTIONS, Transcription
    melnikov                          Melnikov analysis of a PlanarHamiltonian
    solve_rfde, fundamental_matrix, voc_pointwise, voc_mp, characteristic_roots,
    stability, stability_chart        linear delay equations
"""
from dmech.derive._errors import DmechError

from ._progress import AccuracyWarning, DmechWarning, FallbackWarning
from ._functions import StepFunctions, build_functions
from ._translate import TranslationError, Translator
from .native import CompileError, Library, build_library, default_cache_dir, driver_source, find_compiler, generate_c
from ._trajectory import BatchTrajectory, SolverError, Trajectory
from ._plots import plot_batch, plot_trajectory
from ._animation import animate, animate_rigid_body, mechanism_points
from ._simulate import Simulator, compile, export_c
from ._sweep import SweepInterrupted, sweep
from . import native, ocp, planar_hamiltonian, rfde
from .ocp import (DEFAULT_IPOPT_OPTIONS, LQRTracker, OptimalControlSolution, OptimizationError, TrajectoryProblem,
                  Transcription, riccati, tracking_lqr)
from .planar_hamiltonian import (Check, FamilyEnd, FirstIntegralObstruction, HomoclinicMelnikov, ManifoldSplitting,
                       MelnikovAnalysis, MelnikovError, PeriodicOrbit, Resonance, SubharmonicMelnikov, Verdict, melnikov)
from .rfde import (CharacteristicFunction, EquilibriumStability, FundamentalMatrix, GeneralRFDESolution, MpElement,
                   MpGrid, RFDEError, RFDESolution, RFDESolver, Spectrum, StabilityChart, breaking_points,
                   characteristic_roots, collocation, compile_rfde, fundamental_matrix, lambert_roots,
                   linearised_stability, mp_grid, riemann_partition, segment, solve_rfde, solve_rfde_general, stability,
                   stability_boundary, stability_chart, voc_mp, voc_pointwise)

__all__ = [
    "compile", "export_c", "Simulator", "Trajectory", "BatchTrajectory", "sweep", "SweepInterrupted", "SolverError", "CompileError",
    "TranslationError", "DmechError", "DmechWarning", "AccuracyWarning", "FallbackWarning",
    "build_functions", "StepFunctions", "Translator", "build_library", "generate_c", "Library",
    "default_cache_dir", "find_compiler", "driver_source",
    "TrajectoryProblem", "OptimalControlSolution", "OptimizationError", "DEFAULT_IPOPT_OPTIONS", "Transcription",
    "ocp", "native", "rfde",
    "tracking_lqr", "LQRTracker", "riccati",
    "melnikov", "MelnikovAnalysis", "MelnikovError", "Resonance", "SubharmonicMelnikov", "PeriodicOrbit",
    "Verdict", "Check", "FamilyEnd",
    "compile_rfde", "solve_rfde", "fundamental_matrix", "RFDESolver", "RFDESolution", "FundamentalMatrix",
    "RFDEError", "collocation", "lambert_roots", "characteristic_roots", "stability", "stability_boundary",
    "stability_chart", "Spectrum", "StabilityChart", "CharacteristicFunction", "MpElement", "mp_grid",
    "segment", "voc_pointwise", "voc_mp",
]
__all__ += ["MpGrid", "riemann_partition", "FirstIntegralObstruction", "HomoclinicMelnikov",
            "ManifoldSplitting", "EquilibriumStability", "linearised_stability",
            "GeneralRFDESolution", "breaking_points", "solve_rfde_general"]
__all__ += ["plot_trajectory", "plot_batch", "animate", "animate_rigid_body", "mechanism_points"]
