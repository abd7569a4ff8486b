"""Every docstring example of the installed package runs, each module imported by its dmech.* name
(pytest's --doctest-modules would import derive/_model.py as a second, top-level ``derive``)."""
from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import dmech


def _modules() -> list[str]:
    names = ["dmech"]
    for info in pkgutil.walk_packages(dmech.__path__, "dmech."):
        if not info.name.endswith("__main__"):
            names.append(info.name)
    for sub in ("dmech.derive", "dmech.solvers"):
        mod = importlib.import_module(sub)
        names += [i.name for i in pkgutil.walk_packages(mod.__path__, sub + ".")]
    return sorted(set(names))


def _with_examples(names):
    finder = doctest.DocTestFinder(exclude_empty=True)
    out = []
    for name in names:
        if name.endswith(".demo") or "._demos" in name:
            continue
        mod = importlib.import_module(name)
        if any(t.examples for t in finder.find(mod, name)):
            out.append(name)
    return out


MODULES = _with_examples(_modules())


def test_doctests_are_found():
    assert len(MODULES) >= 15, MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    mod = importlib.import_module(name)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    runner = doctest.DocTestRunner(optionflags=flags)
    for test in doctest.DocTestFinder().find(mod, name):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name} (output above)"
