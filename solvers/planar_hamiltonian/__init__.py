"""Melnikov analysis of periodically perturbed planar Hamiltonian systems (docs/melnikov.md).

``melnikov(model, params, centre)`` returns a :class:`MelnikovAnalysis`: the family of periodic
orbits and its period function, resonances and subharmonic Melnikov functions, the homoclinic
Melnikov function and the integrability verdicts.
"""
from ._analysis import MelnikovAnalysis, melnikov
from ._results import (Check, FamilyEnd, FirstIntegralObstruction, HomoclinicMelnikov, ManifoldSplitting, MelnikovError,
                       PeriodicOrbit, Resonance, SubharmonicMelnikov, Verdict)

__all__ = ["melnikov", "MelnikovAnalysis", "MelnikovError", "Resonance", "SubharmonicMelnikov", "PeriodicOrbit",
           "Verdict", "Check", "FamilyEnd", "FirstIntegralObstruction", "HomoclinicMelnikov", "ManifoldSplitting"]
