"""The public annotations accept what the docs pass: mypy checks the README's and the guides' python
code blocks against dmech's signatures, as a user's type checker would see them after
``pip install dmech`` (the package ships ``py.typed``).

The blocks of one page are joined into one file (a block may use the names of the blocks before
it). mypy checks only those files: ``--follow-imports=silent`` reads dmech's sources for their
signatures without reporting on the library's own internals, ``--ignore-missing-imports`` lets
untyped third-party packages be ``Any``. An editable install is found through an import hook
mypy does not run, so dmech is laid out as installed (``dmech/derive`` -> ``derive/``, ...) by
symlinks in the cache folder. The cache (``.mypy_cache/``, ignored by git) keeps a repeated run
to a few seconds.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
WORK = ROOT / ".mypy_cache" / "dmech_docs"   # fixed paths: mypy's cache is keyed by them
BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```", re.M | re.S)
# Known failures of a block itself (not of a signature): each must still fail (strict xfail), so
# the mark goes when the block is fixed.
BLOCK_PROBLEMS: dict[str, str] = {}


def python_blocks(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text())


def _module(page: Path) -> str:
    return "page_" + re.sub(r"\W", "_", page.stem)


def _installed_layout(where: Path) -> Path:
    """``where/dmech`` laid out as the wheel installs it, by symlinks into the repository."""
    pkg = where / "dmech"
    pkg.mkdir(parents=True, exist_ok=True)
    links = {p.name: p for p in (ROOT / "dmech").iterdir() if p.name != "__pycache__"}
    links |= {"derive": ROOT / "derive", "solvers": ROOT / "solvers"}
    for name, target in links.items():
        link = pkg / name
        if not (link.is_symlink() and link.resolve() == target.resolve()):
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(target)
    return where


def run_mypy(files: list[Path], search: Path) -> dict[str, list[str]]:
    """mypy's errors per checked file name."""
    env = dict(os.environ, MYPYPATH=str(search))
    cmd = [sys.executable, "-m", "mypy", "--ignore-missing-imports", "--follow-imports=silent",
           "--allow-redefinition", "--no-color-output", "--no-error-summary", "--show-error-codes",
           "--cache-dir", str(WORK / "cache"), *map(str, files)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=WORK, timeout=600)
    if out.returncode not in (0, 1) or "error:" not in out.stdout and out.returncode:
        raise AssertionError(f"mypy did not run: {out.returncode}\n{out.stdout}\n{out.stderr}")
    errors: dict[str, list[str]] = {}
    for line in out.stdout.splitlines():
        m = re.match(r"(.+?\.py):\d+: error: ", line)
        if m:
            errors.setdefault(Path(m.group(1)).stem, []).append(line)
    return errors


@pytest.fixture(scope="module")
def mypy_errors() -> dict[str, list[str]]:
    snippets = WORK / "snippets"
    snippets.mkdir(parents=True, exist_ok=True)
    for old in snippets.glob("*.py"):
        old.unlink()
    files = []
    for page in PAGES:
        blocks = python_blocks(page)
        if blocks:
            path = snippets / f"{_module(page)}.py"
            path.write_text(f"# the python code blocks of {page.relative_to(ROOT)}, joined\n" + "\n\n".join(blocks))
            files.append(path)
    return run_mypy(files, _installed_layout(WORK / "layout"))


def _param(page: Path):
    reason = BLOCK_PROBLEMS.get(page.stem)
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(page, id=page.stem, marks=marks)


@pytest.mark.parametrize("page", [_param(p) for p in PAGES if python_blocks(p)])
def test_the_docs_code_type_checks(page, mypy_errors):
    errors = mypy_errors.get(_module(page), [])
    assert not errors, f"mypy rejects the code of {page.name}:\n" + "\n".join(errors)


def test_the_readme_quick_start_is_checked():
    blocks = python_blocks(ROOT / "README.md")
    assert any("derive.Model(" in b and "params=[" in b for b in blocks)


def test_mypy_sees_dmech_signatures(tmp_path):
    """The check can fail: a call against the annotations is reported (dmech is not Any to mypy)."""
    bad = tmp_path / "bad_call.py"
    bad.write_text("from dmech import derive\nderive.Model(1, 2, lagrangian=0, name=3)\n"
                   "reveal_type(derive.Model)\n")
    WORK.mkdir(parents=True, exist_ok=True)
    errors = run_mypy([bad], _installed_layout(WORK / "layout"))["bad_call"]
    assert any('Argument "name" to "Model" has incompatible type "int"' in e for e in errors), errors
    assert not any("import-not-found" in e or "import-untyped" in e for e in errors), errors
