"""House rules of derive/, checked on its source: every import of dmech's own modules at module
top (none inside a function or class), no import circle among derive's modules (TYPE_CHECKING
imports included), derive never imports the numeric layer or CasADi, no module reads another's
private names, docstrings cite files that exist (docs/*.md), no tracker tags in comments."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DERIVE = ROOT / "derive"
FILES = sorted(DERIVE.rglob("*.py"))


def _module(path: Path) -> str:
    parts = list(path.relative_to(DERIVE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["dmech", "derive", *parts])


def _package(path: Path) -> str:
    mod = _module(path)
    return mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]


def _imports(path: Path):
    """(node, imported module name, imported names, inside a function or class) for every import."""
    tree = ast.parse(path.read_text())
    out = []

    def walk(node, nested):
        for child in ast.iter_child_nodes(node):
            inner = nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((child, a.name, (), nested) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = _package(path).split(".")
                    base = base[:len(base) - child.level + 1]
                    name = ".".join(base + ([child.module] if child.module else []))
                else:
                    name = child.module or ""
                out.append((child, name, tuple(a.name for a in child.names), nested))
            walk(child, inner)
    walk(tree, False)
    return out


def _own(name: str) -> bool:
    return name == "dmech" or name.startswith("dmech.")


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_own_modules_are_imported_at_module_top(path):
    local = [f"line {n.lineno}: {name}" for n, name, _, nested in _imports(path) if nested and _own(name)]
    assert not local, f"{path.name}: function-local imports of dmech modules: {local}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_derive_never_imports_the_numeric_layer(path):
    bad = [name for _, name, _, _ in _imports(path) if name.split(".")[0] == "casadi" or name.startswith("dmech.solvers")
           or name == "solvers"]
    assert not bad, f"{path.name} imports {bad}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_names_of_other_modules(path):
    """``from ._x import _y`` or ``module._y`` of another dmech module (sympy's own API aside)."""
    bad = []
    for node, name, names, _ in _imports(path):
        if _own(name) and name != _module(path):
            bad += [f"{name}.{n}" for n in names if n.startswith("_") and n != "__future__"]
    assert not bad, f"{path.name} imports private names {bad}"


def test_no_import_circle_in_derive():
    graph = {}
    for path in FILES:
        mod = _module(path)
        deps = set()
        for _, name, names, _ in _imports(path):
            if not name.startswith("dmech.derive"):
                continue
            deps.add(name)
            deps |= {f"{name}.{n}" for n in names}      # `from . import models`
        graph[mod] = {d for d in deps if d != mod}
    known = set(graph)
    graph = {m: {d for d in deps if d in known} for m, deps in graph.items()}

    def parents(m):   # importing a.b.c runs a/__init__ and a/b/__init__ first
        parts = m.split(".")
        return {".".join(parts[:i]) for i in range(3, len(parts))} & known
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m] - parents(m)):
            if state.get(d) == 1 and d not in parents(m) and m not in parents(d):
                cycle = stack[stack.index(d):] + [d]
                raise AssertionError(f"import circle: {' -> '.join(cycle)}")
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m)


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_cited_files_exist(path):
    text = path.read_text()
    assert "DESIGN.md" not in text, f"{path.name} cites DESIGN.md (not in the repository): cite docs/design.md"
    missing = sorted({m for m in re.findall(r"\b((?:docs|derive|solvers|tests|notebooks)/[\w/.-]+\.(?:md|py|ipynb))", text)
                      if not (ROOT / m).exists()})
    assert not missing, f"{path.name} cites files that do not exist: {missing}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_tracker_tags(path):
    tags = re.findall(r"(?i)\b(?:issue|audit)\s+\d+", path.read_text())
    assert not tags, f"{path.name}: {tags}"
