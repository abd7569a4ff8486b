"""A compiled Simulator pickles whatever happened to its cache entry, and unpickles where the
sender's build folder is not usable (docs/scaling.md, "What is shipped to workers")."""
from __future__ import annotations

import pickle
import shutil

import numpy as np

from dmech import derive, solvers


def _sim(directory):
    ex = derive.models.pendulum()
    return solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), directory=directory), ex.params


def test_pickles_after_its_cache_entry_was_removed(tmp_path):
    sim, params = _sim(tmp_path / "a")
    before = sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params=params)
    shutil.rmtree(sim.library.folder)           # the live object keeps its loaded library
    blob = pickle.dumps(sim)                    # (was: FileNotFoundError reading the C sources)
    other = pickle.loads(blob)                  # rebuilt from the shipped Functions
    assert other.library.folder.exists()
    after = other.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params=params)
    assert np.array_equal(before["q"], after["q"])


def test_unpickles_where_the_senders_folder_cannot_be_written(tmp_path, monkeypatch):
    sim, params = _sim(tmp_path / "sender")
    blob = pickle.dumps(sim)
    shutil.rmtree(tmp_path / "sender")
    (tmp_path / "sender").write_text("a file where the sender had its build folder")
    monkeypatch.setenv("DMECH_CACHE", str(tmp_path / "receiver-cache"))
    other = pickle.loads(blob)                  # (was: the sender's path, which cannot be made here)
    assert other.library.folder.is_relative_to(tmp_path / "receiver-cache")
    tr = other.run(q0=[1.0], v0=[0.0], h=0.01, steps=20, params=params)
    assert tr.max_residual <= 1.0
