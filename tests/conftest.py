"""Test-session set-up: headless plots; the ``full_disk`` fixture.

The package itself is found as installed (``make test`` runs after ``pip install -e``; the
worktree workflow sets ``PYTHONPATH``); ``pyproject.toml``'s ``pythonpath = ["."]`` only makes the
repository's ``benchmarks`` helpers importable. ``tests/test_packaging.py`` checks the installed
wheel on its own, outside the repository.
"""
import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib  # noqa: E402

matplotlib.use("Agg")


class _HalfWrittenFile:
    """A file whose write stores half of the data and then fails, as on a full disk."""

    def __init__(self, f):
        self.f = f

    def write(self, data):
        self.f.write(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


class _FullDisk:
    """``with full_disk:`` every file opened through ``os.fdopen`` (the atomic writers' temporary
    files) fails half-way through its first write with ENOSPC."""

    def __init__(self, monkeypatch):
        self.monkeypatch, self.real = monkeypatch, os.fdopen

    def __enter__(self):
        real = self.real
        self.monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: _HalfWrittenFile(real(fd, *a, **k)))
        return self

    def __exit__(self, *exc):
        self.monkeypatch.setattr(os, "fdopen", self.real)


@pytest.fixture
def full_disk(monkeypatch):
    return _FullDisk(monkeypatch)
