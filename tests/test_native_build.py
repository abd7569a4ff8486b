"""Builds say what they do and fail clearly: a log line per stage (logger ``dmech``), ``CC`` naming
no compiler is a CompileError naming CC (it silently used cc), a compiler that writes an
unloadable library is a CompileError (a raw OSError before) so that backend="auto" falls back, an
unusable per-user cache folder is a CacheError naming DMECH_CACHE (a raw PermissionError or
FileExistsError before), and exported files are replaced atomically."""
from __future__ import annotations

import logging
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import sympy as sp

from dmech import derive, solvers
from dmech.solvers import FallbackWarning
from dmech.solvers.native._codegen import CacheError, CompileError, build_sources, find_compiler


def _eqs(k: float):
    q, v = derive.coordinates("x")
    c = sp.Symbol("c", positive=True)
    L = v[0] ** 2 / 2 - c * q[0] ** 2 / 2 - sp.Float(k) * q[0] ** 4
    return derive.euler_lagrange(derive.Model(q, v, lagrangian=L, params=[c], name="buildlog"))


def test_each_stage_of_a_build_is_logged(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="dmech"):
        solvers.compile(_eqs(0.31), directory=tmp_path)
    text = "\n".join(r.getMessage() for r in caplog.records if r.name == "dmech")
    assert "generating C for buildlog" in text
    assert "generated " in text and " of C for buildlog in " in text
    assert "compiling buildlog: " in text and " units, " in text and " with " in text and "estimated" in text
    assert "built buildlog in " in text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="dmech"):
        solvers.compile(_eqs(0.31), directory=tmp_path)           # cached: nothing compiled
    assert not any("compiling" in r.getMessage() for r in caplog.records)


def test_cc_naming_no_compiler_is_a_compile_error_naming_cc(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(CompileError, match="CC='no-such-cc' is not an executable C compiler"):
        find_compiler()
    with pytest.raises(CompileError, match="CC='no-such-cc'"):
        solvers.compile(_eqs(0.32), backend="c", directory=tmp_path)


@pytest.fixture
def broken_cc(tmp_path):
    """A 'compiler' that succeeds and writes garbage wherever -o points."""
    script = tmp_path / "broken-cc"
    script.write_text('#!/bin/sh\nif [ "$1" = "--version" ]; then echo "broken-cc 1.0"; exit 0; fi\n'
                      'while [ $# -gt 0 ]; do if [ "$1" = "-o" ]; then echo garbage > "$2"; fi; shift; done\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return str(script)


def test_a_compiler_writing_a_broken_library_is_a_compile_error(broken_cc, tmp_path):
    with pytest.raises(CompileError, match="produced a library that cannot be loaded"):
        build_sources("broken", "int f(void) { return 1; }\n", "", directory=tmp_path / "c", compiler=broken_cc)
    assert [p.name for p in (tmp_path / "c").iterdir() if not p.name.endswith(".lock")] == []   # not kept


def test_backend_auto_falls_back_when_the_compiler_writes_a_broken_library(broken_cc, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", broken_cc)
    with pytest.warns(FallbackWarning, match="the C compiler failed .*cannot be loaded"):
        sim = solvers.compile(_eqs(0.33), backend="auto", directory=tmp_path)
    assert sim.backend == "vm"


@pytest.mark.skipif(sys.platform != "linux", reason="the per-user cache folder comes from HOME on Linux")
def test_an_unusable_home_is_a_cache_error_naming_dmech_cache(tmp_path, monkeypatch):
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    monkeypatch.delenv("DMECH_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(home))
    with pytest.raises(CacheError, match=r"cannot create the compile cache folder .*home-is-a-file.*set \$DMECH_CACHE"):
        solvers.compile(_eqs(0.34), backend="c")


@pytest.mark.skipif(sys.platform != "linux" or os.geteuid() != 0 or not os.path.exists("/usr/sbin/nologin"),
                    reason="needs root to run as another user")
def test_a_read_only_home_is_a_cache_error_naming_dmech_cache(tmp_path):
    home = tmp_path / "ro-home"
    home.mkdir()
    os.chmod(tmp_path, 0o755)
    os.chmod(home, 0o555)                                          # nobody cannot write there
    repo = Path(__file__).resolve().parents[1]
    code = ("import os, sys; sys.path.insert(0, 'tests'); import test_native_build as t; "
            "from dmech import solvers; os.setgid(65534); os.setuid(65534)\n"
            "try:\n    solvers.compile(t._eqs(0.35), backend='c')\nexcept Exception as e:\n"
            "    print(type(e).__name__, e)")
    env = {k: v for k, v in os.environ.items() if k not in ("DMECH_CACHE", "XDG_CACHE_HOME")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(repo), timeout=300,
                         env=dict(env, HOME=str(home)))
    assert out.stdout.startswith("CacheError") and "$DMECH_CACHE" in out.stdout, (out.stdout, out.stderr[-2000:])


# -- exported files are replaced atomically ---------------------------------------------------------

def test_an_export_failing_mid_write_leaves_the_old_files_intact(tmp_path, full_disk):
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    folder = solvers.export_c(eqs, tmp_path / "out")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    with full_disk, pytest.raises(OSError, match="No space left"):
        solvers.export_c(derive.euler_lagrange(ex.model, "trapezoid"), folder)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before     # intact, no temporary file left
    mode = stat.S_IMODE((folder / "main.c").stat().st_mode)
    assert mode & 0o600 == 0o600 and not mode & 0o002
