"""Binding numeric parameter values to a model's parameter symbols (shared by every solver)."""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from derive import ModelError

__all__ = ["bind_params"]


def bind_params(symbols: Sequence[sp.Symbol], params: Mapping | None, what: str) -> tuple[dict, np.ndarray]:
    """Values for ``symbols`` from ``params`` (keys: Symbols or their names), in order.

    Returns the values by name and as a float vector; raises one :class:`derive.ModelError`
    listing every missing, unknown or non-finite parameter.
    """
    by_name = {str(k): v for k, v in dict(params or {}).items()}
    names = [str(s) for s in symbols]
    missing = [n for n in names if n not in by_name]
    unknown = [n for n in by_name if n not in names]
    problems = []
    if missing:
        problems.append(f"missing values for parameters {missing}")
    if unknown:
        problems.append(f"unknown parameters {unknown} (the model's are {names})")
    vec = np.zeros(0)
    if not problems:
        try:
            vec = np.array([float(by_name[n]) for n in names], dtype=float)
        except (TypeError, ValueError) as e:
            problems.append(f"parameter values must be numbers ({e})")
        else:
            bad = [n for n, x in zip(names, vec) if not math.isfinite(x)]
            if bad:
                problems.append(f"non-finite values for {bad}")
    if problems:
        raise ModelError(f"params for {what}", problems)
    return by_name, vec
