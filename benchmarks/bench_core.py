"""Core pipeline benchmarks: time per step, build time and time to accuracy for n-link chains.

Sections (each one command, each meant to finish in <= 5 minutes on an idle 2-core machine):

``--steps``     (a) compiled C loop, (b) CasADi VM loop (mapaccum), (c) a plain Python loop calling
                scipy.optimize.fsolve on the lambdified explicit sympy equations, side by side.
``--build``     cold-cache build per rule and n (midpoint, trapezoid, gauss2, gauss3 x n = 2, 5,
                10, 20, and the 40-link midpoint chain): derive / CasADi functions / C generation /
                gcc wall / gcc CPU / total, the generated size, and the step time of the result.
``--vs-main PATH``  build time and steps of this checkout against the one at PATH (e.g.
                /work/main): its library built by its own code in a subprocess, both timed
                interleaved in this process.
``--accuracy N [N ...]``  time to accuracy over 2 s of motion for chains of N links: dmech's best
                rule at its best h against scipy DOP853 and odeint at matched accuracy.

Run e.g. ``.venv/bin/python benchmarks/bench_core.py --build``; no argument runs
``--steps --build --accuracy 2 10``.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import tempfile
import time
import warnings

import numpy as np
import sympy as sp
from scipy.optimize import fsolve

from dmech import derive
from dmech import solvers

H = 0.01


def python_fsolve_loop(eqs, x0, z0, params, steps):
    """Plain Python/scipy stepping on the explicit sympy equations (the baseline)."""
    ex = eqs.explicit()
    args = [*ex.unknowns.flat(), *ex.state.flat(), *ex.params, ex.h]
    z = sp.Matrix(ex.unknowns.flat())
    r = sp.lambdify(args, list(ex.residual), "numpy")
    J = sp.lambdify(args, ex.residual.jacobian(z), "numpy")
    upd = sp.lambdify(args, list(ex.update.flat()), "numpy")
    p = [params[s] for s in ex.params]
    x, zk = list(x0), np.array(z0)
    nq = len(ex.state["q"])
    warnings.filterwarnings("ignore", "The iteration is not making good progress")  # fsolve near xtol
    t0 = time.perf_counter()
    for _ in range(steps):
        zk = fsolve(lambda zz: r(*zz, *x, *p, H), zk, fprime=lambda zz: np.array(J(*zz, *x, *p, H), float), xtol=1e-12)
        xn = upd(*zk, *x, *p, H)
        zk = 2 * np.asarray(xn[:nq]) - np.asarray(x[:nq])
        x = xn
    return (time.perf_counter() - t0) / steps


def per_step(sim, ex, steps):
    n = sim.eqs.state.sizes["q"]
    q0, v0 = np.linspace(0.3, 0.6, n), np.zeros(n)
    sim.run(q0=q0, v0=v0, h=H, steps=10, params=ex.params)
    t0 = time.perf_counter()
    tr = sim.run(q0=q0, v0=v0, h=H, steps=steps, params=ex.params)
    return (time.perf_counter() - t0) / steps, tr


def continuous_rhs(model, params):
    """f(t, [q, v]) for M(q) v' = dL/dq - (d2L/dv dq) v: M and the right-hand side from one
    CasADi function of L (the graph dmech translates; sympy's own derivatives of a 20-link L
    take minutes), the solve in numpy (the scipy side)."""
    import casadi as ca
    from dmech.solvers._translate import Translator

    n = model.n
    y = ca.SX.sym("y", 2 * n)
    env = {s: y[i] for i, s in enumerate((*model.q, *model.v))} | {s: ca.SX(float(val)) for s, val in params.items()}
    L = Translator(env)([model.lagrangian])
    q, v = y[:n], y[n:]
    Lv = ca.gradient(L, v)
    F = ca.Function("f", [y], [ca.densify(ca.jacobian(Lv, v)), ca.gradient(L, q) - ca.mtimes(ca.jacobian(Lv, q), v)])

    def f(t, yv):
        M, r = F(yv)
        return np.concatenate([yv[n:], np.linalg.solve(M.full(), r.full().ravel())])

    return f


def best_time(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


ACCURACIES = [1e-4, 1e-6, 1e-8, 1e-10]


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def _gcc_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def step_time(sim, n: int, params, steps: int = 2000, repeat: int = 5) -> float:
    """Best-of CPU seconds per step of the compiled loop (chain from rest, h = 0.01)."""
    q0, v0 = np.linspace(0.3, 0.6, n), np.zeros(n)
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        sim.run(q0=q0, v0=v0, h=H, steps=steps, params=params)
        best = min(best, (time.process_time() - t0) / steps)
    return best


def time_to_accuracy(n: int, rules=None, T: float = 2.0) -> None:
    """Error in q(T) against a DOP853 reference at rtol 1e-13, and the wall time each method needs
    to reach it: dmech (its best rule at its best h), scipy DOP853 and odeint (rtol = atol swept).
    dmech's libraries come from the compile cache (build time is the --build section's)."""
    from scipy.integrate import odeint, solve_ivp

    rules = rules or ("midpoint", "gauss2", "gauss3")
    ex = derive.models.pendulum_chain(n)
    q0, v0 = np.linspace(0.3, 0.6, n), np.zeros(n)
    f = continuous_rhs(ex.model, ex.params)
    y0 = np.concatenate([q0, v0])
    ref = solve_ivp(f, (0, T), y0, method="DOP853", rtol=1e-13, atol=1e-13).y[:n, -1]
    points = {"dmech": [], "DOP853": [], "odeint": []}
    for rule in rules:
        sim = solvers.compile(derive.euler_lagrange(ex.model, rule))
        for steps in (25, 50, 100, 200, 400, 800, 1600, 3200, 6400, 12800, 25600):
            t, tr = best_time(lambda: sim.run(q0=q0, v0=v0, h=T / steps, steps=steps, params=ex.params))
            err = np.abs(tr["q"][-1] - ref).max()
            points["dmech"].append((err, t, f"{rule} h={T / steps:.2g}"))
            if err < 3e-11 or t > 20:
                break
    for tol in 10.0 ** -np.arange(3, 13.5, 1.0 if n > 10 else 0.5):
        rep = 3 if n <= 10 else 1
        t, sol = best_time(lambda: solve_ivp(f, (0, T), y0, method="DOP853", rtol=tol, atol=tol).y[:n, -1], rep)
        points["DOP853"].append((np.abs(sol - ref).max(), t, f"tol={tol:.0e}"))
        t, sol = best_time(lambda: odeint(f, y0, [0, T], rtol=tol, atol=tol, tfirst=True)[-1, :n], rep)
        points["odeint"].append((np.abs(sol - ref).max(), t, f"tol={tol:.0e}"))
    for acc in ACCURACIES:
        best = {}
        for k, pts in points.items():
            ok = [(t, lab) for e, t, lab in pts if e <= acc]
            best[k] = min(ok) if ok else (np.nan, "-")
        d, p, o = best["dmech"][0], best["DOP853"][0], best["odeint"][0]
        print(f"{n:4d} {acc:8.0e} {d * 1e3:10.3f} {p * 1e3:10.3f} {o * 1e3:10.3f} {p / d:9.1f} {o / d:9.1f}   "
              f"{best['dmech'][1]}", flush=True)


def build_case(n: int, rule: str) -> dict:
    """One cold build, as solvers.compile does it, timed by phase; and its step time."""
    from dmech.solvers.native._codegen import generate_units
    from dmech.solvers._simulate import Simulator, _build

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ex = derive.models.pendulum_chain(n)
        eqs = derive.euler_lagrange(ex.model, rule)
        t1 = time.perf_counter()
        f = solvers.build_functions(eqs)
        t2 = time.perf_counter()
        c0 = _gcc_cpu()
        lib = _build(f, directory=tmp)
        t3 = time.perf_counter()
        gcc_cpu = _gcc_cpu() - c0
        g0 = time.perf_counter()
        units, _ = generate_units(f.c_functions(), eqs.name)   # (again, to time the generation alone)
        gen = time.perf_counter() - g0
        sim = Simulator(f, "c", lib, {"directory": tmp})
        us = step_time(sim, n, ex.params, steps=2000 if n <= 20 else 500) * 1e6
        return {"derive": t1 - t0, "functions": t2 - t1, "codegen": gen, "gcc": t3 - t2 - gen,
                "gcc_cpu": gcc_cpu, "total": t3 - t0, "kB": sum(map(len, units.values())) / 1e3,
                "ops": sum(g.n_instructions() for g in f.c_functions()), "us": us}


BUILD_CASES = [(n, r) for n in (2, 5, 10, 20) for r in ("midpoint", "trapezoid", "gauss2", "gauss3")] + [(40, "midpoint")]


def build_table(cases=BUILD_CASES) -> None:
    print(f"{'n':>4s} {'rule':>10s} {'derive':>7s} {'funcs':>7s} {'codegen':>7s} {'gcc':>7s} {'gcc cpu':>8s} "
          f"{'total':>7s} {'C kB':>7s} {'ops':>7s} {'us/step':>8s}   (seconds; cold cache, wall unless cpu)")
    for n, rule in cases:
        r = build_case(n, rule)
        print(f"{n:4d} {rule:>10s} {r['derive']:7.2f} {r['functions']:7.2f} {r['codegen']:7.2f} {r['gcc']:7.2f} "
              f"{r['gcc_cpu']:8.2f} {r['total']:7.2f} {r['kB']:7.0f} {r['ops']:7d} {r['us']:8.2f}", flush=True)


_MAIN_BUILD = """
import json, resource, sys, time
t0 = time.perf_counter()
from dmech import derive, solvers
t1 = time.perf_counter()
ex = derive.models.pendulum_chain({n})
sim = solvers.compile(derive.euler_lagrange(ex.model, {rule!r}), directory={tmp!r})
r = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({{"folder": str(sim.library.folder), "build": time.perf_counter() - t1,
                   "gcc_cpu": r.ru_utime + r.ru_stime}}))
"""


def steps_vs_main(main_path: str, cases=((20, "midpoint"), (40, "midpoint"), (10, "gauss2"))) -> None:
    """Build and steps of this checkout against another (``main_path``, e.g. /work/main), in one
    run: the other's library is built by its own code in a subprocess (cold cache; derive +
    functions + compile, imports excluded), loaded here, and both are timed interleaved."""
    import json
    import sys

    from dmech.solvers.native._codegen import open_library
    from dmech.solvers._simulate import Simulator, _build

    print(f"{'n':>4s} {'rule':>10s} {'main build':>10s} {'this build':>10s} {'main gcc cpu':>12s} {'this gcc cpu':>12s} "
          f"{'main us':>8s} {'this us':>8s} {'this/main':>9s}")
    for n, rule in cases:
        with tempfile.TemporaryDirectory() as tmp:
            env = dict(os.environ, PYTHONPATH=main_path)
            out = subprocess.run([sys.executable, "-c", _MAIN_BUILD.format(n=n, rule=rule, tmp=tmp)], env=env,
                                 capture_output=True, text=True, check=True, cwd=main_path)
            other = json.loads(out.stdout.strip().splitlines()[-1])
            t0 = time.perf_counter()
            ex = derive.models.pendulum_chain(n)
            eqs = derive.euler_lagrange(ex.model, rule)
            f = solvers.build_functions(eqs)
            c0 = _gcc_cpu()
            this = Simulator(f, "c", _build(f, directory=tmp), {"directory": tmp})
            build, gcc_cpu = time.perf_counter() - t0, _gcc_cpu() - c0
            # the other library runs through the same Simulator (same layout and C driver ABI)
            main = Simulator(solvers.build_functions(eqs, block_ops=0), "c", open_library(other["folder"], None),
                             {"directory": tmp})
            best = {"main": np.inf, "this": np.inf}
            for _ in range(5):   # interleaved, so that a change of load hits both
                for k, sim in (("main", main), ("this", this)):
                    best[k] = min(best[k], step_time(sim, n, ex.params, steps=1000, repeat=1))
        print(f"{n:4d} {rule:>10s} {other['build']:10.2f} {build:10.2f} {other['gcc_cpu']:12.2f} {gcc_cpu:12.2f} "
              f"{best['main'] * 1e6:8.2f} {best['this'] * 1e6:8.2f} {best['this'] / best['main']:9.3f}", flush=True)


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # the checkout


def _archive(commit: str, dest: str) -> None:
    """derive/ and solvers/ of ``commit`` (git archive) unpacked into ``dest``."""
    tar = subprocess.run(["git", "-C", ROOT, "archive", commit, "derive", "solvers"], capture_output=True,
                         check=True).stdout
    subprocess.run(["tar", "-x", "-C", dest], input=tar, check=True)


def builds_vs_commit(commit: str, cases) -> None:
    """Cold builds of this checkout and of ``commit`` (its derive/ and solvers/ from git archive),
    each in a fresh subprocess with its own empty cache, alternating per case, so that the ratio
    holds on whatever machine runs it (the issues' targets were set on a machine some times
    slower than the one of a later session)."""
    import json
    import sys

    print(f"{'n':>4s} {'rule':>10s} {commit + ' s':>12s} {'this s':>8s} {'old/this':>9s} "
          f"{'old gcc cpu':>11s} {'this gcc cpu':>12s}")
    with tempfile.TemporaryDirectory() as old_code:
        _archive(commit, old_code)
        for n, rule in cases:
            res = {}
            for label, path in (("old", old_code), ("this", ROOT)):
                with tempfile.TemporaryDirectory() as tmp:
                    out = subprocess.run([sys.executable, "-c", _MAIN_BUILD.format(n=n, rule=rule, tmp=tmp)],
                                         env=dict(os.environ, PYTHONPATH=path), capture_output=True, text=True,
                                         check=True, cwd=tmp)
                    res[label] = json.loads(out.stdout.strip().splitlines()[-1])
            o, t = res["old"], res["this"]
            print(f"{n:4d} {rule:>10s} {o['build']:12.2f} {t['build']:8.2f} {o['build'] / t['build']:9.1f} "
                  f"{o['gcc_cpu']:11.2f} {t['gcc_cpu']:12.2f}", flush=True)


_STEPS_AT = """
import json, time, numpy as np, derive, solvers
ex = derive.models.pendulum_chain({n})
sim = solvers.compile(derive.euler_lagrange(ex.model, {rule!r}), directory={cache!r})
q0, v0 = np.linspace(0.3, 0.6, {n}), np.zeros({n})
sim.run(q0=q0, v0=v0, h=0.01, steps=100, params=ex.params)
best = 1e9
for _ in range(5):
    c0 = time.process_time()
    sim.run(q0=q0, v0=v0, h=0.01, steps=1000, params=ex.params)
    best = min(best, (time.process_time() - c0) / 1000)
print(json.dumps({{"us": best * 1e6}}))
"""


def steps_vs_commit(commit: str, cases, rounds: int = 3) -> None:
    """Steps of this checkout and of ``commit``'s code (git archive), each library built once by
    its own code and timed in fresh processes (CPU, best of 5 x 1000 steps of the chain from
    rest at h = 0.01), the two alternating ``rounds`` times; the best of the rounds is kept
    (this VM's processes differ by up to 2x in speed, so one pair of processes decides nothing)."""
    import json
    import sys

    print(f"{'n':>4s} {'rule':>10s} {commit + ' us':>12s} {'this us':>8s} {'this/old':>9s}   (best of {rounds} rounds)")
    with tempfile.TemporaryDirectory() as old_code, tempfile.TemporaryDirectory() as caches:
        _archive(commit, old_code)
        for n, rule in cases:
            best = {"old": np.inf, "this": np.inf}
            for _ in range(rounds):
                for label, path in (("old", old_code), ("this", ROOT)):
                    code = _STEPS_AT.format(n=n, rule=rule, cache=os.path.join(caches, label))
                    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=path),
                                         capture_output=True, text=True, check=True, cwd=caches)
                    best[label] = min(best[label], json.loads(out.stdout.strip().splitlines()[-1])["us"])
            print(f"{n:4d} {rule:>10s} {best['old']:12.2f} {best['this']:8.2f} {best['this'] / best['old']:9.3f}",
                  flush=True)


def per_step_table() -> None:
    print(f"time step h = {H}; times in microseconds per step\n")
    print(f"{'system':18s} {'C loop':>9s} {'VM loop':>9s} {'py+fsolve':>10s} {'VM/C':>7s} {'py/C':>8s}")
    cases = [("pendulum", derive.models.pendulum()), ("double pendulum", derive.models.double_pendulum())]
    cases += [(f"chain n={n}", derive.models.pendulum_chain(n)) for n in (5, 10, 20)]
    for label, ex in cases:
        eqs = derive.euler_lagrange(ex.model, "midpoint")
        c, vm = solvers.compile(eqs), solvers.compile(eqs, backend="vm")
        n = ex.model.n
        tc, tr = per_step(c, ex, 200_000 if n <= 2 else 20_000)
        tv, _ = per_step(vm, ex, 20_000 if n <= 5 else 2_000)
        tp = None
        if n <= 10:
            x0 = list(tr["q"][0]) + list(tr["p"][0])
            tp = python_fsolve_loop(eqs, x0, tr["q"][0], ex.params, 300 if n <= 5 else 60)
        py = f"{tp * 1e6:10.1f}" if tp else f"{'-':>10s}"
        ratio = f"{tp / tc:8.0f}" if tp else f"{'-':>8s}"
        print(f"{label:18s} {tc * 1e6:9.2f} {tv * 1e6:9.2f} {py} {tv / tc:7.1f} {ratio}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", action="store_true", help="time per step: C loop, VM loop, Python + fsolve")
    ap.add_argument("--build", action="store_true", help="cold-cache build table per rule and n")
    ap.add_argument("--build-cases", nargs="+", metavar="N:RULE", help="only these build cases, e.g. 20:gauss2")
    ap.add_argument("--vs-main", metavar="PATH", help="build and steps against the checkout at PATH (e.g. /work/main)")
    ap.add_argument("--build-vs", metavar="COMMIT", help="cold builds of the --build-cases (default: the build "
                    "targets' cases) against the code of COMMIT, e.g. af68117 (main when issues 11-17 were filed)")
    ap.add_argument("--steps-vs", metavar="COMMIT", help="steps of the --build-cases (default: chains of 2-40 links) "
                    "against the code of COMMIT, each timed in fresh processes, alternating")
    ap.add_argument("--accuracy", nargs="+", type=int, metavar="N", help="time to accuracy for these chain sizes")
    a = ap.parse_args()

    def cases(default):
        """The --build-cases given (N:RULE), else ``default``."""
        return [(int(c.split(":")[0]), c.split(":")[1]) for c in a.build_cases] if a.build_cases else default

    if a.build_vs:
        print(f"before: {uptime()}", flush=True)
        print(f"\ncold builds (wall s, derive + functions + compile, each in a fresh process): {a.build_vs} vs this checkout")
        builds_vs_commit(a.build_vs, cases([(20, "midpoint"), (40, "midpoint"), (20, "gauss2"), (20, "gauss3")]))
        print(f"after: {uptime()}")
        return
    if a.steps_vs:
        print(f"before: {uptime()}", flush=True)
        print(f"\nsteps (CPU us per step): {a.steps_vs} vs this checkout")
        steps_vs_commit(a.steps_vs, cases([(2, "midpoint"), (10, "gauss2"), (20, "midpoint"), (40, "midpoint"),
                                            (20, "gauss2")]))
        print(f"after: {uptime()}")
        return
    if not (a.steps or a.build or a.build_cases or a.vs_main or a.accuracy):
        a.steps, a.build, a.accuracy = True, True, [2, 10]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, casadi {__import__('casadi').__version__}")
    print(f"before: {uptime()}", flush=True)
    if a.steps:
        per_step_table()
    if a.build or a.build_cases:
        print("\nbuild per rule, cold cache: derive (model + euler_lagrange), CasADi functions, C generation, "
              "gcc (all units in parallel), total = what solvers.compile takes; C loop us/step (CPU, best of 5)")
        build_table(cases(BUILD_CASES))
    if a.vs_main:
        print(f"\nbuild (wall s, cold cache, derive + functions + compile) and gcc CPU s, then steps (CPU us, "
              f"best of 5 x 1000, interleaved): {a.vs_main} vs this checkout")
        steps_vs_main(a.vs_main)
    if a.accuracy:
        print("\ntime to accuracy over 2 s of motion: max error in q(T) vs DOP853 at rtol 1e-13; wall ms to reach it")
        print(f"{'n':>4s} {'accuracy':>8s} {'dmech':>10s} {'DOP853':>10s} {'odeint':>10s} {'DOP/dm':>9s} "
              f"{'odeint/dm':>9s}   dmech rule")
        for n in a.accuracy:
            time_to_accuracy(n)
    print(f"after: {uptime()}")


if __name__ == "__main__":
    main()
