"""(±) discrete Lagrange–Dirac systems, derived from the discrete Lagrange–d'Alembert–Pontryagin
principle (docs/design.md §1.3; Peng & Yoshimura, arXiv:2411.09530; Leok & Ohsawa, FoCM 2011).

The derivation is carried out symbolically, not typed in:

1. the discrete action sum  S_d = sum_k [ L_d(q_k, v_k) + <p_{k+1}, q_{k+1} - v_k> ]  is built
   with L_d an opaque function (``v_k`` is a point of Q, the discrete tangent vector's head);
2. its first variation delta S_d is taken by sympy over the window of terms k-1, k, which holds
   every occurrence of q_k, v_k, v_{k-1}, p_k, p_{k+1} (and of the interior Galerkin points);
3. the constrained variations are imposed: (+) delta q_k in Delta_Q(q_k), (-) delta v_k in
   Delta_Q(v_k), the others free. A coefficient E that must vanish on Delta_Q(y) = ker A(y) lies
   in the annihilator, E = A(y)^T lam (finite-dimensional linear algebra); free ones vanish;
4. the discrete constraint (q_k, v_k) in Delta^d is added, and the slot derivatives of L_d are
   replaced by their chain-rule expressions through the rule (named functions, as everywhere);
5. the equations are put in one-step form by solving the linear ones for q_{k+1}, p_{k+1}.

Which unknowns a step solves for. (+): state (q_k, p_k), unknowns (v_k, lam_k): the delta q_k
equation p_k + D1 L_d(q_k, v_k) = A(q_k)^T lam_k with (q_k, v_k) in Delta^d; then
p_{k+1} = D2 L_d(q_k, v_k) and q_{k+1} = v_k explicitly. (-): p_k = -D1 L_d(q_k, v_k) carries the
impulse -A(q_k)^T lam_{k-1} that the delta v_{k-1} equation attaches to it, so the state is
(q_k, pbar_k) with pbar_k = p_k + A(q_k)^T lam_{k-1} = D2 L_d(q_{k-1}, q_k), and the unknowns are
(v_k, lam_{k-1}). In both the Newton matrix is [[D1D2 L_d, -A^T], [dC/dv, 0]]: no Legendre map is
inverted, so a singular d2L/dv2 is harmless as long as D1D2 L_d is nonsingular on the discrete
constraint directions (see docs/lagrange_dirac.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import sympy as sp

from ._discrete_lagrangian import continuous_partials, discrete_lagrangian, state_energy
from ._equations import Blocks, DiscreteEquations, step_key
from ._model import Model, ModelError
from ._rules import Rule, get_rule
from ._symbols import internal, internals
from ._time import clock_of, time_blocks

__all__ = ["lagrange_dirac", "dirac_principle", "DiracPrinciple", "VARIANTS", "CONSTRAINT_SETS",
           "INITIAL_DATA"]

#: The two principles: which variations are constrained to Delta_Q.
VARIANTS = ("+", "-")
#: Discrete constraint sets A(q_c)(v_k - q_k) = 0 with q_c = q_k ('+', Delta^{d+}),
#: v_k ('-', Delta^{d-}) or (q_k + v_k)/2 ('midpoint').
CONSTRAINT_SETS = ("+", "-", "midpoint", "nodes")
#: Initial data: (q0, v0) with p0 = dL/dv(q0, v0); (q0, p0); or q0 alone when dL/dv depends on q only.
INITIAL_DATA = ("qv", "qp", "q")
#: L_d = h L o phi^+ (left point) and h L o phi^- (right point), the source's discrete Lagrangians.
RULE_ALIASES: Mapping[str, str] = MappingProxyType({"phi+": "left", "phi-": "right"})

_REFERENCE = ("Peng & Yoshimura, Discrete Dirac structures and discrete Lagrange–Dirac dynamical systems "
              "in mechanics, arXiv:2411.09530; Leok & Ohsawa, FoCM 11 (2011); docs/design.md §1.3")


@dataclass(frozen=True)
class _Step:
    """Symbols of one index of the action sum (configuration, interior points, head, momentum)."""

    q: tuple
    c: list
    v: tuple
    p: tuple
    u: tuple
    lam: tuple


@dataclass(frozen=True, eq=False)
class DiracPrinciple:
    """The (±) discrete Lagrange–d'Alembert–Pontryagin principle of a model, worked out.

    Attributes
    ----------
    model : Model
    rule : Rule
    variant : {'+', '-'}
    constraint_set : {'+', '-', 'midpoint'}
    h : Symbol
    action_sum : sympy.Sum
        S_d = sum_k [L_d(q_k, v_k) + <p_{k+1}, q_{k+1} - v_k>] (display form, indexed).
    action : Expr
        The window of the sum (terms k-1 and k) with ``L_d`` an opaque function; it holds every
        occurrence of the varied variables ``varied``.
    varied : dict of str to tuple of Symbol
        The variables varied (e.g. ``'v_k'``) and ``variations`` their variation symbols.
    variations : dict of str to tuple of Symbol
    variation_constraints : dict of str to Matrix
        For each constrained variation, A(y) delta x (which the principle requires to vanish).
    first_variation : Expr
        delta S_d + virtual work of the forces, linear in the variations; L_d's slot derivatives
        unevaluated (``Derivative(L_d(...), x_k)``).
    equations : dict of str to Matrix
        One block per variation (its coefficient, with the annihilator multipliers added for the
        constrained ones) plus ``'Delta^d'``, the discrete constraint; ``L_d`` still opaque.
    realized : dict of str to Matrix
        The same with L_d's derivatives replaced by the chain rule through the rule.
    functions : dict
        Named functions used by ``realized`` (L and its partials).
    """

    model: Model
    rule: Rule
    variant: str
    constraint_set: str
    h: sp.Symbol
    action_sum: sp.Expr
    action: sp.Expr
    varied: dict
    variations: dict
    variation_constraints: dict
    first_variation: sp.Expr
    equations: dict
    realized: dict
    functions: dict
    steps: dict

    def latex(self) -> str:
        """The derivation as LaTeX: action sum, constrained variations, delta S, equations."""
        rows = [r"S_d &= " + sp.latex(self.action_sum)]
        for name, c in self.variation_constraints.items():
            rows.append(rf"\text{{{name}}}:\ &" + sp.latex(c) + " = 0")
        rows.append(r"\delta S_d + W_d &= " + sp.latex(self.first_variation))
        for name, eq in self.equations.items():
            rows.append(rf"\text{{{name}}}:\ &" + sp.latex(eq) + " = 0")
        head = rf"\text{{({self.variant}) discrete Lagrange–d'Alembert–Pontryagin, rule {self.rule.name}, " \
               rf"constraint set {self.constraint_set}}}"
        return head + r"\\ \begin{aligned}" + r"\\ ".join(rows) + r"\end{aligned}"

    def _repr_latex_(self) -> str:
        return "$$" + self.latex() + "$$"

    def __str__(self) -> str:
        lines = [f"({self.variant}) discrete LDAP principle for {self.model.name!r}, rule {self.rule.name}, "
                 f"constraint set {self.constraint_set}",
                 f"  S_d = {self.action_sum}",
                 f"  window = {self.action}"]
        lines += [f"  {k}: {list(m)} = 0" for k, m in self.variation_constraints.items()]
        lines.append(f"  dS + W = {self.first_variation}")
        lines += [f"  {k}: {list(m)} = 0" for k, m in self.equations.items()]
        return "\n".join(lines)


def _syms(fmt: str, names) -> tuple[sp.Symbol, ...]:
    return internals(fmt.format(str(s)) for s in names)


def _check_model(model: Model, rule: Rule, variant: str, constraint_set: str) -> None:
    problems = []
    if not isinstance(model, Model):
        raise TypeError(f"lagrange_dirac() takes a derive.Model, got {type(model).__name__}")
    if variant not in VARIANTS:
        problems.append(f"variant must be one of {VARIANTS}, got {variant!r}")
    if constraint_set not in CONSTRAINT_SETS:
        problems.append(f"constraint_set must be one of {CONSTRAINT_SETS} (or None for the variant's own), "
                        f"got {constraint_set!r}")
    if model.holonomic:
        problems.append("holonomic constraints are not supported by lagrange_dirac; use derive.euler_lagrange "
                        "for them, or eliminate them with coordinates on the constraint manifold")
    if problems:
        raise ModelError(f"lagrange_dirac({model.name!r})", problems)


def dirac_principle(model: Model, rule: "str | Rule" = "midpoint", variant: str = "+",
                    constraint_set: str | None = None) -> DiracPrinciple:
    """Work out the (±) discrete Lagrange–d'Alembert–Pontryagin principle of ``model``.

    Parameters
    ----------
    model : Model
        Possibly degenerate (``allow_degenerate=True``); nonholonomic constraints A(q) v = 0 give
        the distribution Delta_Q = ker A(q). Forces enter as discrete virtual work.
    rule : str or Rule
        The discrete Lagrangian: 'midpoint', 'trapezoid', 'left' (= 'phi+', h L o phi^+),
        'right' (= 'phi-', h L o phi^-), 'gauss1'..'gauss3'.
    variant : {'+', '-'}
        (+): delta q_k in Delta_Q(q_k), delta v_k free; (-): delta v_k in Delta_Q(v_k), delta q_k free.
    constraint_set : {'+', '-', 'midpoint'}, optional
        Delta^d; default: the variant's own (Delta^{d+} for '+', Delta^{d-} for '-').

    Returns
    -------
    DiracPrinciple
        Every stage as sympy objects (``.latex()`` for display).
    """
    rule = get_rule(RULE_ALIASES.get(rule, rule) if isinstance(rule, str) else rule)
    if isinstance(model, Model) and variant in VARIANTS:
        constraint_set = default_constraint_set(rule, constraint_set, variant, "dirac_principle", model)
        if constraint_set == "nodes" and model.nonholonomic:
            raise ModelError(f"dirac_principle({model.name!r})", [
                "the principle is worked out here for the end-point constraint sets '+', '-', 'midpoint'; "
                "constraints at the Gauss nodes are derived by derive.lagrange_dirac (see its docs)"])
        constraint_set = variant if constraint_set == "nodes" else constraint_set
    _check_model(model, rule, variant, constraint_set)
    n, q0 = model.n, model.q
    names = [str(s) for s in model.q]
    A = model.constraint_matrix()
    m = A.rows
    h = internal("h", positive=True)
    clock = clock_of(model)   # non-autonomous: L_d of step k at the times t_k + c_i h

    def t_at(c):
        return None if clock is None else clock.at(h, c)

    # Symbols of index k (the waist's own names) and k-1; q_{k+1} closes the window.
    cur = _Step(q=q0, c=[_syms("{}_c%d" % j, names) for j in range(1, rule.degree)], v=_syms("v_{}", names),
                p=_syms("p_{}", names), u=model.inputs, lam=internals(f"lam_{i}" for i in range(m)))
    prev = _Step(q=_syms("{}_prev", names), c=[_syms("{}_c%d_prev" % j, names) for j in range(1, rule.degree)],
                 v=_syms("v_{}_prev", names), p=_syms("p_{}_prev", names), u=_syms("{}_prev", model.inputs),
                 lam=internals(f"lam_{i}_prev" for i in range(m)))
    p_next, q_next = _syms("p_{}_next", names), _syms("{}_next", names)
    # (internal symbols, printed by their plain names: a model symbol named v_qL or p_qC is another symbol)

    # 1. The action sum (display) and its window with L_d opaque.
    Ld = sp.Function("L_d", real=True)
    k, N = sp.symbols("k N", integer=True)
    Q = [sp.IndexedBase(s) for s in names]
    Vi = [sp.IndexedBase(f"v_{s}") for s in names]
    Pi = [sp.IndexedBase(f"p_{s}") for s in names]
    term = Ld(*[x[k] for x in Q], *[x[k] for x in Vi]) + sum(
        (Pi[a][k + 1] * (Q[a][k + 1] - Vi[a][k]) for a in range(n)), sp.S.Zero)
    action_sum = sp.Sum(term, (k, 0, N - 1))

    def ld_args(s: _Step) -> tuple:
        return (*s.q, *[x for c in s.c for x in c], *s.v)

    def pairing(p, qn, v):
        return sum((pa * (qa - va) for pa, qa, va in zip(p, qn, v)), sp.S.Zero)

    action = Ld(*ld_args(prev)) + pairing(cur.p, cur.q, prev.v) + Ld(*ld_args(cur)) + pairing(p_next, q_next, cur.v)

    # 2. First variation over the variables that occur only inside the window.
    varied = {"q_k": cur.q, **{f"c{j + 1}_k": c for j, c in enumerate(cur.c)}, "v_k": cur.v, "p_{k+1}": p_next,
              **{f"c{j + 1}_{{k-1}}": c for j, c in enumerate(prev.c)}, "v_{k-1}": prev.v, "p_k": cur.p}
    variations = {key: internals(f"delta_{s}" for s in syms) for key, syms in varied.items()}
    dS = sum((sp.diff(action, x) * dx for key in varied for x, dx in zip(varied[key], variations[key])), sp.S.Zero)

    # Discrete Lagrangians of both terms (chain rule through the rule) and the forces' virtual work.
    Ld_k = discrete_lagrangian(model, rule, [cur.q, *cur.c, cur.v], h, t_at(0))
    Ld_prev = discrete_lagrangian(model, rule, [prev.q, *prev.c, prev.v], h, t_at(-1))
    u_prev = dict(zip(model.inputs, prev.u))
    realize: dict = {}
    work = sp.S.Zero
    point_keys = {id(cur): ["q_k", *[f"c{j + 1}_k" for j in range(len(cur.c))], "v_k"],
                  id(prev): [None, *[f"c{j + 1}_{{k-1}}" for j in range(len(prev.c))], "v_{k-1}"]}
    for s, Ldj, sub in ((cur, Ld_k, {}), (prev, Ld_prev, u_prev)):
        args = ld_args(s)
        for J in range(rule.degree + 1):
            key = point_keys[id(s)][J]
            for a in range(n):
                x = args[J * n + a]
                realize[sp.Derivative(Ld(*args), x)] = Ldj.slot[J][a]
                if key is not None and model.forces:
                    work += Ldj.force[J][a].xreplace(sub) * variations[key][a]
    first_variation = dS + work

    # 3. Coefficients of the variations; constrained ones lie in the annihilator, E = A(y)^T lam.
    def A_at(point, c) -> sp.Matrix:
        """A at the configuration ``point``, reached at time t_k + c h (a non-autonomous A(q, t))."""
        return A.xreplace(dict(zip(q0, point)) | ({} if clock is None else {model.time: t_at(c)}))

    if variant == "+":
        constrained = {"q_k": (cur.q, 0, cur.lam)}
        variation_constraints = {"delta q_k in Delta_Q(q_k)": A_at(cur.q, 0) * sp.Matrix(variations["q_k"])}
    else:
        constrained = {"v_k": (cur.v, 1, cur.lam), "v_{k-1}": (prev.v, 0, prev.lam)}
        variation_constraints = {"delta v_k in Delta_Q(v_k)": A_at(cur.v, 1) * sp.Matrix(variations["v_k"]),
                                 "delta v_{k-1} in Delta_Q(v_{k-1})":
                                     A_at(prev.v, 0) * sp.Matrix(variations["v_{k-1}"])}
    equations: dict[str, sp.Matrix] = {}
    for key in varied:
        E = sp.Matrix([first_variation.diff(dx) for dx in variations[key]])
        if key in constrained and m:
            point, c, lam = constrained[key]
            E = E - A_at(point, c).T * sp.Matrix(lam)
        equations[f"delta {key}"] = E
    if m:
        qc, c = {"+": (cur.q, 0), "-": (cur.v, 1),
                 "midpoint": (tuple((a + b) / 2 for a, b in zip(cur.q, cur.v)), sp.S.Half)}[constraint_set]
        equations["Delta^d"] = A_at(qc, c) * (sp.Matrix(cur.v) - sp.Matrix(cur.q))
    realized = {key: E.xreplace(realize) for key, E in equations.items()}
    leftover = [key for key, E in realized.items() if any(d.expr.func == Ld for d in E.atoms(sp.Derivative))]
    if leftover:  # every slot derivative of L_d must have been replaced (a derivation bug otherwise)
        raise RuntimeError(f"unrealised L_d derivatives in {leftover}")
    return DiracPrinciple(
        model=model, rule=rule, variant=variant, constraint_set=constraint_set, h=h, action_sum=action_sum,
        action=action, varied=varied, variations=variations, variation_constraints=variation_constraints,
        first_variation=first_variation, equations=equations, realized=realized, functions=Ld_k.functions,
        steps={"cur": cur, "prev": prev, "p_next": p_next, "q_next": q_next, "clock": clock})


def _solve_linear(eqs: sp.Matrix, unknowns, what: str) -> tuple[sp.Expr, ...]:
    """Solve equations that the principle makes linear with a constant invertible matrix."""
    J = eqs.jacobian(list(unknowns))
    if J.free_symbols & set(unknowns) or J.det() == 0:
        raise RuntimeError(f"{what}: expected a linear equation with an invertible constant matrix, got {J}")
    b = eqs.xreplace({x: 0 for x in unknowns})
    return tuple(-(J.inv() * b))


def lagrange_dirac(model: Model, rule: "str | Rule" = "midpoint", variant: str = "+",
                   constraint_set: str | None = None, initial: str | None = None) -> DiscreteEquations:
    """(±) discrete Lagrange–Dirac equations of ``model`` in (q, v, p) form with multipliers.

    Derived from the (±) discrete Lagrange–d'Alembert–Pontryagin principle by
    :func:`dirac_principle`; works for degenerate Lagrangians (``Model(..., allow_degenerate=True)``).

    Parameters
    ----------
    model : Model
    rule : str or Rule
        Discrete Lagrangian ('midpoint', 'trapezoid', 'left'/'phi+', 'right'/'phi-', 'gauss1'..3).
    variant : {'+', '-'}
    constraint_set : {'+', '-', 'midpoint'}, optional
        Discrete constraint set; default the variant's own Delta^{d±}.
    initial : {'qv', 'qp', 'q'}, optional
        Initial data: ``q0, v0`` (p0 = dL/dv(q0, v0), A(q0) v0 = 0 is checked), ``q0, p0``, or
        ``q0`` alone (p0 = dL/dv(q0), only when L is affine in v). Default 'q' for L affine in v,
        else 'qv'.

    Returns
    -------
    DiscreteEquations
        (+): state (q, p), unknowns (v, [interior points], lam). (-): state (q, p_bar) with
        p_bar_k = p_k + A(q_k)^T lam = D2 L_d(q_{k-1}, q_k), unknowns (v, [interior], lam) where lam
        is the multiplier of the delta v_{k-1} equation (the impulse at q_k). Invariants: 'energy'
        (the energy of the state at t_k, p_k . w_k - L(q_k, w_k) with w_k the discrete curve's
        velocity at t_k: the rule's order, as for euler_lagrange; docs/lagrange_dirac.md), 'p'
        (the Dirac momentum p_k) and 'constraint' (Delta^d rows / h).

    Examples
    --------
    >>> from dmech import derive
    >>> ex = derive.models.chaplygin_sled()
    >>> eqs = derive.lagrange_dirac(ex.model, "midpoint", variant="+")
    >>> eqs.state.names, eqs.unknowns.names
    (('q', 'p'), ('v', 'lam'))
    """
    if isinstance(model, Model) and model.nonholonomic and variant in VARIANTS:
        rule_ = get_rule(RULE_ALIASES.get(rule, rule) if isinstance(rule, str) else rule)
        if default_constraint_set(rule_, constraint_set, variant, "lagrange_dirac", model) == "nodes":
            return _lagrange_dirac_nodes(model, rule_, variant, initial)
    P = dirac_principle(model, rule, variant, constraint_set)
    rule_, n, A = P.rule, model.n, model.constraint_matrix()
    m = A.rows
    cur, prev, p_next, q_next, clock = (P.steps[k] for k in ("cur", "prev", "p_next", "q_next", "clock"))
    R = P.realized
    h = P.h

    interior_rows = [r for j in range(len(cur.c)) for r in R[f"delta c{j + 1}_k"]]
    constraint_rows = list(R["Delta^d"]) if m else []
    q_upd = _solve_linear(R["delta p_{k+1}"], q_next, "delta p_{k+1}")
    p_upd = _solve_linear(R["delta v_k"], p_next, "delta v_k")
    interior_unknowns = [(f"q_c{j + 1}", c) for j, c in enumerate(cur.c)]
    if variant == "+":
        first = list(R["delta q_k"])
        state = Blocks.of(q=cur.q, p=cur.p)
        update = Blocks.of(q=q_upd, p=p_upd)
        p_dirac = sp.Matrix(cur.p)
        lam = cur.lam
        notes = ["(+): unknowns v_k, lam_k of  p_k + D1 L_d(q_k, v_k) = A(q_k)^T lam_k,  (q_k, v_k) in Delta^d"]
    else:
        # p_k from the delta v_{k-1} equation, with v_{k-1} = q_k (delta p_k): pbar_k - A(q_k)^T lam_{k-1}.
        v_prev = _solve_linear(R["delta p_k"], prev.v, "delta p_k")
        p_k = sp.Matrix(_solve_linear(R["delta v_{k-1}"], cur.p, "delta v_{k-1}"))
        impulse = (p_k - p_k.xreplace({x: 0 for x in prev.lam})).xreplace(dict(zip(prev.v, v_prev)))
        pbar = _syms("pbar_{}", [str(s) for s in model.q])
        lam = cur.lam
        rename = dict(zip(prev.lam, lam))
        first = list(R["delta q_k"].xreplace(dict(zip(cur.p, sp.Matrix(pbar) + impulse))).xreplace(rename))
        pbar_upd = tuple(e.xreplace({x: 0 for x in cur.lam}) for e in p_upd)
        # Self-consistency of the derivation: pbar_{k+1} shifted back one index is the lam-free
        # part of p_k from the delta v_{k-1} equation.
        shift = dict(zip((*cur.q, *[x for c in cur.c for x in c], *cur.v, *cur.u),
                         (*prev.q, *[x for c in prev.c for x in c], *prev.v, *prev.u)))
        shift |= {} if clock is None else clock.shifted(-1)
        back = sp.Matrix([e.xreplace(shift) for e in pbar_upd])
        diff = back - p_k.xreplace({x: 0 for x in prev.lam})
        if diff != sp.zeros(n, 1) and sp.simplify(diff) != sp.zeros(n, 1):
            raise RuntimeError("(-) derivation: pbar_{k+1} does not match the lam-free part of p_k")
        state = Blocks.of(q=cur.q, p_bar=pbar)
        update = Blocks.of(q=q_upd, p_bar=pbar_upd)
        p_dirac = sp.Matrix(pbar) + impulse.xreplace(rename)
        notes = ["(-): unknowns v_k, lam_{k-1} of  pbar_k - A(q_k)^T lam_{k-1} + D1 L_d(q_k, v_k) = 0,  "
                 "(q_k, v_k) in Delta^d; the unknown block 'lam' is the principle's lam_{k-1}"]

    residual = sp.Matrix(first + interior_rows + constraint_rows)
    unknowns = [("v", cur.v), *interior_unknowns] + ([("lam", lam)] if m else [])
    scheme = f"lagrange_dirac[{variant}{'' if P.constraint_set == variant else ', ' + P.constraint_set}]"
    # The adjoint of a step: reverse it (k <-> k+1, h -> -h). A symmetric L_d is its own adjoint;
    # the (+) principle (reaction at q_k, Delta^{d+}) then reverses into the (-) one (reaction at
    # q_{k+1}, Delta^{d-}) and back. Without constraints both are the discrete Euler–Lagrange step.
    adjoint = None
    if rule_.symmetric and not m:
        adjoint = step_key(scheme, rule_.name)
    elif rule_.symmetric and P.constraint_set == variant:
        adjoint = step_key(f"lagrange_dirac[{'-' if variant == '+' else '+'}]", rule_.name)
    return _assemble(model, rule_, cur, h, initial, state, update, residual, unknowns, p_dirac, constraint_rows,
                     notes, constrained_order(model, rule_, P.constraint_set), scheme, P.functions, clock, adjoint)


def _lagrange_dirac_nodes(model: Model, rule: Rule, variant: str, initial: str | None) -> DiscreteEquations:
    """Galerkin step with the constraints at the quadrature nodes (both variants).

    The (±) principles constrain delta q_k resp. delta v_k at the end points; with the variations
    restricted at the nodes instead, delta q(c_i h) in Delta_Q(q_i), no end-point variation is
    constrained on its own and both principles give the same equations: the annihilator puts the
    reaction h b_i phi_ij A(q_i)^T lam_i on each control point (see :func:`node_constraints`):

        p_k + D1 L_d + R_0 = 0,  dL_d/dQ_j + R_j = 0,  A(q_i) q'(c_i h) = 0,
        q_{k+1} = v_k,  p_{k+1} = D2 L_d + R_d.
    """
    n, names = model.n, [str(s) for s in model.q]
    h = internal("h", positive=True)
    clock = clock_of(model)   # non-autonomous: L_d, forces and A at the node times t_k + c_i h
    tk = None if clock is None else clock.at(h)
    cur = _Step(q=model.q, c=[_syms("{}_c%d" % j, names) for j in range(1, rule.degree)], v=_syms("v_{}", names),
                p=_syms("p_{}", names), u=model.inputs, lam=())
    points = [cur.q, *cur.c, cur.v]
    Ld = discrete_lagrangian(model, rule, points, h, tk)
    R, rows, lams = node_constraints(model, rule, points, h, t=tk)
    slot = [[Ld.slot[j][a] + Ld.force[j][a] + R[j][a] for a in range(n)] for j in range(len(points))]
    first = [pa + e for pa, e in zip(cur.p, slot[0])]
    residual = sp.Matrix(first + [e for j in range(1, rule.degree) for e in slot[j]] + rows)
    unknowns = [("v", cur.v), *[(f"q_c{j + 1}", c) for j, c in enumerate(cur.c)],
                *[(f"lam_{i + 1}", lam) for i, lam in enumerate(lams)]]
    notes = [f"constraints at the {len(rule.nodes)} quadrature nodes (constrained Galerkin): the (+) and (-) "
             "principles coincide; unknowns v_k, interior points, lam_i per node"]
    # symmetric nodes and weights: reversing the step gives the same equations (its own adjoint)
    scheme = f"lagrange_dirac[{variant}, nodes]"
    return _assemble(model, rule, cur, h, initial, Blocks.of(q=cur.q, p=cur.p), Blocks.of(q=cur.v, p=slot[-1]),
                     residual, unknowns, sp.Matrix(cur.p), rows, notes, constrained_order(model, rule, "nodes"),
                     scheme, Ld.functions, clock, step_key(scheme, rule.name) if rule.symmetric else None)


def _assemble(model, rule_, cur, h, initial, state, update, residual, unknowns, p_dirac, constraint_rows, notes,
              order, scheme, functions, clock=None, adjoint=None) -> DiscreteEquations:
    """Invariants, initial data, guesses and the DiscreteEquations of a Lagrange–Dirac step."""
    n, A = model.n, model.constraint_matrix()
    m = A.rows
    initial = _initial_mode(model, initial)
    # the energy of the state at t_k, as euler_lagrange and lagrange_dalembert report it:
    # p_k . w_k - L(q_k, w_k), w_k the discrete curve's velocity at t_k (rule's order, see
    # state_energy); p_k the Dirac momentum (the state p of (+), p_bar_k - A(q_k)^T lam of (-))
    E = state_energy(model, rule_, [cur.q, *cur.c, cur.v], tuple(p_dirac), h,
                     None if clock is None else clock.at(h, sp.S.Zero))
    invariants = {"energy": sp.Matrix([E]), "p": p_dirac}
    if m:
        invariants["constraint"] = sp.Matrix(constraint_rows) / h

    p0 = continuous_partials(model)[1]
    if initial == "qv":
        init_data = Blocks.of(q=cur.q, v=model.v)
        x0 = p0
        step_guess = tuple(h * va for va in model.v)
        consistency = {"nonholonomic constraint A(q0) v0": A * sp.Matrix(model.v)} if m else {}
    elif initial == "qp":
        init_data = Blocks.of(q=cur.q, p=cur.p)
        x0, step_guess, consistency = cur.p, (sp.S.Zero,) * n, {}
    else:
        init_data = Blocks.of(q=cur.q)
        x0, step_guess, consistency = p0, (sp.S.Zero,) * n, {}
    tb = time_blocks(clock, h)
    state = Blocks.from_pairs([*state.items, *tb["state"]])
    update = Blocks.from_pairs([*update.items, *tb["update"]])
    init_data = Blocks.from_pairs([*init_data.items, *tb["initial_data"]])
    initial_state = Blocks.from_pairs([("q", cur.q), (state.names[1], x0), *tb["initial_state"]])
    guess = [("v", tuple(a + d for a, d in zip(cur.q, step_guess)))]
    guess += [(f"q_c{j + 1}", tuple(a + sp.Rational(j + 1, rule_.degree) * d for a, d in zip(cur.q, step_guess)))
              for j in range(len(cur.c))]
    warm = [("v", tuple(2 * b - a for a, b in zip(cur.q, cur.v)))]
    warm += [(f"q_c{j + 1}", tuple(x + b - a for x, a, b in zip(c, cur.q, cur.v))) for j, c in enumerate(cur.c)]
    for name, lam in unknowns[1 + len(cur.c):]:
        guess.append((name, (sp.S.Zero,) * len(lam)))
        warm.append((name, lam))
    if initial != "qp":
        notes.append("p_0 = dL/dv(q_0, v_0) (continuous Legendre relation)" + (" of q_0 alone" if initial == "q" else ""))
    return DiscreteEquations(
        name=model.name,
        scheme=scheme,
        reference=_REFERENCE,
        rule=rule_.name,
        order=order,
        h=h,
        state=state,
        unknowns=Blocks.from_pairs(unknowns),
        inputs=Blocks.of(u=model.inputs) if model.inputs else Blocks(),
        params=model.params,
        residual=residual,
        update=update,
        invariants=invariants,
        initial_data=init_data,
        initial_state=initial_state,
        initial_guess=Blocks.from_pairs(guess),
        warm_start=Blocks.from_pairs(warm),
        consistency=consistency,
        notes=tuple(notes),
        functions=functions,
        time=tb["time"],
        clock=tb["clock"],
        adjoint=adjoint,
        # p_0 = dL/dv(q_0, v_0) must keep v_0; a degenerate L's map is singular by design
        legendre=((state.names[1],), ("v",)) if initial == "qv" and not model.degenerate else None,
        forced=bool(model.forces),
    )


def _initial_mode(model: Model, initial: str | None) -> str:
    """'q' alone is possible only if dL/dv does not depend on v (L affine in the velocities)."""
    # Checked symbolically (first derivatives only): Model's numerical Hessian test cannot be
    # relied on to flag a Lagrangian with d2L/dv2 == 0 as degenerate.
    vset = set(model.v)
    affine = all(not (sp.diff(model.lagrangian, a).free_symbols & vset) for a in model.v)
    if initial is None:
        return "q" if affine else "qv"
    if initial not in INITIAL_DATA:
        raise ValueError(f"initial must be one of {INITIAL_DATA}, got {initial!r}")
    if initial == "q" and not affine:
        raise ModelError(f"lagrange_dirac({model.name!r})", [
            "initial='q' needs p0 = dL/dv(q0) to depend on q0 only, but dL/dv depends on the velocities; "
            "give initial='qv' (q0 and v0) or initial='qp' (q0 and p0)"])
    return initial


def node_constraints(model: Model, rule: Rule, points: list, h: sp.Symbol, names: str = "lam",
                     t: sp.Expr | None = None):
    """Nonholonomic constraints of a Galerkin step at the quadrature nodes (constrained Galerkin).

    The Lagrange–d'Alembert variations are restricted at the nodes, delta q(c_i h) in Delta_Q(q_i),
    with delta q(c_i h) = sum_j phi_ij delta Q_j. Their annihilator gives the reaction on control
    point Q_j, h sum_i b_i phi_ij A(q_i)^T lam_i (a discrete force, like the rule's forces), and the
    curve satisfies A(q_i) q'(c_i h) = 0 at every node (rows scaled by h).

    Returns
    -------
    reaction : list of tuple of Expr
        Per control point (len(points) of them), n entries each.
    rows : list of Expr
        The s * m node constraints h A(q_i) q'(c_i h).
    multipliers : list of tuple of Symbol
        lam_i per node (m each), named ``{names}_{i}_{a}``.

    For a non-autonomous model, ``t`` is the step's start time t_k and A(q, t) is taken at the
    node times t_k + c_i h.
    """
    A = model.constraint_matrix()
    n, m = model.n, A.rows
    phi, dphi = rule.tableau()
    reaction = [[sp.S.Zero] * n for _ in points]
    rows: list[sp.Expr] = []
    multipliers = []
    for i, b in enumerate(rule.weights):
        lam = internals(f"{names}_{i + 1}_{a}" for a in range(m))
        multipliers.append(lam)
        qi = [sum((phi[i][j] * pt[a] for j, pt in enumerate(points)), sp.S.Zero) for a in range(n)]
        hv = sp.Matrix([sum((dphi[i][j] * pt[a] for j, pt in enumerate(points)), sp.S.Zero) for a in range(n)])
        Ai = A.xreplace(dict(zip(model.q, qi)) | ({} if t is None else {model.time: t + rule.nodes[i] * h}))
        rows += list(Ai * hv)
        force = Ai.T * sp.Matrix(lam)
        for j in range(len(points)):
            if phi[i][j] != 0:
                for a in range(n):
                    reaction[j][a] += h * b * phi[i][j] * force[a]
    return [tuple(r) for r in reaction], rows, multipliers


def default_constraint_set(rule: Rule, chosen: str | None, default: str, what: str, model: Model) -> str:
    """The discrete constraint set: the caller's default for degree-1 rules, 'nodes' for Galerkin
    rules (the only correct choice there: Delta^d at the end points leaves the interior control
    points free and the constraint force vanishes)."""
    if chosen is None:
        return "nodes" if rule.degree > 1 else default
    if chosen not in CONSTRAINT_SETS:   # not a constraint set at all: the caller's check names the choices
        return chosen
    if chosen == "nodes" and not all(0 < c < 1 for c in rule.nodes):
        raise ModelError(f"{what}({model.name!r})", [
            f"constraints at the quadrature nodes need nodes inside the step; rule {rule.name!r} has nodes "
            f"{list(rule.nodes)}: use '+', '-' or 'midpoint', or a Gauss rule"])
    if chosen != "nodes" and rule.degree > 1 and model.nonholonomic:
        raise ModelError(f"{what}({model.name!r})", [
            f"rule {rule.name!r} has interior control points, and a constraint set {chosen!r} at the end points "
            "leaves them free (the constraint force vanishes: a wrong trajectory); use 'nodes' (constraints "
            "at the Gauss nodes, the default for Galerkin rules) or a degree-1 rule"])
    return chosen


def constrained_order(model: Model, rule: Rule, constraint_set: str | None) -> int:
    """Order of a nonholonomic scheme, as measured (tests/test_constrained_orders.py).

    Constant A: the constraints are linear, the curve stays in an affine subspace and the rule keeps
    its order. Otherwise Delta^{d+/-} with the reaction at q_k is first order, the midpoint set
    second order, and constraints at the Gauss nodes keep the rule's order 2s (measured for
    s = 2, 3 on the Chaplygin sled, the nonholonomic particle and the rolling disk).
    """
    A = model.constraint_matrix()
    if not model.nonholonomic or not (A.free_symbols & set(model.q)) or constraint_set == "nodes":
        return rule.order
    return min(rule.order, 2 if constraint_set == "midpoint" else 1)
