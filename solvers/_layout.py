"""How the blocks of one set of discrete equations lie in the flat arrays a run reads and writes.

A :class:`RunLayout` is computed once per Simulator from its equations (no sympy after that) and
shared by every run path: single runs, packed runs, batches and the VM. It reads and checks the
user's arguments (initial data, states, inputs) into flat arrays and turns a run's flat outputs
into a :class:`~dmech.solvers.Trajectory`.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from dmech.derive import DiscreteEquations

from ._checks import finite, vector
from ._kernel import RunResult
from ._params import ParamBinder, real_array
from ._trajectory import PackedLayout, Trajectory
from .native._abi import CONSISTENCY_TOL, HEADER

__all__ = ["RunLayout", "spans"]


def spans(sizes: Mapping[str, int]) -> tuple[tuple[str, int, int], ...]:
    """(name, start, stop) of each block laid end to end."""
    out, i = [], 0
    for name, size in sizes.items():
        out.append((name, i, i + size))
        i += size
    return tuple(out)


class RunLayout:
    """The layout of runs of ``eqs`` (sizes from ``StepFunctions.sizes`` and friends).

    Attributes
    ----------
    binder : ParamBinder
        Parameter names and order, with the checks of their values.
    sizes : dict
        Block sizes x, z, u, p, d, cons, inv.
    data_blocks : tuple of (name, size)
        The initial-data blocks (``q0=, v0=``, ...).
    labels : dict
        Component names of each state, unknown and input block.
    clock : int or None
        Column of the carried clock (t_0, k) of non-autonomous equations.
    state_spans, unknown_spans, input_spans, invariant_spans, consistency_spans : tuples
        (name, start, stop) of each block in its flat vector.
    packed : PackedLayout
        Where the blocks lie in the buffer of a packed compiled run.
    """

    def __init__(self, eqs: DiscreteEquations, sizes: Mapping[str, int], invariant_sizes: Mapping[str, int],
                 consistency_sizes: Mapping[str, int]):
        self.eqs = eqs
        self.sizes = dict(sizes)
        self.binder = ParamBinder(eqs.params, repr(eqs.name))
        self.data_blocks = tuple(eqs.initial_data.sizes.items())
        keys: dict[str, str] = {}
        for n in eqs.initial_data.names:
            keys[n] = keys[f"{n}0"] = n
        self.data_keys = keys
        # component names of each block (BatchTrajectory.labels), printed once here, not per batch
        self.labels = {name: tuple(str(s) for s in syms) for blocks in (eqs.state, eqs.unknowns, eqs.inputs)
                       for name, syms in blocks}
        self.state_spans = spans(eqs.state.sizes)
        self.clock = next((a for name, a, _ in self.state_spans if name == "clock"), None) \
            if eqs.time is not None else None
        self.unknown_spans = spans(eqs.unknowns.sizes)
        self.input_spans = spans(eqs.inputs.sizes)
        self.invariant_spans = spans(invariant_sizes)
        self.consistency_spans = spans(consistency_sizes)
        s = self.sizes
        self.base = HEADER + s["p"] + s["d"] + s["x"] + s["z"] + s["cons"]   # where X starts in a packed buffer
        self.per_step = s["x"] + s["z"] + 3 + s["inv"]                        # X, Z, R, TOL, INV, NIT
        self.packed = PackedLayout(self.state_spans, self.unknown_spans, self.input_spans, self.invariant_spans,
                                   self.binder.names, self.clock, s["x"], s["z"], s["inv"], self.base)

    # -- reading arguments -------------------------------------------------------------------------
    def data_parts(self, initial: Mapping[str, object]) -> list[np.ndarray]:
        """The initial data blocks from ``q0=, v0=`` ... (names checked, not finiteness)."""
        keys = self.data_keys
        given: dict[str, object] = {}
        unknown = []
        for k, val in initial.items():
            n = keys.get(k)
            if n is None:
                unknown.append(k)
            else:
                given[n] = val
        missing = [f"{n}0" for n, _ in self.data_blocks if n not in given]
        if missing or unknown:
            raise ValueError(f"initial data: expected {[n + '0' for n, _ in self.data_blocks]}"
                             + (f"; missing {missing}" if missing else "")
                             + (f"; unknown {unknown}" if unknown else ""))
        return [vector(real_array(given[n], f"initial data {n}0"), size, f"initial data {n}0", check_finite=False)
                for n, size in self.data_blocks]

    def fill_data(self, arr, buf: np.ndarray, at: int, initial: Mapping[str, object], t0: float) -> None:
        """Write the initial data blocks into the ctypes array ``arr`` (``buf`` views it) from
        index ``at``, checked like :meth:`data_parts`; finiteness is checked by the C entry point."""
        D = buf[at:at + self.sizes["d"]]
        if self.eqs.time is not None:
            initial = {"t0": t0} | initial
        keys, blocks = self.data_keys, self.data_blocks
        given = {}
        for key, val in initial.items():
            n = keys.get(key)
            if n is None or n in given:
                return self._fill_data_checked(D, initial)
            given[n] = val
        if len(given) != len(blocks):
            return self._fill_data_checked(D, initial)
        i = 0
        for n, size in blocks:
            val = given[n]
            t = type(val)
            try:   # lists and tuples of exactly ``size`` floats or ints go straight in (ctypes checks both;
                # booleans, which ctypes would read as 0 and 1, take the full check, which refuses them)
                if (t is not list and t is not tuple) or bool in map(type, val):
                    raise TypeError
                arr[at + i:at + i + size] = val
            except (TypeError, ValueError, OverflowError):   # arrays, other shapes, strings: the full check
                D[i:i + size] = vector(real_array(val, f"initial data {n}0"), size, f"initial data {n}0",
                                       check_finite=False)
            i += size
        return None

    def _fill_data_checked(self, D, initial) -> None:
        parts = self.data_parts(initial)
        D[:] = np.concatenate(parts) if parts else D[:0]

    def check_consistency(self, cons: np.ndarray) -> None:
        """Raise when the initial data violate the constraints (``cons``: their residuals)."""
        if cons.size and not np.all(np.abs(cons) <= CONSISTENCY_TOL):   # NaN fails this test too
            for cname, a, b in self.consistency_spans:
                val = cons[a:b]
                if not np.all(np.abs(val) <= CONSISTENCY_TOL):
                    raise ValueError(
                        f"initial data violate the {cname}: residual {val} (max {np.max(np.abs(val)):.2e} > "
                        f"{CONSISTENCY_TOL:g}{' or not finite' if not np.all(np.isfinite(val)) else ''}). Give "
                        "initial data on the constraint set (project them yourself), or pass check_initial=False "
                        "to start from them anyway.")

    def state_vector(self, state0: Mapping[str, object], what: str = "state0") -> np.ndarray:
        """The flat state from its blocks (exactly the state's block names)."""
        sizes = self.eqs.state.sizes
        if not isinstance(state0, Mapping) or set(state0) != set(sizes):
            raise ValueError(f"{what} must give exactly the state blocks {list(sizes)}, got "
                             f"{list(state0) if isinstance(state0, Mapping) else type(state0).__name__}")
        x = np.concatenate([vector(real_array(state0[n], f"{what}[{n!r}]"), size, f"{what}[{n!r}]")
                            for n, size in sizes.items()])
        if self.clock is not None and not float(x[self.clock + 1]).is_integer():
            raise ValueError(f"{what}['clock'] = {x[self.clock:self.clock + 2].tolist()}: the clock is (t_0, k) with k "
                             "the number of steps taken, a whole number; give (t, 0) to start at time t")
        return x

    def inputs(self, u, steps: int) -> np.ndarray:
        """Inputs as a contiguous (steps, n_u) array (a constant (n_u,) input repeated)."""
        nu = self.sizes["u"]
        if nu == 0:
            if u is not None and np.asarray(u).size:
                raise ValueError("u given but the equations have no inputs")
            return np.zeros((steps, 0))
        if u is None:
            raise ValueError(f"the equations have {nu} inputs {list(self.eqs.inputs.flat())}; pass u= "
                             f"with shape ({steps}, {nu}) or ({nu},) for a constant input")
        U = real_array(u, "u")
        if U.shape == (nu,):
            U = np.tile(U, (steps, 1))
        elif U.ndim == 1 and nu == 1 and U.size == steps:
            U = U.reshape(steps, 1)
        if U.shape != (steps, nu):
            raise ValueError(f"u has shape {np.asarray(u).shape}; expected ({steps}, {nu}) or ({nu},)")
        if not finite(U):
            raise ValueError("u contains non-finite values")
        return np.ascontiguousarray(U)

    @staticmethod
    def offset(blocks, name: str) -> int:
        """Where block ``name`` starts in the flat vector of ``blocks``."""
        return sum(size for n, size in blocks.sizes.items() if blocks.names.index(n) < blocks.names.index(name))

    @classmethod
    def blocks_by_name(cls, target, source, values) -> np.ndarray:
        """A vector laid out like ``target`` holding ``source``'s blocks of the same name (else 0)."""
        out = np.zeros(target.size)
        for n, size in target.sizes.items():
            if n in source.names and source.sizes[n] == size:
                i, j = cls.offset(target, n), cls.offset(source, n)
                out[i:i + size] = values[j:j + size]
        return out

    # -- writing results ---------------------------------------------------------------------------
    def trajectory(self, out: RunResult, p, h: float, k: int, wall: float, t0: float, tol: float,
                   backend: str) -> Trajectory:
        """The :class:`Trajectory` of a run's flat outputs (rows kept every ``k`` steps)."""
        X, Z, U, INV = out.X, out.Z, out.U, out.INV
        rows = len(out.R)
        if self.clock is None:
            t = t0 + h * (k * np.arange(len(X)))
        else:   # the times the compiled step used: t_0 + k h from the carried clock (t_0, k)
            t = X[:, self.clock] + X[:, self.clock + 1] * h
        inv = {}
        for name, a, b in self.invariant_spans:
            inv[name] = INV[:rows, a] if b - a == 1 else INV[:rows, a:b]
        return Trajectory(
            t=t, h=h,
            states={name: X[:, a:b] for name, a, b in self.state_spans},
            unknowns={name: Z[:rows, a:b] for name, a, b in self.unknown_spans},
            inputs={name: U[:rows, a:b] for name, a, b in self.input_spans},
            residual=out.R, invariants=inv, params=dict(zip(self.binder.names, np.asarray(p).tolist())),
            tol=tol, backend=backend, wall_time=wall, extra=dict(out.extra), store_every=k)
