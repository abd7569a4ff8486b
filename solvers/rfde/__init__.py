"""Linear (and linearised nonlinear) retarded delay equations (docs/delay_equations.md): the
compiled collocation solver, fundamental matrices, variation of constants in M^p and the
characteristic roots with the stability verdicts built on them."""
from ._general import GeneralRFDESolution, breaking_points, solve_rfde_general
from ._solver import (FundamentalMatrix, RFDEError, RFDESolution, RFDESolver, collocation, compile_rfde,
                      fundamental_matrix, solve_rfde)
from ._spectrum import (CharacteristicFunction, EquilibriumStability, Spectrum, StabilityChart, characteristic_roots,
                        lambert_roots, linearised_stability, stability, stability_boundary, stability_chart)
from ._voc import MpElement, MpGrid, mp_grid, riemann_partition, segment, voc_mp, voc_pointwise

__all__ = ["compile_rfde", "solve_rfde", "fundamental_matrix", "RFDESolver", "RFDESolution", "FundamentalMatrix",
           "RFDEError", "collocation", "lambert_roots", "characteristic_roots", "stability", "stability_boundary",
           "stability_chart", "Spectrum", "StabilityChart", "CharacteristicFunction", "MpElement", "mp_grid",
           "segment", "voc_pointwise", "voc_mp", "MpGrid", "riemann_partition", "EquilibriumStability",
           "linearised_stability", "GeneralRFDESolution", "breaking_points", "solve_rfde_general"]
