"""Trajectories to and from xarray Datasets and ``.npz`` files, exactly.

Both formats go through one flat description, a :class:`_Table`: named variables with their
dimension names and attributes, coordinates, and the trajectory's scalars. Every variable says
which part of the trajectory it came from (``dmech_group``: state, unknown, input, invariant,
extra, ...) and its name there (``dmech_name``), so reading it back needs no guessing. Dimensions:
``time`` (N+1 states), ``step`` (N per-step values), ``<block>_dim`` (components, labelled with the
symbol names when known), ``param``, and a leading ``member`` for a batch. Floats are stored as
float64 and NaN stays NaN, so a round trip is exact (``np.array_equal(..., equal_nan=True)``).

xarray is imported only when a Dataset is asked for (``pip install 'dmech[scale]'``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["trajectory_table", "table_to_dataset", "dataset_to_table", "trajectory_from_table",
           "save_npz", "load_npz", "FORMAT"]

FORMAT = "dmech-trajectory-1"

_BLOCKS = (("state", "states", "time"), ("unknown", "unknowns", "step"), ("input", "inputs", "step"))


@dataclass
class _Table:
    variables: dict[str, tuple[tuple[str, ...], np.ndarray, dict]] = field(default_factory=dict)
    coords: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def add(self, var: str, dims: tuple[str, ...], data, group: str, name: str) -> None:
        while var in self.variables or var in self.coords:  # an invariant named like a block
            var = f"{group}_{var}"
        self.variables[var] = (tuple(dims), np.asarray(data), {"dmech_group": group, "dmech_name": name})


def trajectory_table(traj) -> _Table:
    """The flat description of a :class:`Trajectory` or :class:`BatchTrajectory`."""
    from ._batch import BatchTrajectory

    batch = isinstance(traj, BatchTrajectory)
    lead = ("member",) if batch else ()
    labels = getattr(traj, "labels", {}) or {}
    tab = _Table(attrs={"dmech_format": FORMAT, "kind": "batch" if batch else "single", "h": float(traj.h),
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


def trajectory_from_table(tab: _Table):
    """The :class:`Trajectory` (or :class:`BatchTrajectory`) that :func:`trajectory_table` described."""
    from ._batch import BatchTrajectory
    from ._simulate import Trajectory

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


def table_to_dataset(tab: _Table):
    import xarray as xr

    data_vars = {k: xr.Variable(dims, data, attrs) for k, (dims, data, attrs) in tab.variables.items()}
    return xr.Dataset(data_vars, coords=dict(tab.coords), attrs=dict(tab.attrs))


def dataset_to_table(ds) -> _Table:
    tab = _Table(attrs=dict(ds.attrs))
    tab.coords = {k: np.asarray(v.values) for k, v in ds.coords.items()}
    for k, v in ds.data_vars.items():
        tab.variables[k] = (tuple(v.dims), np.asarray(v.values),
                            {a: v.attrs[a] for a in ("dmech_group", "dmech_name") if a in v.attrs})
    return tab


def save_npz(tab: _Table, path) -> Path:
    """Write a table to ``path`` (``.npz``, uncompressed; strings as unicode arrays, no pickles)."""
    arrays, header = {}, {"attrs": tab.attrs, "coords": list(tab.coords), "variables": {}}
    for i, (k, arr) in enumerate(tab.coords.items()):
        arrays[f"c{i}"] = _plain(arr)
    for i, (k, (dims, data, attrs)) in enumerate(tab.variables.items()):
        arrays[f"v{i}"] = _plain(data)
        header["variables"][k] = {"dims": list(dims), "attrs": attrs}
    path = Path(path)
    with open(path, "wb") as fh:
        np.savez(fh, __header__=np.array(json.dumps(header)), **arrays)
    return path


def load_npz(path) -> _Table:
    with np.load(Path(path), allow_pickle=False) as f:
        header = json.loads(str(f["__header__"]))
        tab = _Table(attrs=header["attrs"])
        tab.coords = {k: f[f"c{i}"] for i, k in enumerate(header["coords"])}
        for i, (k, info) in enumerate(header["variables"].items()):
            tab.variables[k] = (tuple(info["dims"]), f[f"v{i}"], info["attrs"])
    return tab


def _plain(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a.astype(str) if a.dtype.kind == "O" else a
