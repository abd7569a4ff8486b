"""Transcriptions: how the discrete equations become NLP variables and constraints.

A transcription implements :class:`Transcription`:

``symbols(eqs)``
    the symbols costs, bounds and path constraints may use (a :class:`StepSymbols`);
``obstacle(eqs)``
    why it does not apply to these equations (``None`` if it does);
``build(spec, f, nlp, P, H)``
    declare decision variables, simple bounds and constraint blocks on the
    :class:`~solvers.ocp.NLPBuilder` ``nlp`` and return :class:`Outputs`: the waist's states
    ``X`` (nx, N+1), unknowns ``Z`` (nz, N), inputs ``U`` (nu, N), the boundary data ``D0``, ``DN``
    (expressions of the decision variables ``w`` and the NLP parameters ``P``, ``H``), the
    objective ``J``, and ``guess``: any further named expressions whose values a guess provides;
``guess(spec, f, p, G)``
    values for those outputs (a dict of arrays shaped like them) from the waist-level guess
    ``G`` = {X, Z, U, D0, DN, h}; entries of outputs that are decision variables are filled from
    it, the rest start at zero.

Two built-in transcriptions, both read only from the waist's blocks:

:class:`PositionDMOC` (``"dmoc"``, the default when it applies)
    Every state block is either *carried* (its update is exactly a block of unknowns, like
    q_{k+1} = q_next) or *eliminable* (its update does not depend on any eliminable block, like
    p_{k+1} = D2 L_d(q_k, q_{k+1}) + f^+_k). The decision variables are the carried blocks at
    k = 0, the unknowns z_k (holding q_{k+1}, interior points, multipliers) and the inputs u_k;
    the eliminable blocks are substituted from the previous step's update, so for a discrete
    Euler–Lagrange waist the step residual at k becomes the forced discrete Euler–Lagrange
    equation D2 L_d(q_{k-1}, q_k) + f^+_{k-1} + D1 L_d(q_k, q_{k+1}) + f^-_k = 0 and the
    boundary conditions on velocities enter through the discrete Legendre transforms
    p_0 = -D1 L_d(q_0, q_1) - f^-_0 = dL/dv(q_0, v_0) and p_N = D2 L_d + f^+ = dL/dv(q_N, v_N).
:class:`StateUnknowns` (``"generic"``)
    The states x_0..x_N, unknowns z_k and inputs u_k are all decision variables, with
    residual(z_k, x_k, u_k) = 0 and x_{k+1} = update(x_k, z_k, u_k) as constraints: any waist,
    e.g. Lie-group states.

Boundary conditions are given on the waist's *initial data* (e.g. q and v): the decision
variables d_0 and d_N hold them (given entries fixed by bounds, missing ones free) and
x_0 = init(d_0), x_N = init(d_N) are constraints, so velocities enter through the same Legendre
map a simulation starts from.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from dmech.derive import DiscreteEquations

from dmech.solvers._functions import StepFunctions
from dmech.solvers._translate import Translator
from ._nlp import NLPBuilder
from ._spec import ProblemSpec, StepSymbols, velocity_pairs, waist_structure
from dmech.derive._groups import ORIENTATION_CHECK
from dmech.derive._time import TIME_BLOCK

__all__ = ["Transcription", "Outputs", "WaistTranscription", "PositionDMOC", "StateUnknowns",
           "waist_symbols", "block_offsets", "residual_and_update"]

#: Bound on |x_N - x_target|^2 for a group block whose final condition is imposed up to the normal
#: space of its data constraints: inactive at the target (0), below the spurious critical points of
#: the distance on rotation groups (8: a half-turn away); allows 90 degrees between R_N and R_target.
GROUP_FINAL_GUARD = 4.0


@dataclass
class Outputs:
    """What a transcription hands back to the façade (CasADi expressions of w and P, H)."""

    X: object
    Z: object
    U: object
    D0: object
    DN: object
    J: object
    guess: dict = field(default_factory=dict)


def block_offsets(blocks) -> dict[str, int]:
    return dict(zip(blocks.names, np.cumsum([0, *blocks.sizes.values()])[:-1].astype(int)))


def waist_symbols(eqs: DiscreteEquations, velocities) -> StepSymbols:
    return StepSymbols(state=eqs.state.flat(), unknowns=eqs.unknowns.flat(), inputs=eqs.inputs.flat(),
                       velocities=tuple(velocities), params=tuple(eqs.params), h=eqs.h,
                       terminal=frozenset({*eqs.initial_data.flat(), *eqs.state.flat(), *eqs.params}),
                       time=() if eqs.time is None else (eqs.time,))


def residual_and_update(f: StepFunctions) -> ca.Function:
    """One step's residual and update as one function, (z, x, u, p, h) -> (r, x_next): the
    quantities both read (a Galerkin step's node positions and velocities, L's derivatives there)
    are built once per step in the NLP, so it needs no common-subexpression pass."""
    args = [ca.SX.sym(f.residual.name_in(i), f.residual.sparsity_in(i)) for i in range(5)]
    both = ca.cse(ca.vertcat(f.residual(*args), f.update(*args)))
    nr = f.residual.size1_out(0)
    return ca.Function("residual_update", args, [both[:nr], both[nr:]], [f.residual.name_in(i) for i in range(5)],
                       ["r", "x_next"])


def clock_time(e: DiscreteEquations, x, H):
    """t at the node with state ``x`` (t_0 + k h from the clock), as a CasADi expression."""
    return Translator({s: x[i] for i, s in enumerate(e.state.flat())} | {e.h: H})([e.clock])


class Transcription:
    """Interface of a transcription (see the module notes); subclass and implement ``build``.

    ``name`` names it in results; ``symbols``, ``obstacle`` and ``guess`` have defaults for a
    transcription of the waist's own variables.
    """

    name = "custom"
    #: merge common subexpressions of the objective and constraints (SX) before Ipopt builds
    #: their derivatives: pays where the NLP evaluates a quantity more than once (e.g. a step's
    #: update inside the next step's residual); the built-in transcriptions build each step once
    merge_subexpressions = True

    def symbols(self, eqs: DiscreteEquations) -> StepSymbols:
        return waist_symbols(eqs, velocity_pairs(eqs, waist_structure(eqs)))

    def obstacle(self, eqs: DiscreteEquations) -> str | None:
        return None

    def build(self, spec: ProblemSpec, f: StepFunctions, nlp: NLPBuilder, P, H) -> Outputs:
        raise NotImplementedError

    def guess(self, spec: ProblemSpec, f: StepFunctions, p: np.ndarray, G: dict) -> dict:
        return {}

    def input_layout(self, eqs: DiscreteEquations, h: float, N: int):
        """When each waist input row acts (times, shape (nu, N)) and which user input it is
        (shape (nu,)): one input per step at the step midpoint by default."""
        nu = eqs.inputs.size
        return np.tile(h * (np.arange(N) + 0.5), (nu, 1)), np.arange(nu)

    def cost_order(self, eqs: DiscreteEquations) -> int | None:
        """The order at which the discrete cost converges (the refinement report checks it)."""
        return None

    def expand_inputs(self, U: np.ndarray) -> np.ndarray:
        """A user's input guess (one row per symbol of ``symbols().inputs``, one column per step)
        as the waist's inputs."""
        return U

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class WaistTranscription(Transcription):
    """Shared by the built-in transcriptions: boundary data, final conditions, costs, bounds.

    Subclasses implement :meth:`dynamics` (variables and dynamics constraints, returning the
    nodes X, unknowns Z and inputs U as expressions).
    """

    merge_subexpressions = False    # each step's residual and update come from one function

    def cost_order(self, eqs: DiscreteEquations) -> int | None:
        # inputs held over the step and costs at the step midpoint: second order at best
        return None if eqs.order is None else min(eqs.order, 2)

    def dynamics(self, spec: ProblemSpec, f: StepFunctions, nlp: NLPBuilder, P, H, X0, structure):
        raise NotImplementedError

    def build(self, spec: ProblemSpec, f: StepFunctions, nlp: NLPBuilder, P, H) -> Outputs:
        e, N = spec.eqs, spec.N
        nx, nd = f.sizes["x"], f.sizes["d"]
        structure = waist_structure(e)
        D0 = nlp.variable("d0", nd)
        DN = nlp.variable("dN", nd)
        X0 = f.init(D0, P, H)[0]
        XN = f.init(DN, P, H)[0]
        X, Z, U = self.dynamics(spec, f, nlp, P, H, X0, structure)
        # the final condition holds up to directions in which it is redundant (see final_reaction
        # and final_normals); their coefficients are free decision variables
        normals, normal_blocks = final_normals(e, f, P, structure)
        slack = [F for F in (final_reaction(e, f, P, structure), normals) if F is not None]
        final = X[:, N] - XN
        for j, F in enumerate(slack):
            final = final - ca.mtimes(F(X[:, N], P, H), nlp.variable(f"slackN{j}", F.size2_out(0)))
        keep = final_rows(e)
        nlp.constrain(final[keep] if len(keep) < nx else final, 0, 0, "final condition")
        # x_N - x_target in the normal space also holds at the other critical points of the
        # distance to the target on the group (on rotations: R_N = R_target times a half-turn, at
        # squared distance 8), so Ipopt could report success far from the target; an inequality
        # that is inactive at the target excludes them
        for o, n in normal_blocks:
            d = X[o:o + n, N] - XN[o:o + n]
            nlp.constrain(ca.dot(d, d), -np.inf, GROUP_FINAL_GUARD, "final condition (distance to the target)")
        if e.time is not None:   # the final data's time is the time reached: t_0 + N h
            t_row = int(block_offsets(e.initial_data)[TIME_BLOCK])
            nlp.constrain(DN[t_row] - clock_time(e, X[:, N], H), 0, 0, "final time t_0 + T")
        J = self.running(spec, f, nlp, X, Z, U, P, H)
        J = J + self.terminal(spec, f, DN, X[:, N], P)
        self.bounds(spec, nlp, X, Z, U)
        return Outputs(X=X, Z=Z, U=U, D0=D0, DN=DN, J=J)

    # -- costs and constraints on steps ------------------------------------------------------------
    def step_env(self, spec: ProblemSpec, xk, xk1, zk, uk, P, H) -> dict:
        """Bindings for running cost and path constraints on one step: states at the midpoint,
        velocities as finite differences of the carried block they pair with."""
        e = spec.eqs
        env = {s: (xk[i] + xk1[i]) / 2 for i, s in enumerate(e.state.flat())}
        env |= {s: zk[i] for i, s in enumerate(e.unknowns.flat())}
        env |= {s: uk[i] for i, s in enumerate(e.inputs.flat())}
        env |= {s: P[i] for i, s in enumerate(e.params)} | {e.h: H}
        if e.time is not None:   # the step's midpoint time t_k + h/2, like the midpoint states
            env[e.time] = (clock_time(e, xk, H) + clock_time(e, xk1, H)) / 2
        st = e.state.flat()
        for vsym, (qsym, _) in velocity_pairs(e, waist_structure(e)).items():
            i = st.index(qsym)
            env[vsym] = (xk1[i] - xk[i]) / H
        return env

    def running(self, spec: ProblemSpec, f: StepFunctions, nlp: NLPBuilder, X, Z, U, P, H):
        """The discrete running cost sum_k h l_k, and the path constraints at every step."""
        e, N = spec.eqs, spec.N
        nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
        xk, xk1, zk, uk = ca.SX.sym("xk", nx), ca.SX.sym("xk1", nx), ca.SX.sym("zk", nz), ca.SX.sym("uk", nu)
        Ps, hs = ca.SX.sym("p", P.numel()), ca.SX.sym("h")
        T = Translator(self.step_env(spec, xk, xk1, zk, uk, Ps, hs), e.functions)
        step_args = [xk, xk1, zk, uk, Ps, hs]
        Pm, Hm = ca.repmat(P, 1, N), ca.repmat(H, 1, N)
        lcost = ca.Function("lcost", step_args, [hs * T([spec.running_cost])])
        J = ca.sum2(lcost.map(N)(X[:, :N], X[:, 1:], Z, U, Pm, Hm))
        if spec.path:
            pc = ca.Function("path", step_args, [T([c for c, _, _ in spec.path])])
            lo = np.array([lo for _, lo, _ in spec.path])
            hi = np.array([hi for _, _, hi in spec.path])
            nlp.constrain(pc.map(N)(X[:, :N], X[:, 1:], Z, U, Pm, Hm), np.tile(lo, N), np.tile(hi, N),
                          "path constraint")
        return J

    def terminal(self, spec: ProblemSpec, f: StepFunctions, DN, xN_expr, P):
        e = spec.eqs
        nx, nd = f.sizes["x"], f.sizes["d"]
        dN, xN, Ps = ca.SX.sym("dN", nd), ca.SX.sym("xN", nx), ca.SX.sym("p", P.numel())
        Tt = Translator({s: xN[i] for i, s in enumerate(e.state.flat())}
                        | {s: dN[i] for i, s in enumerate(e.initial_data.flat())}
                        | {s: Ps[i] for i, s in enumerate(e.params)}, e.functions)
        return ca.Function("tcost", [dN, xN, Ps], [Tt([spec.terminal_cost])])(DN, xN_expr, P)

    def bounds(self, spec: ProblemSpec, nlp: NLPBuilder, X, Z, U) -> None:
        """Bounds on inputs and unknowns (every step) and state symbols (every node): simple
        bounds where the value is a decision variable, otherwise general constraints."""
        for j, (lo, hi) in enumerate(spec.input_bounds):
            if lo > -np.inf or hi < np.inf:
                nlp.bound(U[j, :], lo, hi)
        for j, (lo, hi) in enumerate(spec.unknown_bounds):
            if lo > -np.inf or hi < np.inf:
                nlp.bound(Z[j, :], lo, hi)
        for j, (lo, hi) in enumerate(spec.state_bounds):
            if lo == -np.inf and hi == np.inf:
                continue
            row = X[j, :]
            if nlp.is_variable(row):
                nlp.bound(row, lo, hi)
            else:
                nlp.constrain(row, lo, hi, f"bound on {spec.symbols.state[j]}")

def final_rows(e: DiscreteEquations) -> list[int]:
    """State rows on which the final condition x_N = init(d_N) is imposed.

    A block that is not initial data and whose update depends on itself (an advected
    parameter a_{k+1} = tau(-h xi_k) a_k) is carried from the initial data by the steps alone;
    its final value is implied by the others (a_N = g_N^{-1} a_0) and imposing it again would
    make the constraints redundant, so it is left out.
    """
    rows, i = [], 0
    for b, syms in e.state:
        implied = b not in e.initial_data.names and any(ex.free_symbols & set(syms) for ex in e.update[b])
        if not implied:
            rows += list(range(i, i + len(syms)))
        i += len(syms)
    return rows


def final_reaction(e: DiscreteEquations, f: StepFunctions, P, st) -> ca.Function | None:
    """Reaction of the multipliers on the final momentum condition, or None.

    With constraints (multiplier unknowns such as ``lam`` or ``mu``, entering the residual
    linearly with a coefficient that depends on the state only) the discrete momentum is
    determined only up to the constraint reaction: the residual at step k reads
    p_k + ... - A(q_k)^T lam_k = 0, and the final condition p_N = dL/dv(q_N, v_N) with v_N
    on the constraint set is redundant in the reaction directions (Ipopt then cannot
    converge the duals). So it is imposed modulo the reaction, p_N - dL/dv(q_N, v_N) =
    (dr/dp)^T (dr/dlam)(x_N) mu_N with free mu_N (the discrete Lagrange–d'Alembert form
    p_N - D2 L_d - f^+ in the annihilator of the constraints).
    """
    if not st.eliminable:
        return None
    nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
    xs, zs, us = ca.SX.sym("x", nx), ca.SX.sym("z", nz), ca.SX.sym("u", nu)
    Ps, Hs = ca.SX.sym("p", P.numel()), ca.SX.sym("h")
    r = f.residual(zs, xs, us, Ps, Hs)
    s_off, u_off = block_offsets(e.state), block_offsets(e.unknowns)
    E = [i for b in st.eliminable for i in range(s_off[b], s_off[b] + len(e.state[b]))]
    Rp = ca.jacobian(r, xs[E])
    if ca.depends_on(Rp, ca.vertcat(xs, zs, us, Ps, Hs)):
        return None
    mult = []
    upd = f.update(zs, xs, us, Ps, Hs)
    for b, syms in e.unknowns:
        if b in st.carried.values():
            continue
        idx = list(range(u_off[b], u_off[b] + len(syms)))
        G = ca.jacobian(r, zs[idx])
        # multipliers enter the residual linearly and not the update; Galerkin interior points
        # (linear too when L is quadratic) shape p_{k+1}, and relaxing along them is wrong
        if not ca.depends_on(G, ca.vertcat(zs, us)) and not ca.depends_on(upd, zs[idx]):
            mult.append(G)
    if not mult:
        return None
    react = ca.SX.zeros(nx, sum(G.size2() for G in mult))
    react[E, :] = ca.mtimes(ca.evalf(Rp).T, ca.horzcat(*mult))
    return ca.Function("reaction", [xs, Ps, Hs], [react])

def final_normals(e: DiscreteEquations, f: StepFunctions, P, st) -> tuple[ca.Function | None, list]:
    """Normals of the data constraints at the final state, for self-dependent blocks (or None),
    and the (offset, size) of those blocks.

    A block such as g_k on a matrix group is carried by an update that keeps it on the group
    (the waist's ``consistency`` constraints of the initial data, e.g. R^T R = I, hold along
    the trajectory), so x_N = init(d_N) on all its entries is redundant: only dim G of the
    9 entries of R are free. The condition is imposed up to the normal space of those
    constraints at x_N, which leaves exactly the tangential conditions.
    """
    # det R = +1 is checked on the initial data only: its gradient lies in the span of the
    # orthogonality rows, a normal it would add twice
    cons = [c for name, m in e.consistency.items() if not name.startswith(ORIENTATION_CHECK) for c in m]
    nx = f.sizes["x"]
    s_off = block_offsets(e.state)
    xs, Ps, Hs = ca.SX.sym("x", nx), ca.SX.sym("p", P.numel()), ca.SX.sym("h")
    cols = []
    normal_blocks = []
    for b in st.self_dependent:
        syms = e.state[b]
        if b not in e.initial_data.names or tuple(e.initial_data[b]) != tuple(syms) \
                or tuple(e.initial_state[b]) != tuple(syms):
            continue
        rows = [c for c in cons if c.free_symbols and c.free_symbols <= set(syms) | set(e.params)]
        if not rows:
            continue
        o, n = s_off[b], len(syms)
        T = Translator({s: xs[o + i] for i, s in enumerate(syms)} | {s: Ps[i] for i, s in enumerate(e.params)},
                       e.functions)
        C = T(rows)
        Nb = ca.SX.zeros(nx, len(rows))
        Nb[o:o + n, :] = ca.jacobian(C, xs[o:o + n]).T
        cols.append(Nb)
        normal_blocks.append((int(o), n))
    if not cols:
        return None, normal_blocks
    return ca.Function("normals", [xs, Ps, Hs], [ca.horzcat(*cols)]), normal_blocks




def momentum_rows(e: DiscreteEquations, f: StepFunctions, st) -> np.ndarray:
    """1.0 for the residual rows that are momentum balances, 0.0 for constraint rows.

    A discrete Euler–Lagrange row p_k + D1 L_d + f^-_k (or an interior row dL_d/dQ_j + f_j) has
    derivatives ~ M/h in the positions, so as N grows its Jacobian row grows like N; the position
    DMOC hands Ipopt these rows multiplied by h (units of M dq, like a collocation defect), which
    keeps the iteration count flat in N (measured in docs/optimal_control.md). Constraint rows (phi(q_{k+1}),
    A(q)(q_{k+1} - q_k)) depend only on the carried blocks and are left as they are. A row is a
    momentum balance if it depends on an eliminable state block (p_k), a non-carried unknown
    (interior points, multipliers) or an input.
    """
    nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
    xs, zs, us = ca.SX.sym("x", nx), ca.SX.sym("z", nz), ca.SX.sym("u", nu)
    Ps, Hs = ca.SX.sym("p", f.sizes["p"]), ca.SX.sym("h")
    r = f.residual(zs, xs, us, Ps, Hs)
    s_off, u_off = block_offsets(e.state), block_offsets(e.unknowns)
    E = [i for b in st.eliminable for i in range(s_off[b], s_off[b] + len(e.state[b]))]
    free = [i for b, syms in e.unknowns if b not in st.carried.values()
            for i in range(u_off[b], u_off[b] + len(syms))]
    dep = ca.vertcat(xs[E], zs[free], us)
    return np.array([1.0 if dep.numel() and ca.depends_on(r[i], dep) else 0.0 for i in range(r.numel())])


class PositionDMOC(WaistTranscription):
    """Position-only DMOC: carried blocks at k = 0, unknowns and inputs per step (module notes)."""

    name = "dmoc"
    #: hand Ipopt the momentum-balance rows multiplied by h (see :func:`momentum_rows`); False
    #: reproduces the unscaled formulation (the before/after benchmark in docs/optimal_control.md)
    scale_momentum_rows = True

    def obstacle(self, eqs: DiscreteEquations) -> str | None:
        return waist_structure(eqs).obstacle

    def dynamics(self, spec, f, nlp, P, H, X0, structure):
        e, N = spec.eqs, spec.N
        nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
        offsets, un_off = block_offsets(e.state), block_offsets(e.unknowns)
        carried = structure.carried
        nI = sum(len(e.state[s]) for s in carried)
        S0 = nlp.variable("s0", nI)
        # decision variables per step are interleaved (z_k, u_k) for a banded KKT matrix
        ZU = nlp.variable("zu", nz + nu, N)
        Z, U = ZU[:nz, :], ZU[nz:, :]
        # carried blocks: node 0 from S0, node k+1 from z_k
        X = (ca.MX if nlp.kind == "MX" else ca.SX).zeros(nx, N + 1)
        i0 = 0
        for s, b in carried.items():
            n = len(e.state[s])
            X[offsets[s]:offsets[s] + n, :] = ca.horzcat(S0[i0:i0 + n], Z[un_off[b]:un_off[b] + n, :])
            i0 += n
        if structure.clock:   # the clock (t_0, k) at node k: t_0 from the initial data, k itself
            o = offsets[structure.clock]
            X[o, :] = ca.repmat(X0[o], 1, N + 1)
            X[o + 1, :] = ca.DM(np.arange(N + 1, dtype=float)).T
        # eliminable blocks: node 0 from the initial data, node k+1 from update(k); step k's
        # residual reads them at node k, so the steps are assembled in order
        E = [i for s in structure.eliminable for i in range(offsets[s], offsets[s] + len(e.state[s]))]
        if E:
            X[E, 0] = X0[E]
        step = residual_and_update(f)
        R = []
        for k in range(N):
            r, x_next = step(Z[:, k], X[:, k], U[:, k], P, H)
            R.append(r)
            if E:
                X[E, k + 1] = x_next[E]
        s0_init = ca.vertcat(*[X0[offsets[s]:offsets[s] + len(e.state[s])] for s in carried])
        nlp.constrain(S0 - s0_init, 0, 0, "initial condition (carried blocks)")
        scale = None
        if self.scale_momentum_rows:
            mask = momentum_rows(e, f, structure)
            scale = H * ca.DM(mask) + ca.DM(1.0 - mask)
        nlp.constrain(ca.horzcat(*R), 0, 0, "dynamics residual", scale=scale)
        return X, Z, U


class StateUnknowns(WaistTranscription):
    """State-and-unknowns transcription: x_k, z_k, u_k all decision variables (module notes)."""

    name = "generic"

    def dynamics(self, spec, f, nlp, P, H, X0, structure):
        N = spec.N
        nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
        XZU = nlp.variable("xzu", nx + nz + nu, N)
        Xl = nlp.variable("xN", nx)
        Xs = XZU[:nx, :]
        Z, U = XZU[nx:nx + nz, :], XZU[nx + nz:, :]
        X = ca.horzcat(Xs, Xl)
        nlp.constrain(Xs[:, 0] - X0, 0, 0, "initial condition")
        Pm, Hm = ca.repmat(P, 1, N), ca.repmat(H, 1, N)
        r, x_next = residual_and_update(f).map(N)(Z, X[:, :N], U, Pm, Hm)
        nlp.constrain(r, 0, 0, "dynamics residual")
        nlp.constrain(X[:, 1:] - x_next, 0, 0, "dynamics update")
        return X, Z, U
