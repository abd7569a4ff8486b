"""Optional parts say their name: every extra of pyproject.toml is in the README's install section,
a call that needs a missing optional package raises an ImportError naming the extra, and
``verbose=True`` without tqdm warns once (the packages are hidden with ``sys.modules[name] = None``,
which makes ``import name`` fail as if it were not installed)."""
from __future__ import annotations

import re
import sys
import tomllib
import warnings
from pathlib import Path

import pytest

from dmech import derive, solvers
from dmech.solvers import _progress

ROOT = Path(__file__).resolve().parents[1]
EXTRAS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]


def _install_section() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("### Installing dmech as a package")
    return text[start:text.index("\n## ", start)]


@pytest.mark.parametrize("extra", sorted(EXTRAS))
def test_every_extra_is_in_the_readme(extra):
    lines = [ln for ln in _install_section().splitlines() if f"'.[{extra}]'" in ln]
    assert lines, f"README's install section has no line `pip install '.[{extra}]'`"
    what = lines[0].split("#", 1)[1].strip() if "#" in lines[0] else ""
    assert len(what) > 10, f"the line of [{extra}] does not say what it is for: {lines[0]!r}"


def test_the_readme_names_no_extra_that_does_not_exist():
    named = set(re.findall(r"'\.\[(\w+)\]'", _install_section()))
    assert named and named <= set(EXTRAS), named - set(EXTRAS)


@pytest.mark.parametrize("module, extra", sorted(_progress.EXTRAS.items()))
def test_the_named_extra_installs_the_module(module, extra):
    """The extra an error message names really brings the package."""
    assert extra in EXTRAS
    assert any(re.match(rf"{module}\b|dask\[{module}\]", req) for req in EXTRAS[extra]), (module, EXTRAS[extra])


@pytest.fixture(scope="module")
def sim():
    ex = derive.models.pendulum()
    return solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm"), ex.params


def _hide(monkeypatch, *names):
    for name in names:
        monkeypatch.setitem(sys.modules, name, None)


def test_to_xarray_without_xarray_names_the_extra(sim, monkeypatch):
    s, params = sim
    traj = s.run(q0=[0.5], v0=[0.0], h=0.01, steps=5, params=params)
    batch = s.run_batch(q0=[[0.5], [0.4]], v0=[0.0], h=0.01, steps=5, params=params)
    ds = traj.to_xarray()   # with xarray: works, and from_xarray needs no import of its own
    _hide(monkeypatch, "xarray")
    for obj in (traj, batch):
        with pytest.raises(ImportError) as e:
            obj.to_xarray()
        assert type(e.value) is ImportError   # not the bare ModuleNotFoundError
        assert "pip install 'dmech[scale]'" in str(e.value) and "xarray" in str(e.value)
        assert "to_xarray" in str(e.value)
    assert solvers.Trajectory.from_xarray(ds).steps == 5


def test_sweep_without_xarray_says_so_before_running(monkeypatch):
    calls = []

    def target(x):
        calls.append(x)
        return x

    _hide(monkeypatch, "xarray")
    with pytest.raises(ImportError, match=re.escape("pip install 'dmech[scale]'")) as e:
        solvers.sweep(target, {"x": [1.0, 2.0]}, workers=1)
    assert "sweep" in str(e.value) and calls == []


def test_optional_import_names_the_extra(monkeypatch):
    _hide(monkeypatch, "zarr", "matplotlib", "matplotlib.pyplot")
    with pytest.raises(ImportError, match=re.escape("pip install 'dmech[scale]'")):
        _progress.optional_import("zarr", "saving with to_zarr")
    with pytest.raises(ImportError, match=re.escape("pip install 'dmech[plot]'")):
        _progress.optional_import("matplotlib.pyplot", "plot()")
    assert _progress.optional_import("numpy", "x").__name__ == "numpy"


def _dmech_warnings(record):
    return [w for w in record if issubclass(w.category, solvers.DmechWarning)]


def test_verbose_without_tqdm_warns_once(sim, monkeypatch):
    s, params = sim
    _hide(monkeypatch, "tqdm", "tqdm.auto")
    monkeypatch.setattr(_progress, "_tqdm_warned", False)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        traj = s.run(q0=[0.5], v0=[0.0], h=0.01, steps=20, params=params, verbose=True)
        s.run(q0=[0.5], v0=[0.0], h=0.01, steps=20, params=params, verbose=True)
        s.run_batch(q0=[[0.5], [0.4]], v0=[0.0], h=0.01, steps=5, params=params, verbose=True)
        assert list(_progress.progress(range(3), verbose=True)) == [0, 1, 2]
    shown = _dmech_warnings(record)
    assert len(shown) == 1, [str(w.message) for w in shown]
    assert "pip install 'dmech[progress]'" in str(shown[0].message) and "tqdm" in str(shown[0].message)
    assert traj.steps == 20


def test_quiet_runs_never_warn_about_tqdm(sim, monkeypatch):
    s, params = sim
    _hide(monkeypatch, "tqdm", "tqdm.auto")
    monkeypatch.setattr(_progress, "_tqdm_warned", False)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        s.run(q0=[0.5], v0=[0.0], h=0.01, steps=20, params=params)
        assert list(_progress.progress(range(3))) == [0, 1, 2]
    assert _dmech_warnings(record) == []
