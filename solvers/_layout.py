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
from ._functions import LEGENDRE_CHECK
from ._kernel import RunResult
from ._params import ParamBinder, real_array
from ._trajectory import PackedLayout, Trajectory
from .native._abi import CONSISTENCY_TOL, HEADER

__all__ = ["RunLayout", "spans", "legendre_message", "SingularLegendre", "unresolved_message", "ENERGY_DRIFT", "ENERGY_JUMP"]


#: Spread of the energy of an autonomous unforced run, as a fraction of its scale, beyond which
#: the steps are reported as not resolving the motion (RunLayout.unresolved_energy)
ENERGY_DRIFT = 0.1
#: The largest one-step change of the energy of a forced, driven or time-dependent run, as a
#: fraction of the run's energy scale, beyond which the steps are reported
ENERGY_JUMP = 0.25


#: invariants that mark nonholonomic (not symplectic) steps: their energy is tested for jumps only
NONHOLONOMIC = frozenset({"nonholonomic_violation", "constraint"})
#: Energy changes up to this (absolute) are never reported: round-off of a motion at rest
ENERGY_FLOOR = 1e-12


def unresolved_message(name: str, h: float, what: str) -> str:
    """The AccuracyWarning text for a run whose steps do not resolve the motion."""
    return (f"{name}: the step h = {h:g} does not resolve the motion: {what}. Newton met its tolerance, but on "
            "discrete equations whose solution no longer follows the continuous motion (for large h, another "
            "of their roots). Run again with a smaller h (e.g. h/10) and compare. To silence this warning: "
            "warnings.filterwarnings('ignore', category=dmech.solvers.AccuracyWarning).")


class SingularLegendre(ValueError):
    """The Legendre map is singular at the initial data (the constraints hold there).
    ``start``: (x0, zg0) the data give, set by the Simulator, which runs from them first: a run
    that fails anyway (a zero mass: singular Newton matrix at step 0) reports its SolverError, and
    one that does not is refused with this error."""

    start = None


def legendre_message(eqs: DiscreteEquations, where: str) -> str:
    """The error for initial data at which the Legendre map of ``eqs`` is singular."""
    rows, cols = eqs.legendre or (("p",), ("v",))
    state, data = "/".join(rows), "/".join(f"{c}0" for c in cols)
    return (f"{eqs.name}: the Legendre map {data} -> {state} (the momentum d(L)/d(velocity)) is singular at the "
            f"initial data{' ' + where if where else ''}: its Jacobian d{state}/d{data} (the velocity Hessian) has "
            f"a zero pivot, so the state cannot hold the {data} given and the run would silently start from "
            "another motion. Start from initial data where the velocity Hessian is regular, give the momentum "
            "directly where the scheme allows it (derive.lagrange_dirac(model, rule, initial='qp'), run with "
            "q0=, p0=), or pass check_initial=False to start from the state these data give anyway.")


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
        #: (energy column, how to form ~2T) or (None,): what unresolved_energy reads
        self.energy = self.energy_columns() or (None,)
        # a variational (symplectic) step of an autonomous model without forces or inputs: its
        # energy error stays bounded; nonholonomic steps are not symplectic (their energy may
        # drift at the order of the discrete constraint, e.g. Delta^{d+}: first order)
        #: whether unresolved_energy tests the energy's spread (else its one-step changes)
        self.conservative = not (eqs.forced or eqs.time is not None or eqs.inputs.size
                                 or NONHOLONOMIC & set(eqs.invariants))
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

    def check_consistency(self, cons: np.ndarray, data: np.ndarray | None = None) -> None:
        """Raise when the initial data violate the constraints (``cons``: their residuals) or
        their Legendre map is singular (``data``: the flat initial data, named in the message)."""
        if cons.size and not np.all(np.abs(cons) <= CONSISTENCY_TOL):   # NaN fails this test too
            # the constraints first, then the Legendre map (SingularLegendre: its own error)
            for cname, a, b in sorted(self.consistency_spans, key=lambda span: span[0] == LEGENDRE_CHECK):
                val = cons[a:b]
                if cname == LEGENDRE_CHECK and not np.all(np.abs(val) <= CONSISTENCY_TOL):
                    raise SingularLegendre(legendre_message(self.eqs, self.data_text(data)))
                if not np.all(np.abs(val) <= CONSISTENCY_TOL):
                    raise ValueError(
                        f"initial data violate the {cname}: residual {val} (max {np.max(np.abs(val)):.2e} > "
                        f"{CONSISTENCY_TOL:g}{' or not finite' if not np.all(np.isfinite(val)) else ''}). Give "
                        "initial data on the constraint set (project them yourself), or pass check_initial=False "
                        "to start from them anyway.")

    def data_text(self, data: np.ndarray | None) -> str:
        """``q0 = [...], v0 = [...]`` for a message ('' without data)."""
        if data is None:
            return ""
        out, i = [], 0
        for n, size in self.data_blocks:
            out.append(f"{n}0 = {np.asarray(data[i:i + size]).tolist()}")
            i += size
        return ", ".join(out)

    # -- whether the steps resolved the motion ---------------------------------------------------------
    def energy_columns(self):
        """(energy column in the invariants, the blocks whose products give about twice the kinetic
        energy: ("dq", q spans, p spans) for p . dq/h, ("z", momentum spans in the state, velocity
        spans in the unknowns) for mu . xi, or None) for :meth:`unresolved_energy`; None when the
        equations report no energy. Computed once per layout."""
        col = next((a for name, a, b in self.invariant_spans if name == "energy" and b - a == 1), None)
        if col is None:
            return None
        st = {name: (a, b) for name, a, b in self.state_spans}
        q, p = st.get("q"), st.get("p")
        if q is not None and p is not None and q[1] - q[0] == p[1] - p[0]:
            return col, ("dq", [q], [p])
        # momenta of the Legendre map in the state, their velocities among the unknowns (mu . xi)
        un = {name: (a, b) for name, a, b in self.unknown_spans}
        rows, cols = self.eqs.legendre or ((), ())
        if rows and all(r in st for r in rows) and all(c in un for c in cols) and \
                [st[r][1] - st[r][0] for r in rows] == [un[c][1] - un[c][0] for c in cols]:
            return col, ("z", [st[r] for r in rows], [un[c] for c in cols])
        return col, None

    def energy_change(self, E: np.ndarray) -> float | None:
        """The common case of :meth:`unresolved_energy` in one pass: None when the energies ``E``
        change within the bound on |E| alone (the scale is at least max|E|), else the change
        (the spread, or the largest one-step change). Short runs go through Python lists: two
        numpy reductions of 10 values cost more than the rest of a 10-step run's Python. NaN
        compares False (the finiteness checks report it)."""
        if len(E) < 2:
            return None
        if len(E) <= 64:
            El = E.tolist()
            hi, lo = max(El), min(El)
            jump = 0.0 if self.conservative else max(abs(b - a) for a, b in zip(El, El[1:]))
        else:
            hi, lo = float(E.max()), float(E.min())
            jump = 0.0 if self.conservative else float(np.abs(np.diff(E)).max())
        return self.energy_change_of(lo, hi, jump)

    def energy_change_of(self, lo: float, hi: float, jump: float) -> float | None:
        """:meth:`energy_change` from the energies' range [lo, hi] and largest one-step change
        ``jump`` (what the compiled short run computes in C, see ``_abi.SLOT_E_MIN``)."""
        change = hi - lo if self.conservative else jump
        bound = ENERGY_DRIFT if self.conservative else ENERGY_JUMP
        if not change > max(bound * max(abs(hi), abs(lo)), ENERGY_FLOOR):
            return None
        return change

    def unresolved_energy(self, INV: np.ndarray, X: np.ndarray, h: float, k: int = 1,
                          Z: np.ndarray | None = None) -> str | None:
        """A description of how the energy shows that the steps did not resolve the motion, or
        None. ``INV`` (rows, n_inv): the invariants of the kept steps; ``X`` (rows + 1, n_x): the
        kept states; rows are ``k`` steps apart.

        The energy's scale is S = max(max_j |E_j|, max_j |p_j . (q_{j+1} - q_j)| / (k h)): the
        second term, about twice the largest kinetic energy, keeps S away from zero when E is
        (a pendulum released at the height of its pivot). Changes up to ENERGY_FLOOR are never
        reported (round-off of a motion at rest). For an
        autonomous model without forces or inputs the energy of the schemes' state oscillates
        boundedly about its initial value (variational steps; not the nonholonomic ones); a spread max E - min E above ENERGY_DRIFT S says the
        steps did not follow the motion. Forced, driven or time-dependent models may gain or
        lose energy: only a single step that changes it by more than ENERGY_JUMP S is reported."""
        col, kinetic = self.energy if len(self.energy) == 2 else (None, None)
        if col is None or len(INV) < 2:
            return None
        E = INV[:, col]
        change = self.energy_change(E)
        if change is None:
            return None
        conservative = self.conservative
        bound = ENERGY_DRIFT if conservative else ENERGY_JUMP
        S = float(np.abs(E).max())
        rows = len(E)
        if kinetic is not None and (kinetic[0] == "dq" or Z is not None):   # about twice the kinetic energy
            kind, moms, vels = kinetic
            two_t = np.zeros(rows)
            for (a, b), (c, d) in zip(moms, vels):
                if kind == "dq":   # p_j . (q_{j+1} - q_j) / (k h)
                    two_t += np.einsum("ij,ij->i", X[:rows, c:d], X[1:rows + 1, a:b] - X[:rows, a:b]) / (k * h)
                else:              # mu_j . xi_j (the velocities are unknowns of the step)
                    two_t += np.einsum("ij,ij->i", X[:rows, a:b], Z[:rows, c:d])
            S = max(S, float(np.abs(two_t).max()))
        if not change > bound * S:
            return None
        if conservative:
            return (f"the energy spreads over {change:.3g} ({change / S:.0%} of its scale {S:.3g}), though the "
                    "model conserves it and the scheme's energy error stays bounded where the steps resolve "
                    "the motion")
        j = int(np.abs(np.diff(E)).argmax())
        return (f"the energy changes by {change:.3g} in one step (stored step {j * k}, "
                f"{change / S:.0%} of its scale {S:.3g} over the run)")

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
