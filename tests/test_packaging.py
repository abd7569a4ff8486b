"""The built wheel works on its own: installed (not editable) into a fresh virtual environment,
run from a folder with no repository, the README quick start, ``python -m dmech`` and the
``dmech-demo`` console script work, the compile cache goes to the per-user cache folder, and the
package data (``py.typed``, C templates) is installed. The distribution installs one import name,
``dmech``: nothing called ``derive`` or ``solvers`` lands at the top of site-packages, in the
wheel or in an editable install.

The fresh environment reuses the already installed dependencies of the running interpreter
through a ``.pth`` file (only that folder is added: ``.pth`` files inside it, such as an editable
install of this repository, are not processed), so the test needs no network and stays fast.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("derive", "solvers")          # the repository's folders ...
INSTALLED = {"derive": "dmech/derive", "solvers": "dmech/solvers"}   # ... and where they install


def readme_quick_start() -> str:
    """The Python block under the README's "Quick start" heading, verbatim."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def _clean_env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DMECH_CACHE", "PYTHONHOME")}
    env["XDG_CACHE_HOME"] = str(tmp / "xdg-cache")  # platformdirs' user cache on Linux
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, bin folder, env, work folder) of a fresh venv with the wheel installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    # build from a copy: the build writes build/ and *.egg-info next to the sources
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in (*PACKAGES, "dmech"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    dist = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                    "-w", str(dist), str(src)], check=True, capture_output=True, text=True)
    wheel = next(dist.glob("dmech-*.whl"))
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    parent = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    (site / "_dmech_test_parent.pth").write_text("\n".join(sorted(parent)) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                    str(wheel)], check=True, capture_output=True, text=True)
    work = tmp / "elsewhere"
    work.mkdir()
    return python, env_dir / "bin", _clean_env(tmp), work, site


def _run(cmd, env, cwd, timeout=300):
    proc = subprocess.run([str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.slow
def test_quick_start_runs_from_the_installed_wheel(installed):
    python, _, env, work, site = installed
    check = readme_quick_start() + """
import json
print(json.dumps({"derive": derive.__file__, "solvers": solvers.__file__,
                  "cache": str(solvers.default_cache_dir()), "q_last": float(traj["q"][-1, 0]),
                  "energy_drift": float(abs(traj.invariants["energy"] - traj.invariants["energy"][0]).max())}))
"""
    out = json.loads(_run([python, "-c", check], env, work).splitlines()[-1])
    for pkg in PACKAGES:
        assert Path(out[pkg]).is_relative_to(site / "dmech"), f"{pkg} imported from {out[pkg]}, not from the wheel"
    cache = Path(out["cache"])
    assert cache == Path(env["XDG_CACHE_HOME"]) / "dmech"
    assert any(cache.glob("pendulum-*/libpendulum.so")), "the quick start's library is not in the user cache"
    assert -2.0 < out["q_last"] < 2.0 and out["energy_drift"] < 1e-3  # the midpoint pendulum, 100 s, h = 0.01
    assert not (site / "generated").exists(), "the package must not write next to its own files"


@pytest.mark.slow
def test_demo_entry_points_run_from_the_installed_wheel(installed):
    python, bindir, env, work, _ = installed
    from dmech import solvers  # the quick start checked the fresh per-user cache; reuse this user's (warm) one here

    env = env | {"DMECH_CACHE": str(solvers.default_cache_dir())}
    out = _run([python, "-m", "dmech", work / "out", "--section", "core"], env, work)
    assert "double pendulum" in out and "knife edge" in out
    assert (work / "out" / "core_pendulums_knife_edge.png").stat().st_size > 10_000
    helptext = _run([bindir / "dmech-demo", "--help"], env, work)  # imports every section
    assert "--section" in helptext and "core" in helptext


@pytest.mark.slow
def test_package_data_is_installed(installed):
    *_, site = installed
    assert (site / "dmech" / "py.typed").exists()
    for pkg in PACKAGES:
        assert (site / INSTALLED[pkg] / "py.typed").exists()
        sources = {p.relative_to(ROOT / pkg) for ext in ("*.c", "*.h", "*.in") for p in (ROOT / pkg).rglob(ext)}
        missing = [str(p) for p in sources if not (site / INSTALLED[pkg] / p).exists()]
        assert not missing, f"C files of the package missing from the wheel: {missing}"
    for mod in ("solvers/_demos/core.py", "solvers/demo.py"):
        assert (site / "dmech" / mod).exists()


@pytest.mark.slow
def test_one_import_name_at_the_top_of_site_packages(installed):
    python, _, env, work, site = installed
    assert not (site / "derive").exists() and not (site / "solvers").exists()
    for name in ("derive", "solvers"):
        proc = subprocess.run([str(python), "-c", f"import {name}"], env=env, cwd=work, capture_output=True, text=True)
        assert proc.returncode != 0 and "No module named" in proc.stderr, (name, proc.stdout, proc.stderr)
    _run([python, "-c", "from dmech import Model, compile, derive, solvers, euler_lagrange, TrajectoryProblem; "
                        "assert derive.Model is Model and solvers.compile is compile"], env, work)


def test_every_package_folder_is_in_the_distribution():
    """Each folder of derive/ and solvers/ with an __init__.py is listed in pyproject's packages."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"dmech"} | {"dmech." + ".".join(p.parent.relative_to(ROOT).parts) for pkg in PACKAGES
                         for p in (ROOT / pkg).rglob("__init__.py")}
    assert found == listed, (found - listed, listed - found)


@pytest.mark.slow
def test_editable_install_has_one_import_name(tmp_path):
    """``pip install -e`` maps dmech.derive/dmech.solvers to the repository's folders; from a
    folder outside the repository ``import solvers`` fails and the quick start runs."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    parent = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    (site / "_dmech_test_parent.pth").write_text("\n".join(sorted(parent)) + "\n")
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.so", "build",
                                                             "docs", "notebooks", "generated", "demo_output"))
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                    "--no-build-isolation", "-e", str(src)], check=True, capture_output=True, text=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = _clean_env(tmp_path) | {"DMECH_CACHE": str(tmp_path / "cache")}
    out = _run([python, "-c", "import dmech, json; print(json.dumps([dmech.derive.__file__, dmech.solvers.__file__]))"],
               env, work)
    files = json.loads(out.splitlines()[-1])
    assert [Path(f).parent for f in files] == [src / "derive", src / "solvers"]
    proc = subprocess.run([str(python), "-c", "import solvers"], env=env, cwd=work, capture_output=True, text=True)
    assert proc.returncode != 0 and "No module named" in proc.stderr
    _run([python, "-c", readme_quick_start()], env, work)


NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebooks_need_only_the_installed_package(path):
    """No ``sys.path`` edits, no imports from the repository's benchmarks/ or tests/."""
    nb = json.loads(path.read_text())
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    assert "sys.path" not in code
    assert not re.search(r"^\s*(from|import)\s+(benchmarks|tests|scripts)\b", code, re.M)


def test_rk8_tableau_is_dop853_of_order_8():
    """The tableau written in dmech (no import of scipy's private module) equals scipy's DOP853
    coefficients bit for bit and converges at order 8 on a nonlinear problem with a closed form."""
    import numpy as np
    from scipy.integrate._ivp import dop853_coefficients as dop  # only here, as the reference

    from dmech.solvers.planar_hamiltonian._rk8 import rk8_tableau

    A, b, c = rk8_tableau()
    assert np.array_equal(A, dop.A[:12, :12]) and np.array_equal(b, dop.B) and np.array_equal(c, dop.C[:12])
    for k in range(1, 9):  # bushy-tree order conditions sum b_i c_i^(k-1) = 1/k
        assert abs(b @ c ** (k - 1) - 1 / k) < 1e-14

    def solve(n):  # y' = y^2 on [0, 0.5], y(0) = 1: y = 1/(1 - t)
        h, y = 0.5 / n, 1.0
        for _ in range(n):
            k = np.zeros(12)
            for i in range(12):
                k[i] = (y + h * A[i, :i] @ k[:i]) ** 2
            y += h * b @ k
        return abs(y - 2.0)

    e1, e2 = solve(8), solve(16)
    assert 7.5 < np.log2(e1 / e2) < 8.7
