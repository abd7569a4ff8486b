"""The compile cache: content-addressed, never stale, safe under concurrent compiles."""
import json
import multiprocessing as mp
from pathlib import Path

import sympy as sp

import derive
import solvers


def _eqs(k: float):
    q, v = derive.coordinates("x")
    c = sp.Symbol("c", positive=True)
    L = v[0] ** 2 / 2 - c * q[0] ** 2 / 2 - sp.Float(k) * q[0] ** 4
    return derive.euler_lagrange(derive.Model(q, v, lagrangian=L, params=[c], name="anharmonic"))


def test_changed_equations_get_a_new_library(tmp_path):
    a = solvers.compile(_eqs(0.1), directory=tmp_path)
    b = solvers.compile(_eqs(0.2), directory=tmp_path)
    assert a.library.folder != b.library.folder
    ta = a.run(q0=[1.0], v0=[0.0], h=0.01, steps=100, params={"c": 1.0})
    tb = b.run(q0=[1.0], v0=[0.0], h=0.01, steps=100, params={"c": 1.0})
    assert abs(ta["q"][-1, 0] - tb["q"][-1, 0]) > 1e-3
    again = solvers.compile(_eqs(0.1), directory=tmp_path)
    assert again.library.folder == a.library.folder
    m = json.loads((a.library.folder / "manifest.json").read_text())
    assert m["casadi"] and m["scheme"] == "euler_lagrange" and m["layout"]["p (params)"] == ["c"]


def test_corrupt_cache_entry_is_rebuilt(tmp_path):
    a = solvers.compile(_eqs(0.3), directory=tmp_path)
    (a.library.folder / "manifest.json").write_text("{ broken")
    b = solvers.compile(_eqs(0.3), directory=tmp_path)
    assert json.loads((b.library.folder / "manifest.json").read_text())["hash"]


def _compile_in_child(directory: str) -> str:
    sim = solvers.compile(_eqs(0.77), directory=directory)
    return str(sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={"c": 1.0})["q"][-1, 0])


def test_concurrent_compiles_do_not_corrupt(tmp_path):
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        results = pool.map(_compile_in_child, [str(tmp_path)] * 2)
    assert results[0] == results[1]
    entries = [p for p in Path(tmp_path).iterdir() if not p.name.endswith(".lock")]
    assert len(entries) == 1 and entries[0].name.startswith("anharmonic-")
