"""Results of a trajectory optimisation: :class:`OptimalControlSolution`, :class:`OptimizationError`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dmech.derive._errors import DmechError

from dmech.solvers._simulate import Trajectory

from ._plotting import plot_optimal_control

__all__ = ["OptimalControlSolution", "OptimizationError", "Refinement"]


class OptimizationError(DmechError, RuntimeError):
    """Ipopt did not find an optimum. ``status`` is Ipopt's return status, ``max_violation`` the
    largest constraint violation at the returned point, ``solution`` that (non-optimal) point."""

    def __init__(self, msg: str, status: str, max_violation: float, solution: "OptimalControlSolution"):
        super().__init__(msg)
        self.status = status
        self.max_violation = max_violation
        self.solution = solution


@dataclass
class OptimalControlSolution:
    """The result of :meth:`TrajectoryProblem.solve`.

    Attributes
    ----------
    trajectory : Trajectory
        States x_0..x_N, unknowns and inputs u_0..u_{N-1}, like a simulation; ``residual`` holds
        max |step residual| at every step and ``invariants`` the waist's diagnostics.
    cost : float
    status : str
        Ipopt's return status (e.g. ``'Solve_Succeeded'``).
    success : bool
        True when Ipopt reached its optimal level, or its acceptable level with the constraints
        within ``constr_viol_tol`` (see 'Success and the acceptable level' in
        docs/optimal_control.md).
    level : str
        Which of Ipopt's convergence levels was reached: ``'optimal'`` (its tests at ``tol``,
        ``constr_viol_tol``, ...), ``'acceptable'`` (only its ``acceptable_*`` tests; a success
        comes with an ``AccuracyWarning``) or ``'failed'``.
    iterations : int
    solve_time : float
        Wall time of the Ipopt call [s].
    build_time : float
        Wall time to build (and, with ``codegen``, compile) the NLP [s].
    max_violation : float
        Largest violation of any constraint or bound at the returned point.
    T : float
        Final time (optimised when the final time is free).
    transcription : str
        Name of the transcription that produced it.
    stats : dict
        Ipopt's statistics.
    w : ndarray
        The decision vector at the returned point (in the problem's layout).
    nodes : dict
        Values at the quadrature nodes for the Galerkin DMOC: ``t`` (N, s), ``q`` and ``v``
        (N, s, n), ``u`` (N, s, n_u), ``weights`` (s,); empty otherwise.
    multipliers : dict
        Ipopt's multipliers at the returned point (``lam_g``, ``lam_x``), used to warm-start
        a solve of the same NLP seeded from this solution.
    """

    trajectory: Trajectory
    cost: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    build_time: float
    max_violation: float
    T: float
    transcription: str
    stats: dict = field(default_factory=dict, repr=False)
    w: np.ndarray = field(default=None, repr=False)
    multipliers: dict = field(default_factory=dict, repr=False)
    nodes: dict = field(default_factory=dict, repr=False)
    recipe: tuple | None = field(default=None, repr=False, compare=False)
    level: str = "optimal"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.trajectory[name]

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @property
    def N(self) -> int:
        return self.trajectory.steps

    def plot(self, **kw):
        """A figure of the optimum: states at the mesh points, inputs (held on each step, or at the
        Galerkin quadrature nodes) with the problem's bounds dashed, and the margins
        min(value - lo, hi - value) of its path constraints (``pip install 'dmech[plot]'``).

        Keyword arguments: ``blocks`` (state blocks to draw, default ``q``), ``labels``
        (component names per block), ``fig`` or ``axes`` to draw into. Returns the matplotlib Figure.
        """
        return plot_optimal_control(self, **kw)

    def refine(self, N: int, *, rule: str | None = None, **solve_kw) -> "OptimalControlSolution":
        """The same problem solved with N steps, seeded from this solution (resampled in the
        scheme's own variables, warm-started); ``solve_kw`` go to :meth:`TrajectoryProblem.solve`.

        ``rule``: for a problem built on a Model, solve with this Galerkin rule instead (e.g. a
        gauss2 solution at N/3 seeds gauss3 at N: ``sol.refine(N, rule="gauss3")``, the fastest
        way to a gauss3 optimum measured in docs/optimal_control.md).
        """
        if self.recipe is None:
            raise ValueError("this solution does not know its problem; use problem.with_N(N).solve(params, guess=sol)")
        cls, system, args = self.recipe
        args = dict(args) | {"N": N} | ({} if rule is None else {"rule": rule})   # N checked there
        problem = cls(system, **args)
        return problem.solve(self.trajectory.params, guess=self, **solve_kw)

    def __repr__(self) -> str:
        return (f"OptimalControlSolution({self.transcription}, N={self.trajectory.steps}, T={self.T:.6g}, "
                f"cost={self.cost:.10g}, status={self.status!r}, iterations={self.iterations}, "
                f"solve {self.solve_time * 1e3:.1f} ms, max violation {self.max_violation:.1e})")


class Refinement:
    """Costs over a geometric sequence of N (from :meth:`TrajectoryProblem.solve_refined`).

    With ratio r = N_{i+1}/N_i, the observed order between three successive solves is
    p_i = log(|J_i - J_{i-1}| / |J_{i+1} - J_i|) / log r, and the error of the finest cost is
    estimated as |J_n - J_{n-1}| / (r^p - 1) (Richardson). When the observed orders are not close
    to the scheme's order (``expected``), the coarse solutions are not in the asymptotic range:
    a mesh too coarse, or optima in different basins (a coarse N can find a spurious optimum far
    below the continuous one) -- ``warnings`` says so and the estimate is not to be trusted.

    Attributes
    ----------
    Ns : list of int
        The levels solved (the first of ``requested``, up to the one before ``failed``).
    solutions : list of OptimalControlSolution
    costs : ndarray
    orders : ndarray
        Observed orders (len(Ns) - 2 of them; empty with two solves or fewer).
    expected : int or None
        The order of the transcription's cost.
    error_estimate : float
        Estimated |J_finest - J*| (NaN without an observed order).
    warnings : list of str
    requested : list of int
        The levels asked for.
    failed : (int, OptimizationError) or None
        The level at which the refinement stopped and its error (``error.solution`` is Ipopt's
        point there); None when every level was solved.
    """

    def __init__(self, Ns, solutions, expected, *, ratio: float | None = None, requested=None, failed=None):
        self.Ns = list(Ns)
        self.solutions = list(solutions)
        self.expected = expected
        self.requested = list(self.Ns if requested is None else requested)
        self.failed = failed
        self.costs = np.array([s.cost for s in solutions])
        r = self.Ns[1] / self.Ns[0] if ratio is None else ratio
        d = np.abs(np.diff(self.costs))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.orders = np.log(d[:-1] / d[1:]) / np.log(r) if d.size >= 2 else np.zeros(0)
        p = self.orders[-1] if self.orders.size else (expected or np.nan)
        self.error_estimate = float(d[-1] / (r ** p - 1)) if d.size and np.isfinite(p) and p > 0 else float("nan")
        self.warnings = []
        if failed is not None:
            self.warnings.append(f"stopped at N = {failed[0]}: {failed[1].status} (largest violation "
                                 f"{failed[1].max_violation:.2e}); levels {self.requested[len(self.Ns) + 1:]} not "
                                 "attempted")
        signs = np.sign(np.diff(self.costs))
        if d.size >= 2 and np.any(signs != signs[-1]):
            self.warnings.append("the cost does not change monotonically with N: the solutions are not in the "
                                 "asymptotic range (a coarse N may sit in another, spurious basin); refine further "
                                 "before trusting any of them")
        if expected is not None and self.orders.size and abs(self.orders[-1] - expected) > 0.5:
            self.warnings.append(f"observed order {self.orders[-1]:.2f} at the finest level, expected {expected}: "
                                 "not yet in the asymptotic range; the error estimate is unreliable")

    @property
    def order(self) -> float:
        """The observed order at the finest level (NaN with two solves)."""
        return float(self.orders[-1]) if self.orders.size else float("nan")

    def __str__(self) -> str:
        lines = [f"{'N':>6} {'cost':>18} {'|dJ|':>10} {'order':>6} {'iter':>5} {'solve [s]':>9}"]
        for i, (N, s) in enumerate(zip(self.Ns, self.solutions)):
            dJ = f"{abs(self.costs[i] - self.costs[i - 1]):.3e}" if i else ""
            p = f"{self.orders[i - 2]:.2f}" if i >= 2 else ""
            lines.append(f"{N:>6} {s.cost:>18.10f} {dJ:>10} {p:>6} {s.iterations:>5} {s.solve_time:>9.3f}")
        lines.append(f"expected order {self.expected}; estimated error of the finest cost {self.error_estimate:.2e}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Refinement(Ns={self.Ns}, order={self.order:.3g}, error_estimate={self.error_estimate:.3g})"
