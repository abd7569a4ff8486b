"""Internal symbols of a derivation (step h, momenta, q_next, control points, multipliers).

They are :class:`sympy.Dummy` symbols, so no symbol a user writes can equal one, whatever its
name and assumptions: a length parameter named ``h`` or a coordinate named ``p_x`` stays distinct
from the step and from the momentum of ``x``. They print under their plain readable names.
(:func:`velocity_name` is the one rule naming a user's velocity symbols.)
"""
from __future__ import annotations

import sympy as sp

__all__ = ["InternalSymbol", "internal", "internals", "velocity_name"]


def velocity_name(name: str) -> str:
    """Name of the velocity symbol matching a coordinate name (``theta`` -> ``theta_dot``)."""
    return f"{name}_dot"


class InternalSymbol(sp.Dummy):
    """A :class:`sympy.Dummy` that prints as its name (``h``, not ``_h``)."""

    def _sympystr(self, printer) -> str:
        return self.name


def internal(name: str, **assumptions) -> InternalSymbol:
    """One internal symbol, real unless other assumptions are given."""
    return InternalSymbol(name, **(assumptions or {"real": True}))


def internals(names, **assumptions) -> tuple[InternalSymbol, ...]:
    """Internal symbols for each name in ``names`` (an iterable of str)."""
    return tuple(internal(n, **assumptions) for n in names)
