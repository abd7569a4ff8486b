"""export_c: the exported folder builds with make and with CMake, no Python involved, and its
example program reproduces the Python run; the header declares every exported function."""
import re
import shutil
import subprocess

import numpy as np
import pytest

from dmech import derive
from dmech import solvers


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    return ex, eqs, solvers.export_c(eqs, tmp_path_factory.mktemp("export") / "dp")


def test_header_declares_every_function_and_the_run(exported):
    _, eqs, folder = exported
    import json

    info = json.loads((folder / "manifest.json").read_text())
    api = (folder / f"{eqs.name}_api.h").read_text()
    assert re.search(rf"\b{eqs.name}_run\s*\(", api) and re.search(rf"\b{eqs.name}_run_carry\s*\(", api)
    assert re.search(rf"#define {eqs.name.upper()}_CARRY {2 * 2 + 6 * 2 + 5}\n", api)
    for fn in info["functions"]:
        assert re.search(rf"\bint {fn}_eval\(", api), fn
    assert set(info["files"]) <= {p.name for p in folder.iterdir()}


def _check_output(out: str, ex, eqs):
    data = np.loadtxt(out.splitlines())
    tr = solvers.compile(eqs).run(q0=[1.0, 0.5], v0=[0.0, 0.2], h=0.01, steps=500, params=ex.params)
    assert data.shape == (501, 1 + eqs.state.size)
    assert np.abs(data[:, 0] - tr.t).max() < 1e-12
    assert np.abs(data[:, 1:3] - tr["q"]).max() <= 1e-12
    assert np.abs(data[:, 3:] - tr["p"]).max() <= 1e-12


def _args(ex, eqs):
    p = [ex.params[s] for s in eqs.params]
    return ["500", "0.01", "1.0", "0.5", "0.0", "0.2", *map(repr, p)]


@pytest.mark.skipif(shutil.which("make") is None or solvers.find_compiler() is None, reason="needs make and cc")
def test_example_builds_with_make_and_matches_python(exported):
    ex, eqs, folder = exported
    env_cc = {"CC": solvers.find_compiler()}
    subprocess.run(["make", "-s", f"CC={env_cc['CC']}"], cwd=folder, check=True, capture_output=True, text=True)
    out = subprocess.run([str(folder / f"{eqs.name}_demo"), *_args(ex, eqs)], check=True, capture_output=True,
                         text=True).stdout
    _check_output(out, ex, eqs)
    bad = subprocess.run([str(folder / f"{eqs.name}_demo")], capture_output=True, text=True)
    assert bad.returncode == 2 and "usage" in bad.stderr


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_example_builds_with_cmake(exported, tmp_path):
    ex, eqs, folder = exported
    build = tmp_path / "build"
    subprocess.run(["cmake", "-S", str(folder), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"], check=True,
                   capture_output=True, text=True)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True, text=True)
    out = subprocess.run([str(build / f"{eqs.name}_demo"), *_args(ex, eqs)], check=True, capture_output=True,
                         text=True).stdout
    _check_output(out, ex, eqs)
