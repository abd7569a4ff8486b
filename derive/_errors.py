"""The error classes shared by every dmech module (:class:`DmechError`, :class:`ModelError`), and the
guard against strings as code.

Every dmech exception derives from :class:`DmechError` *and* from ``ValueError`` (bad input) or
``RuntimeError`` (a computation failed), so ``except ValueError`` keeps working. They pickle
whatever their ``__init__`` signature: a worker process that raises one reports it to its pool
instead of hanging it.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

import sympy as sp

__all__ = ["DmechError", "ModelError", "no_strings", "name_problem"]


def _rebuild(cls, args, state):
    obj = cls.__new__(cls)
    Exception.__init__(obj, *args)
    obj.__dict__.update(state)
    return obj


class DmechError(Exception):
    """Base class of every dmech error (pickles by its message and attributes)."""

    def __reduce__(self):
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


class ModelError(DmechError, ValueError):
    """A model (or another symbolic input) is malformed; the message lists every problem."""

    def __init__(self, what: str, problems: Sequence[str]):
        self.problems = tuple(problems)
        lines = "\n".join(f"  {i + 1}. {p}" for i, p in enumerate(self.problems))
        n = len(self.problems)
        super().__init__(f"{what}: {n} problem{'s' if n != 1 else ''} found\n{lines}")


def no_strings(value, what: str):
    """Return ``value`` unchanged, or raise ``TypeError`` if it is or contains a string.

    sympy's ``sympify`` evaluates strings as Python code, so dmech never passes a string to it:
    expressions must be built from sympy symbols. Nested lists, tuples and matrices are searched.
    """
    stack = [value]
    while stack:
        x = stack.pop()
        if isinstance(x, (str, bytes)):
            raise TypeError(f"{what} contains the string {x!r}: dmech does not evaluate strings as "
                            "code. Build the expression from sympy symbols instead, e.g. "
                            "m, l = sp.symbols('m l', positive=True); L = m*l**2*v[0]**2/2")
        if isinstance(x, sp.MatrixBase):
            continue  # entries are already sympy objects
        if isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, Iterable) and not isinstance(x, sp.Basic):
            stack.extend(x)
    return value


MAX_NAME_LENGTH = 64   # a name is part of cache file names (".<name>-<hash>.lock", "lib<name>_batch.so", ...)
RESERVED_NAMES = ("null", "jac", "hess")   # refused by CasADi's Function::check_name
_NAME = re.compile(r"[A-Za-z](?:_?[A-Za-z0-9])*")   # single underscores between letters/digits


def name_problem(name) -> str | None:
    """Why ``name`` cannot name a model, or None if it can.

    A model's name becomes part of CasADi function names (CasADi's ``Function.check_name``: an
    ASCII letter first, then letters, digits and non-consecutive underscores, and none of
    ``RESERVED_NAMES``), of C symbols ``<name>_<suffix>`` (so it may not end with an
    underscore, which would make ``__``) and of file names in the compile cache (so at most
    ``MAX_NAME_LENGTH`` characters). ``str.isidentifier`` accepts more than that, and the
    compile step then failed inside CasADi or the file system.

    Parameters
    ----------
    name : object
        The proposed name.

    Returns
    -------
    str or None
        A problem for a :class:`~derive.ModelError` (what is wrong, then the rule), or None.

    Examples
    --------
    >>> name_problem("double_pendulum") is None
    True
    >>> name_problem("a__b").split(":")[0]
    "name 'a__b' has two underscores in a row"
    """
    if not isinstance(name, str):
        why = f"is of type {type(name).__name__}, not a str"
    elif not name:
        why = "is empty"
    elif len(name) > MAX_NAME_LENGTH:
        why = f"has {len(name)} characters"
    elif not name.isascii():
        why = "has non-ASCII characters"
    elif not name[0].isalpha():
        why = "does not start with a letter"
    elif "__" in name:
        why = "has two underscores in a row"
    elif name.endswith("_"):
        why = "ends with an underscore"
    elif not _NAME.fullmatch(name):
        why = f"has characters other than letters, digits and underscores: {sorted(set(re.sub('[A-Za-z0-9_]', '', name)))}"
    elif name in RESERVED_NAMES:
        why = "is reserved by CasADi"
    else:
        return None
    shown = repr(name) if len(repr(name)) <= 40 else repr(name)[:30] + "..."
    return (f"name {shown} {why}: a model name becomes part of CasADi function names, C symbols "
            "<name>_<suffix> and cache file names, so it must start with an ASCII letter, continue with "
            "ASCII letters, digits and single underscores, not end with an underscore, not be one of "
            f"{', '.join(map(repr, RESERVED_NAMES))} (reserved by CasADi) and have at most "
            f"{MAX_NAME_LENGTH} characters, e.g. 'double_pendulum'")
