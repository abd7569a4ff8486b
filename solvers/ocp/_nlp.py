"""The nonlinear programme: decision-variable layout, bounds, constraint labels, Ipopt, violation
report and (optionally) generated C.

Generic: it receives variables, constraint blocks and an objective from a transcription and knows
nothing about any of them. Every constraint block carries a label ("dynamics residual") and the
number of rows per step, so a violation is reported as "dynamics residual, row 0 at step 12".
"""
from __future__ import annotations

import functools
import threading
import time
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from dmech.solvers._cache import BoundedCache
from dmech.solvers.native._codegen import build_library

__all__ = ["NLPBuilder", "NLP", "SolveResult", "SolveInterrupted"]

#: Flags for the compiled NLP's functions (backend="c"), each its own translation unit.
NLP_UNIT_FLAGS = ("-O1", "-fira-region=one")

#: Ipopt instances kept per NLP besides the default one (one per set of per-solve options: a warm
#: start, another log level); the least recently used is rebuilt when needed again.
SOLVER_VARIANTS = 8

#: Ipopt's own defaults of the options the success rule reads (when neither the problem nor the
#: solve sets them).
IPOPT_CONSTR_VIOL_TOL = 1e-4
IPOPT_BOUND_RELAX_FACTOR = 1e-8

#: Ipopt's return statuses by the level they reach: "optimal" (the convergence tests at ``tol``,
#: ``constr_viol_tol``, ...) and "acceptable" (the looser ``acceptable_*`` tests).
LEVELS = {"Solve_Succeeded": "optimal", "Solved_To_Acceptable_Level": "acceptable"}

#: Ipopt's status when something outside it raised during the solve. dmech's NLPs call no Python
#: code from Ipopt, so it is CasADi's interrupt check meeting a signal: Ctrl-C, a notebook's
#: "interrupt kernel" (SIGINT), or an alarm (sweep(timeout=)).
INTERRUPTED = "NonIpopt_Exception_Thrown"


class SolveInterrupted(KeyboardInterrupt):
    """An Ipopt solve was interrupted (SIGINT: Ctrl-C or a notebook's interrupt). A
    ``KeyboardInterrupt``, so it ends what called the solve (a refinement, a sweep) instead of
    being recorded as a failed optimisation; ``iterations`` is how far Ipopt had got."""

    def __init__(self, msg: str = "the solve was interrupted", iterations: int = 0):
        super().__init__(msg)
        self.iterations = iterations

    def __reduce__(self):
        return (type(self), (str(self), self.iterations))


#: Largest equality-constraint Jacobian (rows x free variables) whose rank a failed solve checks
#: (a dense SVD: about a second at this size).
DEPENDENCE_CHECK_SIZE = 2_000_000


class NLPBuilder:
    """Collects decision variables, simple bounds and constraint blocks.

    Transcriptions call :meth:`variable`, :meth:`bound` and :meth:`constrain`; the façade calls
    :meth:`finish` once with the objective.
    """

    def __init__(self, kind: str = "SX"):
        if kind not in ("SX", "MX"):
            raise ValueError(f"kind must be 'SX' or 'MX', got {kind!r}")
        self.kind = kind
        self._sym = ca.SX if kind == "SX" else ca.MX
        self._parts: list = []
        self._bounds: list[tuple[ca.SX, float, float]] = []
        self.n = 0
        self._g: list[ca.SX] = []
        self._scaled: list[ca.SX] = []
        self._lbg: list[np.ndarray] = []
        self._ubg: list[np.ndarray] = []
        self._labels: list[tuple[str, int, int]] = []

    def variable(self, name: str, rows: int, cols: int = 1) -> ca.SX:
        """A (rows, cols) block of decision variables (stored column by column)."""
        s = self._sym.sym(name, rows, cols)
        self._parts.append(ca.vec(s))
        self.n += rows * cols
        return s

    def bound(self, sym: ca.SX, lo: float, hi: float) -> None:
        """Simple bounds lo <= sym <= hi on decision-variable entries (intersected with earlier ones)."""
        self._bounds.append((sym, float(lo), float(hi)))

    def constrain(self, expr: ca.SX, lo, hi, label: str, scale=None) -> None:
        """lo <= expr <= hi; ``expr`` has one column per step (or node), so rows are labelled per step.

        ``scale`` (an expression of one column, e.g. the step h on the rows that are momentum
        balances) multiplies the rows Ipopt sees, for an equality ``expr = 0`` only; violations
        are still reported on ``expr`` itself.
        """
        per = expr.shape[0]
        if scale is not None:
            if not (np.all(np.asarray(lo) == 0) and np.all(np.asarray(hi) == 0)):
                raise ValueError("NLPBuilder.constrain: scale= applies to equality constraints expr = 0 only")
            scaled = ca.vec(expr * ca.repmat(scale, 1, expr.shape[1]))
        expr = ca.vec(expr)
        n = expr.numel()
        self._g.append(expr)
        self._scaled.append(expr if scale is None else scaled)
        self._lbg.append(np.broadcast_to(np.asarray(lo, float), (n,)).copy()
                         if np.ndim(lo) == 0 else np.asarray(lo, float).reshape(-1))
        self._ubg.append(np.broadcast_to(np.asarray(hi, float), (n,)).copy()
                         if np.ndim(hi) == 0 else np.asarray(hi, float).reshape(-1))
        self._labels.append((label, n, per))

    def is_variable(self, expr) -> bool:
        """Whether every entry of ``expr`` is a decision variable itself (so it can take a simple bound)."""
        if self.kind == "SX":
            return all(expr[k].is_symbolic() for k in range(expr.numel()))
        return bool(np.all(self._positions(expr, ca.vertcat(*self._parts), None, None) >= 0))

    def _positions(self, expr, w, index, params) -> np.ndarray:
        """Position in w of each entry of ``expr`` that is a decision variable itself, else -1."""
        if self.kind == "SX":
            expr = ca.SX(expr)
            out = np.full(expr.shape, -1, dtype=int)
            for r in range(expr.shape[0]):
                for c in range(expr.shape[1]):
                    s = expr[r, c]
                    if s.is_symbolic():
                        out[r, c] = index.get(s.name(), -1)
            return out
        # MX: an entry is a variable if it depends on exactly one entry of w and equals it
        # at two generic points
        e = ca.vec(expr)
        rows, cols = (np.asarray(a, dtype=int) for a in ca.jacobian_sparsity(e, w).get_triplet())
        out = np.full(e.numel(), -1, dtype=int)
        single = np.array([i for i in range(e.numel()) if np.count_nonzero(rows == i) == 1], dtype=int)
        if single.size:
            col = np.array([cols[rows == i][0] for i in single], dtype=int)
            sel = e[list(single)]
            # the other symbols the entries read (the NLP parameters, e.g. h, before finish()
            # knows them) take generic values too
            others = [params] if params is not None else [s for s in ca.symvar(sel) if not ca.depends_on(w, s)]
            f = ca.Function("probe", [w, *others], [sel])
            rng = np.random.default_rng(0)
            same = np.ones(single.size, dtype=bool)
            for _ in range(2):
                a = rng.standard_normal(w.numel())
                fa = np.asarray(f(a, *(rng.standard_normal(o.shape) for o in others))).reshape(-1)
                same &= fa == a[col]
            out[single[same]] = col[same]
        return out.reshape(expr.shape[1], expr.shape[0]).T

    def finish(self, objective: ca.SX, params: ca.SX, outputs: Mapping[str, ca.SX], *, name: str,
               ipopt_options: Mapping, codegen: bool = False, manifest: Mapping | None = None,
               merge_subexpressions: bool = True) -> "NLP":
        """Build the Ipopt solver. ``outputs`` are expressions of (w, p) the results are read from;
        ``merge_subexpressions``: run CasADi's common-subexpression elimination on the SX objective
        and constraints first (see ``Transcription.merge_subexpressions``)."""
        w = ca.vertcat(*self._parts)
        index = {w[i].name(): i for i in range(self.n)} if self.kind == "SX" else None
        lbx, ubx = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        for sym, lo, hi in self._bounds:
            idx = self._positions(sym, w, index, params).reshape(-1)
            if np.any(idx < 0):
                raise ValueError("NLPBuilder.bound: only decision variables take simple bounds; use constrain()")
            lbx[idx], ubx[idx] = np.maximum(lbx[idx], lo), np.minimum(ubx[idx], hi)
        g = ca.vertcat(*self._g) if self._g else self._sym(0, 1)
        g_scaled = ca.vertcat(*self._scaled) if self._g else self._sym(0, 1)
        lbg = np.concatenate(self._lbg) if self._lbg else np.zeros(0)
        ubg = np.concatenate(self._ubg) if self._ubg else np.zeros(0)
        names = list(outputs)
        unpack = ca.Function("unpack", [w, params], [outputs[k] for k in names])
        return NLP(w=w, p=params, f=objective, g=g, g_scaled=g_scaled, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                   labels=list(self._labels), positions={k: self._positions(v, w, index, params) for k, v in outputs.items()},
                   output_names=names, unpack=unpack, name=name, ipopt_options=dict(ipopt_options),
                   codegen=codegen, manifest=dict(manifest or {}), merge_subexpressions=merge_subexpressions)


@dataclass
class SolveResult:
    """One Ipopt call: the point, its objective, multipliers, statistics and violations."""

    w: np.ndarray
    cost: float
    lam_g: np.ndarray
    lam_x: np.ndarray
    stats: dict
    solve_time: float
    max_violation: float
    where: str          # the constraint (or "simple bounds") with the largest violation
    #: largest violation of the constraints as Ipopt solves them (rows scaled as handed to it,
    #: bounds relaxed by its ``bound_relax_factor``), the measure ``constr_viol_tol`` bounds
    ipopt_violation: float = 0.0
    #: ``constr_viol_tol`` of the solve: what success promises of ``ipopt_violation``
    tolerance: float = IPOPT_CONSTR_VIOL_TOL

    @property
    def level(self) -> str:
        """'optimal' (Ipopt's convergence tests met), 'acceptable' (only its ``acceptable_*`` tests)
        or 'failed'."""
        if not self.stats.get("success", False):
            return "failed"
        return LEVELS.get(self.status, "acceptable")

    @property
    def feasible(self) -> bool:
        """The constraints hold to ``constr_viol_tol`` as Ipopt measures them."""
        return self.ipopt_violation <= self.tolerance

    @property
    def success(self) -> bool:
        """Optimal, or acceptable with the constraints within ``constr_viol_tol`` (an acceptable
        stop can be far from feasible: Ipopt's ``acceptable_constr_viol_tol`` defaults to 1e-2)."""
        level = self.level
        return level == "optimal" or (level == "acceptable" and self.feasible)

    @property
    def status(self) -> str:
        return self.stats.get("return_status", "unknown")

    @property
    def iterations(self) -> int:
        return int(self.stats.get("iter_count", -1))


class NLP:
    """A built NLP: Ipopt solver(s), bounds, labels and the positions of the outputs in w."""

    def __init__(self, *, w, p, f, g, g_scaled, lbx, ubx, lbg, ubg, labels, positions, output_names, unpack, name,
                 ipopt_options, codegen, manifest, merge_subexpressions=True):
        self.w, self.p, self.f, self.gexpr = w, p, f, g
        self.lbx, self.ubx, self.lbg, self.ubg = lbx, ubx, lbg, ubg
        self.labels, self.positions, self.output_names = labels, positions, output_names
        self.unpack = unpack
        self.name = name
        self.ipopt_options = ipopt_options
        self.n_variables, self.n_constraints = int(w.numel()), int(g.numel())
        self.g = ca.Function("g", [w, p], [g])          # as labelled (for the violation report)
        if merge_subexpressions and isinstance(g_scaled, ca.SX):
            # merge the subexpressions that separately mapped per-step functions duplicate (e.g.
            # the update of step k - 1 inside the residual of step k): it halved the Hessian graph
            f, g_scaled = ca.cse(f), ca.cse(g_scaled)
        self._nlp = {"x": w, "p": p, "f": f, "g": g_scaled}
        self.library = None
        self._base: ca.Function | None = None
        # Ipopt instances for other per-solve options, keyed by those options (their values' repr)
        self._variants: BoundedCache[ca.Function] = BoundedCache(SOLVER_VARIANTS)
        # one Ipopt call at a time per NLP: CasADi's nlpsol instance is not re-entrant (two threads
        # solving one problem crashed the interpreter); one problem per thread runs in parallel
        self._lock = threading.Lock()
        if codegen:
            base = self._build_solver({})
            fs = [ca.Function("nlp", [w, p], [f, g_scaled], ["x", "p"], ["f", "g"])]
            fs += [base.get_function(n) for n in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")]
            # one unit per function, compiled in parallel at -O1 -fira-region=one: the NLP's functions
            # are long straight-line code, for which -O2 takes minutes (see NLP_UNIT_FLAGS)
            self.library = build_library(fs, name, unit_flags={f.name(): NLP_UNIT_FLAGS for f in fs},
                                         manifest=dict(manifest) | {
                                             "variables": self.n_variables, "constraints": self.n_constraints})
        self._base = self._build_solver({})   # the default solver now (build time is reported separately)

    def solver(self, options: Mapping | None = None) -> ca.Function:
        """The Ipopt instance (a CasADi ``nlpsol``) for these per-solve Ipopt ``options`` on top of
        the NLP's own: the default one for none, else built on first use (sharing the default
        one's derivative functions) and kept, at most :data:`SOLVER_VARIANTS` of them."""
        extra = dict(options or {})
        if not extra:
            return self._base
        key = tuple(sorted((k, repr(v)) for k, v in extra.items()))
        return self._variants.get(key, lambda: self._build_solver(extra))

    @property
    def solver_count(self) -> int:
        """Ipopt instances currently kept (the default one and the per-options ones)."""
        return 1 + len(self._variants)

    def _build_solver(self, extra: Mapping) -> ca.Function:
        # record_time: CasADi's own wall and CPU timers of the call (stats t_wall_total,
        # t_proc_total), the measure the benchmarks compare with other nlpsol users
        opts = {"ipopt." + k: v for k, v in (self.ipopt_options | dict(extra)).items()} | {
            "print_time": False, "record_time": True,
            # no multipliers of the parameters: their function (reverse AD of the whole
            # Lagrangian) was a fifth of a solver's build and is never used
            "calc_lam_p": False, "no_nlp_grad": True}
        if self.library is not None:
            source = str(self.library.path)
        else:
            source = self._nlp
            if self._base is not None:   # its derivatives serve this one (AD is most of a build)
                for option, fn in (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g"), ("hess_lag", "nlp_hess_l")):
                    if self._base.has_function(fn):
                        opts[option] = self._base.get_function(fn)
        return ca.nlpsol(f"{self.name}_solver", "ipopt", source, opts)

    def solve(self, w0, lbx, ubx, p, *, options: Mapping | None = None,
              lam_g0: np.ndarray | None = None, lam_x0: np.ndarray | None = None) -> SolveResult:
        """One Ipopt solve from ``w0``; ``options`` are Ipopt options for this solve only."""
        args = dict(x0=w0, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg, p=p)
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        with self._lock:
            solver = self.solver(options)
            t0 = time.perf_counter()
            res = solver(**args)
            solve_time = time.perf_counter() - t0
            stats = dict(solver.stats())
        if stats.get("return_status") == INTERRUPTED:
            raise SolveInterrupted(f"{self.name}: the Ipopt solve was interrupted after {stats.get('iter_count', 0)} "
                                   "iterations (SIGINT: Ctrl-C or an interrupt of the notebook's kernel)",
                                   int(stats.get("iter_count", 0)))
        w = np.asarray(res["x"]).reshape(-1)
        vmax, where = self.violation(w, p, lbx, ubx)
        effective = self.ipopt_options | dict(options or {})
        tol = float(effective.get("constr_viol_tol", IPOPT_CONSTR_VIOL_TOL))
        out = SolveResult(w=w, cost=float(res["f"]), lam_g=np.asarray(res["lam_g"]).reshape(-1),
                          lam_x=np.asarray(res["lam_x"]).reshape(-1), stats=stats, solve_time=solve_time,
                          max_violation=vmax, where=where, tolerance=tol)
        if out.level == "acceptable":   # an optimal stop has met constr_viol_tol by Ipopt's own test
            out.ipopt_violation = self.ipopt_violation(
                w, p, lbx, ubx, tol, float(effective.get("bound_relax_factor", IPOPT_BOUND_RELAX_FACTOR)))
        return out

    @functools.cached_property
    def _g_solved(self) -> ca.Function:
        """The constraints as handed to Ipopt (rows scaled by the transcription)."""
        return ca.Function("g_solved", [self.w, self.p], [self._nlp["g"]])

    def ipopt_violation(self, w, p, lbx, ubx, constr_viol_tol: float, bound_relax_factor: float) -> float:
        """Largest violation at ``w`` of the constraints as Ipopt solves them: the scaled rows, and
        inequality bounds relaxed as Ipopt relaxes them (by ``bound_relax_factor`` max(1, |b|), at
        most ``constr_viol_tol``; equalities and fixed variables are not relaxed)."""
        def excess(value, lo, hi):
            relax = np.where(lo < hi, np.minimum(bound_relax_factor * np.maximum(1.0, np.abs(
                np.where(np.isfinite(lo), lo, 0.0))), constr_viol_tol), 0.0)
            relax_hi = np.where(lo < hi, np.minimum(bound_relax_factor * np.maximum(1.0, np.abs(
                np.where(np.isfinite(hi), hi, 0.0))), constr_viol_tol), 0.0)
            return np.maximum(lo - relax - value, value - hi - relax_hi).max(initial=0.0)
        gval = np.asarray(self._g_solved(w, p)).reshape(-1)
        return float(max(excess(gval, self.lbg, self.ubg), excess(w, lbx, ubx), 0.0))

    def violation(self, w, p, lbx, ubx) -> tuple[float, str]:
        """Largest violation of any constraint or bound at ``w`` and where it is."""
        gval = np.asarray(self.g(w, p)).reshape(-1)
        viol_g = np.maximum(self.lbg - gval, gval - self.ubg)
        viol_x = np.maximum(lbx - w, w - ubx)
        vg, vx = float(viol_g.max(initial=0.0)), float(viol_x.max(initial=0.0))
        where = "simple bounds"
        if viol_g.size and vg >= vx:
            where = self.label_of(int(np.argmax(viol_g)))
        return max(vg, vx, 0.0), where

    @functools.cached_property
    def _jac_solved(self) -> ca.Function:
        g = self._nlp["g"]
        return ca.Function("jac_g_solved", [self.w, self.p], [ca.jacobian(g, self.w)])

    def dependent_rows(self, w, p, lbx, ubx, rows, *, max_size: int = DEPENDENCE_CHECK_SIZE) -> list[int]:
        """Which of the equality constraints ``rows`` are linearly dependent on the other equality
        constraints at ``w`` (the Jacobian of the rows Ipopt solves, in the variables not fixed by
        ``lbx == ubx``, is rank deficient and its left null space has weight on them); [] when the
        Jacobian has full row rank, or has more than ``max_size`` entries (not checked)."""
        eq = np.flatnonzero(self.lbg == self.ubg)
        free = np.flatnonzero(lbx < ubx)
        if not eq.size or eq.size * free.size > max_size:
            return []
        J = np.asarray(ca.DM(self._jac_solved(w, p)).full())[np.ix_(eq, free)]
        if not np.isfinite(J).all():
            return []
        U, S, _ = np.linalg.svd(J, full_matrices=True)
        tol = max(J.shape) * np.finfo(float).eps * (S[0] if S.size else 0.0)
        rank = int(np.count_nonzero(S > max(tol, 1e-10 * (S[0] if S.size else 0.0))))
        if rank == eq.size:
            return []
        null = U[:, rank:]                         # y with y^T J = 0: the dependent combinations
        weight = np.abs(null).max(axis=1)
        involved = set(eq[weight > 1e-8].tolist())
        return [int(i) for i in rows if int(i) in involved]

    def rows_labelled(self, prefix: str) -> np.ndarray:
        """Indices (in g) of the rows of the blocks whose label starts with ``prefix``."""
        out, start = [], 0
        for label, n, _ in self.labels:
            if label.startswith(prefix):
                out.append(np.arange(start, start + n))
            start += n
        return np.concatenate(out) if out else np.zeros(0, dtype=int)

    def label_of(self, i: int) -> str:
        start = 0
        for label, n, per in self.labels:
            if i < start + n:
                j = i - start
                if n > per:
                    return f"{label}, row {j % per} at step {j // per}"
                return f"{label}, entry {j}"
            start += n
        return "constraints"

    def outputs(self, w, p) -> dict[str, np.ndarray]:
        return dict(zip(self.output_names, (np.asarray(o) for o in self.unpack(w, p))))

    def place(self, values: Mapping[str, np.ndarray], w0: np.ndarray) -> np.ndarray:
        """Write guesses for outputs (arrays shaped like them) into the decision vector ``w0``."""
        for key, arr in values.items():
            idx = self.positions[key]
            mask = idx >= 0
            w0[idx[mask]] = np.asarray(arr, float).reshape(idx.shape)[mask]
        return w0
