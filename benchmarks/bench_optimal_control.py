"""Benchmark: dmech's DMOC against CasADi Opti direct collocation on Kelly's cart-pole swing-up.

Run ``python benchmarks/bench_optimal_control.py --quick`` (not a test; <= 5 minutes idle) for
the equal-accuracy comparison, without ``--quick`` for the full sweeps (midpoint,
gauss2, gauss3, Hermite–Simpson, Legendre-3) and the Ipopt-iteration table, ``--codegen`` for the
compiled NLP. The problem (Kelly, SIAM Review 59(4) 2017: cart 1 kg, pole 0.3 kg, l = 0.5 m,
g = 9.81, T = 2 s, d = 1 m, |u| <= 20 N, |x| <= 2 m, minimise the integral of u^2) is solved with

* dmech ``TrajectoryProblem``: the Galerkin DMOC (gauss2, gauss3; cold, or seeded from N/3 as
  ``solve_refined`` does, or gauss3 seeded from a gauss2 solve at N/3) and the midpoint DMOC
  (SX, Ipopt/MUMPS),
* CasADi Opti, Hermite–Simpson (Kelly's transcription, u piecewise linear),
* CasADi Opti, degree-3 Legendre collocation with u at the collocation points,

both Opti problems expanded to SX (``expand=True``), all with the same Ipopt options, interleaved
level by level in one process. Timed for every method alike: the Ipopt call, by CasADi's own
``record_time`` timers (CPU ``t_proc_total`` and wall ``t_wall_total``); NLP construction is
printed separately, and ``first``: the wall time from nothing to the first solution (build and
first calls, Python included: what a one-off solve costs a user). The cost error is against ``solvers.ocp.collocation_reference`` (degree 6).

The functions here are also the independent reference the tests use: the continuous
cart-pole dynamics are Kelly's closed form (his eq. E.1-E.2), written by hand, not derived by dmech.
"""
from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

KELLY = {"m1": 1.0, "m2": 0.3, "l": 0.5, "g": 9.81, "T": 2.0, "d": 1.0, "umax": 20.0, "xmax": 2.0}
IPOPT = {"tol": 1e-10, "constr_viol_tol": 1e-10, "max_iter": 3000, "print_level": 0, "sb": "yes"}


def cart_pole_ode(s, u, m1=KELLY["m1"], m2=KELLY["m2"], l=KELLY["l"], g=KELLY["g"]):
    """Kelly (2017) eq. (E.1)-(E.2): s = (x, theta, x_dot, theta_dot), theta = 0 hanging down."""
    q2, dq1, dq2 = s[1], s[2], s[3]
    c, sn = ca.cos(q2), ca.sin(q2)
    ddq1 = (l * m2 * sn * dq2**2 + u + m2 * g * c * sn) / (m1 + m2 * (1 - c**2))
    ddq2 = -(l * m2 * c * sn * dq2**2 + u * c + (m1 + m2) * g * sn) / (l * m1 + l * m2 * (1 - c**2))
    return ca.vertcat(dq1, dq2, ddq1, ddq2)


def _boundary(opti, s0, sN, p=KELLY):
    opti.subject_to(s0 == ca.DM([0, 0, 0, 0]))
    opti.subject_to(sN == ca.DM([p["d"], np.pi, 0, 0]))


def _finish(opti, t_start, repeats=1):
    """Build and solve once (time to first solution), then ``repeats`` timed solves from the same
    guess; the fastest by CPU is kept. record_time: CasADi's wall and CPU timers of the nlpsol
    call, as for dmech's solves."""
    opti.solver("ipopt", {"expand": True, "print_time": False, "record_time": True}, IPOPT)
    sol = opti.solve()
    first = time.perf_counter() - t_start
    best = None
    for _ in range(repeats):
        t1 = time.perf_counter()
        sol = opti.solve()  # the solver is built; this times the solve alone
        solve = time.perf_counter() - t1
        st = sol.stats()
        if best is None or st["t_proc_total"] < best[1]["t_proc_total"]:
            best = (solve, st, sol)
    solve, st, sol = best
    return {"cost": float(sol.value(opti.f)), "iterations": int(st["iter_count"]),
            "status": st["return_status"], "solve_time": solve, "first_solution": first,
            "ipopt_wall": float(st["t_wall_total"]), "ipopt_cpu": float(st["t_proc_total"]),
            "variables": int(opti.nx), "constraints": int(opti.ng), "sol": sol}


def hermite_simpson(N: int, p=KELLY, repeats: int = 1) -> dict:
    """Kelly's Hermite–Simpson (separated) transcription in Opti: states and u at knots and midpoints."""
    t_start = time.perf_counter()
    opti = ca.Opti()
    h = p["T"] / N
    S = opti.variable(4, N + 1)
    Sm = opti.variable(4, N)
    U = opti.variable(1, N + 1)
    Um = opti.variable(1, N)
    J = 0
    for k in range(N):
        fk, fk1 = cart_pole_ode(S[:, k], U[k], p["m1"], p["m2"], p["l"], p["g"]), \
            cart_pole_ode(S[:, k + 1], U[k + 1], p["m1"], p["m2"], p["l"], p["g"])
        fm = cart_pole_ode(Sm[:, k], Um[k], p["m1"], p["m2"], p["l"], p["g"])
        opti.subject_to(Sm[:, k] == (S[:, k] + S[:, k + 1]) / 2 + h / 8 * (fk - fk1))
        opti.subject_to(S[:, k + 1] == S[:, k] + h / 6 * (fk + 4 * fm + fk1))
        J += h / 6 * (U[k]**2 + 4 * Um[k]**2 + U[k + 1]**2)
    opti.minimize(J)
    opti.subject_to(opti.bounded(-p["umax"], ca.vec(U), p["umax"]))
    opti.subject_to(opti.bounded(-p["umax"], ca.vec(Um), p["umax"]))
    opti.subject_to(opti.bounded(-p["xmax"], S[0, :], p["xmax"]))
    _boundary(opti, S[:, 0], S[:, N], p)
    s = np.linspace(0, 1, N + 1)
    opti.set_initial(S, np.vstack([p["d"] * s, np.pi * s, 0 * s, 0 * s]))
    sm = (s[:-1] + s[1:]) / 2
    opti.set_initial(Sm, np.vstack([p["d"] * sm, np.pi * sm, 0 * sm, 0 * sm]))
    return _finish(opti, t_start, repeats)


def _collocation_matrices(degree: int):
    """Gauss–Legendre collocation on [0, 1] with tau_0 = 0 (``solvers.ocp.collocation_matrices``)."""
    from dmech.solvers.ocp import collocation_matrices

    return collocation_matrices(degree)


def legendre_collocation(N: int, degree: int = 3, controls: str = "constant", p=KELLY, repeats: int = 1) -> dict:
    """Direct collocation at Gauss–Legendre points (CasADi's ``direct_collocation`` scheme).

    ``controls='constant'``: u constant on each interval (CasADi's example; the benchmark).
    ``controls='collocated'``: u a free value at every collocation point, cost by the Gauss
    quadrature; then the cost converges at high order and serves as the continuous limit.
    """
    t_start = time.perf_counter()
    tau, C, D, B = _collocation_matrices(degree)
    opti = ca.Opti()
    h = p["T"] / N
    S = opti.variable(4, N + 1)
    Sc = opti.variable(4, N * degree)
    U = opti.variable(1, N if controls == "constant" else N * degree)
    J = 0
    for k in range(N):
        pts = [S[:, k]] + [Sc[:, k * degree + j] for j in range(degree)]
        for j in range(1, degree + 1):
            xp = sum(C[r, j] * pts[r] for r in range(degree + 1))
            uj = U[k] if controls == "constant" else U[k * degree + j - 1]
            opti.subject_to(h * cart_pole_ode(pts[j], uj, p["m1"], p["m2"], p["l"], p["g"]) == xp)
            J += B[j] * uj**2 * h
        opti.subject_to(S[:, k + 1] == sum(D[r] * pts[r] for r in range(degree + 1)))
    opti.minimize(J)
    opti.subject_to(opti.bounded(-p["umax"], ca.vec(U), p["umax"]))
    opti.subject_to(opti.bounded(-p["xmax"], S[0, :], p["xmax"]))
    _boundary(opti, S[:, 0], S[:, N], p)
    s = np.linspace(0, 1, N + 1)
    opti.set_initial(S, np.vstack([p["d"] * s, np.pi * s, 0 * s, 0 * s]))
    sc = np.concatenate([(k + tau[1:]) / N for k in range(N)])
    opti.set_initial(Sc, np.vstack([p["d"] * sc, np.pi * sc, 0 * sc, 0 * sc]))
    out = _finish(opti, t_start, repeats)
    out["states"] = np.asarray(out["sol"].value(S))     # (x, theta, x_dot, theta_dot) at t_k = k T/N
    return out


def gauss_collocation_reference(N: int, degree: int = 6, p=KELLY) -> dict:
    """The converged continuous optimum: ``solvers.ocp.collocation_reference`` (Gauss–Legendre
    collocation of degree ``degree`` with collocated controls, cost and mesh states of order
    2 degree) of Kelly's hand-written ODE.

    Returns the cost, Ipopt's status and the states (x, theta, x_dot, theta_dot) at t_k = k T/N.
    """
    from dmech.solvers.ocp import collocation_reference

    ref = collocation_reference(lambda s, u: cart_pole_ode(s, u[0], p["m1"], p["m2"], p["l"], p["g"]),
                                N=N, T=p["T"], initial=[0, 0, 0, 0], final=[p["d"], np.pi, 0, 0], n_u=1,
                                degree=degree, state_bounds=([-p["xmax"], np.nan, np.nan, np.nan],
                                              [p["xmax"], np.nan, np.nan, np.nan]),
                                input_bounds=([-p["umax"]], [p["umax"]]), ipopt_options=IPOPT)
    return {"cost": ref.cost, "status": ref.status, "iterations": ref.iterations, "states": ref.states.T}


def dmech_dmoc(N: int, codegen: bool = False, p=KELLY) -> dict:
    """dmech: model -> derive.euler_lagrange -> TrajectoryProblem -> Ipopt (timed from the model)."""
    from dmech import derive
    from dmech import solvers

    t_start = time.perf_counter()
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    ocp = solvers.TrajectoryProblem(
        eqs, N=N, T=p["T"], running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
        final={"q": [p["d"], np.pi], "v": [0, 0]}, bounds={u: (-p["umax"], p["umax"]), x: (-p["xmax"], p["xmax"])},
        ipopt_options=IPOPT, backend="c" if codegen else "vm")
    values = {s: p[str(s)] for s in ex.model.params}
    sol = ocp.solve(values)
    first = time.perf_counter() - t_start
    sol = ocp.solve(values)
    return {"cost": sol.cost, "iterations": sol.iterations, "status": sol.status, "solve_time": sol.solve_time,
            "first_solution": first, "variables": ocp.n_variables, "constraints": ocp.n_constraints,
            "build_time": ocp.build_time}


def _best(fn, N, repeats=3, **kw):
    """Median solve time over ``repeats`` runs (each builds afresh); first-solution time of the first."""
    runs = [fn(N, **kw) for _ in range(repeats)]
    out = dict(runs[0])
    out["solve_time"] = float(np.median([r["solve_time"] for r in runs]))
    out["first_solution"] = float(np.median([r["first_solution"] for r in runs]))
    return out


class _Dmech:
    """dmech problems on one model, derived once per rule: midpoint DMOC, Galerkin gauss2/gauss3."""

    def __init__(self, p=KELLY):
        from dmech import derive
        from dmech import solvers

        self.solvers, self.p = solvers, p
        self.ex = derive.models.cart_pole()
        self.values = {s: p[str(s)] for s in self.ex.model.params}
        t0 = time.perf_counter()
        self.midpoint = derive.euler_lagrange(self.ex.model, "midpoint")
        self.derive_time = {"midpoint": time.perf_counter() - t0}
        self.galerkin = {}
        for rule in ("gauss2", "gauss3"):
            t0 = time.perf_counter()
            self.galerkin[rule] = solvers.ocp.GalerkinDMOC(self.ex.model, rule)
            self.derive_time[rule] = time.perf_counter() - t0

    def problem(self, rule: str, N: int, scaled: bool = True):
        m, p, solvers = self.ex.model, self.p, self.solvers
        (u,) = m.inputs
        x = m.q[0]
        kw = dict(N=N, T=p["T"], running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                  final={"q": [p["d"], np.pi], "v": [0, 0]},
                  bounds={u: (-p["umax"], p["umax"]), x: (-p["xmax"], p["xmax"])}, ipopt_options=IPOPT)
        if rule == "midpoint":
            tr = solvers.ocp.PositionDMOC()
            if not scaled:
                tr.scale_momentum_rows = False
            return solvers.TrajectoryProblem(self.midpoint, transcription=tr, **kw)
        g = self.galerkin[rule]
        return solvers.TrajectoryProblem(g.equations, transcription=g, **kw)

    def run(self, rule: str, N: int, repeats: int = 3, scaled: bool = True) -> dict:
        """Cold solves from the straight-line guess: the fastest of ``repeats`` (Ipopt call only)."""
        t0 = time.perf_counter()
        ocp = self.problem(rule, N, scaled)
        build = time.perf_counter() - t0
        sols, calls = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sols.append(ocp.solve(self.values))
            calls.append(time.perf_counter() - t0)
        best = min(sols, key=lambda s: s.stats["t_proc_total"])
        return {"cost": sols[0].cost, "iterations": sols[0].iterations, "status": sols[0].status,
                "solve_time": float(np.min([s.solve_time for s in sols])), "build": build, "call": min(calls),
                "first": build + calls[0],
                "ipopt_cpu": float(best.stats["t_proc_total"]), "ipopt_wall": float(best.stats["t_wall_total"]),
                "variables": ocp.n_variables}

    def run_refined(self, rule: str, N: int, ratio: int = 3, repeats: int = 3, coarse_rule: str | None = None) -> dict:
        """Solve at N // ratio from the straight-line guess, then at N seeded (resampled, warm-started)
        from it: ``solve_refined(params, [N // ratio, N])``'s two solves, or with ``coarse_rule``
        the coarse level by another rule (``fine.solve(params, guess=coarse.solve(params))``; the
        guess is resampled as curves in time, whatever the rule). The time is the sum of both Ipopt
        calls (the fastest pair of ``repeats``); both NLP constructions are excluded."""
        Nc = max(N // ratio, 5)
        t0 = time.perf_counter()
        coarse, fine = self.problem(coarse_rule or rule, Nc), self.problem(rule, N)
        build = time.perf_counter() - t0
        pairs, calls = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sc = coarse.solve(self.values)
            sf = fine.solve(self.values, guess=sc)
            calls.append(time.perf_counter() - t0)
            pairs.append((sc, sf))
        sc, sf = min(pairs, key=lambda ab: ab[0].stats["t_proc_total"] + ab[1].stats["t_proc_total"])
        return {"cost": sf.cost, "iterations": f"{sc.iterations}+{sf.iterations}", "status": sf.status,
                "solve_time": sc.solve_time + sf.solve_time, "build": build, "call": min(calls),
                "first": build + calls[0],
                "ipopt_cpu": float(sc.stats["t_proc_total"] + sf.stats["t_proc_total"]),
                "ipopt_wall": float(sc.stats["t_wall_total"] + sf.stats["t_wall_total"]),
                "variables": fine.n_variables}


def _opti(fn, N, repeats=3, **kw) -> dict:
    r = fn(N, repeats=repeats, **kw)
    r["build"] = r["first_solution"] - r["solve_time"]
    r["call"] = r["solve_time"]     # opti.solve(), the whole call
    r["first"] = r["first_solution"]
    return r


# N grids with about the same relative spacing (15-25 %) where each method crosses the targets
SWEEPS = {
    "dmech midpoint DMOC": [50, 100, 200, 400, 800, 1600],
    "dmech Galerkin gauss2": [20, 40, 60, 80, 100, 120, 140, 160, 200, 240],
    "dmech Galerkin gauss3": [20, 30, 35, 40, 45, 50, 60, 70, 80, 90, 100, 120],
    "dmech gauss3, from N/3": [30, 35, 40, 45, 50, 60, 70, 80, 90, 100, 120],
    "dmech gauss3, from gauss2 N/3": [30, 35, 40, 45, 50, 60, 70, 80, 90, 100, 120],
    "Opti Hermite-Simpson": [25, 50, 60, 75, 90, 100, 125, 150, 175, 200, 250, 300, 400],
    "Opti Legendre-3 (u collocated)": [10, 20, 30, 35, 40, 45, 50, 60, 70, 80, 90],
}
# --quick: only the levels around the 1e-5 and 1e-7 crossings of the contenders (<= 5 minutes)
QUICK = {
    "dmech Galerkin gauss3": [40, 45, 50, 60, 70, 80, 90, 100, 120],
    "dmech gauss3, from N/3": [40, 45, 50, 60, 70, 80, 90, 100, 120],
    "dmech gauss3, from gauss2 N/3": [40, 45, 50, 60, 70, 80, 90, 100, 120],
    "Opti Hermite-Simpson": [60, 75, 90, 100, 150, 175, 200, 250],
    "Opti Legendre-3 (u collocated)": [35, 40, 45, 50, 60, 70, 80, 90],
}
TARGETS = (1e-3, 1e-5, 1e-7)


def equal_accuracy(repeats: int = 3, quick: bool = False) -> dict:
    """Cost error against the converged optimum and Ipopt time per method and N, interleaved
    level by level. Timed: the Ipopt call alone (CasADi's ``record_time`` timers, the same for
    every method; NLP construction and, for dmech, the Python around the call excluded), the
    fastest of ``repeats`` solves from the same guess (on a shared machine the least disturbed)."""
    sweeps = QUICK if quick else SWEEPS
    ref = gauss_collocation_reference(60, degree=6)
    J_star = ref["cost"]
    dm = _Dmech()
    print(f"converged optimum J* = {J_star:.12f} (solvers.ocp.collocation_reference, degree 6, N = 60); "
          f"derivation: " + ", ".join(f"{k} {v:.2f} s" for k, v in dm.derive_time.items()))
    runners = {
        "dmech midpoint DMOC": lambda N: dm.run("midpoint", N, repeats),
        "dmech Galerkin gauss2": lambda N: dm.run("gauss2", N, repeats),
        "dmech Galerkin gauss3": lambda N: dm.run("gauss3", N, repeats),
        "dmech gauss3, from N/3": lambda N: dm.run_refined("gauss3", N, 3, repeats),
        "dmech gauss3, from gauss2 N/3": lambda N: dm.run_refined("gauss3", N, 3, repeats, coarse_rule="gauss2"),
        "Opti Hermite-Simpson": lambda N: _opti(hermite_simpson, N, repeats),
        "Opti Legendre-3 (u collocated)": lambda N: _opti(legendre_collocation, N, repeats, controls="collocated"),
    }
    rows = {name: [] for name in sweeps}
    print(f"{'method':<32} {'N':>5} {'vars':>6} {'iter':>6} {'cost':>16} {'|J-J*|':>9} {'cpu [s]':>9} "
          f"{'wall [s]':>9} {'call [s]':>9} {'build [s]':>10} {'first [s]':>10}")
    for i in range(max(len(v) for v in sweeps.values())):      # interleaved: level i of every method
        for name, Ns in sweeps.items():
            if i < len(Ns):
                r = runners[name](Ns[i])
                r["N"], r["error"] = Ns[i], abs(r["cost"] - J_star)
                rows[name].append(r)
                print(f"{name:<32} {Ns[i]:>5} {r['variables']:>6} {r['iterations']:>6} {r['cost']:>16.10f} "
                      f"{r['error']:>9.2e} {r['ipopt_cpu']:>9.4f} {r['ipopt_wall']:>9.4f} {r['call']:>9.4f} {r['build']:>10.3f} {r['first']:>10.3f}",
                      flush=True)
    print("\ntime to reach a cost error: Ipopt CPU time at the smallest N of the sweep from which on every "
          "level stays below it ('-' if none):")
    print(f"{'method':<32} " + " ".join(f"{f'{t:.0e}':>18}" for t in TARGETS))
    reach = {}
    for name, rs in rows.items():
        reach[name] = []
        for tgt in TARGETS:
            # reached and kept: an error that oscillates in N (e.g. changes sign) must not win by luck
            stays = [i for i in range(len(rs)) if all(r["error"] <= tgt for r in rs[i:])]
            reach[name].append(rs[stays[0]] if stays else None)
        cells = [f"{r['ipopt_cpu']:.4f} s (N={r['N']})" if r else "-" for r in reach[name]]
        print(f"{name:<32} " + " ".join(f"{c:>18}" for c in cells))
    print("\ntarget: dmech gauss2/gauss3 reaches the error in <= 0.5x the time of the faster Opti "
          "transcription, same run")
    for i, tgt in enumerate(TARGETS[1:], start=1):
        def best(names, key):
            got = [(reach[n][i][key], n) for n in names if n in reach and reach[n][i] is not None]
            return min(got) if got else None
        for key, what in (("ipopt_cpu", "CPU"), ("ipopt_wall", "wall")):
            for label, names in (("cold", ["dmech Galerkin gauss2", "dmech Galerkin gauss3"]),
                                 ("seeded", ["dmech gauss3, from N/3", "dmech gauss3, from gauss2 N/3"])):
                d = best(names, key)
                o = best(["Opti Hermite-Simpson", "Opti Legendre-3 (u collocated)"], key)
                if d and o:
                    verdict = "met" if d[0] <= 0.5 * o[0] else "missed"
                    print(f"TARGET {tgt:.0e} {what:<4} dmech {label:<8}: {d[1]} {d[0]:.4f} s / {o[1]} {o[0]:.4f} s "
                          f"= {d[0] / o[0]:.2f}  ({verdict}, target <= 0.50)")
                else:
                    print(f"TARGET {tgt:.0e} {what:<4} dmech {label:<8}: not reached in the sweep")
    return reach


def iteration_growth() -> None:
    """Ipopt iterations of the midpoint DMOC vs N, momentum rows scaled by h (now) and not (before)."""
    dm = _Dmech()
    print(f"{'N':>5} {'iter (rows x h)':>16} {'iter (unscaled)':>16} {'solve [s]':>10} {'unscaled [s]':>12}")
    for N in (50, 100, 200, 400, 800, 1600):
        a, b = dm.run("midpoint", N, 1), dm.run("midpoint", N, 1, scaled=False)
        print(f"{N:>5} {a['iterations']:>16} {b['iterations']:>16} {a['solve_time']:>10.3f} {b['solve_time']:>12.3f}",
              flush=True)


def main(argv=None) -> int:
    import os
    import subprocess

    argv = sys.argv[1:] if argv is None else argv
    with_codegen = "--codegen" in argv
    only_codegen = "--only-codegen" in argv
    quick = "--quick" in argv
    print(f"cart-pole swing-up (Kelly 2017), Ipopt {IPOPT}, MUMPS; {os.cpu_count()} cores, "
          f"{platform.processor() or platform.machine()}, CasADi {ca.__version__}, {time.strftime('%Y-%m-%d %H:%M')}")
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    if not only_codegen:
        equal_accuracy(quick=quick)
        if not quick:
            print()
            iteration_growth()
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    if with_codegen or only_codegen:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            os.environ["DMECH_CACHE"] = tmp   # a cold cache: gcc time included
            for N in (20, 50):
                vm = _best(dmech_dmoc, N)
                c = dmech_dmoc(N, codegen=True)
                c_solve = float(np.median([dmech_dmoc(N, codegen=True)["solve_time"] for _ in range(3)]))
                gain = vm["solve_time"] - c_solve
                pays = f"pays off after ~{c['build_time'] / gain:.0f} solves" if gain > 0 else "never pays off"
                print(f"{N:>5} compiled NLP (C, -O2): build {c['build_time']:.1f} s (cold cache), solve "
                      f"{c_solve:.4f} s vs SX VM {vm['solve_time']:.4f} s (speed-up {vm['solve_time'] / c_solve:.2f}x); "
                      f"{pays}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    raise SystemExit(main())
