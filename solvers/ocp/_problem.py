"""The :class:`TrajectoryProblem` façade: picks a transcription, builds the NLP, solves, returns results.

Discrete mechanics and optimal control (DMOC): the discrete equations of motion of any
:class:`~derive.DiscreteEquations` become the equality constraints of a nonlinear programme
(Ober-Blöbaum, Junge & Marsden, ESAIM:COCV 17 (2011); Kobilarov & Marsden, IEEE T-RO 27 (2011)
on Lie groups), solved by Ipopt through CasADi. What is asked is checked in
:mod:`solvers.ocp._spec`, turned into variables and constraints by a transcription
(:mod:`solvers.ocp._transcription`), assembled by the generic NLP builder (:mod:`solvers.ocp._nlp`).
"""
from __future__ import annotations

import functools
import time
import warnings
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from dmech.derive import DiscreteEquations, Model

from dmech.solvers._cache import BoundedCache
from dmech.solvers._checks import positive_int, positive_real, read_only
from dmech.solvers._functions import StepFunctions, build_functions
from dmech.solvers._params import ParamBinder, real_array
from dmech.solvers._progress import AccuracyWarning
from dmech.solvers._simulate import Simulator, SolverError, Trajectory
from dmech.solvers._simulate import compile as compile_simulator
from ._galerkin import GalerkinDMOC
from ._nlp import NLP, NLPBuilder
from ._result import OptimalControlSolution, OptimizationError, Refinement
from ._guess import interpolated_guess, resampled_guess, trajectory_guess
from ._spec import ProblemSpec, boundary, waist_structure
from ._transcription import PositionDMOC, StateUnknowns, Transcription, block_offsets, final_rows

__all__ = ["TrajectoryProblem", "DEFAULT_IPOPT_OPTIONS", "WARM_START_OPTIONS", "TRANSCRIPTIONS"]

#: Ipopt options used unless overridden: tight enough that the dynamics residuals at the optimum
#: are ~1e-10 (tests require <= 1e-8), quiet output. Read-only: pass ``ipopt_options=`` to a
#: problem (it copies them) instead of editing the default.
DEFAULT_IPOPT_OPTIONS: Mapping[str, object] = read_only({
    "tol": 1e-10, "constr_viol_tol": 1e-10, "max_iter": 3000, "print_level": 0, "sb": "yes",
})

#: Ipopt options of a warm start (a guess that is already close to an optimum): a small barrier
#: parameter, so Ipopt does not first push the iterate away from the bounds it touches, and, when
#: the multipliers of the same NLP are known, the warm-start initial point with tight pushes.
WARM_START_OPTIONS: Mapping[str, object] = read_only({
    "mu_init": 1e-6, "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9, "warm_start_slack_bound_push": 1e-9, "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
})

#: Transcriptions by name (``transcription=`` also takes a :class:`Transcription` instance).
TRANSCRIPTIONS: Mapping[str, type[Transcription]] = read_only({"dmoc": PositionDMOC, "generic": StateUnknowns})

#: Simulators of 'simulate' guesses kept per problem (one per Newton tolerance asked for).
GUESS_SIMULATORS = 4


class TrajectoryProblem:
    """An optimal control problem on discrete equations of motion, solved with Ipopt.

    Parameters
    ----------
    eqs : DiscreteEquations or Model
        The discrete dynamics (any scheme with inputs: ``derive.euler_lagrange``,
        ``derive.lagrange_dalembert``, ...), or a ``derive.Model`` for the high-order Galerkin DMOC
        with ``rule`` (controls, costs and path constraints at the quadrature nodes; see
        :mod:`solvers.ocp._galerkin`).
    N : int
        Number of steps.
    T : float or (float, float)
        Final time, or bounds (T_min, T_max) for a free final time (then h = T/N is a decision
        variable).
    running_cost : sympy expression, optional
        l(...) with the discrete cost sum_k h l_k. Symbols allowed: inputs (u_k), unknowns
        (z_k), state symbols (at the step midpoint (x_k + x_{k+1})/2), the initial-data symbols
        that are not state symbols -- velocities -- as finite differences (s_{k+1} - s_k)/h of the
        carried state block they pair with (v with q), params, and ``eqs.h``. With a free final
        time, ``running_cost=1`` is the final time.
    terminal_cost : sympy expression, optional
        Of the initial-data symbols (e.g. q, v) at t_N, state symbols at N and params.
    initial, final : mapping of initial-data block name -> values
        Boundary conditions, e.g. ``initial={"q": [0, 0], "v": [0, 0]}``. A missing block, or
        NaN entries, are free.
    bounds : mapping of Symbol -> (lo, hi), optional
        Bounds on inputs (every step), state symbols (every node k = 0..N), unknowns (every step)
        or velocity symbols (every step, as finite differences). ``None`` means unbounded.
    path_constraints : sequence of (expr, lo, hi), optional
        lo <= expr <= hi at every step, with the symbols of ``running_cost``.
    transcription : {'auto', 'dmoc', 'generic'} or Transcription
        'auto' uses the position-only 'dmoc' transcription when the waist's structure allows it
        (see :mod:`solvers.ocp._transcription`), else 'generic'. A :class:`Transcription`
        instance plugs in a user-defined one.
    backend : {'vm', 'c'}
        ``'c'``: generate C for the NLP functions (objective, constraints, their Jacobian and the
        Lagrangian Hessian) and compile it through the compile cache (see the docs for when it
        pays); ``'vm'`` (default): evaluate them in CasADi's virtual machine.
    codegen : bool
        Deprecated spelling: ``codegen=True`` is ``backend='c'``.
    verbose : bool
        Show Ipopt's iteration log on every solve (``print_level`` 5 unless ``ipopt_options`` sets
        it); ``solve(verbose=...)`` switches it for one solve.
    ipopt_options : mapping, optional
        Ipopt options (without the ``ipopt.`` prefix) on top of :data:`DEFAULT_IPOPT_OPTIONS`.
    name : str, optional
        Names the generated code (default ``<eqs.name>_ocp<N>``).
    rule : {'gauss1', 'gauss2', 'gauss3'}, optional
        With a Model: the Gauss–Legendre rule of the Galerkin DMOC (default 'gauss2', order 4;
        'gauss3' is order 6).

    Examples
    --------
    >>> import numpy as np
    >>> from dmech import derive, solvers
    >>> ex = derive.models.cart_pole()
    >>> eqs = derive.euler_lagrange(ex.model, "midpoint")
    >>> (u,) = eqs.inputs["u"]; x = ex.model.q[0]
    >>> ocp = solvers.TrajectoryProblem(eqs, N=50, T=2.0, running_cost=u**2,
    ...     initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]},
    ...     bounds={u: (-20, 20), x: (-2, 2)})
    >>> sol = ocp.solve(ex.params)
    >>> sol.success, sol.trajectory["q"].shape
    (True, (51, 2))
    """

    def __init__(self, eqs: DiscreteEquations | Model, *, N: int, T, running_cost=0, terminal_cost=0,
                 initial: Mapping | None = None, final: Mapping | None = None,
                 bounds: Mapping | None = None, path_constraints: Sequence = (),
                 transcription="auto", backend: str | None = None, codegen: bool | None = None,
                 ipopt_options: Mapping | None = None, name: str | None = None, rule: str | None = None,
                 verbose: bool = False):
        t_start = time.perf_counter()
        codegen = _codegen_from_backend(backend, codegen)
        self._args = dict(N=N, T=T, running_cost=running_cost, terminal_cost=terminal_cost, initial=initial,
                          final=final, bounds=bounds, path_constraints=path_constraints,
                          transcription=transcription, backend="c" if codegen else "vm",
                          ipopt_options=ipopt_options, name=name, verbose=verbose,
                          rule=rule)
        self._system = eqs
        if isinstance(eqs, Model):
            if transcription not in ("auto", "galerkin"):
                raise ValueError(f"a Model is transcribed by the Galerkin DMOC (transcription='galerkin'), got "
                                 f"transcription={transcription!r}; for other transcriptions pass "
                                 "derive.euler_lagrange(model, rule)")
            self._method = GalerkinDMOC(eqs, "gauss2" if rule is None else rule)
            eqs = self._method.equations
        elif not isinstance(eqs, DiscreteEquations):
            raise TypeError(f"TrajectoryProblem takes DiscreteEquations (from derive.euler_lagrange etc.) or a "
                            f"derive.Model (Galerkin DMOC), got {type(eqs).__name__}")
        elif rule is not None:
            raise ValueError(f"rule={rule!r} is for a Model (Galerkin DMOC); the rule of DiscreteEquations is "
                             f"fixed when they are derived (here {eqs.rule!r})")
        else:
            self._method = self._pick(eqs, transcription)
        self.eqs = eqs
        self.transcription = self._method.name
        self.spec = ProblemSpec.build(eqs, self._method.symbols(eqs), N=N, T=T, running_cost=running_cost,
                                      terminal_cost=terminal_cost, initial=initial, final=final,
                                      bounds=bounds, path_constraints=path_constraints)
        self.N, self.free_time, self.T_bounds = self.spec.N, self.spec.free_time, self.spec.T_bounds
        self.name = name or f"{eqs.name}_ocp{self.N}"
        self._user_options = frozenset(dict(ipopt_options or {}))
        self.ipopt_options = dict(DEFAULT_IPOPT_OPTIONS) | dict(ipopt_options or {})
        if verbose and "print_level" not in self._user_options:  # Ipopt's own iteration log
            self.ipopt_options["print_level"] = 5
        self.codegen = bool(codegen)
        self.backend = "c" if self.codegen else "vm"
        self._params = ParamBinder(eqs.params, repr(eqs.name))
        self.f: StepFunctions = build_functions(eqs)
        self.nlp: NLP = self._build()
        self.library = self.nlp.library
        self.n_variables, self.n_constraints = self.nlp.n_variables, self.nlp.n_constraints
        self.build_time = time.perf_counter() - t_start

    @staticmethod
    def _pick(eqs: DiscreteEquations, transcription) -> Transcription:
        if isinstance(transcription, Transcription):
            obstacle = transcription.obstacle(eqs)
            if obstacle:
                raise ValueError(f"transcription {transcription!r} does not apply to {eqs.scheme}: {obstacle}")
            return transcription
        if not isinstance(transcription, str) or transcription not in ("auto", *TRANSCRIPTIONS):
            raise ValueError(f"transcription must be 'auto', 'dmoc' or 'generic' (or a solvers.ocp.Transcription), "
                             f"got {transcription!r}")
        obstacle = waist_structure(eqs).obstacle
        if transcription == "dmoc" and obstacle:
            raise ValueError(f"transcription='dmoc' does not apply to {eqs.scheme}: {obstacle}; "
                             "use transcription='generic' (or 'auto')")
        if transcription == "auto":
            transcription = "generic" if obstacle else "dmoc"
        return TRANSCRIPTIONS[transcription]()

    # -- pickling: rebuilt from its arguments (the CasADi solver is not picklable) -----------------
    def __reduce__(self):
        return (_rebuild, (type(self), self._system, self._args))

    @property
    def initial(self) -> np.ndarray:
        return self.spec.initial

    @property
    def final(self) -> np.ndarray:
        return self.spec.final

    @property
    def structure(self):
        return waist_structure(self.eqs)

    @property
    def _guess_index(self) -> dict[str, np.ndarray]:
        """Positions in w of each entry of X, Z, U, D0, DN, H (-1 where not a decision variable)."""
        return self.nlp.positions

    # -- NLP construction -------------------------------------------------------------------
    def _build(self) -> NLP:
        e, N, f = self.eqs, self.N, self.f
        kind = getattr(self._method, "kind", "SX")
        nlp = NLPBuilder(kind)
        Sym = ca.SX if kind == "SX" else ca.MX
        P = Sym.sym("p", f.sizes["p"])
        if self.free_time:
            H = nlp.variable("h", 1)
            nlp.bound(H, self.T_bounds[0] / N, self.T_bounds[1] / N)
            nlp_p = P
        else:
            H = Sym.sym("h")
            nlp_p = ca.vertcat(P, H)
        out = self._method.build(self.spec, f, nlp, P, H)
        outputs = {"X": out.X, "Z": out.Z, "U": out.U, "D0": out.D0, "DN": out.DN, "H": H, "J": out.J} \
            | dict(out.guess)
        return nlp.finish(out.J, nlp_p, outputs, name=self.name, ipopt_options=self.ipopt_options,
                          codegen=self.codegen,
                          merge_subexpressions=getattr(self._method, "merge_subexpressions", True), manifest={
                              "kind": "trajectory optimisation NLP", "scheme": e.scheme, "rule": e.rule, "N": N,
                              "transcription": self.transcription})

    # -- guesses ----------------------------------------------------------------------------
    def _param_vector(self, params) -> np.ndarray:
        return self._params.vector(params)     # the model's own Symbols are found by identity

    def initial_guess(self, params, guess="interpolate", u=None) -> dict[str, np.ndarray]:
        """The guess as arrays: ``X`` (nx, N+1), ``Z`` (nz, N), ``U`` (nu, N), ``D0``, ``DN``, ``h``.

        ``guess`` is 'interpolate' (initial data linear in time between the boundary conditions,
        free entries taken from the other end or 0; states from the data by ``init``), 'simulate'
        (a simulation from the initial conditions with inputs ``u``, default 0, by the same
        ``Simulator.run`` a user calls), a :class:`Trajectory` with N steps, or an
        :class:`OptimalControlSolution` at any N and of any transcription (resampled in the
        scheme's own variables, see :mod:`solvers.ocp._guess`).
        """
        G = self._initial_guess(self._param_vector(params), self.spec.initial, self.spec.final, params,
                                guess, u)
        G.pop("same")
        return G

    def _initial_guess(self, p, initial, final, params, guess, u, guess_tol=None,
                       simulator=None) -> dict[str, np.ndarray]:
        e, N = self.eqs, self.N
        nx, nz, nu = (self.f.sizes[k] for k in ("x", "z", "u"))
        h = self.spec.h_guess
        d0 = np.where(np.isnan(initial), np.nan_to_num(final), initial)
        dN = np.where(np.isnan(final), d0, final)
        U = np.zeros((nu, N)) if u is None else self._inputs_guess(u)
        same = False
        if isinstance(guess, OptimalControlSolution):
            same = self._same_layout(guess)
            if not same:      # another N or transcription: resample (mesh refinement)
                h = guess.T / N
                X, Z, Ug, d0, dN = resampled_guess(e, self.f, guess, N=N, h=h, p=p,
                                                   d0=np.where(np.isnan(initial), np.nan, initial),
                                                   dN=np.where(np.isnan(final), np.nan, final),
                                                   input_layout=self._method.input_layout(e, h, N))
                dN = self._set_clock(X, d0, dN, h)
                return {"X": X, "Z": Z, "U": Ug if u is None else U, "D0": d0, "DN": dN, "h": h, "same": False}
            guess = guess.trajectory
        if isinstance(guess, str) and guess == "simulate":
            sim = simulator if simulator is not None else self._simulator(guess_tol)
            data = dict(zip([f"{n}0" for n in e.initial_data.names],
                            np.split(d0, np.cumsum(list(e.initial_data.sizes.values()))[:-1])))
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", AccuracyWarning)
                    guess = sim.run(h=h, steps=N, params=params, u=U.T, check_initial=False, **data)
                unresolved = [w for w in caught if "does not resolve the motion" in str(w.message)]
                for w in caught:   # other warnings reach the user as they were
                    if w not in unresolved:
                        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
                if unresolved:   # an NLP seeded with it starts far from any solution of the dynamics
                    raise ValueError(f"guess='simulate': the simulation with h = T/N = {h:g} does not follow the "
                                     f"dynamics ({unresolved[0].message}); give a larger N (a smaller h), "
                                     "guess='interpolate' or a trajectory")
            except SolverError as err:
                raise ValueError(f"guess='simulate': the simulation ({sim.backend} backend, tol = {sim.tol:.1e}) "
                                 f"failed ({err}); give guess_tol= (a looser Newton tolerance for the guess), "
                                 "guess='interpolate' or a trajectory") from err
        if isinstance(guess, Trajectory):
            if guess.steps != N:
                raise ValueError(f"the guess trajectory has {guess.steps} steps, the problem N = {N}; pass a "
                                 "previous OptimalControlSolution (it is resampled to any N)")
            X, Z, Ug = trajectory_guess(e, guess)
            if nu and u is None:
                U = Ug
            h = guess.h
        elif isinstance(guess, str) and guess == "interpolate":
            X, Z = interpolated_guess(e, self.f, p, h, N, d0, dN)
        else:
            raise ValueError(f"guess must be 'interpolate', 'simulate', a Trajectory or an "
                             f"OptimalControlSolution, got {guess!r}")
        dN = self._set_clock(X, d0, dN, h)
        return {"X": X, "Z": Z, "U": U, "D0": d0, "DN": dN, "h": h, "same": same}

    def _check_on_constraint_set(self, data: np.ndarray, which: str, p: np.ndarray) -> None:
        """Refuse boundary data off the constraint set of the data (a group element with R^T R != I
        or det R = -1, configurations off a holonomic constraint, ...), as Simulator.run refuses
        such initial data. Rows that read a free entry (NaN) cannot be checked. A group element is
        imposed only tangentially at the final time: off the group it was projected silently."""
        if not self.f.consistency_sizes:
            return
        cons = np.asarray(self.f.init(data, p, self.spec.h_guess)[2], dtype=float).reshape(-1)
        i = 0
        for name, size in self.f.consistency_sizes.items():
            val = cons[i:i + size]
            i += size
            known = val[np.isfinite(val)]
            if known.size and not np.all(np.abs(known) <= 1e-9):
                raise ValueError(
                    f"{self.name}: the {which} condition violates the {name} (residual up to "
                    f"{np.max(np.abs(known)):.2e} > 1e-9); give {which} data on the constraint set (a group "
                    "element must be in the group: R^T R = I and det R = +1), as Simulator.run requires "
                    "of initial data")

    def _set_clock(self, X, d0, dN, h) -> np.ndarray:
        """For a model with explicit time: the clock (t_0, k) at every node of the guess ``X`` (in
        place), and the final data with t_N = t_0 + N h."""
        e, N = self.eqs, self.N
        if e.time is None:
            return dN
        o, t_row = block_offsets(e.state)["clock"], block_offsets(e.initial_data)["t"]
        X[o, :], X[o + 1, :] = d0[t_row], np.arange(N + 1)
        dN = dN.copy()
        dN[t_row] = d0[t_row] + N * h
        return dN

    def _same_layout(self, sol: OptimalControlSolution) -> bool:
        """Whether ``sol`` came from this very NLP layout (then its w and multipliers apply)."""
        return (sol.transcription == self.transcription and sol.trajectory.steps == self.N
                and sol.w is not None and sol.w.size == self.n_variables
                and sol.multipliers.get("lam_g", np.zeros(0)).size == self.n_constraints
                and list(sol.trajectory.states) == list(self.eqs.state.names)
                and list(sol.trajectory.unknowns) == list(self.eqs.unknowns.names))

    @functools.cached_property
    def _simulators(self) -> BoundedCache[Simulator]:
        return BoundedCache(GUESS_SIMULATORS)

    def _simulator(self, tol) -> Simulator:
        """The simulator of a 'simulate' guess: ``solvers.compile`` with the backend a user's
        ``run`` gets (C when a compiler is found, else the VM), cached per tolerance."""
        tol = 1e-12 if tol is None else positive_real(tol, "guess_tol")
        return self._simulators.get(tol, lambda: compile_simulator(self.eqs, backend="auto", tol=tol))

    def _inputs_guess(self, u) -> np.ndarray:
        nu, N = len(self.spec.symbols.inputs), self.N
        U = real_array(u, "u guess")
        if not np.isfinite(U).all():
            raise ValueError("u guess is not finite (NaN or inf entries); give finite inputs, or leave u out")
        if U.shape == (nu,):
            U = np.tile(U[:, None], (1, N))
        elif U.shape == (N, nu):
            U = U.T
        elif U.ndim == 1 and nu == 1 and U.size == N:
            U = U[None, :]
        else:
            raise ValueError(f"u guess has shape {np.shape(u)}; expected ({N}, {nu}) or ({nu},)")
        return self._method.expand_inputs(U)

    # -- solving ----------------------------------------------------------------------------
    def solve(self, params: Mapping | None = None, *, guess="interpolate", u=None, initial: Mapping | None = None,
              final: Mapping | None = None, warm_start: bool | None = None, guess_tol: float | None = None,
              simulator: Simulator | None = None, verbose: bool | None = None) -> OptimalControlSolution:
        """Solve with Ipopt.

        Parameters
        ----------
        params : dict, optional
            Values of every parameter of the equations (may be omitted when there are none).
        guess : 'interpolate', 'simulate', Trajectory or OptimalControlSolution
            See :meth:`initial_guess`.
        u : array (N, n_u) or (n_u,), optional
            Input guess (and the inputs of a 'simulate' guess).
        initial, final : mapping, optional
            Boundary conditions for this solve instead of the constructor's (same NLP: they are
            bounds); the problem itself is not changed.
        warm_start : bool, optional
            Start Ipopt as a warm start: ``mu_init`` = 1e-6 and, when the guess is a solution of
            this same NLP, ``warm_start_init_point`` with its multipliers. Default: when the guess
            is an OptimalControlSolution. If the warm start fails, a cold start from the same guess
            is tried; the error says what was tried.
        guess_tol : float, optional
            Newton tolerance of the 'simulate' guess (default 1e-12, as ``solvers.compile``).
        simulator : Simulator, optional
            Run the 'simulate' guess with this simulator (its backend and tolerance).
        verbose : bool, optional
            Show Ipopt's iteration log for this solve (``print_level`` 5; ``False``: 0). Default:
            the problem's ``verbose``. A ``print_level`` in the problem's ``ipopt_options`` wins.

        Raises
        ------
        OptimizationError
            If Ipopt does not report success; the message has Ipopt's status, the iterations and
            the largest constraint violation with the constraint it belongs to.
        """
        init = self.spec.initial if initial is None else boundary(self.eqs, initial, "initial")
        fin = self.spec.final if final is None else boundary(self.eqs, final, "final")
        p = self._param_vector(params)
        for data, which in ((init, "initial"), (fin, "final")):
            self._check_on_constraint_set(data, which, p)
        G = self._initial_guess(p, init, fin, params, guess, u, guess_tol, simulator)
        nlp = self.nlp
        values = {"X": G["X"], "Z": G["Z"], "U": G["U"], "D0": G["D0"][:, None], "DN": G["DN"][:, None],
                  "H": np.array([[G["h"]]])} | self._method.guess(self.spec, self.f, p, G)
        w0 = nlp.place(values, np.zeros(nlp.n_variables))
        lbx, ubx = nlp.lbx.copy(), nlp.ubx.copy()
        for key, data in (("D0", init), ("DN", fin)):
            idx = nlp.positions[key].reshape(-1)
            given = ~np.isnan(data)
            lbx[idx[given]] = ubx[idx[given]] = data[given]
        if G["same"]:
            w0 = guess.w.copy()
        w0 = np.clip(w0, lbx, ubx)
        nlp_p = p if self.free_time else np.append(p, self.T_bounds[0] / self.N)
        if warm_start is None:
            warm_start = isinstance(guess, OptimalControlSolution)
        log = {}    # Ipopt options of this solve's log level (none: the problem's own)
        if verbose is not None and "print_level" not in self._user_options \
                and (5 if verbose else 0) != self.ipopt_options.get("print_level"):
            log = {"print_level": 5 if verbose else 0}
        attempts = []
        if warm_start:
            opts = {k: v for k, v in WARM_START_OPTIONS.items() if k not in self._user_options} | log
            mult = {}
            if G["same"]:
                mult = {"lam_g0": guess.multipliers["lam_g"], "lam_x0": guess.multipliers["lam_x"]}
            else:
                opts = {k: v for k, v in opts.items() if not k.startswith("warm_start")}
            res = nlp.solve(w0, lbx, ubx, nlp_p, options=opts, **mult)
            attempts.append((("warm start with the guess's multipliers, " if mult else "warm start, ")
                             + ", ".join(f"{k}={v}" for k, v in opts.items() if not k.startswith("warm_start_")),
                             res))
            if not res.success:
                res = nlp.solve(w0, lbx, ubx, nlp_p, options=log)
                attempts.append(("cold start from the same guess", res))
        else:
            res = nlp.solve(w0, lbx, ubx, nlp_p, options=log)
            attempts.append(("cold start", res))
        sol = self._solution(res, nlp_p, p)
        sol.stats["attempts"] = [(what, r.status, r.iterations) for what, r in attempts]
        tried = "; ".join(f"{what}: {r.status} after {r.iterations} iterations" for what, r in attempts)
        if res.level == "acceptable" and not res.success:
            raise OptimizationError(
                f"{self.name}: Ipopt stopped at its acceptable level ({sol.status!r} after {sol.iterations} "
                f"iterations) with the constraints violated by {res.ipopt_violation:.3e} as Ipopt solves them "
                f"(largest violation {res.max_violation:.3e}, in {res.where}), above constr_viol_tol = "
                f"{res.tolerance:.1e}: not a solution. Ipopt options in effect: {self._acceptance_options()}. "
                f"Tried: {tried}. Tighten or drop the acceptable_* options, or loosen constr_viol_tol if that "
                "violation is good enough; see 'Success and the acceptable level' in docs/optimal_control.md.",
                status=sol.status, max_violation=res.max_violation, solution=sol)
        if not res.success:
            dependent = self._dependent_boundary_conditions(w0, res.w, lbx, ubx, nlp_p)
            if dependent:
                raise OptimizationError(
                    f"{self.name}: Ipopt failed with status {sol.status!r} after {sol.iterations} iterations; "
                    f"the boundary conditions are linearly dependent (with the dynamics, the Jacobian of the "
                    f"equality constraints is rank deficient at the guess): {', '.join(dependent)}. One of them "
                    "follows from the others and the dynamics (e.g. a coordinate no input moves, given at both "
                    "ends): leave it free (NaN, or leave the block out) in initial= or final=. Tried: "
                    f"{tried}; see 'When Ipopt does not converge' in docs/optimal_control.md.",
                    status=sol.status, max_violation=res.max_violation, solution=sol)
            raise OptimizationError(
                f"{self.name}: Ipopt failed with status {sol.status!r} after {sol.iterations} iterations; "
                f"largest constraint violation {res.max_violation:.3e} (in {res.where}). Tried: {tried}. "
                "The problem may be infeasible (check bounds, boundary conditions and T) or need a better "
                "guess (guess='simulate', a previous solution, or solve_refined from a coarse N) or more "
                "iterations (ipopt_options={'max_iter': ...}); see 'When Ipopt does not converge' in "
                "docs/optimal_control.md.",
                status=sol.status, max_violation=res.max_violation, solution=sol)
        if res.level == "acceptable":
            warnings.warn(
                f"{self.name}: Ipopt stopped at its acceptable level ({sol.status!r} after {sol.iterations} "
                f"iterations): the constraints hold to constr_viol_tol = {res.tolerance:.1e} (violation "
                f"{res.ipopt_violation:.1e} as Ipopt solves them), optimality only to the acceptable_* "
                f"tolerances ({self._acceptance_options()}); solution.level is 'acceptable'",
                AccuracyWarning, stacklevel=2)
        return sol

    def _dependent_boundary_conditions(self, w0, w, lbx, ubx, nlp_p) -> list[str]:
        """The boundary-condition rows that are linearly dependent on the other equality
        constraints both at the guess ``w0`` and at Ipopt's point ``w``, named by state symbol."""
        nlp = self.nlp
        rows = np.concatenate([nlp.rows_labelled("initial condition"), nlp.rows_labelled("final condition")])
        if not rows.size:
            return []
        both = set(nlp.dependent_rows(w0, nlp_p, lbx, ubx, rows)) & set(nlp.dependent_rows(w, nlp_p, lbx, ubx, rows))
        return [self._boundary_row_name(nlp.label_of(i)) for i in sorted(both)]

    def _boundary_row_name(self, label: str) -> str:
        """'final condition, entry 1' as 'final condition on y' (the state symbol of the row)."""
        head, _, entry = label.partition(", entry ")
        if not entry.isdigit():
            return label
        j, e = int(entry), self.eqs
        state = e.state.flat()
        if head == "final condition":
            rows = final_rows(e)
            symbols = [state[r] for r in rows]
        elif head == "initial condition (carried blocks)":
            symbols = [s for b in waist_structure(e).carried for s in e.state[b]]
        elif head == "initial condition":
            symbols = list(state)
        else:
            return label
        return f"{head} on {symbols[j]}" if j < len(symbols) else label

    def _acceptance_options(self) -> str:
        """The Ipopt options that decide an acceptable stop, as in effect for this problem."""
        keys = ["tol", "constr_viol_tol"] + sorted(k for k in self.ipopt_options if k.startswith("acceptable"))
        return ", ".join(f"{k}={self.ipopt_options[k]!r}" for k in keys if k in self.ipopt_options)

    def solve_refined(self, params: Mapping | None, Ns: Sequence[int], *, guess="interpolate", u=None,
                      **solve_kw) -> "Refinement":
        """Solve at each N of a geometric sequence (e.g. 25, 50, 100, 200), each seeded from the
        previous solution (resampled, warm-started), and report the costs and their observed
        order, an error estimate for the user (see :class:`Refinement`).

        This problem's own settings are used at every N; ``guess`` and ``u`` seed the first solve.
        If a level after the first fails, the refinement stops there and returns the levels it
        solved, with the failed N and its :class:`OptimizationError` in ``Refinement.failed`` and an
        ``AccuracyWarning`` (see docs/optimal_control.md); a failure of the first level raises.
        """
        Ns = [positive_int(n, f"Ns[{i}]") for i, n in enumerate(Ns)]
        if len(Ns) < 2:
            raise ValueError(f"Ns must hold at least two positive step counts, got {Ns}")
        ratios = np.array(Ns[1:]) / np.array(Ns[:-1])
        if np.any(ratios <= 1) or not np.allclose(ratios, ratios[0], rtol=1e-12):
            raise ValueError(f"Ns must grow geometrically (e.g. doubling), got {Ns}")
        sols, failed = [], None
        for i, N in enumerate(Ns):
            prob = self if N == self.N else self.with_N(N)
            try:
                sol = prob.solve(params, guess=guess if i == 0 else sols[-1], u=u if i == 0 else None, **solve_kw)
            except OptimizationError as err:
                if not sols:
                    raise
                failed = (N, err)
                break
            sols.append(sol)
        rep = Refinement(Ns[:len(sols)], sols, self._method.cost_order(self.eqs), ratio=float(ratios[0]),
                         requested=Ns, failed=failed)
        if failed is not None:
            warnings.warn(f"{self.name}: solve_refined stopped at N = {failed[0]} (not solved: {failed[1].status}, "
                          f"largest violation {failed[1].max_violation:.2e}); the result holds the levels "
                          f"N = {rep.Ns} and the failure in Refinement.failed", AccuracyWarning, stacklevel=2)
        return rep

    def with_N(self, N: int) -> "TrajectoryProblem":
        """The same problem with N steps."""
        args = dict(self._args) | {"N": N}
        if args.get("name") is not None:
            args["name"] = f"{args['name']}_N{N}"
        return type(self)(self._system, **args)

    @functools.cached_property
    def _replay(self) -> ca.Function:
        """(Z, X_0..N-1, U, p, h) -> (residual, update, invariants) at every step: the solution's
        step residuals and invariants, one call (built on the first solve, reused by every other)."""
        f, N = self.f, self.N
        args = [ca.SX.sym(f.residual.name_in(i), f.residual.sparsity_in(i)) for i in range(5)]
        step = ca.Function("replay_step", args, [f.residual(*args), f.update(*args), f.invariants(*args)])
        return step.map(N, [False, False, False, True, True], [False, False, False])

    def _solution(self, res, nlp_p, p) -> OptimalControlSolution:
        e, N = self.eqs, self.N
        out = self.nlp.outputs(res.w, nlp_p)
        X, Z, U = out["X"], out["Z"], out["U"]
        h = float(out["H"].item())
        R, upd, INV = (np.asarray(a).reshape(-1, N) for a in self._replay(Z, X[:, :N], U, p, h))
        rnorm = np.abs(R).max(axis=0) if R.size else np.zeros(N)
        rnorm = np.maximum(rnorm, np.abs(upd - X[:, 1:]).max(axis=0) if upd.size else 0.0)

        def split(arr, blocks):
            out, i = {}, 0
            for name, size in blocks.sizes.items():
                out[name] = arr[i:i + size, :].T.copy()
                i += size
            return out

        inv, i = {}, 0
        for name, size in self.f.invariant_sizes.items():
            a = INV[i:i + size, :].T
            inv[name] = a[:, 0] if size == 1 else a
            i += size
        if e.time is None:
            t = h * np.arange(N + 1)
        else:   # the times the dynamics used, from the clock (t_0, k)
            o = block_offsets(e.state)["clock"]
            t = X[o, :] + X[o + 1, :] * h
        traj = Trajectory(
            t=t, h=h, states=split(X, e.state), unknowns=split(Z, e.unknowns),
            inputs=split(U, e.inputs), residual=rnorm, invariants=inv,
            params=dict(zip(self._params.names, p)), tol=float(self.ipopt_options["constr_viol_tol"]),
            backend="ipopt+c" if self.library else "ipopt", wall_time=res.solve_time,
            extra={"cost": res.cost, "status": res.status})
        nodes = {}
        if hasattr(self._method, "node_values"):
            nodes = self._method.node_values(self.spec, X, Z, U, h)
        return OptimalControlSolution(
            nodes=nodes, trajectory=traj, cost=res.cost, status=res.status, success=res.success, level=res.level,
            iterations=res.iterations, solve_time=res.solve_time, build_time=self.build_time,
            max_violation=res.max_violation, T=h * N, transcription=self.transcription, stats=res.stats,
            w=res.w, multipliers={"lam_g": res.lam_g, "lam_x": res.lam_x},
            recipe=(type(self), self._system, dict(self._args)))

    def __repr__(self) -> str:
        T = f"T in {self.T_bounds}" if self.free_time else f"T={self.T_bounds[0]}"
        return (f"TrajectoryProblem({self.eqs.name!r}, {self.transcription}, N={self.N}, {T}, "
                f"{self.n_variables} variables, {self.n_constraints} constraints"
                f"{', C' if self.library else ''})")


def _rebuild(cls, system, args):
    return cls(system, **args)


def _codegen_from_backend(backend: str | None, codegen: bool | None) -> bool:
    """``backend='c'|'vm'`` as everywhere in dmech; ``codegen=`` is its deprecated spelling."""
    if codegen is not None:
        warnings.warn("TrajectoryProblem(codegen=...) is deprecated; use backend='c' (codegen=True) or "
                      "backend='vm' (codegen=False), as for solvers.compile", DeprecationWarning, stacklevel=3)
        if backend is not None and backend != ("c" if codegen else "vm"):
            raise ValueError(f"backend={backend!r} contradicts codegen={codegen!r}; give backend= only")
        return bool(codegen)
    if backend is None:
        return False
    if backend not in ("vm", "c"):
        raise ValueError(f"backend must be 'vm' or 'c', got {backend!r}")
    return backend == "c"
