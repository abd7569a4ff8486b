"""Symmetric composition of one-step schemes: one DiscreteEquations whose step is a sequence of
sub-steps with scaled time steps (Yoshida 1990; Suzuki 1990; Hairer, Lubich & Wanner, Geometric
Numerical Integration, §II.4 and §V.3).

    Psi_h = Phi^{(m)}_{gamma_m h} o ... o Phi^{(1)}_{gamma_1 h}

The composed step's unknowns are the sub-steps' unknowns (block ``name_j`` for sub-step j) and
the intermediate states (``state_after<j>``, with residual rows s_j - update_j(s_{j-1}) = 0); its
residual chains the sub-steps: sub-step j's residual is written in the state after sub-step j-1,
so the existing compiled loop (one Newton solve per step, block lower-triangular Jacobian) runs the
whole composition without any change to the driver. (Substituting the update expressions
themselves instead would nest them: the group update g tau makes each entry refer to three of the
previous ones, 3^j terms at sub-step j.) A composition of symplectic (momentum-preserving) steps is symplectic (preserves the same
momenta).

The order of the composition is what the theory proves from the sub-steps (docs/design.md,
"Composition"): with sum gamma = 1, a composition of steps of order >= p has order >= p; it is
symmetric when the coefficients are a palindrome and sub-step m + 1 - j is the adjoint of sub-step j
(``DiscreteEquations.adjoint``), and a symmetric method has even order. Of one symmetric step of
order p, a symmetric composition with sum gamma^(p+1) = 0 has order p + 2 (Hairer, Lubich & Wanner,
Theorems II.3.2, II.4.1), applied level by level to nested compositions (the recursive triple
jump). The triple jump of a step that is not symmetric (``left``) keeps the step's order, 1.

Explicit time (Model(..., time=t)): the clock (t_0, k) is not chained like the other state. The
base steps evaluate t_0 + (k + c) h with their own h; sub-step j is given the clock
(t_k + (gamma_1 + ... + gamma_{j-1}) h, 0) and the step gamma_j h, so it runs at the times
t_k + (gamma_1 + ... + gamma_{j-1} + c gamma_j) h, and the composed step updates the clock once,
(t_0, k) -> (t_0, k + 1). The time axis t_0 + k h is then that of the base scheme.

Why here and not as a sequence in the C driver: the composed step is an ordinary DiscreteEquations,
so every consumer (both backends, trajectory optimisation, export, invariants) gets it for free,
and the derivation stays inspectable; the price is one larger Newton system per step (m blocks)
instead of m small ones, which for the block-triangular Jacobian costs a dense factorisation of
size m * n_unknowns (cheap for the mechanical systems here).
"""
from __future__ import annotations

from dataclasses import replace
from types import MappingProxyType
from typing import Mapping, Sequence

import mpmath
import sympy as sp

from ._errors import no_strings
from ._equations import Blocks, DiscreteEquations
from ._model import ModelError
from ._time import CLOCK_BLOCK

__all__ = ["compose", "triple_jump", "COMPOSITIONS", "proved_order"]


def triple_jump(order: int) -> tuple[sp.Expr, ...]:
    """Coefficients of the recursive triple jump raising a symmetric order-2 step to ``order``
    (4: 3 sub-steps; 6: 9 sub-steps; 8: 27). Exact sympy numbers.

    gamma_1 = gamma_3 = 1 / (2 - 2^{1/(2k+1)}), gamma_2 = -2^{1/(2k+1)} / (2 - 2^{1/(2k+1)}) lift
    order 2k to 2k + 2 (Yoshida 1990; Hairer, Lubich & Wanner §II.4, eq. (4.4)).
    """
    if order < 2 or order % 2:
        raise ValueError(f"triple_jump(order): order must be an even integer >= 2, got {order!r}")
    gammas: tuple[sp.Expr, ...] = (sp.S.One,)
    for p in range(2, order, 2):
        r = sp.Integer(2) ** sp.Rational(1, p + 1)
        g1, g2 = 1 / (2 - r), -r / (2 - r)
        gammas = tuple(g * c for c in (g1, g2, g1) for g in gammas)
    return gammas


#: Named compositions: name -> (coefficients, order gained from a symmetric order-2 base).
COMPOSITIONS: Mapping[str, tuple] = MappingProxyType({"triple_jump4": (triple_jump(4), 4), "triple_jump6": (triple_jump(6), 6)})


def compose(steps: "DiscreteEquations | Sequence[DiscreteEquations]", gammas: Sequence, *,
            order: int | None = None, name: str | None = None) -> DiscreteEquations:
    """The composition of one-step schemes with time steps gamma_j h, as one DiscreteEquations.

    Parameters
    ----------
    steps : DiscreteEquations or sequence of them
        One scheme used for every sub-step, or one per sub-step (e.g. alternating variants). All
        must have the same state blocks (names and sizes), inputs, parameters and initial data.
    gammas : sequence of numbers
        Step fractions h_j / h, e.g. :func:`triple_jump` (4) or ``[1/2, 1/2]``. They must sum to 1
        (exactly for rationals, to 40 digits for other exact numbers, to 1e-12 relative for
        floats): the composed step covers sum(gamma) h while the clock and ``Trajectory.t``
        advance by h. Negative fractions (the triple jump's middle step) are allowed.
    order : int, optional
        The order to report, at most the order the composition is proved to have (see the module
        docstring: 4 for the triple jump of a symmetric second-order step, but 1 for that of a
        first-order step). Default: the proved order.
    name : str, optional

    Returns
    -------
    DiscreteEquations
        State and initial data of the sub-steps; unknown blocks ``<block>_<j>`` and the
        intermediate states ``<state block>_after<j>`` (not for the clock); invariants of the
        first sub-step (at gamma_1 h) except those depending on the state alone, which are exact
        for the composed step too.

    Raises
    ------
    ModelError
        If the schemes differ in state, inputs or parameters, the counts of schemes and
        coefficients do not match, the coefficients are not numbers summing to 1, or ``order`` is
        higher than the proved order (e.g. ``order=4`` for the triple jump of ``left``).

    Notes
    -----
    Non-autonomous equations (``Model(..., time=t)``, state block ``clock`` = (t_0, k)): sub-step j
    runs at the times t_k + (gamma_1 + ... + gamma_{j-1} + c gamma_j) h of its rule's nodes c, and
    the clock advances once per composed step, so ``Trajectory.t`` = t_0 + k h as for the base
    scheme. ``compose(eqs, [1/2, 1/2])`` equals ``eqs`` at h/2 (every other node).

    Examples
    --------
    >>> from dmech import derive
    >>> ex = derive.models.free_rigid_body()
    >>> step = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), "trapezoid")
    >>> eqs = derive.compose(step, derive.triple_jump(4), order=4)
    >>> eqs.unknowns.names[:3], eqs.order
    (('omega_1', 'g_after1', 'mu_after1'), 4)
    """
    no_strings(gammas, "compose(gammas=)")   # sympify would run a string as code
    given = list(gammas)
    gammas = [sp.nsimplify(g) if isinstance(g, float) else sp.sympify(g) for g in given]
    subs = list(steps) if isinstance(steps, (list, tuple)) else [steps] * len(gammas)
    what = f"compose({subs[0].name if subs else '?'!r})"
    problems = []
    if not gammas or len(subs) != len(gammas):
        problems.append(f"{len(subs)} schemes for {len(gammas)} coefficients; give one scheme or one per coefficient")
    for e in subs:
        if not isinstance(e, DiscreteEquations):
            raise TypeError(f"compose() takes DiscreteEquations, got {type(e).__name__}")
        # (±) Lagrange–Dirac steps carry the same quantity under two names: p_{k+1} = D2 L_d(q_k, v_k)
        # in (+) and pbar_{k+1} = D2 L_d(q_k, q_{k+1}) in (-), so they chain position by position.
        dirac = all(x.scheme.startswith("lagrange_dirac") for x in subs)
        same = list(e.state.sizes.values()) == list(subs[0].state.sizes.values()) if dirac else (
            e.state.names == subs[0].state.names and e.state.sizes == subs[0].state.sizes)
        if not same:
            problems.append(f"{e.scheme}: state blocks {e.state.sizes} differ from {subs[0].state.sizes}; sub-steps "
                            "must carry the same state")
        if e.inputs.sizes != subs[0].inputs.sizes or tuple(e.params) != tuple(subs[0].params):
            problems.append(f"{e.scheme}: inputs or parameters differ from the first scheme's")
    if any(g.free_symbols for g in gammas):
        problems.append("the coefficients must be numbers")
    elif gammas:
        problems += _unit_sum_problems(given, gammas)
    if order is not None and (isinstance(order, bool) or not isinstance(order, int) or order < 1):
        problems.append(f"order must be a positive int, got {order!r}")
    if problems:
        raise ModelError(what, problems)
    proved, why = proved_order(subs, gammas, floats=any(isinstance(g, float) for g in given))
    if order is not None and (proved is None or order > proved):
        raise ModelError(what, [
            f"order={order} is more than this composition can be proved to have ({why}); a symmetric "
            "composition raises the order only of a symmetric step (midpoint, trapezoid, gauss<s>, or a "
            "step followed by its adjoint). Leave order= out to report the proved order"
            + (f" ({proved})" if proved is not None else "") + ", or compose a symmetric step"])
    symmetric = _palindrome(gammas) and all(a.adjoint == b.key for a, b in zip(subs, reversed(subs)))

    base = subs[0]
    h = base.h
    state = base.state
    # The clock (t_0, k) is not chained (see the module docstring): chained, it would tick once
    # per sub-step and each sub-step would read t_0 + k gamma_j h. Sub-step j gets the clock
    # (t_k + elapsed h, 0) and step gamma_j h instead; the composed step then advances it once.
    clock = state[CLOCK_BLOCK] if base.time is not None else ()
    chained = [(b, syms) for b, syms in state.items if not (clock and b == CLOCK_BLOCK)]
    current = {s: s for _, syms in chained for s in syms}      # state entering the next sub-step
    elapsed = sp.S.Zero                                        # gamma_1 + ... + gamma_{j-1}
    residual, unknowns, guess, warm, functions = [], [], [], [], {}
    first_invariants = None
    for j, (e, g) in enumerate(zip(subs, gammas), start=1):
        rename = {u: sp.Dummy(f"{u}_{j}", real=True) for u in e.unknowns.flat()}
        at = {s: current[t] for s, t in zip(e.state.flat(), state.flat()) if t in current}
        if clock:
            (start, count), (own_start, own_count) = clock, e.state[CLOCK_BLOCK]
            at |= {own_start: start + (count + elapsed) * h, own_count: sp.S.Zero}
        at |= {**rename, e.h: g * h, **dict(zip(e.inputs.flat(), base.inputs.flat()))}
        elapsed += g
        residual += [r.xreplace(at) for r in e.residual]
        for (bname, syms) in e.unknowns.items:
            unknowns.append((f"{bname}_{j}", tuple(rename[s] for s in syms)))
            warm.append((f"{bname}_{j}", tuple(rename[s] for s in syms)))   # previous step's values
        for (bname, exprs) in e.initial_guess.items:
            guess.append((f"{bname}_{j}", tuple(x.xreplace({e.h: g * h}) for x in exprs)))
        if first_invariants is None:
            first_invariants = {k: M.xreplace(at) for k, M in e.invariants.items()}
        nxt = {t: x.xreplace(at) for t, x in zip(state.flat(), e.update.flat()) if t in current}
        functions |= e.functions
        if j == len(gammas):
            current = nxt
            break
        # The state after sub-step j is an unknown of its own (residual s_j - update_j = 0): the
        # next sub-step is written in s_j, so expressions do not nest from sub-step to sub-step.
        mid = {s: sp.Dummy(f"{s}_after{j}", real=True) for s in current}
        residual += [mid[s] - x for s, x in nxt.items()]
        for (bname, syms) in chained:
            unknowns.append((f"{bname}_after{j}", tuple(mid[s] for s in syms)))
            warm.append((f"{bname}_after{j}", tuple(mid[s] for s in syms)))
            guess.append((f"{bname}_after{j}", base.initial_state[bname]))
        current = mid
    update = Blocks(tuple((bname, base.update[bname] if clock and bname == CLOCK_BLOCK   # (t_0, k + 1)
                           else tuple(current[s] for s in syms)) for bname, syms in state.items))
    coeffs = ", ".join(str(sp.N(g, 6)) for g in gammas)
    eqs = replace(
        base,
        name=name or base.name,
        scheme=f"compose[{' o '.join(e.scheme for e in reversed(subs)) if len(set(id(e) for e in subs)) > 1 else base.scheme} "
               f"x {len(gammas)}]",
        order=order if order is not None else proved,
        residual=sp.Matrix(residual),
        unknowns=Blocks.from_pairs(unknowns),
        update=update,
        invariants=first_invariants,
        initial_guess=Blocks.from_pairs(guess),
        warm_start=Blocks.from_pairs(warm),
        notes=tuple(base.notes) + (f"composition of {len(gammas)} sub-steps with h_j = gamma_j h, gamma = ({coeffs})",)
        + (("sub-step j at the times t_k + (gamma_1 + ... + gamma_{j-1} + c gamma_j) h; the clock advances "
             "once per composed step",) if clock else ()),
        functions=functions,
        adjoint=None,
    )
    return replace(eqs, adjoint=eqs.key) if symmetric else eqs


def proved_order(subs: Sequence[DiscreteEquations], gammas: Sequence[sp.Expr], *,
                 floats: bool = False) -> tuple[int | None, str]:
    """(the order the composition of ``subs`` with step fractions ``gammas`` is proved to have,
    the reason), from the sub-steps' ``order`` and ``adjoint`` (the module docstring; sum gamma = 1
    is checked by the caller). None if a sub-step's order is unknown. ``floats``: the coefficients
    were given as floats, so sums vanish to 1e-12 relative rather than to 40 digits.

    Examples
    --------
    >>> from dmech import derive
    >>> ex = derive.models.pendulum()
    >>> proved_order([derive.euler_lagrange(ex.model, "midpoint")] * 3, derive.triple_jump(4))
    (4, 'the triple jump of a symmetric step of order 2')
    >>> proved_order([derive.euler_lagrange(ex.model, "left")] * 3, derive.triple_jump(4))[0]
    1
    """
    orders = [e.order for e in subs]
    if any(o is None for o in orders):
        return None, "the order of a sub-step is not known"
    p = min(orders)
    mirrored = _palindrome(gammas) and all(a.adjoint == b.key for a, b in zip(subs, reversed(subs)))
    if not mirrored:
        lacking = next((e for e in subs if not e.symmetric), subs[0])
        why = (f"{lacking.key} is not symmetric" if not lacking.symmetric
               else "the coefficients are not a palindrome")
        return p, f"{why}, so the composition keeps the sub-steps' order {p}"
    p += p % 2                       # a symmetric method has even order
    if len({e.key for e in subs}) > 1 or not subs[0].symmetric:
        return p, f"a symmetric composition of a step and its adjoint, order {p}"
    with mpmath.workdps(_DIGITS):
        values = [mpmath.mpf(g) if floats else mpmath.mpf(sp.N(g, _DIGITS)) for g in gammas]
        raised = _raised_order(values, p, _TINY_FLOAT if floats else _TINY_EXACT)
    name = "the triple jump" if len(gammas) % 3 == 0 and raised > p else "a symmetric composition"
    return raised, f"{name} of a symmetric step of order {p}"


_DIGITS = 60            # working precision of the order conditions
_TINY_EXACT = 1e-40     # |sum| below this (times its scale) is zero, for exact coefficients
_TINY_FLOAT = 1e-12     # ... for coefficients given as floats


def _palindrome(gammas) -> bool:
    return all(a == b or sp.simplify(a - b) == 0 for a, b in zip(gammas, reversed(gammas)))


def _raised_order(gammas: list, p: int, tiny: float) -> int:
    """The order of the symmetric composition of one symmetric step of even order p with the
    palindromic fractions ``gammas`` (mpmath numbers, sum 1): p + 2 if sum gamma^(p+1) = 0 (HLW
    Theorem II.4.1 and symmetry), and, for fractions that factor as a nested composition
    gamma = outer (x) inner (both palindromes), the order of the outer composition of the inner
    one, level by level."""
    def zero(x, scale=1) -> bool:
        return abs(x) <= tiny * max(1, scale)

    def palindrome(xs) -> bool:
        return all(zero(a - b) for a, b in zip(xs, reversed(xs)))

    n = len(gammas)
    best = p + 2 if zero(mpmath.fsum(g**(p + 1) for g in gammas), mpmath.fsum(abs(g)**(p + 1) for g in gammas)) else p
    for d in range(2, n):
        if n % d:
            continue
        total = mpmath.fsum(gammas[:d])
        if zero(total):
            continue
        inner = [g / total for g in gammas[:d]]
        outer = [mpmath.fsum(gammas[i * d:(i + 1) * d]) for i in range(n // d)]
        if all(zero(gammas[i * d + j] - outer[i] * inner[j]) for i in range(n // d) for j in range(d)) \
                and palindrome(inner) and palindrome(outer):
            best = max(best, _raised_order(outer, _raised_order(inner, p, tiny), tiny))
    return best


def _unit_sum_problems(given, gammas) -> list[str]:
    """[] if the step fractions sum to 1, else the problem. Floats as given (nsimplify may round
    them) to 1e-12 relative; rationals exactly; other exact numbers (2^(1/3) in the triple jump)
    to 40 digits."""
    total = sp.Add(*gammas)
    if any(isinstance(g, float) for g in given) or total.has(sp.Float):
        values = [complex(g) for g in given]
        shown = sum(values)
        off = abs(shown - 1) > 1e-12 * max(1.0, sum(abs(x) for x in values))
        shown = shown.real if shown.imag == 0 else shown
    else:
        off = total != 1 if all(g.is_Rational for g in gammas) else abs(complex(sp.N(total - 1, 50))) > 1e-40
        shown = total if total.is_Rational else sp.N(total, 15)
    if not off:
        return []
    return [f"the coefficients sum to {shown}, not 1: the sub-steps would cover sum(gamma) h while "
            "Trajectory.t advances by h (an inconsistent method); pass step fractions that sum to 1, "
            "e.g. derive.triple_jump(4) or [1/2, 1/2], and choose h for the step length"]
