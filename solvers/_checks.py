"""Argument checks shared by every entry point: one validator per kind of argument.

Each returns the value as the type the callers compute with, or raises ``ValueError`` naming the
argument, what it must be and what was given. Nothing here knows about models or solvers.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = ["positive_int", "positive_real", "step_size", "step_count", "finite_real", "start_time", "finite",
           "vector", "read_only"]

_REALS = (int, float, np.integer, np.floating)


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def positive_int(value, what: str) -> int:
    """``value`` as a positive ``int`` (bools and non-integral numbers refused)."""
    if type(value) is int and value >= 1:
        return value
    if _is_bool(value) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def positive_real(value, what: str) -> float:
    """``value`` as a positive finite ``float``."""
    if type(value) is float and 0.0 < value < math.inf:
        return value
    if _is_bool(value) or not isinstance(value, _REALS) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{what} must be a positive finite number, got {value!r}")
    return float(value)


def step_size(h, what: str = "h") -> float:
    """A time step: a positive finite number."""
    return positive_real(h, what)


def step_count(steps, what: str = "steps") -> int:
    """A number of steps: a positive integer."""
    return positive_int(steps, what)


def finite_real(value, what: str) -> float:
    """A finite real number (a 0-d array or a one-element sequence too); strings and bools refused."""
    if type(value) is float and math.isfinite(value):
        return value
    message = f"{what} must be a finite real number, got {value!r}"
    if isinstance(value, (str, bytes)) or _is_bool(value):
        raise ValueError(message)
    try:
        out = float(np.asarray(value, dtype=float).reshape(()))
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if not math.isfinite(out):
        raise ValueError(message)
    return out


def start_time(t0) -> float:
    """The start time ``t0`` of a run."""
    return finite_real(t0, "t0 (the start time)")


def finite(a: np.ndarray) -> bool:
    """All entries finite (one reduction; the entry-wise test only when the sum overflows)."""
    return math.isfinite(a.sum()) or bool(np.isfinite(a).all())


def vector(a: np.ndarray, size: int, what: str, check_finite: bool = True) -> np.ndarray:
    """A float array (already converted by the caller) read as exactly ``size`` entries, no broadcasting."""
    a = np.asarray(a, dtype=float).reshape(-1)
    if a.size != size:
        raise ValueError(f"{what} has {a.size} entries, expected {size}")
    if check_finite and not finite(a):
        raise ValueError(f"{what} is not finite: {a}")
    return a


def read_only(options: Mapping[str, Any]) -> Mapping[str, Any]:
    """A library default that cannot be edited by accident (users pass options; they never edit ours)."""
    return MappingProxyType(dict(options))
