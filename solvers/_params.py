"""Binding numeric parameter values to a model's parameter symbols (shared by every solver).

A :class:`ParamBinder` is prepared once per compiled object: it maps each parameter Symbol and
its name to its position, so binding values at call time is a dictionary look-up per value and
never calls sympy (printing a Symbol to find its name costs microseconds each).
"""
from __future__ import annotations

import math
from collections import abc
from numbers import Real
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from dmech.derive import ModelError

__all__ = ["ParamBinder", "bind_params", "real_array"]


class ParamBinder:
    """Parameter values in a fixed order from a mapping keyed by Symbols or their names.

    Parameters
    ----------
    symbols : sequence of Symbol
        The parameters, in the order of the vector :meth:`vector` returns.
    what : str
        Names the owner in error messages (e.g. the model's name).
    """

    def __init__(self, symbols: Sequence[sp.Symbol], what: str):
        self.symbols = tuple(symbols)
        self.names = tuple(str(s) for s in self.symbols)
        self.what = what
        self._index: dict = {}
        self._by_id = {id(s): i for i, s in enumerate(self.symbols)}   # no sympy hashing per call
        for i, (s, n) in enumerate(zip(self.symbols, self.names)):
            self._index[s] = i
            self._index.setdefault(n, i)
        self._by_name = {n: i for i, n in reversed(list(enumerate(self.names)))}
        #: (position, what the symbol is declared to be, test) for parameters with sign or integer
        #: assumptions: sympy may have simplified with them (sqrt(m**2) -> m), so the equations do
        #: not hold for values outside them. Usually empty: nothing to do per call.
        self._assumed = [(i, what, test) for i, s in enumerate(self.symbols) for what, test in _declared(s)]

    def __reduce__(self):
        return (ParamBinder, (self.symbols, self.what))

    def position(self, key):
        i = self._by_id.get(id(key))
        if i is not None and self.symbols[i] is key:
            return i
        i = self._index.get(key)
        if i is None and isinstance(key, sp.Basic):   # another Symbol object with the same name
            i = self._index.get(str(key))
        return i

    def vector(self, params: Mapping | None) -> np.ndarray:
        """The values as a float vector; raises one :class:`derive.ModelError` listing every
        missing, unknown, repeated, non-numeric or non-finite parameter."""
        return np.array(self.values(params), dtype=float)

    def values(self, params: Mapping | None) -> list[float]:
        """The values as a list of floats, checked as by :meth:`vector`."""
        n = len(self.names)
        if type(params) is dict and len(params) == n:   # the common case: every value a float, once
            values = [None] * n
            by_id, by_name, symbols = self._by_id, self._by_name, self.symbols
            for key, val in params.items():
                i = by_id.get(id(key))
                if i is None or symbols[i] is not key:
                    i = by_name.get(key) if type(key) is str else None
                if i is None or values[i] is not None or type(val) is not float:
                    break
                values[i] = val
            else:
                if all(map(math.isfinite, values)) and not self._violations(values):
                    return values
        return self.bind(params)[1].tolist()

    def _violations(self, values) -> list[str]:
        """Values that contradict their symbol's declared assumptions (see ``_assumed``)."""
        return [f"{self.names[i]} = {values[i]!r} (declared {what})" for i, what, test in self._assumed
                if values[i] is not None and not test(values[i])]

    def check_columns(self, P: np.ndarray) -> None:
        """Raise if a row of the (members, n_p) value matrix ``P`` contradicts an assumption."""
        problems = []
        for i, what, test in self._assumed:
            bad = np.flatnonzero([not test(x) for x in P[:, i]])
            if bad.size:
                problems.append(f"{self.names[i]} = {float(P[bad[0], i])!r} in members {bad[:10].tolist()} (declared {what})")
        if problems:
            raise ModelError(f"params for {self.what}", [_ASSUMPTION_HELP.format("; ".join(problems))])

    def bind(self, params: Mapping | None) -> tuple[list, np.ndarray]:
        """The values as given (in order) and as a float vector; see :meth:`vector`."""
        n = len(self.names)
        if params is None:
            params = {}
        elif type(params) is not dict and not isinstance(params, abc.Mapping):
            raise ModelError(f"params for {self.what}", [
                f"params must be a dict of parameter -> value, got {type(params).__name__}"])
        values: list = [None] * n
        given: list = [None] * n
        unknown, repeated, bad = [], [], []
        by_id, symbols = self._by_id, self.symbols
        for key, val in params.items():
            i = by_id.get(id(key))
            if i is None or symbols[i] is not key:
                i = self.position(key)
            if i is None:
                unknown.append(str(key))
                continue
            if values[i] is not None:
                repeated.append(self.names[i])
            t = type(val)
            if t is float or t is int:
                x = float(val)
            elif isinstance(val, (Real, np.floating, np.integer, sp.Number)) and not isinstance(val, (bool, np.bool_)):
                x = float(val)
            elif isinstance(val, np.ndarray) and val.ndim == 0 and val.dtype.kind in "iuf":
                x = float(val)     # a 0-d array is a number
            elif isinstance(val, sp.Expr) and val.is_number and val.is_extended_real:
                x = float(val)     # a sympy constant: pi, sqrt(2), E/2
            else:
                bad.append(f"{self.names[i]} = {val!r}")
                x = 0.0
            values[i], given[i] = x, val
        if not (unknown or repeated or bad) and None not in values and all(map(math.isfinite, values)) \
                and not self._violations(values):
            return given, np.array(values, dtype=float)
        problems = []
        missing = [nm for nm, x in zip(self.names, values) if x is None]
        if missing:
            problems.append(f"missing values for parameters {missing}")
        if unknown:
            problems.append(f"unknown parameters {unknown} (the model's are {list(self.names)})")
        if repeated:
            problems.append(f"parameters given twice (as a Symbol and by name?) {repeated}")
        if bad:
            problems.append(f"parameter values must be real numbers (not strings, booleans or arrays): {bad}")
        if not problems:
            nonfinite = [nm for nm, x in zip(self.names, values) if not math.isfinite(x)]
            if nonfinite:
                problems.append(f"non-finite values for {nonfinite}")
        if not problems:
            violated = self._violations(values)
            if violated:
                problems.append(_ASSUMPTION_HELP.format("; ".join(violated)))
        if problems:
            raise ModelError(f"params for {self.what}", problems)
        return given, (np.array(values, dtype=float) if n else np.zeros(0))


_ASSUMPTION_HELP = ("values outside what their symbols are declared to be: {} — sympy may have simplified the "
                    "equations with the assumption (e.g. sqrt(m**2) -> m), so they do not hold there; give values "
                    "that satisfy the assumption, or declare the symbol without it (e.g. real=True)")

#: sympy assumption -> its test on a float; the strongest declared ones are checked
_TESTS = (("positive", lambda x: x > 0), ("negative", lambda x: x < 0),
          ("nonnegative", lambda x: x >= 0), ("nonpositive", lambda x: x <= 0),
          ("even", lambda x: x % 2 == 0), ("odd", lambda x: x % 2 == 1),
          ("integer", lambda x: float(x).is_integer()), ("nonzero", lambda x: x != 0))


def _declared(symbol) -> list[tuple[str, object]]:
    """The sign and integer assumptions of ``symbol`` worth testing a value against (positive
    implies nonnegative and nonzero: only the strongest of each kind is listed)."""
    a = getattr(symbol, "assumptions0", {}) or {}
    out = []
    for name, test in _TESTS:
        if not a.get(name):
            continue
        if name in ("nonnegative", "nonzero") and (a.get("positive") or a.get("negative")):
            continue
        if name == "nonpositive" and a.get("negative"):
            continue
        if name == "integer" and (a.get("even") or a.get("odd")):
            continue
        out.append((name, test))
    return out


def bind_params(symbols: Sequence[sp.Symbol], params: Mapping | None, what: str) -> tuple[dict, np.ndarray]:
    """Values for ``symbols`` from ``params`` (keys: Symbols or their names), in order.

    Returns the values by name and as a float vector; raises one :class:`derive.ModelError`
    listing every missing, unknown or non-finite parameter. Solvers called repeatedly should
    keep a :class:`ParamBinder` instead.
    """
    binder = ParamBinder(symbols, what)
    given, vec = binder.bind(params)
    return dict(zip(binder.names, given)), vec


def real_array(value, what: str) -> np.ndarray:
    """``value`` as a float array; strings, booleans and complex values are refused, also inside a
    list (numpy would read ``["1"]`` as 1.0 and ``True`` as 1.0, where a parameter given as "1"
    or True is refused)."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{what} must be numbers, got the string {value!r}")
    if np.ma.isMaskedArray(value) and np.ma.getmaskarray(value).any():
        raise ValueError(f"{what} has masked entries; give every value (np.ma.filled(a, value) fills them)")
    try:
        raw = np.asarray(value)
    except ValueError as e:   # ragged
        raise ValueError(f"{what} must be real numbers ({e})") from None
    if raw.dtype.kind in "US" or (raw.dtype == object and any(isinstance(x, (str, bytes)) for x in raw.flat)):
        raise TypeError(f"{what} must be numbers, got strings in {value!r}")
    if raw.dtype.kind == "c" or (raw.dtype == object and any(isinstance(x, complex) for x in raw.flat)):
        raise TypeError(f"{what} must be real numbers, got complex values in {value!r}")
    if raw.dtype.kind == "b" or (raw.dtype.kind in "iufO" and _has_bool(value)):
        raise TypeError(f"{what} must be numbers, got booleans in {value!r}")
    try:
        return raw.astype(float, copy=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be real numbers ({e})") from None


def _has_bool(value) -> bool:
    """A boolean anywhere in nested lists/tuples or an object array (numpy reads [True, 0] as [1, 0])."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(x) for x in value)
    if isinstance(value, np.ndarray) and value.dtype == object:
        return any(_has_bool(x) for x in value.flat)
    return False
