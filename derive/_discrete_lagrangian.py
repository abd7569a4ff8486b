"""Discrete Lagrangians and their slot derivatives, by the chain rule through the rule.

For L_d = h sum_i b_i L(q_i, v_i) with q_i = sum_j phi_ij Q_j and v_i = (1/h) sum_j dphi_ij Q_j,

    dL_d/dQ_j = sum_i b_i [ h phi_ij dL/dq(q_i, v_i) + dphi_ij dL/dv(q_i, v_i) ].

L and its partials enter the equations as *named functions* applied at the quadrature points,
e.g. ``dL_dtheta1(theta1/2 + theta1_next/2, ..., (theta1_next - theta1)/h)``, defined once in
``DiscreteEquations.functions`` (as unevaluated ``Derivative(L, theta1)``). The solvers take
these derivatives in CasADi, where they cost milliseconds; sympy's own differentiation of a
20-link chain takes tens of seconds, and big expressions copied into every quadrature point make
every later sympy operation slow (docs/core_pipeline.md, "The waist and where derivatives are taken"). ``DiscreteEquations.explicit()`` expands them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import sympy as sp

from ._equations import NamedFunction
from ._model import Model, ModelError
from ._rules import Rule

__all__ = ["DiscreteLagrangian", "discrete_lagrangian", "continuous_partials", "lagrangian_functions",
           "LagrangianFunctions", "function_args", "unevaluated_derivative", "state_energy"]


@dataclass(frozen=True)
class LagrangianFunctions:
    """L(q, v) and its partials as named functions (placeholders) with their definitions."""

    L: sp.FunctionClass
    Lq: tuple[sp.FunctionClass, ...]
    Lv: tuple[sp.FunctionClass, ...]
    definitions: dict[str, NamedFunction]


def unevaluated_derivative(f: sp.Expr, s: sp.Symbol) -> sp.Derivative:
    """``Derivative(f, s)`` left unevaluated, built without sympy's constructor, which walks all of
    ``f`` to collect its free symbols on every call (1.1 s for the 20 partials of a 20-link chain's
    L; this takes 0.2 ms). Equal to, and hashing like, ``sp.Derivative(f, s)``."""
    return sp.Basic.__new__(sp.Derivative, f, sp.Tuple(s, sp.Integer(1)))


def function_args(model: Model, q, v, t=None) -> tuple:
    """Arguments of the Lagrangian's named functions: (q, v), and the time t if the model has one."""
    if model.time is None:
        return (*q, *v)
    return (*q, *v, model.time if t is None else t)


def lagrangian_functions(model: Model, prefix: str = "L") -> LagrangianFunctions:
    """Named placeholders for L, dL/dq_a, dL/dv_a of ``model`` (arguments (q, v), or (q, v, t)
    for a non-autonomous model)."""
    L = model.lagrangian
    args = function_args(model, model.q, model.v)
    defs = {prefix: NamedFunction(args, L)}
    Lq, Lv = [], []
    for syms, out in ((model.q, Lq), (model.v, Lv)):
        for s in syms:
            name = f"d{prefix}_d{s}"
            defs[name] = NamedFunction(args, unevaluated_derivative(L, s), rf"\partial_{{{sp.latex(s)}}} {prefix}")
            out.append(sp.Function(name, real=True))
    return LagrangianFunctions(sp.Function(prefix, real=True), tuple(Lq), tuple(Lv), defs)


def continuous_partials(model: Model) -> tuple[tuple[sp.Expr, ...], tuple[sp.Expr, ...]]:
    """(dL/dq, dL/dv) at the model's own (q, v[, t]), as named-function applications."""
    F = lagrangian_functions(model)
    qv = function_args(model, model.q, model.v)
    return tuple(f(*qv) for f in F.Lq), tuple(f(*qv) for f in F.Lv)


@dataclass(frozen=True)
class DiscreteLagrangian:
    """L_d on one step and its derivatives with respect to each control point.

    Attributes
    ----------
    points : list of tuple of Symbol
        Control points Q_0 (= q_k), interior points, Q_d (= q_{k+1}).
    value : Expr
        L_d itself (for display and checks).
    slot : list of tuple of Expr
        ``slot[j]`` = dL_d/dQ_j (length n each); ``slot[0]`` is D1 L_d, ``slot[-1]`` is D2 L_d.
    force : list of tuple of Expr
        Discrete generalised forces f_j = h sum_i b_i phi_ij F(q_i, v_i, u) on Q_j
        (f^- = force[0], f^+ = force[-1]); zeros without forces.
    functions : dict of str to NamedFunction
        Definitions of the named functions used above.
    """

    points: list
    value: sp.Expr
    slot: list
    force: list
    functions: dict


def discrete_lagrangian(model: Model, rule: Rule, points: Sequence, h: sp.Symbol, t: sp.Expr | None = None
                        ) -> DiscreteLagrangian:
    """Build L_d for ``model`` with ``rule`` on the control points ``points`` (len = degree + 1).

    For a non-autonomous model, ``t`` is the time t_k at the start of the step: L and the forces
    are evaluated at the quadrature times t_k + c_i h (discrete Lagrange–d'Alembert principle).
    """
    if len(points) != rule.degree + 1:
        raise ValueError(f"rule {rule.name} needs {rule.degree + 1} control points, got {len(points)}")
    if (model.time is None) != (t is None):
        raise ModelError(f"discrete_lagrangian({model.name!r})", [
            "give the step's start time t= exactly when the model is non-autonomous (Model(..., time=t))"])
    n = model.n
    phi, dphi = rule.tableau()
    F_ = lagrangian_functions(model)
    value = sp.S.Zero
    slot = [[sp.S.Zero] * n for _ in points]
    force = [[sp.S.Zero] * n for _ in points]
    for i, b in enumerate(rule.weights):
        qi = [sum((phi[i][j] * points[j][a] for j in range(len(points))), sp.S.Zero) for a in range(n)]
        vi = [sum((dphi[i][j] * points[j][a] for j in range(len(points))), sp.S.Zero) / h for a in range(n)]
        ti = None if t is None else t + rule.nodes[i] * h
        at = dict(zip(model.q, qi)) | dict(zip(model.v, vi)) | ({} if ti is None else {model.time: ti})
        point = function_args(model, qi, vi, ti)
        Lq = [f(*point) for f in F_.Lq]
        Lv = [f(*point) for f in F_.Lv]
        value += h * b * F_.L(*point)
        F = [f.xreplace(at) for f in model.forces] if model.forces else None
        for j in range(len(points)):
            if phi[i][j] == 0 and dphi[i][j] == 0:
                continue
            for a in range(n):
                slot[j][a] += b * (h * phi[i][j] * Lq[a] + dphi[i][j] * Lv[a])
                if F is not None and phi[i][j] != 0:
                    force[j][a] += h * b * phi[i][j] * F[a]
    return DiscreteLagrangian(points, value, [tuple(s) for s in slot], [tuple(f) for f in force], F_.definitions)


def state_energy(model: Model, rule: Rule, points, p, h, t=None) -> sp.Expr:
    """The energy H(q_k, p_k) of the scheme's own state at t_k, to the rule's order (the ``energy``
    invariant of euler_lagrange, lagrange_dalembert and lagrange_dirac).

    ``p . w - L(q_k, w)`` is stationary in w at the Legendre velocity v(q_k, p_k), where it equals
    H(q_k, p_k); at w = the discrete curve's velocity at t_k (the Galerkin polynomial through the
    control points ``points``, w - v = O(h^degree)) it differs from H by -(1/2) dw^T (d2L/dv2) dw
    = O(h^(2 degree)), the order of Gauss rules (for the degree-1 rules, O(h^2)). No linear solve,
    and no evaluation the residual does not already imply: one L per step. ``t``: the time t_k
    for a non-autonomous model.
    """
    tau = sp.Symbol("tau")
    d0 = [sp.diff(b, tau).subs(tau, 0) for b in rule.basis(tau)]
    w = [sum((c * pt[a] for c, pt in zip(d0, points) if c != 0), sp.S.Zero) / h for a in range(model.n)]
    L = lagrangian_functions(model).L
    return sp.Add(*[pa * wa for pa, wa in zip(p, w)]) - L(*function_args(model, model.q, w, t))
