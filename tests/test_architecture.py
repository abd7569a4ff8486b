"""The layering rules of docs/architecture.md, checked on the source (no import is executed).

- no import circle among the project's modules (``if TYPE_CHECKING:`` imports excluded);
- ``derive`` never imports ``solvers`` or CasADi (the symbolic layer knows sympy only);
- no function-local import of the project's own modules (only optional third-party packages are
  imported inside functions);
- no module reads another's private names: no ``from x import _name`` across modules, and no
  ``obj._name`` for a private name that the reading module neither defines nor assigns.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"dmech": ROOT / "dmech", "dmech.derive": ROOT / "derive", "dmech.solvers": ROOT / "solvers"}


def _modules() -> dict[str, Path]:
    out = {}
    for prefix, folder in FOLDERS.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("").parts
            if prefix == "dmech" and rel and rel[0] in ("derive", "solvers"):
                continue
            parts = rel[:-1] if rel[-1] == "__init__" else rel
            out[".".join((prefix, *parts))] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return isinstance(t, ast.Name) and t.id == "TYPE_CHECKING" or isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"


class _Imports(ast.NodeVisitor):
    """(target module, imported name or None, line, inside a function?) of every import."""

    def __init__(self, module: str):
        self.module, self.depth, self.found = module, 0, []

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node):
        if not _type_checking(node):
            self.generic_visit(node)

    def visit_Import(self, node):
        for a in node.names:
            self.found.append((a.name, None, node.lineno, self.depth > 0))

    def visit_ImportFrom(self, node):
        target = _resolve(self.module, node)
        for a in node.names:
            self.found.append((target, a.name, node.lineno, self.depth > 0))


def _imports(name: str):
    v = _Imports(name)
    v.visit(ast.parse(MODULES[name].read_text(), str(MODULES[name])))
    return v.found


def _project_target(target: str, imported: str | None) -> str | None:
    if imported and f"{target}.{imported}" in MODULES:
        return f"{target}.{imported}"
    return target if target in MODULES else None


def _graph() -> dict[str, set[str]]:
    graph = {m: set() for m in MODULES}
    for m in MODULES:
        for target, imported, _, local in _imports(m):
            t = _project_target(target, imported)
            if t and not local and t != m:
                graph[m].add(t)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_checks_see_the_whole_project():
    assert len(MODULES) > 60 and "dmech.solvers._simulate" in MODULES and "dmech.derive._model" in MODULES


def test_no_import_circle():
    assert _cycles(_graph()) == []


def test_the_circle_check_can_fail():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_derive_imports_neither_solvers_nor_casadi():
    bad = [(m, t, line) for m in MODULES if m.startswith("dmech.derive") for t, _, line, _ in _imports(m)
           if t.startswith(("dmech.solvers", "casadi", "solvers")) or t == "dmech"]
    assert bad == []


def test_no_function_local_import_of_the_project():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {t}" for m in MODULES for t, imp, line, local in _imports(m)
           if local and (t.startswith("dmech") or t in ("derive", "solvers") or _project_target(t, imp))]
    assert bad == []


def test_nothing_imports_the_old_top_level_names():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line}" for m in MODULES for t, _, line, _ in _imports(m)
           if t.split(".")[0] in ("derive", "solvers")]
    assert bad == []


class _Private(ast.NodeVisitor):
    def __init__(self):
        self.defined: set[str] = set()
        self.read: list[tuple[str, int]] = []

    def visit_FunctionDef(self, node):
        self.defined.add(node.name)
        self.generic_visit(node)

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_ClassDef(self, node):
        self.defined.add(node.name)
        self.generic_visit(node)

    def visit_Name(self, node):
        if isinstance(node.ctx, ast.Store):
            self.defined.add(node.id)

    def visit_arg(self, node):
        self.defined.add(node.arg)

    def visit_Attribute(self, node):
        a = node.attr
        if isinstance(node.ctx, ast.Store):
            self.defined.add(a)
        elif a.startswith("_") and not a.startswith("__"):
            self.read.append((a, node.lineno))
        self.generic_visit(node)

    def visit_keyword(self, node):
        if node.arg:
            self.defined.add(node.arg)
        self.generic_visit(node)

    def visit_Constant(self, node):   # __slots__ = ("_x", ...) and getattr(obj, "_x") name attributes too
        if isinstance(node.value, str) and node.value.isidentifier():
            self.defined.add(node.value)


def test_no_module_reads_another_modules_private_names():
    bad = []
    for m, path in MODULES.items():
        for target, imported, line, _ in _imports(m):
            if imported and imported.startswith("_") and not imported.startswith("__") and _project_target(target, None) \
                    and f"{target}.{imported}" not in MODULES:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {imported} from {target}")
        v = _Private()
        v.visit(ast.parse(path.read_text()))
        bad += [f"{path.relative_to(ROOT)}:{line} reads .{a}" for a, line in v.read
                if a not in v.defined and a not in _LIBRARY_PRIVATES]
    assert bad == []


#: private names of other libraries that their own docs tell users to use
_LIBRARY_PRIVATES = {"_asdict", "_replace", "_fields", "_make", "_ipython_display_", "_repr_latex_", "_repr_html_",
                     "_sympystr", "_latex", "_print", "_sympyrepr", "_hashable_content", "_eval_derivative",
                     "_eval_subs", "_eval_is_real", "_args", "_mhash", "_print_Symbol", "_current_frames",
                     # sympy.physics.mechanics.LagrangesMethod keeps the Lagrangian and the holonomic
                     # constraints of its constructor only in these (no public accessor)
                     "_L", "_hol_coneqs"}


@pytest.mark.parametrize("source, expected", [
    ("def f():\n    from dmech.solvers import _kernel\n", 1),
    ("import numpy\n", 0),
])
def test_the_local_import_check_can_fail(source, expected):
    v = _Imports("dmech.solvers._x")
    v.visit(ast.parse(source))
    assert sum(local and t.startswith("dmech") for t, _, _, local in v.found) == expected
