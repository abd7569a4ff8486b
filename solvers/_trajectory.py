"""What a run returns and how it is saved: :class:`Trajectory`, :class:`BatchTrajectory`,
:class:`SolverError`, and exact round trips through xarray Datasets and ``.npz`` files.

The foot of the numeric layer: it imports nothing of the project but the error base class, so
every other module can build and return these.

Saving goes through one flat description, a :class:`Table`: named variables with their
dimension names and attributes, coordinates, and the trajectory's scalars. Every variable says
which part of the trajectory it came from (``dmech_group``: state, unknown, input, invariant,
extra, ...) and its name there (``dmech_name``), so reading it back needs no guessing. Dimensions:
``time`` (N+1 states), ``step`` (N per-step values), ``<block>_dim`` (components, labelled with the
symbol names when known), ``param``, and a leading ``member`` for a batch. Floats are stored as
float64 and NaN stays NaN, so a round trip is exact (``np.array_equal(..., equal_nan=True)``).
Files are written to a temporary file in the target folder and renamed over the target, so a
failed write (a full disk) never destroys an existing file. xarray is imported only when a Dataset
is asked for (``pip install 'dmech[scale]'``).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields as _dataclass_fields
from pathlib import Path
from typing import Iterator

import numpy as np

from dmech.derive._errors import DmechError

from ._files import atomic_write
from ._plots import plot_batch, plot_trajectory
from ._progress import optional_import

__all__ = ["SolverError", "Trajectory", "BatchTrajectory", "PackedLayout", "lazy_trajectory", "Table",
           "trajectory_table", "table_to_dataset", "dataset_to_table", "trajectory_from_table", "save_npz",
           "load_npz", "FORMAT"]


class SolverError(DmechError, RuntimeError):
    """A step failed (residual above tolerance or non-finite). ``trajectory`` holds the steps
    up to and including the failed one; ``step`` is its index."""

    def __init__(self, msg: str, step: int | None = None, trajectory: "Trajectory | None" = None):
        super().__init__(msg)
        self.step = step
        self.trajectory = trajectory


@dataclass
class Trajectory:
    """A discrete trajectory: ``traj["q"]`` etc. for state, unknown and input blocks.

    Attributes
    ----------
    t : ndarray (N+1,)
        t0 + k h; for non-autonomous equations read from the carried clock (t_0, k), i.e. exactly
        the times the steps used.
    h : float
    states : dict name -> ndarray (N+1, size)
    unknowns : dict name -> ndarray (N, size), solved at each step (e.g. q_next, multipliers)
    inputs : dict name -> ndarray (N, size)
    residual : ndarray (N,)
        max |residual| reached at each step (with ``store_every=k``: the largest over each block
        of k steps, one entry per stored step).
    invariants : dict name -> ndarray (N,) or (N, size), evaluated at each step
    params : dict
    extra : dict
        C backend: ``newton_iterations`` and the ``tolerance`` applied at each step.
    """

    t: np.ndarray
    h: float
    states: dict[str, np.ndarray]
    unknowns: dict[str, np.ndarray]
    inputs: dict[str, np.ndarray]
    residual: np.ndarray
    invariants: dict[str, np.ndarray]
    params: dict
    tol: float
    backend: str
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)
    store_every: int = 1

    # -- the lazy form of short compiled runs (lazy_trajectory): fields made on first access --
    def __getattr__(self, name):
        raw = self.__dict__.get("_raw")
        if raw is None or name not in _LAZY:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        d = self.__dict__
        d[name] = value = lazy_field(name, d["h"], *raw)
        if _LAZY.issubset(d):   # everything made: the plain form, fields in declaration order
            fields = {k: d[k] for k in _FIELDS}
            d.clear()
            d.update(fields)
        return value

    def __getstate__(self) -> dict:
        if "_raw" in self.__dict__:
            for name in _LAZY:
                getattr(self, name)
        return dict(self.__dict__)

    def __getitem__(self, name: str) -> np.ndarray:
        for blocks in ("states", "unknowns", "inputs"):   # one at a time: a lazy one makes only what it needs
            d = getattr(self, blocks)
            if name in d:
                return d[name]
        raise KeyError(f"no block {name!r}; states {list(self.states)}, unknowns {list(self.unknowns)}, "
                       f"inputs {list(self.inputs)}")

    @property
    def steps(self) -> int:
        """Steps taken (``store_every`` times the number of stored steps)."""
        return len(self.residual) * self.store_every

    @property
    def max_residual(self) -> float:
        """Largest Newton residual (max norm) over all steps."""
        return float(self.residual.max()) if self.residual.size else 0.0

    # -- save and load (below): exact round trips, batches included --------------------------------
    def to_xarray(self):
        """This trajectory as an ``xarray.Dataset`` (dims ``time``, ``step``, ``<block>_dim``, and
        ``member`` for a batch); save it with ``.to_netcdf(path, engine="h5netcdf")``."""
        return table_to_dataset(trajectory_table(self))

    def to_npz(self, path) -> Path:
        """Write this trajectory to a ``.npz`` file (no pickles); read it with :meth:`from_npz`."""
        return save_npz(trajectory_table(self), path)

    @classmethod
    def from_xarray(cls, ds) -> "Trajectory":
        """The trajectory (or ``BatchTrajectory``) that :meth:`to_xarray` made ``ds`` from."""
        return trajectory_from_table(dataset_to_table(ds))

    @classmethod
    def from_npz(cls, path) -> "Trajectory":
        """The trajectory (or ``BatchTrajectory``) saved by :meth:`to_npz`."""
        return trajectory_from_table(load_npz(path))

    def plot(self, **kw):
        """A figure of this run: coordinates, momenta, the energy error E - E_0 on its own axis, and
        the constraint and Newton residuals per step (``pip install 'dmech[plot]'``).

        Keyword arguments (``blocks``, ``labels``, ``energy``, ``residuals``, ``fig``, ``axes``) are
        those of :func:`dmech.solvers.plot_trajectory`. Returns the matplotlib Figure.
        """
        return plot_trajectory(self, **kw)

    def __repr__(self) -> str:
        return (f"Trajectory({self.steps} steps, h={self.h}, backend={self.backend}, "
                f"max residual {self.max_residual:.2e}, states {list(self.states)})")


_LAZY = frozenset(("t", "states", "unknowns", "inputs", "residual", "invariants", "params", "extra"))
_FIELDS = tuple(f.name for f in _dataclass_fields(Trajectory))


def lazy_field(name: str, h: float, buf: np.ndarray, n: int, U: np.ndarray, p: np.ndarray, t0: float, w):
    """One field of a lazy Trajectory (see lazy_trajectory) from its run's packed buffer."""
    nx, nz, ninv = w.nx, w.nz, w.ninv
    o1 = w.base + (n + 1) * nx
    o2 = o1 + n * nz
    o3 = o2 + n
    o4 = o3 + n
    if name == "states":
        X = buf[w.base:o1].reshape(n + 1, nx)
        return {k: X[:, a:b] for k, a, b in w.states}
    if name == "unknowns":
        Z = buf[o1:o2].reshape(n, nz)
        return {k: Z[:, a:b] for k, a, b in w.unknowns}
    if name == "inputs":
        return {k: U[:, a:b] for k, a, b in w.inputs}
    if name == "residual":
        return buf[o2:o3]
    o5 = o4 + n * ninv
    if name == "invariants":
        INV = buf[o4:o5].reshape(n, ninv)
        return {k: INV[:, a] if b - a == 1 else INV[:, a:b] for k, a, b in w.invariants}
    if name == "params":
        return dict(zip(w.names, p))
    if name == "extra":
        return {"newton_iterations": buf[o5:o5 + n].view(np.int64), "tolerance": buf[o3:o4]}
    if w.clock is None:   # name == "t"
        return t0 + h * np.arange(n + 1)
    X = buf[w.base:o1].reshape(n + 1, nx)
    return X[:, w.clock] + X[:, w.clock + 1] * h


class PackedLayout:
    """How the packed buffer of one compiled run maps onto Trajectory fields (built once per
    Simulator; plain tuples, so it pickles)."""

    __slots__ = ("states", "unknowns", "inputs", "invariants", "names", "clock", "nx", "nz", "ninv", "base")

    def __init__(self, states, unknowns, inputs, invariants, names, clock, nx, nz, ninv, base):
        self.states, self.unknowns, self.inputs, self.invariants = states, unknowns, inputs, invariants
        self.names, self.clock, self.nx, self.nz, self.ninv, self.base = names, clock, nx, nz, ninv, base

    def __reduce__(self):
        return (PackedLayout, tuple(getattr(self, k) for k in self.__slots__))


def lazy_trajectory(buf: np.ndarray, n: int, U: np.ndarray, p: np.ndarray, t0: float, h: float, tol: float,
                     wall: float, wrap: PackedLayout) -> Trajectory:
    """The :class:`Trajectory` of a short compiled run: its arrays are views of the run's one
    buffer, made on first access (``Trajectory.__getattr__``), so a run call costs the C work
    plus microseconds. It behaves, compares and pickles like an eagerly built one."""
    traj = object.__new__(Trajectory)
    d = traj.__dict__
    d["h"], d["tol"], d["backend"], d["wall_time"], d["store_every"] = h, tol, "c", wall, 1
    d["_raw"] = (buf, n, U, p, t0, wrap)
    return traj


@dataclass(repr=False)
class BatchTrajectory(Trajectory):
    """Trajectories of a batch, stacked: every array has a leading member axis.

    ``t`` (N+1,) is shared, or (B, N+1) when the members of a non-autonomous system start at
    different times (``run_batch(t0=...)`` with one start per member): each row is that member's
    own times. ``traj["q"]`` is (B, N+1, n), ``residual`` (B, N), ``params`` maps each name to a
    (B,) array. A member that failed at step k has finite rows up to its failed
    step (inclusive, as in ``SolverError.trajectory``) and NaN after.

    Attributes
    ----------
    failed_step : ndarray of int (B,)
        -1 where every step met the tolerance, else the first failed step.
    error : ndarray of str (B,)
        '' or the reason the member failed.
    labels : dict
        Component names of each block (e.g. ``{"q": ["theta1", "theta2"], ...}``).
    """

    failed_step: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    error: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    labels: dict = field(default_factory=dict)

    @property
    def ok(self) -> np.ndarray:
        """(B,) bool: members that ran every step."""
        return self.failed_step < 0

    @property
    def steps(self) -> int:
        return self.residual.shape[-1]

    @property
    def max_residual(self) -> float:
        """Largest Newton residual over the steps of the members that succeeded."""
        r = self.residual[self.ok]
        return float(r.max()) if r.size else 0.0

    def __len__(self) -> int:
        return len(self.failed_step)

    def __getitem__(self, key):
        """``batch["q"]``: a block, stacked (B, ...); ``batch[i]``: member i as a Trajectory;
        ``batch[i:j]``, ``batch[[i, j]]`` or ``batch[mask]``: those members as a BatchTrajectory."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not -len(self) <= key < len(self):
                raise IndexError(f"member {key} of a batch of {len(self)}")
            return self.member(int(key) % len(self))
        if isinstance(key, (slice, list, np.ndarray)):
            return self.select(key)
        return super().__getitem__(key)

    def select(self, members) -> "BatchTrajectory":
        """The members ``members`` (a slice, indices or a boolean mask of length B) as a batch."""
        idx = np.arange(len(self))[members]

        def take(d):
            return {k: np.asarray(a)[idx] for k, a in d.items()}

        return dataclasses.replace(
            self, t=self.t[idx] if np.ndim(self.t) == 2 else self.t, states=take(self.states),
            unknowns=take(self.unknowns), inputs=take(self.inputs), residual=self.residual[idx],
            invariants=take(self.invariants), params=take(self.params), extra=take(self.extra),
            failed_step=self.failed_step[idx], error=self.error[idx],
            wall_time=self.wall_time * idx.size / max(len(self), 1))

    def __iter__(self) -> Iterator[Trajectory]:
        return (self.member(b) for b in range(len(self)))

    def member(self, b: int) -> Trajectory:
        """Member ``b`` as a plain :class:`Trajectory` (cut at its failed step if it failed)."""
        k = int(self.failed_step[b])
        n = self.steps if k < 0 else k + 1

        def cut(d, rows):
            return {name: a[b, :rows] for name, a in d.items()}

        t = (self.t[b] if np.ndim(self.t) == 2 else self.t)[:n + 1]
        if "clock" in self.states:   # non-autonomous: this member's own times t_0 + k h
            clock = self.states["clock"][b, :n + 1]
            t = clock[:, 0] + clock[:, 1] * self.h
        return Trajectory(
            t=t, h=self.h, states=cut(self.states, n + 1), unknowns=cut(self.unknowns, n),
            inputs=cut(self.inputs, n), residual=self.residual[b, :n], invariants=cut(self.invariants, n),
            params={k_: float(v[b]) for k_, v in self.params.items()}, tol=self.tol, backend=self.backend,
            wall_time=self.wall_time / max(len(self), 1), extra=cut(self.extra, n))

    def plot(self, **kw):
        """The spread of the batch per component: median, 5-95 % and min-max bands over members
        (``pip install 'dmech[plot]'``). Keyword arguments (``block``, ``labels``, ``energy``,
        ``percentiles``, ``fig``, ``axes``) are those of :func:`dmech.solvers.plot_batch`; returns
        the matplotlib Figure. ``batch[i].plot()`` draws one member."""
        return plot_batch(self, **kw)

    def __repr__(self) -> str:
        nf = int((~self.ok).sum())
        return (f"BatchTrajectory({len(self)} members x {self.steps} steps, h={self.h}, backend={self.backend}, "
                f"{nf} failed, max residual {self.max_residual:.2e}, states {list(self.states)})")



# -- saving and loading ----------------------------------------------------------------------------

FORMAT = "dmech-trajectory-1"

_BLOCKS = (("state", "states", "time"), ("unknown", "unknowns", "step"), ("input", "inputs", "step"))


@dataclass
class Table:
    variables: dict[str, tuple[tuple[str, ...], np.ndarray, dict]] = field(default_factory=dict)
    coords: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def add(self, var: str, dims: tuple[str, ...], data, group: str, name: str) -> None:
        while var in self.variables or var in self.coords:  # an invariant named like a block
            var = f"{group}_{var}"
        self.variables[var] = (tuple(dims), np.asarray(data), {"dmech_group": group, "dmech_name": name})


def trajectory_table(traj) -> Table:
    """The flat description of a :class:`Trajectory` or :class:`BatchTrajectory`."""
    batch = isinstance(traj, BatchTrajectory)
    lead = ("member",) if batch else ()
    labels = getattr(traj, "labels", {}) or {}
    tab = Table(attrs={"dmech_format": FORMAT, "kind": "batch" if batch else "single", "h": float(traj.h),
                        "tol": float(traj.tol), "backend": str(traj.backend), "wall_time": float(traj.wall_time)})
    if getattr(traj, "store_every", 1) != 1:  # thinned runs (Simulator.run(store_every=k))
        tab.attrs["store_every"] = int(traj.store_every)
    t = np.asarray(traj.t)
    if t.ndim == 2:   # members starting at different times: the time since each start, and the starts
        tab.coords["time"] = traj.h * np.arange(t.shape[1])
        tab.add("start_time", ("member",), t[:, 0], "start", "start_time")
    else:
        tab.coords["time"] = t
    tab.coords["step"] = np.arange(np.shape(traj.residual)[-1])
    if batch:
        tab.coords["member"] = np.arange(len(traj))
    for group, attr, tdim in _BLOCKS:
        for name, a in getattr(traj, attr).items():
            dim = f"{name}_dim"
            tab.coords[dim] = np.asarray(labels.get(name, np.arange(a.shape[-1])))
            tab.add(name, (*lead, tdim, dim), a, group, name)
    tab.add("residual", (*lead, "step"), traj.residual, "residual", "residual")
    for name, a in traj.invariants.items():
        a = np.asarray(a)
        dims = (*lead, "step") + ((f"{name}_dim",) if a.ndim > len(lead) + 1 else ())
        if len(dims) > len(lead) + 1:
            tab.coords.setdefault(f"{name}_dim", np.arange(a.shape[-1]))
        tab.add(name, dims, a, "invariant", name)
    for name, a in traj.extra.items():  # per-step arrays, or scalars such as an optimum's cost
        a = np.asarray(a)
        rest = a.shape[len(lead):]
        dims = tuple("step" if i == 0 and n == len(tab.coords["step"]) else f"{name}_dim{i}" for i, n in enumerate(rest))
        tab.add(name, (*lead, *dims), a, "extra", name)
    names = list(traj.params)
    tab.coords["param"] = np.asarray(names, dtype=str)
    P = np.array([np.asarray(traj.params[n], dtype=float) for n in names]).reshape(len(names), -1) if names \
        else np.zeros((0, len(traj) if batch else 1))
    tab.add("params", (*lead, "param"), P.T if batch else P[:, 0], "params", "params")
    if batch:
        tab.add("failed_step", ("member",), np.asarray(traj.failed_step, dtype=np.int64), "status", "failed_step")
        tab.add("error", ("member",), np.asarray(traj.error, dtype=str), "status", "error")
    return tab


def trajectory_from_table(tab: Table):
    """The :class:`Trajectory` (or :class:`BatchTrajectory`) that :func:`trajectory_table` described."""
    if tab.attrs.get("dmech_format") != FORMAT:
        raise ValueError(f"not a dmech trajectory (dmech_format = {tab.attrs.get('dmech_format')!r}, "
                         f"expected {FORMAT!r}); sweep results are plain Datasets: open them with xarray")
    parts: dict[str, dict] = {g: {} for g in ("state", "unknown", "input", "invariant", "extra", "residual",
                                              "params", "status", "start")}
    for dims, data, attrs in tab.variables.values():
        parts[attrs["dmech_group"]][attrs["dmech_name"]] = data.item() if data.ndim == 0 else data
    batch = tab.attrs["kind"] == "batch"
    pnames = [str(n) for n in tab.coords["param"]]
    P = parts["params"]["params"]
    params = {n: (P[:, j].copy() if batch else float(P[j])) for j, n in enumerate(pnames)}
    t = np.asarray(tab.coords["time"], dtype=float)
    if "start_time" in parts["start"]:
        t = np.asarray(parts["start"]["start_time"], dtype=float)[:, None] + t[None, :]
    common = dict(
        t=t, h=float(tab.attrs["h"]), states=parts["state"],
        unknowns=parts["unknown"], inputs=parts["input"], residual=parts["residual"]["residual"],
        invariants=parts["invariant"], params=params, tol=float(tab.attrs["tol"]), backend=str(tab.attrs["backend"]),
        wall_time=float(tab.attrs["wall_time"]), extra=parts["extra"])
    if "store_every" in tab.attrs:
        common["store_every"] = int(tab.attrs["store_every"])
    _check_lengths(tab, batch)
    if not batch:
        return Trajectory(**common)
    labels = {}
    for _, attr, _t in _BLOCKS:
        for name in common[attr]:
            c = tab.coords.get(f"{name}_dim")
            if c is not None and c.dtype.kind in "UO":
                labels[name] = [str(s) for s in c]
    return BatchTrajectory(**common, failed_step=parts["status"]["failed_step"].astype(np.int64),
                           error=np.asarray(parts["status"]["error"], dtype=str), labels=labels)


def _check_lengths(tab: Table, batch: bool) -> None:
    """Every variable's time or step axis has the length of its coordinate (a file cut or edited
    by hand is refused, not loaded as a trajectory whose arrays disagree)."""
    lengths = {d: len(tab.coords[d]) for d in ("time", "step")}
    if lengths["time"] != lengths["step"] + 1 and "store_every" not in tab.attrs:
        raise ValueError(f"not a consistent dmech trajectory: {lengths['time']} times for {lengths['step']} steps "
                         "(expected one time more than steps)")
    members = len(tab.coords["member"]) if batch else None
    bad = []
    for name, (dims, data, _) in tab.variables.items():
        if len(dims) != data.ndim:
            bad.append(f"{name} has {data.ndim} axes for dims {dims}")
            continue
        for d, n in zip(dims, data.shape):
            want = lengths.get(d, members if d == "member" else None)
            if want is None and d in tab.coords:
                want = len(tab.coords[d])
            if want is not None and n != want:
                bad.append(f"{name} has {n} entries along {d!r}, expected {want}")
    if bad:
        raise ValueError("not a consistent dmech trajectory: " + "; ".join(bad[:5]) + (" ..." if len(bad) > 5 else ""))


def table_to_dataset(tab: Table):
    xr = optional_import("xarray", "Trajectory.to_xarray()")

    data_vars = {k: xr.Variable(dims, data, attrs) for k, (dims, data, attrs) in tab.variables.items()}
    return xr.Dataset(data_vars, coords=dict(tab.coords), attrs=dict(tab.attrs))


def dataset_to_table(ds) -> Table:
    tab = Table(attrs=dict(ds.attrs))
    tab.coords = {k: np.asarray(v.values) for k, v in ds.coords.items()}
    for k, v in ds.data_vars.items():
        tab.variables[k] = (tuple(v.dims), np.asarray(v.values),
                            {a: v.attrs[a] for a in ("dmech_group", "dmech_name") if a in v.attrs})
    return tab


def save_npz(tab: Table, path) -> Path:
    """Write a table to ``path`` (``.npz``, uncompressed; strings as unicode arrays, no pickles)."""
    arrays, header = {}, {"attrs": tab.attrs, "coords": list(tab.coords), "variables": {}}
    for i, (k, arr) in enumerate(tab.coords.items()):
        arrays[f"c{i}"] = _plain(arr)
    for i, (k, (dims, data, attrs)) in enumerate(tab.variables.items()):
        arrays[f"v{i}"] = _plain(data)
        header["variables"][k] = {"dims": list(dims), "attrs": attrs}
    path = Path(path)
    with atomic_write(path) as fh:
        np.savez(fh, __header__=np.array(json.dumps(header)), **arrays)
    return path


def load_npz(path) -> Table:
    with np.load(Path(path), allow_pickle=False) as f:
        header = json.loads(str(f["__header__"]))
        tab = Table(attrs=header["attrs"])
        tab.coords = {k: f[f"c{i}"] for i, k in enumerate(header["coords"])}
        for i, (k, info) in enumerate(header["variables"].items()):
            tab.variables[k] = (tuple(info["dims"]), f[f"v{i}"], info["attrs"])
    return tab


def _plain(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a.astype(str) if a.dtype.kind == "O" else a
