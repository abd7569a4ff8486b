"""Every C, Make and CMake text of dmech is a file under ``templates/``, rendered by :func:`render`.

Templates use :class:`string.Template` placeholders (``${name}``): C's braces need no escaping, a
template compiles and lints as it stands wherever its placeholders are absent or given defaults,
and the standard library is enough (no template engine is worth a dependency for substitution
without loops; loops stay in Python, which builds the repeated pieces and passes them in).
A missing value is an error (``Template.substitute``), never an empty string. A literal ``$``
(Make's ``$(CC)``, CMake's ``${VAR}``) is written ``$$`` in a template; C templates have none.

The folder is found next to this module (a plain path, not ``importlib.resources``, whose lazy
imports fail in a process that dropped its privileges after start-up: a shared read-only cache
loaded as another user). Template texts are read once per process.
"""
from __future__ import annotations

import functools
import string
from pathlib import Path

__all__ = ["TEMPLATES", "template_text", "render", "template_names"]

TEMPLATES = Path(__file__).resolve().parent / "templates"


@functools.cache
def template_text(name: str) -> str:
    """The text of template ``name`` (e.g. ``"run_driver.c"``)."""
    return (TEMPLATES / name).read_text(encoding="utf-8")


def template_names() -> list[str]:
    """Every template file's name."""
    return sorted(p.name for p in TEMPLATES.iterdir() if p.is_file())


def render(name: str, /, **values: object) -> str:
    """Template ``name`` with every ``${key}`` replaced by ``str(values[key])``; a missing key raises KeyError.

    Examples
    --------
    >>> print(render("eval_wrapper.h", doc="x[2] -> y[1]", function="f", params="const casadi_real* x, casadi_real* y"))
    /* x[2] -> y[1] (dense, column-major); 0 on success */
    int f_eval(const casadi_real* x, casadi_real* y);
    <BLANKLINE>
    """
    return string.Template(template_text(name)).substitute({k: str(v) for k, v in values.items()})
