"""DiscreteEquations -> CasADi Functions (residual, Jacobian, Newton step, initial data, runs).

Every scheme goes through the same code: the solvers read the waist's blocks, never its scheme.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import casadi as ca
import sympy as sp

from dmech.derive import DiscreteEquations

from ._trajectory import SolverError
from ._translate import Translator

__all__ = ["StepFunctions", "build_functions", "convergence_measure", "LEGENDRE_CHECK", "legendre_singular",
           "legendre_jacobian"]


@dataclass(frozen=True)
class StepFunctions:
    """CasADi Functions of one scheme. Argument conventions (all column vectors):

    ``residual(z, x, u, p, h) -> r`` and ``jacobian(z, x, u, p, h) -> dr/dz``;
    ``step(x, zg, u, p, h) -> (x_next, zg_next, z, rnorm, inv)`` solves the residual by Newton
    (code-generable ``fast_newton``), then evaluates the update, the convergence measure reached
    (see ``convergence``), the invariants and the next Newton guess;
    ``init(d, p, h) -> (x0, zg0, consistency)`` maps initial data to the state;
    ``update``, ``invariants``: the next state and the invariants at (z, x, u, p, h).

    What the C driver calls is :meth:`c_functions`: ``<name>_residual -> (r, x_next, zg_next)``
    (the update and the next guess at the same iterate come almost free with the residual, so
    the converged step needs no further evaluation), ``<name>_jacobian``, ``<name>_invariants``
    and ``<name>_init`` — not ``step``, whose ``fast_newton`` would be a second copy of the
    residual and Jacobian — and, where the driver refactorises at every step
    (:attr:`fuse_first`), ``<name>_residual_jacobian -> (r, drdz)`` for each step's first
    iterate, where both are needed and share their subexpressions.

    A step is converged when every residual row satisfies |r_i| <= tol + rtol s_i, with
    s_i = sum_j |J_ij| max(1, |z_j|) the size of the row's terms (``rtol = 0``: absolute test).
    ``rnorm`` and the C driver's residuals are in units of tol: max_i w_i |r_i| with
    w_i = tol / (tol + rtol s_i) (see :func:`convergence_measure`).
    """

    eqs: DiscreteEquations
    residual: ca.Function
    init: ca.Function
    update: ca.Function
    warm: ca.Function
    newton_residual: ca.Function
    c_jacobian: ca.Function | None
    invariants: ca.Function
    invariant_sizes: dict[str, int]
    consistency_sizes: dict[str, int]
    tol: float
    max_iter: int
    rtol: float = 4e-15
    #: the C driver's Jacobian as column blocks ``<name>_jacobian<k>`` (dense, columns
    #: ``jacobian_columns[k]:jacobian_columns[k+1]``), or () for the one ``<name>_jacobian``
    jacobian_parts: tuple = ()
    jacobian_columns: tuple = ()
    #: keep the Newton factors from step to step (True/False), or None: decided by cost
    keep_factors: bool | None = None
    #: ``<name>_residual_jacobian(z, x, u, p, h) -> (r, drdz)``: both at one iterate (None: not built)
    residual_jacobian: ca.Function | None = None
    #: ``legendre(d, p, h) -> H``, the Jacobian of the equations' Legendre map at the initial data,
    #: where it is checked in Python (more than LEGENDRE_IN_C rows); None: checked by ``init``
    #: (its last consistency entry) or not at all
    legendre: ca.Function | None = None

    @functools.cached_property
    def keep_jacobian(self) -> bool:
        """Whether the C driver keeps the Newton matrix's factors from step to step: where a
        Jacobian and its LU cost more than KEEP_JACOBIAN_RATIO residuals and solves (operation
        counts), the few extra iterations of slightly stale factors are cheaper than new ones
        (``keep_factors`` overrides the choice)."""
        if self.keep_factors is not None:
            return bool(self.keep_factors)
        nz = self.sizes["z"]
        jac = sum(f.n_instructions() for f in (self.jacobian_parts or [self.c_jacobian or self.jacobian]))
        return jac + nz ** 3 / 3 > KEEP_JACOBIAN_RATIO * (self.newton_residual.n_instructions() + nz ** 2)

    @property
    def fuse_first(self) -> bool:
        """Whether the C driver evaluates each step's first residual and Jacobian as one call of
        ``<name>_residual_jacobian`` (``DMECH_RES_JAC``): where it refactorises at every step and
        the Jacobian is one function, both are needed at the first iterate and share most of their
        work (the double pendulum's trigonometric terms: a step 217 -> 175 ns, 2026-12-24)."""
        return self.residual_jacobian is not None and not self.jacobian_parts and not self.keep_jacobian

    def c_functions(self) -> list[ca.Function]:
        """The generated functions the C backend compiles (and the driver calls)."""
        jac = list(self.jacobian_parts) or [self.c_jacobian or self.jacobian]
        first = [self.residual_jacobian] if self.fuse_first else []
        functions = [self.newton_residual, *first, *jac, self.invariants, self.init]
        for f in functions:   # the driver reads dense vectors (generated C writes nonzeros only)
            sparse = [f.name_out(i) for i in range(f.n_out()) if not f.sparsity_out(i).is_dense()]
            if sparse:
                raise AssertionError(f"{f.name()}: outputs {sparse} are not dense (internal error)")
        return functions

    # The VM's Jacobian and Newton step are built when first used: the C backend compiles its
    # own (c_jacobian / the blocks) and never needs them, and for a 20-link Gauss rule their CSE
    # and the rootfinder took most of build_functions.
    @functools.cached_property
    def jacobian(self) -> ca.Function:
        """``jacobian(z, x, u, p, h) -> dr/dz`` (dense), the SX graph of the residual's."""
        f = self.residual
        args = f.sx_in()   # fresh symbols: the residual's graph in them by a symbolic call
        drdz = ca.cse(ca.densify(ca.jacobian(f.call(args)[0], args[0])))
        return ca.Function(f"{self.eqs.name}_jacobian", args, [drdz], f.name_in(), ["drdz"])

    @functools.cached_property
    def step(self) -> ca.Function:
        """``step(x, zg, u, p, h) -> (x_next, zg_next, z, rnorm, inv)`` (see the class notes)."""
        name, f = self.eqs.name, self.residual
        # fast_newton stops on an absolute residual (abstol) or step (abstolStep) test; where
        # round-off keeps the residual above tol, the step test (rtol on unknowns of size ~1)
        # ends it, and the measure computed below decides acceptance as in the C driver
        opts = {"abstol": self.tol, "abstolStep": float(self.rtol), "max_iter": self.max_iter,
                "error_on_fail": False}
        self._check_structural_rank()
        rf = ca.rootfinder(f"{name}_newton", "fast_newton", f, opts)
        X, ZG, U, P, H = (ca.MX.sym(n, f.sparsity_in(i)) for n, i in
                          (("x", 1), ("zg", 0), ("u", 2), ("p", 3), ("h", 4)))
        Z = rf(ZG, X, U, P, H)
        R = f(Z, X, U, P, H)
        rnorm = convergence_measure(R, self.jacobian(Z, X, U, P, H), Z, self.tol, self.rtol)
        return ca.Function(f"{name}_step", [X, ZG, U, P, H],
                           [self.update(Z, X, U, P, H), self.warm(Z, X, U, P, H), Z, rnorm,
                            self.invariants(Z, X, U, P, H)],
                           ["x", "zg", "u", "p", "h"], ["x_next", "zg_next", "z", "rnorm", "inv"])

    def _check_structural_rank(self) -> None:
        """Raise SolverError when dr/dz is singular at every state (its sparsity has rank < nz):
        CasADi's rootfinder would refuse it with an internal message."""
        J = self.residual.sparsity_jac(0, 0)
        nz = J.size2()
        rank = ca.sprank(J)
        if rank >= nz:
            return
        names = [str(s) for s in self.eqs.unknowns.flat()]
        unused = [names[j] for j in range(nz) if J.colind()[j + 1] == J.colind()[j]]
        which = f"unknowns {unused} appear in no residual row" if unused else "some rows repeat others"
        raise SolverError(
            f"{self.eqs.name}: the Newton matrix d(residual)/d(unknowns) is singular at every state (structural "
            f"rank {rank} of {nz}): {which}. E.g. a constraint that does not depend on the coordinates leaves "
            "its multiplier undetermined; check the model's constraints (the C backend reports this as a singular "
            "Newton matrix at step 0).", step=0)

    def compiled_jacobian(self, load) -> ca.Function:
        """``<name>_jacobian`` from a compiled library: ``load(fname)`` gives a generated function
        (e.g. ``Library.external``); column blocks are joined side by side."""
        name = f"{self.eqs.name}_jacobian"
        if not self.jacobian_parts:
            return load(name)
        J = self.c_jacobian
        ins = [ca.MX.sym(J.name_in(i), J.sparsity_in(i)) for i in range(J.n_in())]
        cols = ca.horzcat(*[load(part.name())(*ins) for part in self.jacobian_parts])
        return ca.Function(name, ins, [cols], J.name_in(), J.name_out())

    @property
    def sizes(self) -> dict[str, int]:
        e = self.eqs
        return {"x": e.state.size, "z": e.unknowns.size, "u": e.inputs.size, "p": len(e.params),
                "d": e.initial_data.size, "inv": sum(self.invariant_sizes.values()),
                "cons": sum(self.consistency_sizes.values())}

    def run_function(self, steps: int) -> ca.Function:
        """The whole ``steps``-step run as one CasADi Function (``mapaccum`` over ``step``).

        ``run(x0, zg0, U, p, h) -> (X, ZG, Z, R, INV)`` with one column per step.
        """
        acc = self.step.mapaccum("acc", steps, 2)
        x0, zg0 = ca.MX.sym("x0", self.step.size_in(0)), ca.MX.sym("zg0", self.step.size_in(1))
        U = ca.MX.sym("U", self.step.size1_in(2), steps)
        p, h = ca.MX.sym("p", self.step.size_in(3)), ca.MX.sym("h")
        out = acc(x0, zg0, U, ca.repmat(p, 1, steps), ca.repmat(h, 1, steps))
        return ca.Function(f"{self.eqs.name}_run{steps}", [x0, zg0, U, p, h], out,
                           ["x0", "zg0", "U", "p", "h"], ["X", "ZG", "Z", "R", "INV"])


def _sym(name: str, n: int) -> ca.SX:
    return ca.SX.sym(name, n)


def convergence_measure(r, J, z, tol: float, rtol: float):
    """The residual in units of tol: max_i w_i |r_i|, w_i = tol / (tol + rtol s_i), where
    s_i = sum_j |J_ij| max(1, |z_j|) is the size of row i's terms; converged when <= tol."""
    if r.numel() == 0:
        return ca.MX(0) if isinstance(r, ca.MX) else ca.SX(0)
    s = ca.mtimes(ca.fabs(J), ca.fmax(1, ca.fabs(z)))
    return ca.mmax(tol * ca.fabs(r) / (tol + rtol * s))


#: With ``block_ops > 0`` the Jacobian is generated as column blocks of about that many
#: operations, which compile in parallel (solvers._codegen) but repeat the subexpressions they
#: share. Measured on the idle machine (2026-12-16, blocks of one build timed interleaved with
#: one function), blocks cost step time everywhere and gcc time for the Gauss rules: 40-link
#: midpoint 6 blocks build 7.4 s / 99.6 us per step, 2 blocks 8.0 s / 93.6 us, one function
#: 10.6 s / 86.0 us; 20-link gauss2 8 blocks 10.0 s / 49.0 us, one function 7.4 s / 42.5 us
#: (gcc CPU 15.4 -> 7.9 s). So the default is one function: steps are what a user runs most.
JACOBIAN_BLOCK_OPS = 0
#: the C driver keeps the Newton matrix's factors across steps when a Jacobian and its LU cost
#: more than this many residuals and solves (StepFunctions.keep_jacobian)
KEEP_JACOBIAN_RATIO = 3.0


def jacobian_blocks(J: ca.Function, args: list, names: list, block_ops: int = JACOBIAN_BLOCK_OPS):
    """``J`` (an SX Function of ``args`` with one dense square output) as column blocks of
    about ``block_ops`` operations each: (parts, column offsets), or ((), ()) when it is small."""
    n_ops = J.n_instructions()
    nz = J.size2_out(0)
    k = min(nz, -(-n_ops // block_ops)) if block_ops > 0 else 1
    if k <= 1:
        return (), ()
    J_sx = J.call(args)[0]
    cuts = [round(i * nz / k) for i in range(k + 1)]
    parts = tuple(ca.Function(f"{J.name()}{b}", args, [ca.cse(ca.densify(J_sx[:, cuts[b]:cuts[b + 1]]))],
                              names, ["drdz"]) for b in range(k))
    return parts, tuple(cuts)


def _gradient_jacobian(T: Translator, functions, sig: tuple, rows: list, a_sym):
    """If the used functions of a group are first partials of one f by the group's own
    arguments (L's partials), their values and Jacobian from ``ca.hessian`` (symmetric: about
    30 % cheaper than the Jacobian of the gradient); else None."""
    group = [T.by_signature[sig][i] for i in rows]
    exprs = [functions[n].expr for n in group]
    if not exprs or not all(isinstance(e, sp.Derivative) and len(e.variables) == 1 for e in exprs):
        return None
    f = exprs[0].expr
    if any(e.expr != f or e.variables[0] not in sig for e in exprs):
        return None
    H, grad = ca.hessian(T.sx(f), a_sym)
    idx = [sig.index(e.variables[0]) for e in exprs]
    return grad[idx], H[idx, :]


def _node_structured(eqs: DiscreteEquations, env: dict, args: list, names: list):
    """``<name>_residual`` and ``<name>_jacobian`` for the C driver that evaluate each named
    function group (L and its partials) once per quadrature node, as a call of one generated
    function, instead of inlining a copy of it per node.

    The residual, update and guess are translated with the values of the named functions at each
    call site c as symbols w_c: R(z, ..., w), w_c = G(a_c(z, ...)). Then
    ``residual = R(z, ..., G(a_1), G(a_2), ...)`` and, by the chain rule through the nodes,
    ``dr/dz = dR/dz + dR/dw blockdiag(dG/da(a_c)) da/dz``: G and its Jacobian (the Hessian of L) are
    generated once, the outer algebra is sparse and small, and the dense (s n)^2 Jacobian of a
    Galerkin step is assembled by sparse products at run time instead of as (s n)^2 generated
    expressions (the 20-link gauss3 Jacobian had ~10^5 of them). Returns None when no function
    group is called at two or more sites (nothing to share) or the arguments of a call contain
    calls.
    """
    T = Translator(env, eqs.functions, calls_as_symbols=True)
    R = T(eqs.residual)
    x_next = T(eqs.update.flat())
    warm = T(eqs.warm_start.flat())
    sites = list(T.call_sites.values())
    per_sig: dict[tuple, list] = {}
    for sig, a, w in sites:
        per_sig.setdefault(sig, []).append((a, w))
    if not sites or max(len(v) for v in per_sig.values()) < 2:
        return None
    W = ca.vertcat(*[w for _, _, w in sites])
    if any(ca.depends_on(a, W) for _, a, _ in sites):
        return None
    outs = ca.vertcat(R, x_next, warm)
    used = set(ca.jacobian(outs, W).sparsity().get_col())   # which call values are used at all
    name = eqs.name
    z, prm = args[0], args[3]
    groups = {}                   # per signature: the entries used at any of its call sites
    for sig in per_sig:
        rows, o = set(), 0
        for sig2, a, w in sites:
            if sig2 == sig:
                rows |= {i for i in range(w.numel()) if o + i in used}
            o += w.numel()
        groups[sig] = sorted(rows)
    G, GJ = {}, {}
    for k, sig in enumerate(per_sig):
        rows = groups[sig]
        a_sym = T.signature_symbols(sig)
        g = T.signature_values(sig)[rows] if rows else ca.SX(0, 1)
        hess = _gradient_jacobian(T, eqs.functions, sig, rows, a_sym)
        g, dg = hess if hess is not None else (g, ca.jacobian(g, a_sym))
        # the named functions depend on their arguments and the parameters only
        G[sig] = ca.Function(f"{name}_node{k}", [a_sym, prm], [ca.cse(g)])
        GJ[sig] = ca.Function(f"{name}_node{k}_jac", [a_sym, prm], ca.cse([g, ca.densify(dg)]))
    w_used = [w[groups[sig]] if groups[sig] else ca.SX(0, 1) for sig, _, w in sites]
    Wu = ca.vertcat(*w_used)
    # the outer algebra as SX functions of (z, x, u, p, h) and the node values w; called from an
    # MX graph, so each node function stays one call of generated code (an SX function called
    # with SX arguments would be inlined again, which is what made this no smaller before)
    outer = ca.Function(f"{name}_outer", [*args, Wu], ca.cse([ca.densify(e) for e in (R, x_next, warm)]))
    node_args = ca.Function(f"{name}_node_args", args, [a for _, a, _ in sites])
    # per node c: dR/dw_c and da_c/dz, sparse (constant coefficients times h powers)
    used_sites = [(k, sig, a) for k, (sig, a, _) in enumerate(sites) if groups[sig]]
    Rw_c = [ca.jacobian(R, w_used[k]) for k, _, _ in used_sites]
    Az_c = [ca.jacobian(a, z) for _, _, a in used_sites]
    lin = ca.Function(f"{name}_outer_jac", [*args, Wu], ca.cse([ca.jacobian(R, z), *Rw_c, *Az_c]))
    mx = [ca.MX.sym(nm, a.sparsity()) for nm, a in zip(names, args)]
    a_mx = node_args(*mx)
    vals, hess = [], []
    for k, sig, _ in used_sites:
        g, dg = GJ[sig](a_mx[k], mx[3])
        vals.append(g)
        hess.append(dg)
    W_mx = ca.vertcat(*vals) if vals else ca.MX(0, 1)
    newton_residual = ca.Function(f"{name}_residual", mx,
                                  outer(*mx, ca.vertcat(*[G[sig](a_mx[k], mx[3]) for k, sig, _ in used_sites])
                                        if vals else ca.MX(0, 1)),
                                  names, ["r", "x_next", "zg_next"])
    # dr/dz = dR/dz + sum_c dR/dw_c (dG/da at node c) da_c/dz: products of sparse matrices at
    # run time (loops in the generated C), not (s n)^2 generated expressions
    lin_v = lin(*mx, W_mx)
    m = len(used_sites)
    J = ca.densify(lin_v[0])
    for c in range(m):
        J = J + ca.mtimes(lin_v[1 + c], ca.mtimes(hess[c], lin_v[1 + m + c]))
    jacobian = ca.Function(f"{name}_jacobian", mx, [J], names, ["drdz"])
    # both at one iterate from one evaluation of the nodes (G's values come with its Hessian)
    residual_jacobian = ca.Function(f"{name}_residual_jacobian", mx, [outer(*mx, W_mx)[0], J], names,
                                    ["r", "drdz"])
    return newton_residual, jacobian, residual_jacobian


#: name of the consistency entry that flags a singular Legendre map at the initial data
LEGENDRE_CHECK = "Legendre map"


def legendre_jacobian(eqs: DiscreteEquations, x0: ca.SX, d: ca.SX) -> ca.SX | None:
    """d(state blocks)/d(data blocks) of ``eqs.legendre`` at the initial data (e.g. dp0/dv0 =
    d2L/dv2), from the initial state ``x0(d)``; None when the equations name no Legendre map."""
    if eqs.legendre is None:
        return None
    rows_named, cols_named = eqs.legendre

    def indices(blocks, names):
        out, i = [], 0
        for n, size in blocks.sizes.items():
            if n in names:
                out += range(i, i + size)
            i += size
        return out

    rows, cols = indices(eqs.state, rows_named), indices(eqs.initial_data, cols_named)
    if not rows or len(rows) != len(cols):
        return None
    return ca.jacobian(x0[rows], d)[:, cols]


def legendre_singular(H: ca.SX) -> ca.SX:
    """1 where the square matrix ``H`` (a velocity Hessian, symmetric) is singular to working
    precision, else 0: a pivot of its factorisation is <= n eps max|H_ij| (an all-zero H
    included; the C driver's pivot test of the Newton matrix). Unrolled in SX, so the generated
    init function computes it in C. Up to :data:`LEGENDRE_PIVOTING` rows it is LU with partial
    pivoting; above, LDL^T without pivoting (n^3/6 operations: LU's row swaps are n^3 if_else
    nodes, which doubled the C of a 20-link chain), exact for the definite Hessians of mechanics
    and reporting as singular a symmetric H whose leading principal minor vanishes. NaN entries
    give 0 (the state's finiteness check reports them)."""
    n = H.size1()
    A = [[H[i, j] for j in range(n)] for i in range(n)]
    scale = ca.mmax(ca.fabs(H)) if n > 1 else ca.fabs(H[0, 0])
    pivots = []
    if n <= LEGENDRE_PIVOTING:
        for k in range(n):
            for i in range(k + 1, n):   # bring the largest |A[i][k]|, i >= k, to row k
                swap = ca.fabs(A[i][k]) > ca.fabs(A[k][k])
                for j in range(k, n):
                    a, b = A[k][j], A[i][j]
                    A[k][j], A[i][j] = ca.if_else(swap, b, a), ca.if_else(swap, a, b)
            pivot = A[k][k]
            pivots.append(pivot)
            inv = ca.if_else(pivot == 0, 0, 1 / pivot)
            for i in range(k + 1, n):
                f = A[i][k] * inv
                for j in range(k + 1, n):
                    A[i][j] = A[i][j] - f * A[k][j]
    else:
        # W[i][j] = L_ij d_j (row i of L D), so that each entry costs one multiply-add per term
        W = [[None] * n for _ in range(n)]
        Lf = [[None] * n for _ in range(n)]
        for k in range(n):
            for i in range(k, n):
                acc = A[i][k]
                for j in range(k):
                    acc = acc - W[i][j] * Lf[k][j]
                W[i][k] = acc
            dk = W[k][k]
            pivots.append(dk)
            inv = ca.if_else(dk == 0, 0, 1 / dk)
            for i in range(k + 1, n):
                Lf[i][k] = W[i][k] * inv
    smallest = ca.mmin(ca.fabs(ca.vertcat(*pivots))) if n > 1 else ca.fabs(pivots[0])
    return ca.if_else(smallest <= n * EPS * scale, 1, 0)


#: the size up to which :func:`legendre_singular` pivots
LEGENDRE_PIVOTING = 4

#: Legendre maps up to this size are checked inside the generated init (unrolled factorisation,
#: ~n^3/3 operations: a 10-link chain's init 399 -> 2344 operations); larger ones by numpy
#: (``StepFunctions.legendre``), whose cost is then small beside a run's
LEGENDRE_IN_C = 10


#: double precision's unit round-off (2^-52)
EPS = 2.0 ** -52


def build_functions(eqs: DiscreteEquations, *, tol: float = 1e-12, max_iter: int = 50,
                    rtol: float = 4e-15, node_calls: bool = False,
                    block_ops: int = JACOBIAN_BLOCK_OPS, keep_jacobian: bool | None = None) -> StepFunctions:
    """Translate ``eqs`` to CasADi once and assemble the step functions.

    A step is converged when every residual row satisfies |r_i| <= tol + rtol s_i (see
    :class:`StepFunctions`); ``rtol=0`` is the absolute test max|r| <= tol. ``node_calls``: the
    C driver's residual and Jacobian evaluate L's partials once per quadrature node as calls of
    one generated function (see :func:`_node_structured`) when they are used at two or more
    nodes; False inlines them (as the VM functions always do). ``block_ops``: the C driver's
    Jacobian is generated as column blocks of about that many operations (0: one function).
    ``keep_jacobian``: the C driver keeps the Newton factors from step to step (True), refactorises
    at every step (False), or chooses by the operation counts (None, see
    :attr:`StepFunctions.keep_jacobian`).
    """
    if not (isinstance(tol, (int, float)) and 0 < tol < float("inf")):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    if not (isinstance(rtol, (int, float)) and 0 <= rtol < 1):
        raise ValueError(f"rtol must be a number in [0, 1), got {rtol!r}")
    if keep_jacobian not in (None, True, False):
        raise ValueError(f"keep_jacobian must be True, False or None (chosen by cost), got {keep_jacobian!r}")
    name = eqs.name
    x, z, u = _sym("x", eqs.state.size), _sym("z", eqs.unknowns.size), _sym("u", eqs.inputs.size)
    p, h, d = _sym("p", len(eqs.params)), ca.SX.sym("h"), _sym("d", eqs.initial_data.size)

    def bind(symbols, vec):
        return {s: vec[i] for i, s in enumerate(symbols)}

    step_env = bind(eqs.state.flat(), x) | bind(eqs.unknowns.flat(), z) | bind(eqs.inputs.flat(), u) \
        | bind(eqs.params, p) | {eqs.h: h}
    T = Translator(step_env, eqs.functions)
    # ca.cse merges the common subexpressions that sympy's flattening of sums duplicated
    r = ca.cse(T(eqs.residual))
    x_next = T(eqs.update.flat())
    inv_exprs = [e for m in eqs.invariants.values() for e in m]
    inv = T(inv_exprs)
    warm = T(eqs.warm_start.flat())

    init_env = bind(eqs.initial_data.flat(), d) | bind(eqs.params, p) | {eqs.h: h}
    Ti = Translator(init_env, eqs.functions)
    x0 = Ti(eqs.initial_state.flat())
    zg0 = Ti(eqs.initial_guess.flat())
    cons = Ti([e for m in eqs.consistency.values() for e in m])
    consistency_sizes = {k: m.rows * m.cols for k, m in eqs.consistency.items()}
    hessian = legendre_jacobian(eqs, x0, d)
    legendre = None
    if hessian is not None and hessian.size1() <= LEGENDRE_IN_C:
        # one more consistency entry, computed by the generated init: 1 where the map is singular
        cons = ca.vertcat(cons, legendre_singular(hessian))
        consistency_sizes[LEGENDRE_CHECK] = 1
    elif hessian is not None:   # its factorisation would outgrow the rest of the C: numpy checks it
        legendre = ca.Function(f"{name}_legendre", [d, p, h], [ca.cse(hessian)], ["d", "p", "h"], ["H"])

    args, names = [z, x, u, p, h], ["z", "x", "u", "p", "h"]
    residual = ca.Function(f"{name}_residual", args, [r], names, ["r"])
    update = ca.Function(f"{name}_update", args, [x_next], names, ["x_next"])
    invariants = ca.Function(f"{name}_invariants", args, [inv], names, ["inv"])
    warm_f = ca.Function(f"{name}_warm", args, [warm], names, ["zg_next"])
    init = ca.Function(f"{name}_init", [d, p, h], [x0, zg0, cons], ["d", "p", "h"], ["x0", "zg0", "cons"])

    structured = _node_structured(eqs, step_env, args, names) if node_calls else None
    if structured is not None:
        c_residual, c_jacobian, c_residual_jacobian = structured
        parts, cols = (), ()
    else:
        c_residual = ca.Function(f"{name}_residual", args, ca.cse([r, x_next, warm]), names,
                                 ["r", "x_next", "zg_next"])
        drdz = ca.cse(ca.densify(ca.jacobian(r, z)))
        c_jacobian = ca.Function(f"{name}_jacobian", args, [drdz], names, ["drdz"])
        parts, cols = jacobian_blocks(c_jacobian, args, names, block_ops)
        c_residual_jacobian = None
    functions = StepFunctions(
        eqs=eqs, residual=residual, init=init, update=update, warm=warm_f,
        newton_residual=c_residual, c_jacobian=c_jacobian, invariants=invariants,
        invariant_sizes={k: m.rows * m.cols for k, m in eqs.invariants.items()},
        consistency_sizes=consistency_sizes,
        tol=tol, max_iter=max_iter, rtol=float(rtol), jacobian_parts=parts, jacobian_columns=cols,
        keep_factors=keep_jacobian, residual_jacobian=c_residual_jacobian, legendre=legendre)
    if c_residual_jacobian is None and not parts and not functions.keep_jacobian:
        # (built only where the driver uses it: its CSE is a second pass over the Jacobian)
        functions = dataclasses.replace(functions, residual_jacobian=ca.Function(
            f"{name}_residual_jacobian", args, ca.cse([r, drdz]), names, ["r", "drdz"]))
    if structured is None:   # the same graph serves the VM
        functions.__dict__["jacobian"] = c_jacobian
    return functions
