"""Trajectory optimisation (DMOC with Ipopt), split the way rockit separates a problem from its methods.

Modules, imported one way (no cycles):

- ``_spec``: what the user asks: horizon, costs, boundary conditions, bounds, path constraints --
  all validation (sympy and numpy only)
- ``_transcription``: how discrete equations become variables and constraints: the
  :class:`Transcription` interface, position-only DMOC, state-and-unknowns
- ``_nlp``: the generic NLP: variable layout, bounds, labels, Ipopt, violation report, C
- ``_galerkin``: high-order Galerkin DMOC (Gauss–Legendre, controls at the quadrature nodes)
- ``_result``: :class:`OptimalControlSolution`, :class:`OptimizationError`
- ``_reference``: :func:`collocation_reference`: an independent continuous-time reference
  (Gauss–Legendre collocation of a hand-written ODE), to check a DMOC against
- ``_problem``: the :class:`TrajectoryProblem` façade
- ``_lqr``: :func:`tracking_lqr`: a time-varying discrete LQR around an optimum

A user-defined transcription subclasses :class:`Transcription` and is passed as
``TrajectoryProblem(eqs, ..., transcription=MyTranscription())``; see docs/optimal_control.md.
"""
from ._lqr import LQRTracker, riccati, tracking_lqr
from ._galerkin import GALERKIN_RULES, GalerkinDMOC, galerkin_equations
from ._nlp import NLP, NLPBuilder, SolveInterrupted, SolveResult
from ._problem import DEFAULT_IPOPT_OPTIONS, TRANSCRIPTIONS, TrajectoryProblem
from ._reference import CollocationReference, collocation_matrices, collocation_reference
from ._result import OptimalControlSolution, OptimizationError
from ._spec import ProblemSpec, StepSymbols, WaistStructure, waist_structure
from ._transcription import (Outputs, PositionDMOC, StateUnknowns, Transcription, WaistTranscription,
                             residual_and_update)

__all__ = ["tracking_lqr", "LQRTracker", "riccati", "TrajectoryProblem", "OptimalControlSolution", "OptimizationError", "DEFAULT_IPOPT_OPTIONS",
           "TRANSCRIPTIONS", "Transcription", "GalerkinDMOC", "galerkin_equations", "GALERKIN_RULES", "WaistTranscription", "PositionDMOC", "StateUnknowns", "Outputs",
           "ProblemSpec", "StepSymbols", "WaistStructure", "waist_structure", "NLPBuilder", "NLP", "SolveResult", "SolveInterrupted",
           "residual_and_update",
           "collocation_reference", "CollocationReference", "collocation_matrices"]
