"""Derived equations display as valid LaTeX with readable names.

matplotlib's mathtext rejects what MathJax rejects in Jupyter (double subscripts or superscripts,
unbalanced braces). It parses ~0.5k characters a second, so it checks every display name and
every function name of every shipped model's equations, and every row of a few small ones; every
row of every model gets the structural checks (balanced braces and \\left/\\right, no double
scripts).
"""
import re

import pytest
import sympy as sp
from matplotlib.mathtext import MathTextParser

from dmech import derive
from dmech.derive._display import display_names, latex_rows, with_scripts

M = derive.models
PARSER = MathTextParser("path")


def _cases():
    vector = [M.pendulum, M.double_pendulum, M.spherical_pendulum, M.knife_edge, M.cart_pole,
              lambda: M.pendulum_chain(3)]
    dirac = [M.chaplygin_sled, M.rolling_disk, M.nonholonomic_particle, M.lc_circuit, M.lc_two_loops,
             M.lotka_volterra]
    groups = [M.free_rigid_body, M.heavy_top, M.planar_body_in_fluid]
    for make in vector:
        ex = make()
        if ex.model.nonholonomic:
            yield ex.model.name, lambda ex=ex: derive.lagrange_dalembert(ex.model, "midpoint", "midpoint")
        else:
            yield ex.model.name, lambda ex=ex: derive.euler_lagrange(ex.model, "midpoint")
    yield "pendulum-gauss2", lambda: derive.euler_lagrange(M.pendulum().model, "gauss2")  # control points
    for make in dirac:
        ex = make()
        for variant in "+-":
            yield f"{ex.model.name}{variant}", lambda ex=ex, v=variant: derive.lagrange_dirac(ex.model, "midpoint", variant=v)
    for make in groups:
        ex = make()
        model = ex.model
        yield model.name, lambda model=model: derive.euler_poincare(model, derive.cayley(model.group))


CASES = list(_cases())


def _parses(tex: str) -> None:
    PARSER.parse(f"${tex}$")


SMALL = {"pendulum", "cart_pole", "lc_circuit-"}


def _structure_ok(tex: str) -> None:
    depth = 0
    for ch in tex.replace(r"\{", "").replace(r"\}", ""):
        depth += {"{": 1, "}": -1}.get(ch, 0)
        assert depth >= 0, "unbalanced braces"
    assert depth == 0, "unbalanced braces"
    assert tex.count(r"\left") == tex.count(r"\right")
    assert not re.search(r"_\{[^{}]*\}_\{|\^\{[^{}]*\}\^\{", tex), "double script"


@pytest.mark.parametrize("name,make", CASES, ids=[c[0] for c in CASES])
def test_every_displayed_row_is_valid_latex(name, make):
    from dmech.derive._display import _function_names

    eqs = make()
    names = display_names(eqs)
    for tex in {*names.values(), *_function_names(eqs, names).values()}:
        _parses(tex)
    rows = latex_rows(eqs)
    assert len(rows) >= eqs.residual.rows
    tex = eqs._repr_latex_()
    assert tex.startswith(r"$$\begin{aligned}") and tex.endswith(r"\end{aligned}$$")
    body = tex[len(r"$$\begin{aligned}"):-len(r"\end{aligned}$$")].split(r"\\ ")
    assert len(body) == len(rows) + 1
    for row in body:
        _structure_ok(row)
    assert "_{dot}" not in tex and "_{next}" not in tex and "lam_" not in tex
    if name in SMALL:
        for row in body:
            _parses(row.replace("&", ""))


def test_names_follow_roles_not_strings():
    ex = M.knife_edge()
    eqs = derive.lagrange_dalembert(ex.model, "midpoint", "midpoint")
    names = display_names(eqs)
    x, y, phi = eqs.state["q"]
    assert names[phi] == r"\phi_{k}" and names[eqs.unknowns["q_next"][2]] == r"\phi_{k+1}"
    assert names[eqs.state["p"][0]] == r"p_{x,k}"
    assert names[eqs.unknowns["lam"][0]] == r"\lambda_{0}"
    assert names[eqs.initial_data["v"][2]] == r"\dot{\phi}"
    text = eqs._repr_latex_()
    assert r"\partial_{\dot{\phi}} L" in text and r"p_{\phi,k+1} &=" in text


def test_user_names_that_look_internal_stay_distinct():
    """A coordinate called p_x and a parameter called h: every symbol keeps a distinct name."""
    q, v = derive.coordinates("p_x theta_1")
    h, m = sp.Symbol("h", real=True), sp.Symbol("m", positive=True)
    L = m * (v[0] ** 2 + v[1] ** 2) / 2 - h * sp.cos(q[1])
    eqs = derive.euler_lagrange(derive.Model(q, v, lagrangian=L, params=[h, m], name="odd_names"))
    names = display_names(eqs)
    shown = [names[s] for s in {*eqs.state.flat(), *eqs.unknowns.flat(), *eqs.params, eqs.h}]
    assert len(set(shown)) == len(shown)
    assert names[eqs.h] == r"\Delta t" and names[eqs.state["q"][1]] == r"\theta_{1,k}"
    for left, right in latex_rows(eqs):
        _parses(f"{left} = {right}")


def test_structural_check_agrees_with_mathtext_on_the_old_failures():
    for bad in (r"p_{\theta}_{k+1}", r"x^{2}^{1}", r"\frac{a}{b"):
        with pytest.raises(ValueError):
            _parses(bad)
        with pytest.raises(AssertionError):
            _structure_ok(bad)


def test_with_scripts_merges_scripts():
    assert with_scripts(r"\theta", sub="k") == r"\theta_{k}"
    assert with_scripts(r"x_{1}", sub="k+1") == r"x_{1,k+1}"
    assert with_scripts(r"x_{b}^{a}", sub="k", sup="(2)") == r"x^{a,(2)}_{b,k}"
    assert with_scripts(r"\dot{x}", sub="k") == r"\dot{x}_{k}"
