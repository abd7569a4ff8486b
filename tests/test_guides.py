"""Every ```python block of every guide (docs/*.md) runs, as a reader types them.

A page's blocks build on each other, so they are executed in order in one namespace per page, in
a fresh temporary working directory (files a block writes land there). Fences that are not Python
carry another language tag (``bash``, ``sh``, ``c``, ``text``); an untagged fence is refused, so
nothing escapes by omission.

A block whose first line is ``# not run: <reason>`` is compiled (it must be valid Python) but not
executed. The convention is for what cannot run here (a remote cluster's address), it needs a
reason, and it is used sparingly (``MAX_NOT_RUN``).
"""
from __future__ import annotations

import gc
import re
from pathlib import Path

import pytest
from markdown_it import MarkdownIt

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = sorted(DOCS.glob("*.md"))
NOT_RUN = re.compile(r"#\s*not run:\s*(\S.*)")
MAX_NOT_RUN = 2          # across all guides: the convention is an exception


def _fences(path: Path) -> list[tuple[str, int, str]]:
    """(language, first line number, source) of every fenced block of a page."""
    tokens = MarkdownIt("commonmark").parse(path.read_text())
    return [(t.info.strip().split()[0] if t.info.strip() else "", t.map[0] + 2, t.content)
            for t in tokens if t.type == "fence"]


def _python_blocks(path: Path) -> list[tuple[int, str]]:
    return [(line, src) for lang, line, src in _fences(path) if lang == "python"]


def test_guides_have_python_blocks():
    """The extraction finds the guides' code (a broken parser would make every page pass)."""
    counts = {p.stem: len(_python_blocks(p)) for p in PAGES}
    assert sum(counts.values()) >= 16, counts
    for page in ("core_pipeline", "lie_groups", "lagrange_dirac", "optimal_control", "scaling", "melnikov",
                 "delay_equations", "from_sympy_mechanics"):
        assert counts.get(page, 0) >= 1, (page, counts)


@pytest.mark.parametrize("path", PAGES, ids=[p.stem for p in PAGES])
def test_fences_say_their_language(path):
    """Every fence is tagged; Python is tagged ``python`` (not py/pycon/ipython), so it is run."""
    for lang, line, _ in _fences(path):
        assert lang, f"{path.name}:{line}: untagged fence (use python, bash, c, text, ...)"
        assert lang.lower() not in {"py", "py3", "python3", "pycon", "ipython", "ipython3"}, \
            f"{path.name}:{line}: tag Python blocks 'python' so that they are executed"


def test_not_run_blocks_are_few_and_give_a_reason():
    marked = []
    for path in PAGES:
        for line, src in _python_blocks(path):
            first = src.lstrip().splitlines()[0] if src.strip() else ""
            if first.lstrip().startswith("#") and "not run" in first.lower():
                m = NOT_RUN.fullmatch(first.strip())
                assert m and len(m.group(1)) > 10, f"{path.name}:{line}: '# not run: <reason>' needs a reason"
                marked.append(f"{path.name}:{line}")
    assert len(marked) <= MAX_NOT_RUN, marked


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in PAGES if _python_blocks(p)],
                         ids=[p.stem for p in PAGES if _python_blocks(p)])
def test_guide_code_runs(path, tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__main__"}
    try:
        for line, src in _python_blocks(path):
            code = compile(src, f"{path.name}, block at line {line}", "exec")   # valid Python, run or not
            if NOT_RUN.fullmatch(src.lstrip().splitlines()[0].strip()):
                continue
            try:
                exec(code, namespace)
            except Exception as exc:
                raise AssertionError(f"{path.name}, block at line {line} failed: {type(exc).__name__}: {exc}") \
                    from exc
    finally:
        plt.close("all")
        namespace.clear()
        gc.collect()       # what the page left (an animation never shown) warns under this page's name
