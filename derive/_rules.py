"""Discretisation rules: how a discrete Lagrangian L_d(q0, q1; h) is built from L.

Every rule is one Galerkin construction: a polynomial curve of degree ``degree`` through
``degree + 1`` equally spaced control points (q0, interior points, q1) on the step, and a
quadrature (nodes ``c``, weights ``b``) on [0, 1]:

    L_d = h * sum_i b_i L(q(c_i h), q'(c_i h))

Midpoint, trapezoid, left and right are the degree-1 cases; Gauss–Legendre with s stages uses
degree s and s Gauss nodes (order 2s, Marsden & West 2001 §2.2.6). Interior control points are
extra unknowns of each step. The same quadrature discretises forces (Lagrange–d'Alembert).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import sympy as sp

from ._errors import no_strings

__all__ = ["Rule", "midpoint", "trapezoid", "left", "right", "gauss_legendre", "get_rule", "RULES"]


@dataclass(frozen=True)
class Rule:
    """A discretisation rule (checked data).

    Attributes
    ----------
    name : str
    degree : int
        Degree of the interpolating polynomial; ``degree - 1`` interior control points per step.
    nodes, weights : tuple of sympy Rational or algebraic numbers
        Quadrature on [0, 1].
    order : int
        Order of the resulting one-step method.
    symmetric : bool
        Whether L_d(q0, q1; h) = -L_d(q1, q0; -h).
    reference : str
    """

    name: str
    degree: int
    nodes: tuple
    weights: tuple
    order: int
    symmetric: bool
    reference: str

    def __post_init__(self):
        no_strings((self.nodes, self.weights), f"Rule {self.name!r}")   # sympify would run a string as code
        if len(self.nodes) != len(self.weights) or not self.nodes:
            raise ValueError(f"rule {self.name}: nodes and weights must be non-empty and of equal length")
        if sp.simplify(sum(self.weights) - 1) != 0:
            raise ValueError(f"rule {self.name}: quadrature weights must sum to 1")
        if self.degree < 1:
            raise ValueError(f"rule {self.name}: degree must be >= 1")

    @property
    def interior(self) -> int:
        """Number of interior control points per step."""
        return self.degree - 1

    def basis(self, tau: sp.Symbol) -> list[sp.Expr]:
        """Lagrange basis on the equally spaced control points j/degree, j = 0..degree."""
        d = self.degree
        pts = [sp.Rational(j, d) for j in range(d + 1)]
        out = []
        for j, tj in enumerate(pts):
            e = sp.S.One
            for m, tm in enumerate(pts):
                if m != j:
                    e *= (tau - tm) / (tj - tm)
            out.append(sp.expand(e))
        return out

    def tableau(self) -> tuple[list[list[sp.Expr]], list[list[sp.Expr]]]:
        """Basis values ``phi[i][j] = l_j(c_i)`` and derivatives ``dphi[i][j] = l_j'(c_i)``."""
        phi, dphi = _tableau(self)
        return [list(r) for r in phi], [list(r) for r in dphi]

    def _tableau(self) -> tuple:
        tau = sp.Symbol("tau")
        basis = self.basis(tau)
        phi = [[sp.expand(b.subs(tau, c)) for b in basis] for c in self.nodes]
        dphi = [[sp.expand(sp.diff(b, tau).subs(tau, c)) for b in basis] for c in self.nodes]
        return tuple(map(tuple, phi)), tuple(map(tuple, dphi))

    def __repr__(self) -> str:
        return f"Rule({self.name}, order {self.order}, {'symmetric' if self.symmetric else 'not symmetric'})"


@functools.lru_cache(maxsize=64)
def _tableau(rule: Rule) -> tuple:
    """The tableau of a rule, computed once (sympy expansion of the basis at the nodes)."""
    return rule._tableau()


_MW = "Marsden & West, Discrete mechanics and variational integrators, Acta Numerica 10 (2001)"

midpoint = Rule("midpoint", 1, (sp.Rational(1, 2),), (sp.S.One,), 2, True, _MW + ", §2.2.6")
trapezoid = Rule("trapezoid", 1, (sp.S.Zero, sp.S.One), (sp.Rational(1, 2), sp.Rational(1, 2)), 2, True,
                 _MW + ", §2.2.6 (Störmer–Verlet for L = T - V)")
left = Rule("left", 1, (sp.S.Zero,), (sp.S.One,), 1, False, _MW + " (phi^+ / symplectic Euler)")
right = Rule("right", 1, (sp.S.One,), (sp.S.One,), 1, False, _MW + " (phi^- / symplectic Euler)")


#: Gauss–Legendre nodes and weights on [0, 1] in closed form (Abramowitz & Stegun, Handbook of
#: Mathematical Functions, 25.4.29, mapped from [-1, 1]): computing them with sympy's solve and
#: integrate took 1–3 s per process. tests/test_numerics.py derives them again and compares.
_GAUSS = {
    1: ((sp.S.Half,), (sp.S.One,)),
    2: ((sp.S.Half - sp.sqrt(3) / 6, sp.S.Half + sp.sqrt(3) / 6), (sp.S.Half, sp.S.Half)),
    3: ((sp.S.Half - sp.sqrt(15) / 10, sp.S.Half, sp.S.Half + sp.sqrt(15) / 10),
        (sp.Rational(5, 18), sp.Rational(4, 9), sp.Rational(5, 18))),
}


def gauss_legendre(s: int) -> Rule:
    """Galerkin rule with degree-s polynomials and s-stage Gauss–Legendre quadrature (order 2s)."""
    if not (isinstance(s, int) and s in _GAUSS):
        raise ValueError(f"gauss_legendre(s): s must be 1, 2 or 3, got {s!r}")
    nodes, weights = _GAUSS[s]
    return Rule(f"gauss{s}", s, nodes, weights, 2 * s, True, _MW + ", §2.2.6 (Galerkin, Gauss quadrature)")


def derived_gauss_legendre(s: int) -> tuple[tuple, tuple]:
    """Nodes (roots of the shifted Legendre polynomial P_s(2x - 1)) and weights (integrals of
    the Lagrange basis on the nodes) computed by sympy: the check of the tabulated ones."""
    x = sp.Symbol("x")
    nodes = tuple(sorted((sp.radsimp(r) for r in sp.solve(sp.legendre(s, 2 * x - 1), x)), key=float))
    tau = sp.Symbol("tau")
    weights = []
    for i, ci in enumerate(nodes):  # b_i = int_0^1 prod_{m != i} (tau - c_m)/(c_i - c_m)
        e = sp.S.One
        for m, cm in enumerate(nodes):
            if m != i:
                e *= (tau - cm) / (ci - cm)
        weights.append(sp.radsimp(sp.expand(sp.integrate(sp.expand(e), (tau, 0, 1)))))
    return nodes, tuple(weights)


RULES: Mapping[str, Rule] = MappingProxyType({"midpoint": midpoint, "trapezoid": trapezoid, "left": left, "right": right})


def get_rule(rule: "str | Rule") -> Rule:
    """Look a rule up by name: 'midpoint', 'trapezoid', 'left', 'right', 'gauss1'..'gauss3'."""
    if isinstance(rule, Rule):
        return rule
    if rule in RULES:
        return RULES[rule]
    if isinstance(rule, str) and rule.startswith("gauss") and rule[5:].isdigit():
        return gauss_legendre(int(rule[5:]))
    raise ValueError(
        f"unknown rule {rule!r}; choose one of {sorted(RULES)} or 'gauss1', 'gauss2', 'gauss3'")
