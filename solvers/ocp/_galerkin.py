"""High-order Galerkin DMOC: Gauss–Legendre discrete Lagrangians with controls at the quadrature nodes.

The discrete Lagrangian of a Galerkin rule with s Gauss nodes c_i and weights b_i,
L_d = h sum_i b_i L(q(c_i h), q'(c_i h)) on a degree-s polynomial q through q_k, s - 1 interior
points and q_{k+1} (``derive.discrete_lagrangian``, rules ``gauss2``/``gauss3``), is of order 2s.
The controls are discretised **at the quadrature nodes**: u_k^i = u(t_k + c_i h), i = 1..s, enter
the discrete forces f_j = h sum_i b_i phi_ij F(q_i, v_i, u_k^i) and the running cost
h sum_i b_i l(q_i, v_i, u_k^i), with the same quadrature as L_d. This is the discretisation of
Campos, Ober-Blöbaum & Trélat (DCDS-A 35(9), 2015) and Ober-Blöbaum & Saake (Adv. Comput. Math.
41, 2015): with controls where the quadrature samples the forces, the discrete necessary
conditions are a symplectic partitioned Runge–Kutta discretisation of the Pontryagin boundary
value problem (discretisation and dualisation commute), so states, controls and adjoints converge
at the order of the integrator. A control held constant over the step (as in the midpoint DMOC)
approximates a smooth optimal control only to O(h) and caps the cost error at O(h^2) whatever the
rule: the order 2s needs the s node values.

Velocities in costs and path constraints are the polynomial's derivative at the node (exact for
the discrete curve, no finite differences); path constraints hold at every quadrature node;
state bounds at the mesh nodes t_k, as in the midpoint DMOC. Holonomic and nonholonomic
constraints and Lie groups are not covered (on Lie groups the trapezoid rule of the
state-and-unknowns transcription stays).
"""
from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import sympy as sp

from dmech.derive import DiscreteEquations, Model, ModelError, discrete_lagrangian, euler_lagrange, get_rule
from dmech.derive._equations import Blocks

from dmech.solvers._cache import BoundedCache
from dmech.solvers._translate import Translator
from ._spec import ProblemSpec, StepSymbols
from ._transcription import PositionDMOC, block_offsets, clock_time

__all__ = ["GalerkinDMOC", "galerkin_equations", "GALERKIN_RULES"]

GALERKIN_RULES = ("gauss1", "gauss2", "gauss3")


_RULES: BoundedCache = BoundedCache(len(GALERKIN_RULES))


def cached_rule(name: str):
    """The Gauss–Legendre rule (its nodes and weights take sympy seconds to build; Rule is frozen)."""
    return _RULES.get(name, lambda: get_rule(name))


def galerkin_equations(model: Model, rule: str = "gauss2") -> tuple[DiscreteEquations, tuple]:
    """The discrete Euler–Lagrange step of ``model`` with ``rule``, inputs at the quadrature nodes.

    Returns the waist (state (q, p), unknowns q_next and the interior points, inputs
    u_k^1..u_k^s node by node) and the node-input symbols as a tuple (s, n_u) of tuples.
    Everything else (initial data, Legendre map, guesses, energy diagnostic) is
    ``derive.euler_lagrange(model, rule)``'s.
    """
    if not isinstance(model, Model):
        raise TypeError(f"the Galerkin DMOC takes a derive.Model, got {type(model).__name__}")
    if rule not in GALERKIN_RULES:
        raise ValueError(f"rule must be one of {GALERKIN_RULES} for the Galerkin DMOC, got {rule!r}; the "
                         "midpoint DMOC takes derive.euler_lagrange(model, 'midpoint')")
    if model.holonomic or model.nonholonomic:
        raise ModelError(f"Galerkin DMOC ({model.name!r})", [
            "holonomic and nonholonomic constraints are not supported by the Galerkin DMOC; use "
            "TrajectoryProblem(derive.euler_lagrange(model, rule), ...) or derive.lagrange_dalembert(...)"])
    R = cached_rule(rule)
    base = euler_lagrange(model, R)
    q, n, s = model.q, model.n, len(R.nodes)
    h = base.h
    q_next = base.unknowns["q_next"]
    interior = [base.unknowns[f"q_c{j}"] for j in range(1, R.degree)]
    points = [q, *interior, q_next]
    tk = base.clock   # t_k of a non-autonomous model (None otherwise): L and F at t_k + c_i h
    Ld = discrete_lagrangian(model, R, points, h, tk)
    # node inputs: Dummy symbols, so no user symbol can alias them
    nodes = tuple(tuple(sp.Dummy(f"{u}_node{i + 1}", real=True) for u in model.inputs) for i in range(s))
    phi, dphi = R.tableau()
    force = [[sp.S.Zero] * n for _ in points]
    if model.forces:
        for i, b in enumerate(R.weights):
            qi = [sum((phi[i][j] * points[j][a] for j in range(len(points))), sp.S.Zero) for a in range(n)]
            vi = [sum((dphi[i][j] * points[j][a] for j in range(len(points))), sp.S.Zero) / h for a in range(n)]
            at = dict(zip(q, qi)) | dict(zip(model.v, vi)) | dict(zip(model.inputs, nodes[i]))
            at |= {} if tk is None else {model.time: tk + R.nodes[i] * h}
            F = [f.xreplace(at) for f in model.forces]
            for j in range(len(points)):
                if phi[i][j] != 0:
                    for a in range(n):
                        force[j][a] += h * b * phi[i][j] * F[a]
    p = base.state["p"]
    first = [p[a] + Ld.slot[0][a] + force[0][a] for a in range(n)]
    rest = [Ld.slot[j][a] + force[j][a] for j in range(1, R.degree) for a in range(n)]
    p_next = tuple(Ld.slot[-1][a] + force[-1][a] for a in range(n))
    eqs = replace(base, scheme="euler_lagrange[inputs at the quadrature nodes]", residual=sp.Matrix(first + rest),
                  update=Blocks.from_pairs([("q", q_next), ("p", p_next),
                                            *[(b, e) for b, e in base.update if b not in ("q", "p")]]),
                  inputs=Blocks.of(u=[u for node in nodes for u in node]) if model.inputs else Blocks(),
                  notes=base.notes + (f"inputs u_k^i at the {s} quadrature nodes t_k + c_i h, node by node",))
    return eqs, nodes


class GalerkinDMOC(PositionDMOC):
    """Galerkin DMOC (module notes): the position-only transcription of the Gauss–Legendre step
    with controls, costs and path constraints at the quadrature nodes.

    Parameters
    ----------
    model : Model
    rule : {'gauss1', 'gauss2', 'gauss3'}
    """

    name = "galerkin"

    def __init__(self, model: Model, rule: str = "gauss2"):
        self.model, self.rule = model, rule
        self.equations, self.nodes = galerkin_equations(model, rule)
        R = cached_rule(rule)
        phi, dphi = R.tableau()
        self._c = np.array([float(c) for c in R.nodes])
        self._b = np.array([float(b) for b in R.weights])
        self._phi = np.array([[float(x) for x in row] for row in phi])
        self._dphi = np.array([[float(x) for x in row] for row in dphi])
        self.name = f"galerkin/{rule}"

    def __reduce__(self):
        return (type(self), (self.model, self.rule))

    def __repr__(self) -> str:
        return f"GalerkinDMOC({self.model.name!r}, {self.rule!r})"

    @property
    def s(self) -> int:
        return self._c.size

    def symbols(self, eqs: DiscreteEquations) -> StepSymbols:
        m = self.model
        step = frozenset({*m.q, *m.v, *m.inputs, *m.params, eqs.h, *filter(None, [m.time])})
        return StepSymbols(state=eqs.state.flat(), unknowns=eqs.unknowns.flat(), inputs=tuple(m.inputs),
                           velocities=tuple(m.v), params=tuple(eqs.params), h=eqs.h,
                           terminal=frozenset({*eqs.initial_data.flat(), *eqs.state.flat(), *eqs.params}),
                           costs=step)

    def obstacle(self, eqs: DiscreteEquations) -> str | None:
        if eqs is not self.equations:
            return "it transcribes its own equations (GalerkinDMOC(model, rule).equations)"
        return None

    # -- the step's polynomial at the nodes --------------------------------------------------------
    def _points(self, spec: ProblemSpec, xk, xk1, zk):
        e = spec.eqs
        so, uo, n = block_offsets(e.state), block_offsets(e.unknowns), self.model.n
        pts = [xk[so["q"]:so["q"] + n]]
        pts += [zk[uo[f"q_c{j}"]:uo[f"q_c{j}"] + n] for j in range(1, self._phi.shape[1] - 1)]
        return pts + [xk1[so["q"]:so["q"] + n]]

    def _node_envs(self, spec: ProblemSpec, xk, xk1, zk, uk, P, H) -> list[dict]:
        m, e = self.model, spec.eqs
        pts = self._points(spec, xk, xk1, zk)
        nu = len(m.inputs)
        envs = []
        for i in range(self.s):
            qi = sum(self._phi[i, j] * pts[j] for j in range(len(pts)))
            vi = sum(self._dphi[i, j] * pts[j] for j in range(len(pts))) / H
            env = {s: qi[a] for a, s in enumerate(m.q)} | {s: vi[a] for a, s in enumerate(m.v)}
            env |= {s: uk[i * nu + a] for a, s in enumerate(m.inputs)}
            env |= {s: P[a] for a, s in enumerate(e.params)} | {e.h: H}
            if m.time is not None:   # the node time t_k + c_i h
                env[m.time] = clock_time(e, xk, H) + self._c[i] * H
            envs.append(env)
        return envs

    def running(self, spec, f, nlp, X, Z, U, P, H):
        """h sum_i b_i l(q_i, v_i, u_k^i) per step; path constraints at every node."""
        e, N = spec.eqs, spec.N
        nx, nz, nu = (f.sizes[k] for k in ("x", "z", "u"))
        xk, xk1, zk, uk = ca.SX.sym("xk", nx), ca.SX.sym("xk1", nx), ca.SX.sym("zk", nz), ca.SX.sym("uk", nu)
        Ps, hs = ca.SX.sym("p", P.numel()), ca.SX.sym("h")
        envs = self._node_envs(spec, xk, xk1, zk, uk, Ps, hs)
        args = [xk, xk1, zk, uk, Ps, hs]
        Pm, Hm = ca.repmat(P, 1, N), ca.repmat(H, 1, N)
        cost = hs * sum(b * Translator(env, e.functions)([spec.running_cost]) for b, env in zip(self._b, envs))
        J = ca.sum2(ca.Function("lcost", args, [cost]).map(N)(X[:, :N], X[:, 1:], Z, U, Pm, Hm))
        if spec.path:
            rows = ca.vertcat(*[Translator(env, e.functions)([c for c, _, _ in spec.path]) for env in envs])
            lo = np.tile([lo for _, lo, _ in spec.path], self.s)
            hi = np.tile([hi for _, _, hi in spec.path], self.s)
            nlp.constrain(ca.Function("path", args, [rows]).map(N)(X[:, :N], X[:, 1:], Z, U, Pm, Hm),
                          np.tile(lo, N), np.tile(hi, N), "path constraint (at the quadrature nodes)")
        return J

    def bounds(self, spec, nlp, X, Z, U) -> None:
        """Input bounds at every node; unknowns and states as in the midpoint DMOC."""
        nu = len(self.model.inputs)
        for j, (lo, hi) in enumerate(spec.input_bounds):
            if lo > -np.inf or hi < np.inf:
                for i in range(self.s):
                    nlp.bound(U[i * nu + j, :], lo, hi)
        super().bounds(replace(spec, input_bounds=[]), nlp, X, Z, U)

    def input_layout(self, eqs, h: float, N: int):
        nu = len(self.model.inputs)
        times = np.vstack([np.tile(h * (np.arange(N) + c), (nu, 1)) for c in self._c])
        return times, np.tile(np.arange(nu), self.s)

    def cost_order(self, eqs) -> int:
        return 2 * self.s

    def expand_inputs(self, U: np.ndarray) -> np.ndarray:
        """An input guess per step (n_u, N) -> the same value at every node (s n_u, N)."""
        return np.tile(U, (self.s, 1))

    def guess(self, spec, f, p, G) -> dict:
        """Interior points on the chord between q_k and q_{k+1} of the guess."""
        e = spec.eqs
        so, uo, n = block_offsets(e.state), block_offsets(e.unknowns), self.model.n
        X, Z = G["X"], np.array(G["Z"], dtype=float)
        qk, qk1 = X[so["q"]:so["q"] + n, :-1], X[so["q"]:so["q"] + n, 1:]
        d = self._phi.shape[1] - 1
        for j in range(1, d):
            Z[uo[f"q_c{j}"]:uo[f"q_c{j}"] + n, :] = qk + j / d * (qk1 - qk)
        return {"Z": Z}

    def node_values(self, spec: ProblemSpec, X, Z, U, h: float) -> dict[str, np.ndarray]:
        """Times, configurations, velocities and inputs at the quadrature nodes, shaped (N, s[, n])."""
        e, N, n, nu = spec.eqs, spec.N, self.model.n, len(self.model.inputs)
        so, uo = block_offsets(e.state), block_offsets(e.unknowns)
        d = self._phi.shape[1] - 1
        pts = [X[so["q"]:so["q"] + n, :-1]] + [Z[uo[f"q_c{j}"]:uo[f"q_c{j}"] + n, :] for j in range(1, d)] \
            + [X[so["q"]:so["q"] + n, 1:]]
        P = np.stack(pts)                                    # (d+1, n, N)
        q = np.einsum("ij,jnk->kin", self._phi, P)
        v = np.einsum("ij,jnk->kin", self._dphi, P) / h
        if e.time is None:
            t = h * (np.arange(N)[:, None] + self._c[None, :])
        else:   # t_0 + (k + c_i) h from the clock (t_0, k)
            o = so["clock"]
            t = X[o, :-1, None] + (X[o + 1, :-1, None] + self._c[None, :]) * h
        u = U.T.reshape(N, self.s, nu)
        return {"t": t, "q": q, "v": v, "u": u, "weights": self._b.copy()}
