"""Core pipeline benchmarks: time per step and build time for pendulums and n-link chains.

(a) compiled C loop, (b) CasADi VM loop (mapaccum), (c) a plain Python loop calling
scipy.optimize.fsolve on the lambdified explicit sympy equations — measured side by side in one
run. Also derivation / code generation / compilation time versus n with a cold cache.
Run: .venv/bin/python benchmarks/bench_core.py
"""
from __future__ import annotations

import platform
import tempfile
import time
import warnings

import numpy as np
import sympy as sp
from scipy.optimize import fsolve

import derive
import solvers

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


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores, "
          f"python {platform.python_version()}, casadi {__import__('casadi').__version__}")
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
        print(f"{label:18s} {tc * 1e6:9.2f} {tv * 1e6:9.2f} {py} {tv / tc:7.1f} {ratio}")

    print("\nbuild time with a cold cache (seconds): derive / CasADi functions + C generation / gcc -O2")
    print(f"{'n':>4s} {'derive':>8s} {'codegen':>8s} {'compile':>8s} {'total':>8s}")
    for n in (2, 5, 10, 20):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            ex = derive.models.pendulum_chain(n)
            eqs = derive.euler_lagrange(ex.model, "midpoint")
            t1 = time.perf_counter()
            f = solvers.build_functions(eqs)
            solvers.generate_c([f.step, f.init, f.residual, f.jacobian, f.update, f.invariants], eqs.name)
            t2 = time.perf_counter()
            solvers.compile(eqs, directory=tmp)
            t3 = time.perf_counter()
            # compile() regenerates the C before compiling; subtract that share
            compile_only = (t3 - t2) - (t2 - t1)
            print(f"{n:4d} {t1 - t0:8.2f} {t2 - t1:8.2f} {compile_only:8.2f} {t1 - t0 + t3 - t2:8.2f}")


if __name__ == "__main__":
    main()
