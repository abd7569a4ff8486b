"""The compile cache: content-addressed (the calling convention's generation included), never
stale, private (entries 0700/0600 whatever the umask; an entry that is not the user's or is
writable by others is rebuilt, never loaded), safe under concurrent compiles and failed writes."""
import json
import multiprocessing as mp
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.solvers.native import _codegen
from dmech.solvers.native._codegen import CacheError, build_sources, open_library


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
    with pytest.warns(RuntimeWarning, match="corrupt or was altered"):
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


# -- verified loads, a hostile or read-only cache ----------------------------------------------------


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache_sec")
    sim = solvers.compile(_eqs(0.55), directory=root)
    return root, sim


def _copy_entry(built, dest):
    root, sim = built
    dest.mkdir(mode=0o755, parents=True, exist_ok=True)
    shutil.copytree(sim.library.folder, dest / sim.library.folder.name)
    return dest / sim.library.folder.name, sim.library.manifest["hash"]


def test_manifest_records_the_library_hash_and_a_planted_or_truncated_library_is_refused(built, tmp_path):
    root, sim = built
    m = sim.library.manifest
    assert len(m["sha256"]) == 64 and m["size"] == sim.library.path.stat().st_size
    entry, digest = _copy_entry(built, tmp_path / "c")
    assert open_library(entry, digest) is not None
    lib = entry / sim.library.path.name
    data = lib.read_bytes()
    lib.write_bytes(data[: len(data) // 2])                      # truncated (SIGBUS before)
    assert open_library(entry, digest) is None
    lib.write_bytes(b"")                                         # empty (invalid ELF header before)
    assert open_library(entry, digest) is None
    planted = bytearray(data)
    planted[-100] ^= 0xFF                                        # same size, other content
    lib.write_bytes(bytes(planted))
    assert open_library(entry, digest) is None


@pytest.mark.slow
def test_a_corrupt_entry_is_rebuilt_with_a_warning_and_an_unpickled_simulator_rebuilds(built, tmp_path):
    import pickle

    root, sim = built
    entry, digest = _copy_entry(built, tmp_path / "c")
    state = sim.__getstate__()                     # what pickling ships, pointed at the copy
    state["library"]["folder"], state["build"]["directory"] = str(entry), str(tmp_path / "c")
    blob = pickle.dumps(state)
    lib = entry / sim.library.path.name
    lib.write_bytes(lib.read_bytes()[:1000])
    with pytest.warns(RuntimeWarning, match="corrupt or was altered.*rebuilding"):
        fresh = solvers.compile(_eqs(0.55), directory=tmp_path / "c")
    assert fresh.library.folder == entry and open_library(entry, digest) is not None
    assert not [p for p in (tmp_path / "c").iterdir() if p.name.startswith(".build-")]
    shutil.rmtree(entry)                           # absent on "this machine": unpickling rebuilds it
    clone = solvers.Simulator.__new__(solvers.Simulator)
    clone.__setstate__(pickle.loads(blob))
    assert clone.library.folder == entry          # the same C text: the same content hash
    t = clone.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={"c": 1.0})
    ref = sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={"c": 1.0})
    np.testing.assert_array_equal(t["q"], ref["q"])


def test_a_cache_writable_by_others_is_refused(built, tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    with pytest.raises(CacheError, match="writable by other users"):
        solvers.compile(_eqs(0.55), directory=shared)


def _as_nobody():
    if os.geteuid() != 0:
        return None
    try:
        import pwd
        return pwd.getpwnam("nobody")
    except KeyError:
        return None


@pytest.mark.skipif(_as_nobody() is None, reason="needs root to switch to the unprivileged user 'nobody'")
def test_a_read_only_cache_loads_without_writing_as_another_user(built):
    ro = Path(tempfile.mkdtemp(prefix="dmech-ro-"))
    try:
        os.chmod(ro, 0o755)
        _copy_entry(built, ro / "cache")
        # entries are private (0700/0600): sharing a cache read-only is a deliberate act of its owner
        subprocess.run(["chmod", "-R", "go+rX", str(ro / "cache")], check=True)
        before = sorted(str(p) for p in ro.rglob("*"))
        nobody = _as_nobody()
        # import as root (this machine's Python lives in root's home), then drop to nobody: every
        # file the cache load touches is then opened as an unprivileged user
        code = ("import os, sys; sys.path.insert(0, 'tests'); import test_cache as t; from dmech import solvers;"
                f"eqs = t._eqs(0.55); os.setgid({nobody.pw_gid}); os.setuid({nobody.pw_uid});"
                f"sim = solvers.compile(eqs, directory={str(ro / 'cache')!r});"
                "print(sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={'c': 1.0})['q'][-1, 0])")
        env = dict(os.environ, HOME="/tmp", PYTHONPATH=str(Path(__file__).resolve().parents[1]))
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                             cwd=str(Path(__file__).resolve().parents[1]), timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        ref = built[1].run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={"c": 1.0})["q"][-1, 0]
        assert float(out.stdout.split()[-1]) == ref
        assert sorted(str(p) for p in ro.rglob("*")) == before      # nothing written, no lock file
    finally:
        shutil.rmtree(ro, ignore_errors=True)


# -- four threads compiling the same new model, no process-wide state changed ----------------------
def test_four_threads_compile_the_same_new_model(tmp_path):
    cwd = os.getcwd()
    results, errors = [], []
    stop = threading.Event()
    writes = []

    def relative_writer():   # another thread's relative file writes must land in the cwd
        i = 0
        while not stop.is_set():
            name = f".dmech-cwd-probe-{os.getpid()}-{i}"
            with open(name, "w") as f:
                f.write("x")
            writes.append(os.path.exists(os.path.join(cwd, name)))
            os.remove(name)
            i += 1

    def one():
        try:
            sim = solvers.compile(_eqs(0.91), directory=tmp_path)
            results.append(sim.run(q0=[1.0], v0=[0.0], h=0.01, steps=50, params={"c": 1.0})["q"][-1, 0])
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    w = threading.Thread(target=relative_writer)
    w.start()
    threads = [threading.Thread(target=one) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    w.join()
    assert not errors, errors
    assert len(set(results)) == 1 and len(results) == 4
    assert os.getcwd() == cwd and writes and all(writes)
    assert len([p for p in tmp_path.iterdir() if p.is_dir() and not p.name.startswith(".")]) == 1


# -- private entries whatever the umask; entries that are not private are rebuilt ---------------------
_UMASK0 = """
import os, sys, stat, json
os.umask(0)
sys.path.insert(0, "tests")
import test_cache as t
from dmech import solvers
root = sys.argv[1] + "/deep/er/cache"
sim = solvers.compile(t._eqs(0.61), directory=root)
modes = {}
for base, dirs, files in os.walk(sys.argv[1]):
    for n in dirs + files:
        p = os.path.join(base, n)
        modes[os.path.relpath(p, sys.argv[1])] = stat.S_IMODE(os.lstat(p).st_mode)
print(json.dumps(modes))
"""


def test_entries_are_private_whatever_the_umask(tmp_path):
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", _UMASK0, str(tmp_path)], capture_output=True, text=True,
                         cwd=str(root), timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    modes = json.loads(out.stdout.splitlines()[-1])
    folders = {k: v for k, v in modes.items() if (tmp_path / k).is_dir()}
    files = {k: v for k, v in modes.items() if not (tmp_path / k).is_dir()}
    assert set(folders) >= {"deep", "deep/er", "deep/er/cache"} and len(files) >= 8
    assert set(folders.values()) == {0o700}, folders          # the cache's parents too (umask 0: 0777)
    assert set(files.values()) == {0o600}, files              # sources, objects, library, manifest, lock


@pytest.mark.parametrize("what", ["folder", "library", "manifest"])
def test_an_entry_writable_by_others_is_rebuilt_not_loaded(built, tmp_path, what):
    entry, digest = _copy_entry(built, tmp_path / "c")
    target = {"folder": entry, "library": entry / built[1].library.path.name,
              "manifest": entry / "manifest.json"}[what]
    os.chmod(target, 0o777 if what == "folder" else 0o666)
    assert open_library(entry, digest) is None                 # (it was loaded before)
    with pytest.warns(RuntimeWarning, match="is not private.*rebuilding"):
        fresh = solvers.compile(_eqs(0.55), directory=tmp_path / "c")
    assert fresh.library.folder == entry and open_library(entry, digest) is not None
    assert stat.S_IMODE(target.stat().st_mode) == (0o700 if what == "folder" else 0o600)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give an entry to another user")
def test_an_entry_owned_by_another_user_is_rebuilt_not_loaded(built, tmp_path):
    entry, digest = _copy_entry(built, tmp_path / "c")
    lib = entry / built[1].library.path.name
    os.chown(lib, 65534, 65534)                                # nobody: could have planted it
    assert open_library(entry, digest) is None
    with pytest.warns(RuntimeWarning, match="is not private.*owner uid 65534"):
        fresh = solvers.compile(_eqs(0.55), directory=tmp_path / "c")
    assert lib.stat().st_uid == os.geteuid() and fresh.library.folder == entry


_C = "int dmech_probe_add(int a, int b) { return a + b; }\n"


def test_the_abi_generation_is_part_of_the_cache_key(tmp_path, monkeypatch):
    """A library built under another calling convention is rebuilt, never called: no code path
    keeps compatibility with older generations."""
    a = build_sources("probe", _C, "", directory=tmp_path)
    monkeypatch.setattr(_codegen, "ABI_VERSION", _codegen.ABI_VERSION + 1)
    b = build_sources("probe", _C, "", directory=tmp_path)
    assert a.folder != b.folder and b.manifest["abi"] == _codegen.ABI_VERSION
    assert (a.folder / "dmech_abi.h").is_file() and a.cdll.dmech_probe_add(2, 3) == 5


def test_a_write_failing_mid_way_leaves_no_entry_and_the_next_build_works(tmp_path, full_disk):
    with full_disk, pytest.raises(CacheError, match="writing the sources of probe2 into the compile cache .*No space left"):
        build_sources("probe2", _C, "", directory=tmp_path)
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")] == []   # no entry, no build folder
    with warnings.catch_warnings():
        warnings.simplefilter("error")                           # a clean first build: no "corrupt" warning
        lib = build_sources("probe2", _C, "", directory=tmp_path)
    assert lib.cdll.dmech_probe_add(1, 1) == 2
