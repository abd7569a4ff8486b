"""LaTeX display of :class:`~derive.DiscreteEquations`: readable names without renaming symbols.

Every symbol of a step gets its display name from its *role* in the equations' blocks, never from
its string name (a user may call a coordinate ``p_x``; internal symbols may be ``sp.Dummy``):

==========================  ==================================  =====================
block                       role                                shown as (q = theta)
==========================  ==================================  =====================
state ``q``                 configuration at t_k                ``\\theta_{k}``
state ``p`` / ``p_bar``     momentum at t_k                     ``p_{\\theta,k}`` / ``\\bar{p}_{\\theta,k}``
unknowns ``q_next``         configuration at t_{k+1}            ``\\theta_{k+1}``
unknowns ``q_c<j>``         Galerkin control point j            ``\\theta^{(j)}_{k}``
unknowns ``v``              discrete velocity of step k         ``v_{\\theta,k}``
unknowns ``mu`` / ``lam``   multipliers of step k               ``\\mu_{i}`` / ``\\lambda_{i}``
initial data ``v``          velocity                            ``\\dot{\\theta}``
other state/unknowns/u      value at step k                     ``<name>_{k}``
==========================  ==================================  =====================

The names go to sympy's printer (``sp.latex(expr, symbol_names=...)``) so the symbols themselves
are untouched. Names that already carry a sub- or superscript are merged (``x_{1}`` becomes
``x_{1,k}``), so no double subscript can appear.
"""
from __future__ import annotations

from typing import Any, Mapping, Protocol

import sympy as sp

__all__ = ["Displayed", "display_names", "latex_rows", "with_scripts"]


class Displayed(Protocol):
    """What the display reads of a :class:`~derive.DiscreteEquations` (this module sits below
    derive/_equations.py, which shows its equations through :func:`repr_latex`). The blocks are
    ``Blocks``: iterable as (name, entries), with ``in``, ``[name]`` and ``flat()``."""

    scheme: str
    rule: str
    order: int | None
    h: sp.Symbol
    params: tuple[sp.Symbol, ...]
    state: Any
    unknowns: Any
    inputs: Any
    initial_data: Any
    update: Any
    residual: sp.Matrix
    functions: Mapping[str, Any]


def _split_tail(tex: str, marker: str) -> tuple[str, str | None]:
    """``tex`` = head + marker + "{...}" at the top level at its end -> (head, inside), else (tex, None)."""
    if not tex.endswith("}"):
        return tex, None
    depth = 0
    for i in range(len(tex) - 1, -1, -1):
        if tex[i] == "}":
            depth += 1
        elif tex[i] == "{":
            depth -= 1
            if depth == 0:
                if i > 0 and tex[i - 1] == marker and (i < 2 or tex[i - 2] != "\\"):
                    return tex[:i - 1], tex[i + 1:-1]
                return tex, None
    return tex, None


def with_scripts(tex: str, sub: str | None = None, sup: str | None = None) -> str:
    """``tex`` with ``sub``/``sup`` joined to its own sub- and superscript (no double scripts).

    Examples
    --------
    >>> with_scripts(r"\\theta", sub="k+1")
    '\\\\theta_{k+1}'
    >>> with_scripts("x_{1}", sub="k")
    'x_{1,k}'
    >>> with_scripts("x^{2}_{1}", sub="k", sup="(1)")
    'x^{2,(1)}_{1,k}'
    """
    head, old_sub = _split_tail(tex, "_")
    head, old_sup = _split_tail(head, "^")
    if old_sub is None:  # written x_{b}^{a}
        head, old_sub = _split_tail(head, "_")
    subs = ",".join(x for x in (old_sub, sub) if x)
    sups = ",".join(x for x in (old_sup, sup) if x)
    return head + (f"^{{{sups}}}" if sups else "") + (f"_{{{subs}}}" if subs else "")


def accented(tex: str, accent: str = r"\dot") -> str:
    """``\\dot`` (or another accent) over the symbol's head, keeping its scripts outside.

    Examples
    --------
    >>> accented(r"\\theta_{1}")
    '\\\\dot{\\\\theta}_{1}'
    """
    head, sub = _split_tail(tex, "_")
    head, sup = _split_tail(head, "^")
    return with_scripts(f"{accent}{{{head}}}", sub=sub, sup=sup)


_MULTIPLIERS = {"mu": r"\mu", "lam": r"\lambda"}


def _names(eqs: Displayed) -> tuple[dict[sp.Symbol, str], dict[sp.Symbol, str]]:
    """(name of every symbol, name of each state symbol at the next step)."""
    plain = sp.latex
    names: dict[sp.Symbol, str] = {}
    nxt: dict[sp.Symbol, str] = {}
    q = eqs.state["q"] if "q" in eqs.state else ()
    base = [plain(s) for s in q]

    def aligned(block) -> bool:
        return len(block) == len(q) > 0

    for s in eqs.params:
        names[s] = plain(s)
    for name, block in eqs.initial_data:
        for i, s in enumerate(block):
            if name == "v" and aligned(block):
                names[s] = accented(base[i])
            else:
                names.setdefault(s, plain(s))
    for name, block in eqs.state:
        for i, s in enumerate(block):
            if name in ("p", "p_bar") and aligned(block):
                head = "p" if name == "p" else r"\bar{p}"
                names[s], nxt[s] = (f"{head}_{{{base[i]},{k}}}" for k in ("k", "k+1"))
            else:
                own = base[i] if name == "q" else plain(s)
                names[s], nxt[s] = (with_scripts(own, sub=k) for k in ("k", "k+1"))
    for name, block in eqs.unknowns:
        for i, s in enumerate(block):
            if name == "q_next" and aligned(block):
                names[s] = with_scripts(base[i], sub="k+1")
            elif name.startswith("q_c") and name[3:].isdigit() and aligned(block):
                names[s] = with_scripts(base[i], sub="k", sup=f"({name[3:]})")
            elif name == "v" and aligned(block):
                names[s] = f"v_{{{base[i]},k}}"
            elif name in _MULTIPLIERS:
                names[s] = f"{_MULTIPLIERS[name]}_{{{i}}}"
            else:
                names[s] = with_scripts(plain(s), sub="k")
    for _, block in eqs.inputs:
        for s in block:
            names[s] = with_scripts(plain(s), sub="k")
    taken = {t for s, t in names.items() if s != eqs.h}
    names[eqs.h] = r"\Delta t" if "h" in taken else "h"  # a user parameter may be called h
    return names, nxt


def display_names(eqs: Displayed) -> dict[sp.Symbol, str]:
    """LaTeX name of every symbol of ``eqs``, by its role in the blocks (see the module table)."""
    return _names(eqs)[0]


def _function_names(eqs: Displayed, names: dict[sp.Symbol, str]) -> dict[str, str]:
    """LaTeX of the named functions: ``\\partial_{\\dot{\\theta}} L`` for a first derivative of ``L``."""
    by_expr = {f.expr: k for k, f in eqs.functions.items()}
    # a function's arguments are slots: (q, v) of the model for L and its partials, shown
    # without the step index and with the velocities dotted
    q = tuple(eqs.state["q"]) if "q" in eqs.state else ()
    out = {}
    for k, f in eqs.functions.items():
        d = f.expr
        if isinstance(d, sp.Derivative) and len(d.variables) == 1 and d.variables[0] in f.args \
                and d.expr in by_expr:
            i, n = f.args.index(d.variables[0]), len(q)
            if n and len(f.args) == 2 * n:
                var = sp.latex(q[i]) if i < n else accented(sp.latex(q[i - n]))
            else:
                var = sp.latex(d.variables[0])
            out[k] = rf"\partial_{{{var}}} {sp.latex(sp.Symbol(by_expr[d.expr]))}"
        elif f.latex:
            out[k] = f.latex
    return out


class _Call(sp.Function):
    """An applied named function, printed as ``<tex>\\left(args\\right)``."""

    nargs = None

    def _latex(self, printer):
        tex = self.args[0].name
        return tex + r"{\left(" + ", ".join(printer._print(a) for a in self.args[1:]) + r" \right)}"


def _show(e: sp.Basic, fnames: dict[str, str]) -> sp.Basic:
    if not fnames or not isinstance(e, sp.Basic):
        return e
    return e.replace(lambda x: isinstance(x, sp.core.function.AppliedUndef) and x.func.__name__ in fnames,
                     lambda x: _Call(sp.Symbol(fnames[x.func.__name__]), *x.args))


def latex_rows(eqs: Displayed) -> list[tuple[str, str]]:
    """The step as (left, right) LaTeX pairs: residual rows ``r = 0``, then the state update.

    Rows ``q_{k+1} = q_{k+1}`` (an update that is an unknown itself) are left out.
    """
    names, nxt = _names(eqs)
    fnames = _function_names(eqs, names)
    tex = lambda e: sp.latex(_show(e, fnames), symbol_names=names)  # noqa: E731
    rows = [(tex(r), "0") for r in eqs.residual]
    for (_, syms), (_, exprs) in zip(eqs.state, eqs.update):
        for s, e in zip(syms, exprs):
            right = tex(e)
            if right != nxt[s]:
                rows.append((nxt[s], right))
    return rows


def header(eqs: Displayed) -> str:
    """``\\text{scheme (rule, order)}; unknowns (...)`` as LaTeX."""
    names = display_names(eqs)
    scheme = eqs.scheme.replace("_", r"\_")
    unknowns = ", ".join(names[s] for s in eqs.unknowns.flat())
    return rf"\text{{{scheme} ({eqs.rule}, order {eqs.order}); unknowns }}\left({unknowns}\right)"


def repr_latex(eqs: Displayed) -> str:
    """The whole step for Jupyter: one ``aligned`` environment."""
    rows = [header(eqs)] + [f"{left} &= {right}" for left, right in latex_rows(eqs)]
    return r"$$\begin{aligned}" + r"\\ ".join(rows) + r"\end{aligned}$$"
