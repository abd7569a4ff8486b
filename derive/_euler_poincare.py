"""Reduced models on Q x G and their discrete Euler–Poincaré equations with advected parameters.

docs/design.md §1.2 (Ono, Fiori & Peng, arXiv:2501.12940). The reduced discrete Lagrangian of step k is

    l^d_k = h [ b0 l(eta_k, nu_k, xi_k, a_k) + b1 l(eta_{k+1}, nu^+_k, xi_k, a_{k+1}) ]

with nu^+_k = tau(-h xi_k) nu_k (the same velocity seen from the frame g_{k+1}):
'left' (b0, b1) = (1, 0) is the source's choice, 'right' = (0, 1), and 'trapezoid' = (1/2, 1/2)
is symmetric (reversing the step swaps the two terms), hence second order. Collecting the
variations (zeta_k = g_k^{-1} dg_k, w_k = g_k^{-1} dq_k) gives, with A = partials of l at the
first node and B at the second, D = the diamond terms and T, F body torques and forces,

    EP-xi:  (dtau^{-1}_{h xi_k})^* Xi_k - h b0 (D^A_k + T^A_k) - mu_k = 0,      Xi = b0 A_xi + b1 B_xi
    EP-eta: pi_k + h b0 (A_eta + F^A)_k - b0 A_nu,k - b1 L*_{tau(-h xi_k)} B_nu,k = 0

where the incoming momenta are carried as state:

    mu_{k+1} = (dtau^{-1}_{-h xi_k})^* Xi_k + h b1 (D^B_k + T^B_k)
    pi_{k+1} = b0 L*_{tau(h xi_k)} A_nu,k + b1 (h B_eta,k + B_nu,k + h F^B_k)

and g_{k+1} = g_k tau(h xi_k), a_{k+1} = tau(-h xi_k) a_k, eta_{k+1} = tau(-h xi_k)(eta_k + h nu_k).
For the left rule these are exactly (EP-xi), (EP-eta) of docs/design.md §1.2. dtau^{-1}, its dual, the
diamonds and L* all come from the group map and the representations.
"""
from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import sympy as sp

from ._equations import Blocks, DiscreteEquations, NamedFunction, step_key
from ._group_maps import GroupMap
from ._groups import ORIENTATION_CHECK, MatrixGroup, Representation
from ._errors import ModelError, name_problem, no_strings
from ._model import narrowing_problem, scalar_lagrangian, velocity_hessian_singular
from ._time import no_time_hint
from ._rules import Rule, get_rule
from ._symbols import internal, internals

__all__ = ["Advected", "Shape", "ReducedModel", "euler_poincare", "EP_RULES"]

#: Rules offered by :func:`euler_poincare`: name -> (b0, b1, order, symmetric).
EP_RULES: Mapping[str, tuple] = MappingProxyType({"left": (sp.S.One, sp.S.Zero, 1, False), "right": (sp.S.Zero, sp.S.One, 1, False),
            "trapezoid": (sp.S.Half, sp.S.Half, 2, True)})


@dataclass(frozen=True, eq=False)
class Advected:
    """An advected parameter a in a representation space: body value a_k = g_k^{-1} . a_spatial.

    Parameters
    ----------
    name : str
        Block name in the trajectory (e.g. ``"a"``, ``"Gamma"``).
    symbols : sequence of Symbol
        Body-frame components as they appear in the Lagrangian.
    representation : Representation
    spatial : sequence of Expr
        The fixed spatial value a_0 (may use parameters), e.g. e_3.
    """

    name: str
    symbols: Sequence[sp.Symbol]     # any sequence in, stored as tuples
    representation: Representation
    spatial: Sequence[sp.Expr]

    def __post_init__(self):
        no_strings((self.symbols, self.spatial), f"Advected {self.name!r}")   # before sympify
        object.__setattr__(self, "symbols", tuple(self.symbols))
        object.__setattr__(self, "spatial", tuple(sp.sympify(s) for s in self.spatial))


@dataclass(frozen=True, eq=False)
class Shape:
    """The vector space Q the group acts on: body position eta = g^{-1} q and body velocity
    nu = g^{-1} q_dot, with the representation giving the action."""

    eta: Sequence[sp.Symbol]     # any sequence in, stored as tuples
    nu: Sequence[sp.Symbol]
    representation: Representation

    def __post_init__(self):
        object.__setattr__(self, "eta", tuple(self.eta))
        object.__setattr__(self, "nu", tuple(self.nu))


def _same_group(a: MatrixGroup, b: MatrixGroup) -> bool:
    return a is b or (a.name == b.name and a.basis == b.basis)


@dataclass(frozen=True, eq=False)
class ReducedModel:
    """A mechanical system on Q x G reduced by its left G-symmetry: l(eta, nu, xi, a).

    Parameters
    ----------
    group : MatrixGroup
    xi : sequence of Symbol
        Body angular (algebra) velocity coordinates, ``group.dim`` of them.
    lagrangian : Expr
        The reduced Lagrangian l(eta, nu, xi, a; params).
    params : sequence of Symbol
    advected : sequence of Advected, optional
    shape : Shape, optional
    torques : sequence of Expr, optional
        Body-frame generalised forces on the algebra (one per xi), functions of
        (eta, nu, xi, a, inputs, params); virtual work <T, zeta>.
    forces : sequence of Expr, optional
        Body-frame forces on Q (one per eta); virtual work <F, w>.
    inputs : sequence of Symbol, optional
    name : str
    algebra_name : str
        Block name of xi in the equations and trajectories (e.g. ``"omega"``).
    kelvin_noether : dict name -> sequence of Expr, optional
        Equivariant maps K(a) into the algebra g (= g**), one entry per xi, written in the advected
        symbols and params: K(rho(g) a) = Ad_g K(a) for every g (checked at a random element).
        Each gives the discrete Kelvin–Noether quantity <K(a_k), mu_k> and its balance law as
        invariants (see :func:`euler_poincare`). A parameter ``c`` of the theorem's manifold C is
        declared as an advected parameter that l does not depend on. K(a) = a is added
        automatically for every advected a whose representation is Ad (e.g. R^3 under SO(3)).

    Raises
    ------
    ModelError
        Listing every problem found (wrong counts, mismatched representation sizes, a Lagrangian
        without xi dependence, undeclared symbols, a singular velocity Hessian, ...).
    """

    group: MatrixGroup
    xi: Sequence[sp.Symbol]     # any sequence in (the docs pass lists), stored as tuples
    lagrangian: sp.Expr
    params: Sequence[sp.Symbol] = ()
    advected: Sequence[Advected] = ()
    shape: Shape | None = None
    torques: Sequence[sp.Expr] = ()
    forces: Sequence[sp.Expr] = ()
    inputs: Sequence[sp.Symbol] = ()
    name: str = "reduced"
    algebra_name: str = "xi"
    kelvin_noether: "dict[str, Sequence[sp.Expr]] | tuple" = ()

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        for k in ("xi", "lagrangian", "params", "torques", "forces", "inputs"):
            no_strings(getattr(self, k), f"ReducedModel {k}=")   # sympify would run a string as code
        kn = self.kelvin_noether
        kn = kn.items() if isinstance(kn, Mapping) else (kn or ())
        no_strings([v for _, v in kn], "ReducedModel kelvin_noether=")
        set_("kelvin_noether", tuple((str(k), tuple(sp.sympify(e) for e in v)) for k, v in kn))
        for k in ("xi", "params", "advected", "torques", "forces", "inputs"):
            set_(k, tuple(getattr(self, k) or ()))
        ell, problem = scalar_lagrangian(self.lagrangian, "l(xi, eta, nu, a; params)")
        if problem:
            raise ModelError(f"ReducedModel {self.name!r}", [problem])
        set_("lagrangian", ell)
        set_("torques", tuple(sp.sympify(t) for t in self.torques))
        set_("forces", tuple(sp.sympify(f) for f in self.forces))
        problems: list[str] = []
        G = self.group
        if not isinstance(G, MatrixGroup):
            raise ModelError(f"ReducedModel {self.name!r}", [f"group must be a MatrixGroup, got {type(G).__name__}"])
        if problem := name_problem(self.name):
            problems.append(problem)
        shape_syms = [*self.shape.eta, *self.shape.nu] if isinstance(self.shape, Shape) else []
        advected_syms = [x for a in self.advected if isinstance(a, Advected) for x in a.symbols]
        for syms, what in ((self.xi, "algebra velocities xi"), (self.inputs, "inputs"),
                           (advected_syms, "advected quantities"), (shape_syms, "shape variables")):
            if problem := narrowing_problem(syms, what, None):   # they range over R: see Model
                problems.append(problem)
        if len(self.xi) != G.dim:
            problems.append(f"{len(self.xi)} algebra symbols xi given but {G.name} has dimension {G.dim}; "
                            f"give one per basis element")
        sh = self.shape
        if sh is not None:
            if not isinstance(sh, Shape):
                problems.append("shape must be a derive.Shape(eta, nu, representation)")
                sh = None
            else:
                if len(sh.eta) != len(sh.nu):
                    problems.append(f"shape: eta has {len(sh.eta)} symbols but nu has {len(sh.nu)}")
                if len(sh.eta) != sh.representation.dim:
                    problems.append(f"shape: the representation acts on R^{sh.representation.dim} but eta has "
                                    f"{len(sh.eta)} symbols")
                if not _same_group(sh.representation.group, G):
                    problems.append(f"shape: the representation is of {sh.representation.group.name}, not {G.name}")
        names = [self.algebra_name, "g", "mu", "pi", "eta", "nu"]
        for adv in self.advected:
            if not isinstance(adv, Advected):
                problems.append("advected entries must be derive.Advected(name, symbols, representation, spatial)")
                continue
            r = adv.representation
            if len(adv.symbols) != r.dim:
                problems.append(f"advected {adv.name!r}: the representation acts on R^{r.dim} but "
                                f"{len(adv.symbols)} symbols are given")
            if len(adv.spatial) != r.dim:
                problems.append(f"advected {adv.name!r}: spatial value has {len(adv.spatial)} entries, expected {r.dim}")
            if not _same_group(r.group, G):
                problems.append(f"advected {adv.name!r}: the representation is of {r.group.name}, not {G.name}")
            extra = set().union(*[s.free_symbols for s in adv.spatial]) - set(self.params)
            if extra:
                problems.append(f"advected {adv.name!r}: spatial value uses undeclared symbols {sorted(map(str, extra))}")
            if adv.name in names or not adv.name.isidentifier():
                problems.append(f"advected name {adv.name!r} clashes with another block or is not an identifier")
            names.append(adv.name)
        adv_syms = [s for a in self.advected if isinstance(a, Advected) for s in a.symbols]
        eta = list(sh.eta) if sh else []
        nu = list(sh.nu) if sh else []
        all_syms = [*self.xi, *eta, *nu, *adv_syms, *self.params, *self.inputs]
        bad = [s for s in all_syms if not isinstance(s, sp.Symbol)]
        if bad:
            problems.append(f"xi, eta, nu, advected symbols, params and inputs must be plain Symbols; not symbols: {bad}")
        dup = sorted({str(s) for s in all_syms if all_syms.count(s) > 1})
        if dup:
            problems.append(f"symbols used in more than one role: {dup}")
        state_syms = set(self.xi) | set(eta) | set(nu) | set(adv_syms)
        extra = self.lagrangian.free_symbols - state_syms - set(self.params)
        if extra:
            problems.append(f"the Lagrangian uses undeclared symbols {sorted(map(str, extra))}; add them to "
                            "params= (or declare them as xi, shape or advected symbols)"
                            + no_time_hint(extra, "euler_poincare"))
        if self.xi and not (self.lagrangian.free_symbols & set(self.xi)):
            problems.append("the Lagrangian does not depend on the algebra velocities xi; there is no "
                            "rotational dynamics to derive")
        if self.torques and len(self.torques) != G.dim:
            problems.append(f"torques has {len(self.torques)} entries, expected {G.dim} (one per xi)")
        if self.forces and len(self.forces) != len(eta):
            problems.append(f"forces has {len(self.forces)} entries, expected {len(eta)} (one per eta)")
        if self.inputs and not (self.torques or self.forces):
            problems.append("inputs given but no torques or forces; inputs enter only through them")
        for label, exprs in (("torques", self.torques), ("forces", self.forces)):
            for i, e in enumerate(exprs):
                ex = e.free_symbols - state_syms - set(self.params) - set(self.inputs)
                if ex:
                    problems.append(f"{label}[{i}] uses undeclared symbols {sorted(map(str, ex))}"
                                    + no_time_hint(ex, "euler_poincare"))
        problems += _check_kelvin_noether(self, adv_syms)
        if not problems:
            vel = [*self.xi, *nu]
            if velocity_hessian_singular(self.lagrangian, [*eta, *adv_syms], vel, self.params):
                problems.append("the Hessian of l in (xi, nu) is singular: the discrete Legendre map is not "
                                "invertible and Newton's method cannot solve the step")
        if problems:
            raise ModelError(f"ReducedModel {self.name!r}", problems)

    @property
    def eta(self) -> tuple[sp.Symbol, ...]:
        return self.shape.eta if self.shape else ()

    @property
    def nu(self) -> tuple[sp.Symbol, ...]:
        return self.shape.nu if self.shape else ()

    @property
    def slots(self) -> tuple[sp.Symbol, ...]:
        """Arguments of l in order (eta, nu, xi, advected...)."""
        return (*self.eta, *self.nu, *self.xi, *[s for a in self.advected for s in a.symbols])


def _equivariance_defect(G: MatrixGroup, advected, K: sp.Matrix, params, seed: int = 11) -> float:
    """max |K(rho(g) a) - Ad_g K(a)| at a random exact group element g, advected values a and
    parameter values (30 digits): zero for an equivariant K."""
    rng = random.Random(seed)
    rnd = lambda: sp.Rational(rng.randint(-9, 9), rng.randint(1, 9))  # noqa: E731
    g = G.random_element(rng)
    at = {p: rnd() for p in params}
    moved = {}
    for adv in advected:
        a = sp.Matrix([rnd() for _ in adv.symbols])
        at |= dict(zip(adv.symbols, a))
        moved |= dict(zip(adv.symbols, adv.representation(g) * a))
    moved |= {p: v for p, v in at.items() if p not in moved}
    diff = K.xreplace(moved) - G.Ad(g) * K.xreplace(at)
    return max((abs(complex(sp.N(d, 30))) for d in diff), default=0.0)


def _check_kelvin_noether(m: "ReducedModel", adv_syms) -> list[str]:
    problems = []
    allowed = set(adv_syms) | set(m.params)
    for name, K in m.kelvin_noether:
        where = f"kelvin_noether[{name!r}]"
        if not name.isidentifier() or name.endswith("_source"):
            problems.append(f"{where}: the name must be an identifier not ending in '_source' (it names the "
                            "invariants kelvin_noether_<name> and kelvin_noether_<name>_source)")
        if len(K) != m.group.dim:
            problems.append(f"{where} has {len(K)} entries; K maps into the algebra: give {m.group.dim} (one per xi)")
            continue
        extra = set().union(*[e.free_symbols for e in K]) - allowed
        if extra:
            problems.append(f"{where} uses {sorted(map(str, extra))}; K(a) may use only advected symbols and params")
            continue
        if _equivariance_defect(m.group, m.advected, sp.Matrix(K), m.params) > 1e-20:
            problems.append(f"{where} is not equivariant: K(rho(g) a) != Ad_g K(a) at a random g, so "
                            "<K(a_k), mu_k> obeys no Kelvin–Noether law; build K from the advected "
                            "parameters so that it moves with the body, for all their values (e.g. a "
                            "homogeneous point (c, w) enters as c and w, not as c alone)")
    return problems


def _kelvin_noether_maps(m: "ReducedModel") -> list[tuple[str, sp.Matrix]]:
    """The model's maps K, after K(a) = a for every advected a whose representation is Ad."""
    out = {}
    G = m.group
    for adv in m.advected:
        if adv.representation.dim == G.dim:
            g = G.random_element(random.Random(5))
            if adv.representation(g) == G.Ad(g):
                out[adv.name] = _col(adv.symbols)
    out |= {k: _col(v) for k, v in m.kelvin_noether}
    return list(out.items())


def _col(xs) -> sp.Matrix:
    return sp.Matrix(list(xs)) if len(xs) else sp.zeros(0, 1)


def _rule_weights(rule) -> tuple[str, sp.Expr, sp.Expr, int, bool]:
    if isinstance(rule, str) and rule in EP_RULES:
        return (rule, *EP_RULES[rule])
    r: Rule = get_rule(rule)
    nodes = dict(zip(r.nodes, r.weights))
    if r.degree == 1 and set(nodes) <= {0, 1}:
        return r.name, nodes.get(0, sp.S.Zero), nodes.get(1, sp.S.Zero), r.order, r.symmetric
    raise ValueError(f"euler_poincare supports the rules {sorted(EP_RULES)} (quadrature at the frames "
                     f"g_k, g_k+1); {r.name!r} needs an intermediate frame and is not offered")


def euler_poincare(model: ReducedModel, tau: GroupMap, rule: "str | Rule" = "left",
                   name: str | None = None, *, kelvin_noether_source: bool = False) -> DiscreteEquations:
    """Discrete Euler–Poincaré equations with advected parameters (Ono, Fiori & Peng, arXiv:2501.12940).

    Parameters
    ----------
    model : ReducedModel
    tau : GroupMap
        The group difference map (``derive.cayley(G)``, ``derive.expmap(G)``, ``derive.group_map``).
    rule : {'left', 'right', 'trapezoid'}
        'left' is the source's l^d = h l(eta_k, nu_k, xi_k, a_k) (order 1); 'trapezoid' averages
        it with the same Lagrangian seen from g_{k+1} (symmetric, order 2).
    name : str, optional
        Names the generated code (default: the model's name).
    kelvin_noether_source : bool
        Also report the right-hand side of each Kelvin–Noether balance law as an invariant
        (``kelvin_noether_<name>_source``). Off by default: invariants are evaluated at every
        step, and the source costs more than the rest of the Kelvin–Noether work (vehicle: ~55
        CasADi instructions per step for the left rule, ~110 for the trapezoid, against ~6 for I_k).

    Returns
    -------
    DiscreteEquations
        State ``g`` (free entries of g_k), advected blocks, ``eta``, ``mu`` (incoming algebra
        momentum), ``pi`` (incoming shape momentum); unknowns ``<algebra_name>`` and ``nu``;
        initial data ``g`` (the full matrix), ``<algebra_name>`` and, with a shape space,
        ``eta``, ``nu`` (continuous velocities; the momenta come from the continuous Legendre
        transform mu_0 = dl/dxi, pi_0 = dl/dnu). Invariants: ``energy``, ``spatial_momentum``
        Ad*_{g_k^{-1}} (dtau^{-1}_{h xi_k})^* Xi_k, ``group_defect`` and, with a shape space,
        ``position`` q_k = g_k . eta_k; per equivariant map K (the model's ``kelvin_noether``
        and K(a) = a for advected parameters in the adjoint representation) the discrete
        Kelvin–Noether quantity ``kelvin_noether_<name>`` I_k = <K(a_k), mu_k> and
        (with ``kelvin_noether_source=True``) ``kelvin_noether_<name>_source`` S_k, with
        I_{k+1} - I_k = S_k exactly:
        S_k = <K(a_k), h b0 (D^A + T^A)> + <K(a_{k+1}), h b1 (D^B + T^B)>, D the diamond terms
        dl/da <> a + dl/deta <> eta + dl/dnu <> nu and T the body torques at the frames k (A) and
        k+1 (B) of the step (derivation in docs/lie_groups.md). ``energy`` uses the rule's
        weights over the two frames.

    Examples
    --------
    >>> from dmech import derive
    >>> ex = derive.models.free_rigid_body()
    >>> eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="left")
    >>> eqs.unknowns.names, eqs.state.names
    (('omega',), ('g', 'mu'))
    """
    if not isinstance(model, ReducedModel):
        raise TypeError(f"euler_poincare takes a ReducedModel, got {type(model).__name__}")
    if not isinstance(tau, GroupMap) or not _same_group(tau.group, model.group):
        raise ModelError(f"euler_poincare({model.name!r})", [
            f"tau must be a GroupMap of {model.group.name} (derive.cayley(G), derive.expmap(G) or "
            "derive.group_map(G, ...))"])
    rule_name, b0, b1, order, symmetric = _rule_weights(rule)
    G, m = model.group, model
    h = internal("h", positive=True)
    xi, eta, nu = _col(m.xi), _col(m.eta), _col(m.nu)
    nq = eta.rows
    Q = m.shape.representation if m.shape else None

    # Named functions: l and its partials, derivatives taken in CasADi at compile time.
    slots = m.slots
    fns = {"ell": NamedFunction(slots, m.lagrangian)}
    for s in slots:
        fns[f"dell_d{s}"] = NamedFunction(slots, sp.Derivative(m.lagrangian, s))
    ell = sp.Function("ell", real=True)
    dell = {s: sp.Function(f"dell_d{s}", real=True) for s in slots}

    def partials(at: dict):
        """(l, l_eta, l_nu, l_xi, [l_a per advected]) at the slot values ``at``."""
        args = [at.get(s, s) for s in slots]
        d = lambda syms: _col([dell[s](*args) for s in syms])  # noqa: E731
        return ell(*args), d(m.eta), d(m.nu), d(m.xi), [d(a.symbols) for a in m.advected]

    def subs(exprs, at):
        return _col([e.xreplace(at) for e in exprs]) if exprs else None

    T_plus, T_minus = tau.applied("tau", h * xi), tau.applied("tau", -h * xi)
    fns |= tau.functions
    adv_now = [_col(a.symbols) for a in m.advected]
    adv_next = [a.representation(T_minus) * av for a, av in zip(m.advected, adv_now)]
    eta_next = Q(T_minus) * (eta + h * nu) if Q else eta
    nu_plus = Q(T_minus) * nu if Q else nu

    node0 = {}
    node1 = dict(zip(m.eta, eta_next)) | dict(zip(m.nu, nu_plus)) | \
        {s: e for a, an in zip(m.advected, adv_next) for s, e in zip(a.symbols, an)}

    def diamonds(l_eta, l_nu, l_a, at_eta, at_nu, at_a):
        D = sp.zeros(G.dim, 1)
        for a, la, av in zip(m.advected, l_a, at_a):
            D += a.representation.diamond(la, av)
        if Q:
            D += Q.diamond(l_eta, at_eta) + Q.diamond(l_nu, at_nu)
        return D

    zero_g, zero_q = sp.zeros(G.dim, 1), sp.zeros(nq, 1)
    Xi = zero_g
    res_xi, mu_next_extra = zero_g, zero_g
    src_A = zero_g          # h b0 (D^A + T^A): the body momentum's change within step k, at frame k
    res_eta, pi_next = zero_q, zero_q
    u_syms = m.inputs
    if b0 != 0:
        _, A_eta, A_nu, A_xi, A_a = partials(node0)
        DA = diamonds(A_eta, A_nu, A_a, eta, nu, adv_now)
        TA = subs(m.torques, node0)
        src_A = h * b0 * (DA + (TA if TA is not None else zero_g))
        res_xi = res_xi - src_A
        Xi = Xi + b0 * A_xi
        if Q:
            FA = subs(m.forces, node0)
            res_eta = res_eta + h * b0 * (A_eta + (FA if FA is not None else zero_q)) - b0 * A_nu
            pi_next = pi_next + b0 * Q.cotangent_lift(T_plus, A_nu)
    if b1 != 0:
        _, B_eta, B_nu, B_xi, B_a = partials(node1)
        DB = diamonds(B_eta, B_nu, B_a, eta_next, nu_plus, adv_next)
        TB = subs(m.torques, node1)
        mu_next_extra = h * b1 * (DB + (TB if TB is not None else zero_g))
        Xi = Xi + b1 * B_xi
        if Q:
            FB = subs(m.forces, node1)
            res_eta = res_eta - b1 * Q.cotangent_lift(T_minus, B_nu)
            pi_next = pi_next + b1 * (h * B_eta + B_nu + h * (FB if FB is not None else zero_q))

    mu = _col(internals(f"mu_{i + 1}" for i in range(G.dim)))
    pi = _col(internals(f"pi_{i + 1}" for i in range(nq)))
    if tau.dtau_inv_matrix is not None:     # closed-form dtau^{-1} (Cayley, exp)
        y = tau.applied("dtau_inv", h * xi).T * Xi          # (dtau^{-1}_{h xi})^* Xi
        res_xi = y + res_xi - mu
        mu_next = tau.applied("dtau_inv", -h * xi).T * Xi + mu_next_extra
    else:
        # Inverse-free form for user maps: (dtau^{-1}_{h xi})^* Xi = y := mu + h b0 (D^A + T^A) is
        # Xi = dtau_{h xi}^T y, and dtau^{-1}_{-xi} = dtau^{-1}_xi o Ad_{tau(xi)} gives
        # (dtau^{-1}_{-h xi})^* Xi = Ad_{tau(h xi)}^T y. dtau comes from CasADi's AD of tau.
        y = mu - res_xi
        res_xi = Xi - tau.applied("dtau", h * xi).T * y
        Ad_plus = sp.Matrix.hstack(*[G.vee(T_plus * E * T_minus) for E in G.basis])
        mu_next = Ad_plus.T * y + mu_next_extra
    if Q:
        res_eta = res_eta + pi

    # Group element: state holds its free entries; initial data the full matrix.
    gsym = sp.Matrix(G.size, G.size, lambda i, j: internal(f"g_{i + 1}_{j + 1}"))
    g_state = [gsym[i, j] for i, j in G.free_entries]
    g = G.element(g_state)
    g_next = G.free_of(g * T_plus)

    an = m.algebra_name
    state = [("g", g_state)] + [(a.name, a.symbols) for a in m.advected]
    update = [("g", g_next)] + [(a.name, list(e)) for a, e in zip(m.advected, adv_next)]
    if Q:
        state.append(("eta", m.eta))
        update.append(("eta", list(eta_next)))
    state.append(("mu", list(mu)))
    update.append(("mu", list(mu_next)))
    if Q:
        state.append(("pi", list(pi)))
        update.append(("pi", list(pi_next)))
    unknowns = [(an, m.xi)] + ([("nu", m.nu)] if Q else [])
    residual = sp.Matrix.vstack(res_xi, res_eta) if Q else res_xi

    # Initial data -> state: a_0 = g_0^{-1} . a_spatial; continuous Legendre transform.
    g_inv0 = G.inverse(gsym)
    a0 = [a.representation(g_inv0) * _col(a.spatial) for a in m.advected]
    at0 = {s: e for a, av in zip(m.advected, a0) for s, e in zip(a.symbols, av)}
    _, l_eta0, l_nu0, l_xi0, _ = partials(at0)
    init = [("g", [gsym[i, j] for i, j in G.free_entries])] + [(a.name, list(av)) for a, av in zip(m.advected, a0)]
    if Q:
        init.append(("eta", m.eta))
    init.append(("mu", list(l_xi0)))
    if Q:
        init.append(("pi", list(l_nu0)))
    data = [("g", list(gsym)), (an, m.xi)] + ([("eta", m.eta), ("nu", m.nu)] if Q else [])

    # Diagnostics at step k.
    # Energy with the rule's own quadrature weights over the two frames: xi_k is the velocity of
    # [t_k, t_k+1], and the symmetric rule's energy is the average of the frames (l at a_k alone left
    # an O(h) offset with advected potentials, spoiling the trapezoid's order 2). The one-sided
    # rules, of order 1, use their own frame only: the second frame nearly doubled the invariant
    # instructions of every step (underwater vehicle, 224 -> 417) and gains nothing at order 1.
    energy = sp.S.Zero
    for weight, node, nu_at in ((b0, node0, nu), (b1, node1, nu_plus)):
        if weight != 0:
            l_n, _, N_nu, N_xi, _ = partials(node)
            energy += weight * ((N_xi.T * xi)[0, 0] + ((N_nu.T * nu_at)[0, 0] if Q else 0) - l_n)
    # Full discrete momentum map of the left G-action on (g, q) from the state (incoming momenta):
    # <J, zeta> = <mu, Ad_{g^-1} zeta> + <p, zeta . q> with q = g . eta, p = rho(g)^{-T} pi (the
    # q x p term for SO(3) on R^3). Its components along the isotropy of the advected spatial
    # values are conserved (exactly by a discrete Noether theorem; to solver tolerance in practice).
    spatial = G.Ad(G.inverse(g)).T * mu
    if Q:
        q_s, p_s = Q(g) * eta, Q(G.inverse(g)).T * pi
        spatial += sp.Matrix([(p_s.T * A * q_s)[0, 0] for A in Q.algebra])
    invariants = {"energy": sp.Matrix([energy]), "spatial_momentum": spatial}
    # Casimirs of the Lie–Poisson bracket on so(3)* x R^3 (heavy top): |a| and <mu, a> per advected
    # vector in the defining representation of SO(3).
    if G.family == "SO3" and not Q:
        for a, av in zip(m.advected, adv_now):
            if a.representation.dim == 3 and tuple(a.representation.algebra) == tuple(G.basis):
                invariants[f"casimir_norm_{a.name}"] = sp.Matrix([sp.sqrt((av.T * av)[0, 0])])
                invariants[f"casimir_mu_dot_{a.name}"] = sp.Matrix([(mu.T * av)[0, 0]])
    defect = G.defect(g)
    # Discrete Kelvin–Noether theorem: for K equivariant, K(a_k) = Ad_{g_k^-1} K(a_0), so
    # I_k = <K(a_k), mu_k> = <K(a_0), Ad*_{g_k^-1} mu_k> and, from EP-xi and the momentum update,
    # I_{k+1} - I_k = <K(a_k), h b0 (D^A + T^A)_k> + <K(a_{k+1}), h b1 (D^B + T^B)_k>   (exact).
    at_next = {s: e for a, an in zip(m.advected, adv_next) for s, e in zip(a.symbols, an)}
    for kn_name, K in _kelvin_noether_maps(m):
        invariants[f"kelvin_noether_{kn_name}"] = sp.Matrix([(K.T * mu)[0, 0]])
        if kelvin_noether_source:
            invariants[f"kelvin_noether_{kn_name}_source"] = sp.Matrix(
                [(K.T * src_A)[0, 0] + (K.xreplace(at_next).T * mu_next_extra)[0, 0]])
    if defect.rows:
        invariants["group_defect"] = defect
    if Q:
        invariants["position"] = Q(g) * eta
    consistency = {f"group constraint g0 in {G.name}": sp.Matrix([*G.fixed_violation(gsym), *G.defect(gsym)])}
    orientation = G.orientation_defect(gsym)
    if orientation.rows:   # R^T R = I holds for reflections too
        consistency[f"{ORIENTATION_CHECK} in {G.name} (det R = +1)"] = orientation

    notes = (f"l^d_k = h [{b0} l(frame k) + {b1} l(frame k+1)], rule {rule_name}",
             "mu, pi: incoming momenta (dtau^{-1}_{-h xi_{k-1}})^* Xi_{k-1} + ..., see derive._euler_poincare",
             "mu_0 = dl/dxi, pi_0 = dl/dnu at the initial data (continuous Legendre transform)",
             f"group difference map: {tau.name}")
    return DiscreteEquations(
        name=name or m.name,
        scheme=f"euler_poincare[{tau.name}]",
        reference="Ono, Fiori & Peng, arXiv:2501.12940; docs/design.md §1.2",
        rule=rule_name,
        order=order,
        h=h,
        state=Blocks.from_pairs(state),
        unknowns=Blocks.from_pairs(unknowns),
        inputs=Blocks.of(u=u_syms) if u_syms else Blocks(),
        params=m.params,
        residual=residual,
        update=Blocks.from_pairs(update),
        invariants=invariants,
        initial_data=Blocks.from_pairs(data),
        initial_state=Blocks.from_pairs(init),
        initial_guess=Blocks.from_pairs(unknowns),
        warm_start=Blocks.from_pairs(unknowns),
        consistency=consistency,
        notes=notes,
        functions=fns,
        # the trapezoid l^d_k is symmetric under reversal (tau(-xi) = tau(xi)^{-1}, checked for
        # every group map): the step is its own adjoint
        adjoint=step_key(f"euler_poincare[{tau.name}]", rule_name) if symmetric else None,
        # mu_0 = dl/dxi (and pi_0 = dl/dnu) must keep xi_0 (and nu_0)
        legendre=(("mu", "pi"), (an, "nu")) if Q else (("mu",), (an,)),
        forced=bool(m.torques or m.forces),
    )
