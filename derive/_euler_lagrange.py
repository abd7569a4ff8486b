"""Discrete Euler–Lagrange and Lagrange–d'Alembert equations in position–momentum form.

    p_k + D1 L_d(q_k, q_{k+1}) + f^-_k - Dphi(q_k)^T mu_k - A(q_k)^T lam_k = 0
    dL_d/dQ_j + f_j = 0                                  (interior control points, if any)
    phi(q_{k+1}) = 0,    A(q_c)(q_{k+1} - q_k) = 0        (discrete constraint set Delta^d)
    p_{k+1} = D2 L_d(q_k, q_{k+1}) + f^+_k

(docs/design.md §1.1; Marsden & West 2001 §3.2–3.4; Cortés & Martínez 2001 for Delta^d.)
"""
from __future__ import annotations

import sympy as sp

from ._dirac import constrained_order, default_constraint_set, node_constraints
from ._discrete_lagrangian import continuous_partials, discrete_lagrangian, state_energy
from ._equations import Blocks, DiscreteEquations, step_key
from ._model import Model, ModelError
from ._rules import Rule, get_rule
from ._symbols import internal, internals
from ._time import clock_of, time_blocks

__all__ = ["euler_lagrange", "lagrange_dalembert", "DISCRETE_CONSTRAINTS", "step_symbols"]

#: Where A(q) is evaluated in the discrete constraint A(q_c)(q_{k+1} - q_k) = 0; 'nodes': the
#: constraint at every quadrature node of a Galerkin rule (constrained Galerkin, see node_constraints).
DISCRETE_CONSTRAINTS = ("+", "-", "midpoint", "nodes")


def step_symbols(model: Model, rule: Rule):
    """Symbols of one step: h, p_k, q_{k+1}, interior control points (internal: never equal to a
    user's symbol, see derive/_symbols.py)."""
    h = internal("h", positive=True)
    p = internals(f"p_{s}" for s in model.q)
    q_next = internals(f"{s}_next" for s in model.q)
    interior = [internals(f"{s}_c{j}" for s in model.q) for j in range(1, rule.degree)]
    return h, p, q_next, interior


def euler_lagrange(model: Model, rule: "str | Rule" = "midpoint") -> DiscreteEquations:
    """Discrete Euler–Lagrange equations (forced, with holonomic constraints) of ``model``.

    Parameters
    ----------
    model : Model
        Must not have nonholonomic constraints (use :func:`lagrange_dalembert`).
    rule : str or Rule
        'midpoint', 'trapezoid', 'left', 'right', 'gauss1', 'gauss2', 'gauss3'.

    Returns
    -------
    DiscreteEquations
        State (q, p); unknowns q_next (and interior points, multipliers ``mu`` for holonomic
        constraints); initial data (q, v) with p_0 = dL/dv(q_0, v_0).

    Examples
    --------
    >>> import sympy as sp, derive
    >>> q, v = derive.coordinates("theta")
    >>> g, l = sp.symbols("g l", positive=True)
    >>> pend = derive.Model(q, v, lagrangian=v[0]**2 / 2 + g / l * sp.cos(q[0]), params=[g, l])
    >>> eqs = derive.euler_lagrange(pend, "midpoint")
    >>> eqs.unknowns.names
    ('q_next',)
    """
    if model.nonholonomic:
        raise ModelError(f"euler_lagrange({model.name!r})", [
            "the model has nonholonomic constraints; use derive.lagrange_dalembert(model, rule, "
            "discrete_constraint='+'|'-'|'midpoint') or derive.lagrange_dirac(...)"])
    return _position_momentum(model, get_rule(rule), discrete_constraint=None, scheme="euler_lagrange")


def lagrange_dalembert(model: Model, rule: "str | Rule" = "midpoint",
                       discrete_constraint: str | None = None) -> DiscreteEquations:
    """Discrete Lagrange–d'Alembert equations for nonholonomic constraints A(q) v = 0.

    Parameters
    ----------
    discrete_constraint : {'+', '-', 'midpoint', 'nodes'}, optional
        The discrete constraint set: A(q_k)(q_{k+1}-q_k) = 0 ('+', Delta^{d+}, the default for
        degree-1 rules), A(q_{k+1})(q_{k+1}-q_k) = 0 ('-', Delta^{d-}) or
        A((q_k+q_{k+1})/2)(q_{k+1}-q_k) = 0, each with the reaction A(q_k)^T lam_k; or 'nodes'
        (the default and the only choice for Galerkin rules 'gauss2', 'gauss3'; also 'midpoint',
        'gauss1'): A(q) q' = 0 at every quadrature node, variations restricted to Delta_Q there,
        reactions h b_i phi_ij A(q_i)^T lam_i on the control points (:func:`node_constraints`).
    """
    rule = get_rule(rule)
    discrete_constraint = default_constraint_set(rule, discrete_constraint, "+", "lagrange_dalembert", model)
    if discrete_constraint not in DISCRETE_CONSTRAINTS:
        raise ValueError(f"discrete_constraint must be one of {DISCRETE_CONSTRAINTS}, got {discrete_constraint!r}")
    return _position_momentum(model, rule, discrete_constraint, scheme="lagrange_dalembert")


def _position_momentum(model: Model, rule: Rule, discrete_constraint, scheme: str) -> DiscreteEquations:
    if model.degenerate:
        raise ModelError(f"{scheme}({model.name!r})", [
            "the Lagrangian is degenerate (singular d2L/dv2): the position–momentum step is not "
            "well posed; use derive.lagrange_dirac(model, ...)"])
    q, v = model.q, model.v
    n = model.n
    h, p, q_next, interior = step_symbols(model, rule)
    clock = clock_of(model)

    def at(expr, c):
        """``expr`` at the time t_k + c h (unchanged for an autonomous model)."""
        return expr if clock is None else expr.xreplace({model.time: clock.at(h, c)})

    Ld = discrete_lagrangian(model, rule, [q, *interior, q_next], h, None if clock is None else clock.at(h))

    first = [p[a] + Ld.slot[0][a] + Ld.force[0][a] for a in range(n)]
    constraint_rows: list[sp.Expr] = []
    unknowns = [("q_next", q_next)] + [(f"q_c{j + 1}", c) for j, c in enumerate(interior)]
    invariants: dict[str, sp.Matrix] = {}
    consistency: dict[str, sp.Matrix] = {}

    if model.holonomic:
        phi = sp.Matrix(model.holonomic)
        Dphi = phi.jacobian(q)
        mu = internals(f"mu_{i}" for i in range(len(model.holonomic)))
        reaction = at(Dphi.T, 0) * sp.Matrix(mu)
        first = [f - reaction[a] for a, f in enumerate(first)]
        constraint_rows += list(at(phi, 1).xreplace(dict(zip(q, q_next))))
        unknowns.append(("mu", mu))
        invariants["holonomic_violation"] = at(phi, 1).xreplace(dict(zip(q, q_next)))
        consistency["holonomic constraint phi(q0)"] = phi
        # d/dt phi(q, t) = Dphi v + dphi/dt (the last term only for a moving constraint)
        if clock is None or not phi.has(model.time):
            consistency["velocity constraint Dphi(q0) v0"] = Dphi * sp.Matrix(v)
        else:
            consistency["velocity constraint Dphi(q0, t0) v0 + dphi/dt(q0, t0)"] = \
                Dphi * sp.Matrix(v) + phi.diff(model.time)
    reactions = None
    if model.nonholonomic and discrete_constraint == "nodes":
        reactions, rows, lams = node_constraints(model, rule, [q, *interior, q_next], h,
                                                 t=None if clock is None else clock.at(h))
        first = [f + r for f, r in zip(first, reactions[0])]
        constraint_rows += rows
        unknowns += [(f"lam_{i + 1}", lam) for i, lam in enumerate(lams)]
        invariants["nonholonomic_violation"] = sp.Matrix(rows) / h
        consistency["nonholonomic constraint A(q0) v0"] = model.constraint_matrix() * sp.Matrix(v)
    elif model.nonholonomic:
        A = model.constraint_matrix()
        lam = internals(f"lam_{i}" for i in range(A.rows))
        reaction = at(A.T, 0) * sp.Matrix(lam)
        first = [f - reaction[a] for a, f in enumerate(first)]
        q_c, c = {"+": (dict(zip(q, q)), 0), "-": (dict(zip(q, q_next)), 1),
                  "midpoint": ({qa: (qa + qn) / 2 for qa, qn in zip(q, q_next)}, sp.S.Half)}[discrete_constraint]
        dq = sp.Matrix(q_next) - sp.Matrix(q)
        rows = at(A, c).xreplace(q_c) * dq
        constraint_rows += list(rows)
        unknowns.append(("lam", lam))
        invariants["nonholonomic_violation"] = rows / h
        consistency["nonholonomic constraint A(q0) v0"] = A * sp.Matrix(v)

    interior_rows = [[Ld.slot[j][a] + Ld.force[j][a] + (reactions[j][a] if reactions else 0) for a in range(n)]
                     for j in range(1, rule.degree)]
    if model.holonomic and interior:
        # Constrained Galerkin: every control point on the constraint manifold, with its own
        # reaction Dphi(Q_j)^T mu_j (the augmented L_d + sum_j mu_j . phi(Q_j)).
        for j, Qj in enumerate(interior):
            at_j = dict(zip(q, Qj))
            mu_j = internals(f"mu_c{j + 1}_{i}" for i in range(len(model.holonomic)))
            c_j = sp.Rational(j + 1, rule.degree)       # control point j sits at t_k + c_j h
            react = at(Dphi, c_j).xreplace(at_j).T * sp.Matrix(mu_j)
            interior_rows[j] = [r - react[a] for a, r in enumerate(interior_rows[j])]
            constraint_rows += list(at(phi, c_j).xreplace(at_j))
            unknowns.append((f"mu_c{j + 1}", mu_j))
    residual = sp.Matrix(first + [r for rows in interior_rows for r in rows] + constraint_rows)
    p_next = tuple(Ld.slot[-1][a] + Ld.force[-1][a] + (reactions[-1][a] if reactions else 0) for a in range(n))

    t_k = None if clock is None else clock.at(h, sp.S.Zero)
    invariants = {"energy": sp.Matrix([state_energy(model, rule, [q, *interior, q_next], p, h, t_k)])} | invariants

    u = model.inputs
    guess = [("q_next", tuple(qa + h * va for qa, va in zip(q, v)))]
    guess += [(f"q_c{j + 1}", tuple(qa + sp.Rational(j + 1, rule.degree) * h * va for qa, va in zip(q, v)))
              for j in range(len(interior))]
    warm = [("q_next", tuple(2 * qn - qa for qa, qn in zip(q, q_next)))]
    warm += [(f"q_c{j + 1}", tuple(c + qn - qa for c, qa, qn in zip(cj, q, q_next)))
             for j, cj in enumerate(interior)]
    for name, syms in unknowns[1 + len(interior):]:
        guess.append((name, tuple(sp.S.Zero for _ in syms)))
        warm.append((name, syms))
    note = ("holonomic reaction -Dphi(q_k)^T mu_k in the first equation" if model.holonomic else None)
    tb = time_blocks(clock, h)
    time_note = (f"explicit time {model.time}: L and forces at the quadrature times t_k + c_i h, "
                 "t_k = t_0 + k h carried in the state block 'clock' = (t_0, k)" if clock else None)
    return DiscreteEquations(
        name=model.name,
        scheme=scheme if discrete_constraint is None else f"{scheme}[{discrete_constraint}]",
        reference="Marsden & West, Acta Numerica 10 (2001) §3; docs/design.md §1.1",
        rule=rule.name,
        # Measured (tests/test_constrained_orders.py): constraints at the control points keep gauss2 at order 4
        # but cap gauss3 at 4 (a planar pendulum in Cartesian coordinates, errors h^4).
        order=min(rule.order, 4 if model.holonomic else rule.order,
                  constrained_order(model, rule, discrete_constraint)),
        h=h,
        state=Blocks.from_pairs([("q", q), ("p", p), *tb["state"]]),
        unknowns=Blocks.from_pairs(unknowns),
        inputs=Blocks.of(u=u) if u else Blocks(),
        params=model.params,
        residual=residual,
        update=Blocks.from_pairs([("q", q_next), ("p", p_next), *tb["update"]]),
        invariants=invariants,
        initial_data=Blocks.from_pairs([("q", q), ("v", v), *tb["initial_data"]]),
        initial_state=Blocks.from_pairs([("q", q), ("p", continuous_partials(model)[1]), *tb["initial_state"]]),
        initial_guess=Blocks.from_pairs(guess),
        warm_start=Blocks.from_pairs(warm),
        consistency=consistency,
        notes=tuple(x for x in ("p_0 = dL/dv(q_0, v_0) (continuous Legendre transform)", note, time_note) if x),
        functions=Ld.functions,
        time=tb["time"],
        clock=tb["clock"],
        legendre=(("p",), ("v",)),
        forced=bool(model.forces),
        # unconstrained (forces and explicit time allowed): L_d of a symmetric rule is self-adjoint,
        # L_d*(q0, q1; h) = -L_d(q1, q0; -h) = L_d, and so is the step; constraints: not established
        adjoint=(step_key(scheme, rule.name) if rule.symmetric and not (model.holonomic or model.nonholonomic)
                 else None),
    )
