"""From :mod:`sympy.physics.mechanics` to the arguments of a dmech :class:`~derive.Model`.

A user of sympy.physics.mechanics has dynamicsymbols q(t), frames, points, particles and rigid
bodies, a Lagrangian (``Lagrangian(N, *bodies)``) or a ``LagrangesMethod``, and loads as
``(Point, Vector)`` forces and ``(ReferenceFrame, Vector)`` torques. :func:`mechanics_arguments`
turns these into the keyword arguments of a ``Model`` (:func:`derive.from_mechanics` and
``Model.from_mechanics``, in derive/_model.py, build the model from them; this module sits below
``_model`` and does not import it):

* q_i(t) becomes the real symbol ``q_i`` with the same name, q_i'(t) the velocity ``q_i_dot``
  (so displayed equations keep the user's names, e.g. :math:`\\dot{q}_{1}`);
* loads become generalised forces by virtual work, Q_j = sum F . dv_P/dq'_j + T . dw_B/dq'_j
  (the partial velocities of the points and frames in the inertial frame);
* holonomic constraints (in q(t)) and nonholonomic ones (linear in q'(t)) are converted alike;
* inputs may be plain symbols or dynamicsymbols u(t), parameters are every other free symbol.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import sympy as sp

from ._errors import ModelError, no_strings
from ._symbols import velocity_name

__all__ = ["mechanics_arguments"]


def _t():
    from sympy.physics.mechanics import dynamicsymbols   # lazily: sympy.physics costs ~0.2 s of import

    return dynamicsymbols._t


def _is_dynamic(x) -> bool:
    return isinstance(x, sp.core.function.AppliedUndef) and x.args == (_t(),)


def mechanics_arguments(lagrangian, q: Sequence | None = None, *, forces: Iterable = (), frame=None,
                        holonomic: Sequence = (), nonholonomic: Sequence = (), inputs: Sequence = (),
                        params: Sequence[sp.Symbol] | None = None, name: str = "model",
                        allow_degenerate: bool = False) -> dict:
    """The keyword arguments of a :class:`~derive.Model` from a sympy.physics.mechanics description.

    The parameters are those of :func:`derive.from_mechanics` (documented there, derive/_model.py);
    ``Model(**mechanics_arguments(...))`` is the model.

    Returns
    -------
    dict
        ``q``, ``v``, ``lagrangian``, ``params``, ``holonomic``, ``nonholonomic``, ``forces``,
        ``inputs``, ``name``, ``allow_degenerate``.

    Raises
    ------
    ModelError
        As :func:`derive.from_mechanics`.
    """
    from sympy.physics.mechanics import KanesMethod, LagrangesMethod   # lazily: sympy.physics is slow to import

    problems: list[str] = []
    forces = list(forces)
    holonomic, nonholonomic = list(holonomic), list(nonholonomic)
    if isinstance(lagrangian, LagrangesMethod):
        lm = lagrangian
        lagrangian = lm._L[0]
        q = list(lm.q) if q is None else q
        forces = list(lm.forcelist or []) + forces
        frame = frame if frame is not None else lm.inertial
        holonomic = list(lm._hol_coneqs) + holonomic
        n_hol_velocity = len(lm._hol_coneqs)
        nonholonomic = list(lm.coneqs[n_hol_velocity:]) + nonholonomic
    no_strings([lagrangian, holonomic, nonholonomic, inputs], "from_mechanics()")
    what = f"from_mechanics {name!r}"
    if not isinstance(lagrangian, sp.Basic):
        # checked here: sympify would fail later with a bare SympifyError (e.g. for a KanesMethod)
        try:
            lagrangian = sp.sympify(lagrangian, strict=True)
        except sp.SympifyError:
            raise ModelError(what, [
                "the first argument must be a Lagrangian (a sympy expression in q(t), q'(t), e.g. "
                f"Lagrangian(N, *bodies)) or a LagrangesMethod, got a {type(lagrangian).__name__}"
                + ("; a KanesMethod is not supported: pass Lagrangian(N, *bodies) of the same bodies"
                   if isinstance(lagrangian, KanesMethod) else "")]) from None
    if q is None:
        raise ModelError(what, ["give the generalised coordinates q (dynamicsymbols q(t))"])
    if isinstance(q, sp.Basic) and not isinstance(q, sp.MatrixBase):
        raise ModelError(what, [f"q must be a list of dynamicsymbols q(t): write q=[{q}], not q={q}"])
    try:
        q = list(q)
    except TypeError:
        raise ModelError(what, [f"q must be a list of dynamicsymbols q(t), got a {type(q).__name__}"]) from None
    bad = [x for x in q if not _is_dynamic(x)]
    if bad:
        raise ModelError(what, [f"q must be dynamicsymbols q(t) (e.g. dynamicsymbols('q1 q2')); not: {bad}"])
    if not q:
        raise ModelError(what, ["no coordinates given; pass q=[q1, q2, ...] (dynamicsymbols q(t))"])
    t = _t()
    names = [x.func.__name__ for x in q]   # real symbols, as derive.coordinates makes them
    qs = tuple(sp.Symbol(n, real=True) for n in names)
    vs = tuple(sp.Symbol(velocity_name(n), real=True) for n in names)
    qdot = [x.diff(t) for x in q]
    u_dyn = [u for u in inputs if _is_dynamic(u)]
    u_syms = [sp.Symbol(u.func.__name__, real=True) if _is_dynamic(u) else u for u in inputs]

    to_plain = {**dict(zip(qdot, vs)), **dict(zip(q, qs)), **dict(zip(u_dyn, [s for u, s in zip(inputs, u_syms)
                                                                           if _is_dynamic(u)]))}

    def plain(expr, what: str):
        expr = sp.sympify(expr)
        higher = [d for d in expr.atoms(sp.Derivative) if d not in to_plain]
        if higher:
            problems.append(f"{what} contains derivatives dmech cannot take as a coordinate or velocity: "
                            f"{sorted(map(str, higher))}; only q(t) and q'(t) of the given q may appear")
        out = expr.subs(to_plain)  # derivatives first (they are keys), then q(t)
        left = [f for f in out.atoms(sp.core.function.AppliedUndef) if t in f.free_symbols]
        if left:
            problems.append(f"{what} depends on functions of time that are not coordinates or inputs: "
                            f"{sorted(map(str, left))}; add them to q= or inputs=")
        elif t in out.free_symbols:
            problems.append(f"{what} depends explicitly on the time {t}; dmech models are autonomous")
        return out

    L = plain(lagrangian, "the Lagrangian")
    Q = _generalised_forces(forces, frame, qdot, problems)
    Q = [plain(f, f"the generalised force on {x.func.__name__}") for f, x in zip(Q, q)] if Q is not None else []
    hol = [plain(c, f"holonomic[{i}]") for i, c in enumerate(holonomic)]
    nonhol = [plain(c, f"nonholonomic[{i}]") for i, c in enumerate(nonholonomic)]
    if problems:
        raise ModelError(what, problems)
    if all(f == 0 for f in Q):
        Q = []
    if params is None:
        known = {*qs, *vs, *u_syms}
        free = set().union(*(e.free_symbols for e in [L, *Q, *hol, *nonhol])) - known
        params = sorted(free, key=lambda s: s.name)
    return dict(q=qs, v=vs, lagrangian=L, params=list(params), holonomic=hol, nonholonomic=nonhol,
                forces=Q, inputs=u_syms, name=name, allow_degenerate=allow_degenerate)


def _generalised_forces(loads, frame, qdot, problems) -> list[sp.Expr] | None:
    """Q_j by virtual work from (Point, Vector) forces and (ReferenceFrame, Vector) torques."""
    if not loads:
        return None
    from sympy.physics.vector import Point, ReferenceFrame, Vector   # lazily: sympy.physics is slow to import

    if frame is None:
        problems.append("loads were given without the inertial frame: pass frame=N (the ReferenceFrame in "
                        "which the points' velocities and the frames' angular velocities are taken)")
        return None
    Q = [sp.S.Zero] * len(qdot)
    for i, load in enumerate(loads):
        try:
            where, vec = load
        except (TypeError, ValueError):
            problems.append(f"load {i} must be a (Point, Vector) or (ReferenceFrame, Vector) pair, got {load!r}")
            continue
        if not isinstance(vec, Vector) and vec != 0:
            problems.append(f"load {i}: the second entry must be a sympy.physics.vector Vector, got {vec!r}")
            continue
        if vec == 0:
            continue
        try:
            if isinstance(where, Point):
                vel = where.vel(frame)
            elif isinstance(where, ReferenceFrame):
                vel = where.ang_vel_in(frame)
            else:
                problems.append(f"load {i}: the first entry must be a Point (force) or a ReferenceFrame "
                                f"(torque), got {type(where).__name__}")
                continue
        except ValueError as e:
            problems.append(f"load {i}: the velocity of {where} in {frame} is not defined ({e}); "
                            "set it, e.g. P.v2pt_theory(O, N, A)")
            continue
        for j, qd in enumerate(qdot):
            Q[j] += vec.dot(vel.diff(qd, frame))
    return Q
