from __future__ import annotations

from typing import NamedTuple

import sympy as sp

from dmech.derive._model import Model


class Example(NamedTuple):
    """A ready model and example parameter values (keys are the model's parameter symbols)."""

    model: Model
    params: dict[sp.Symbol, float]
    description: str = ""
