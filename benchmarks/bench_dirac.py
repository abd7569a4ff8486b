"""Time per step of the (±) discrete Lagrange–Dirac schemes: compiled C loop vs CasADi VM vs a plain
Python loop around scipy.optimize.fsolve (on the same equations, lambdified). Not a test.

Run: .venv/bin/python benchmarks/bench_dirac.py
"""
from __future__ import annotations

import platform
import time
import warnings

import numpy as np
import scipy.optimize
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import models as M

CASES = {
    "chaplygin_sled": (M.chaplygin_sled, [0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 1.0]),
    "rolling_disk": (M.rolling_disk, [0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 2.0, 1.0]),
}
H, N_COMPILED, N_PYTHON = 0.01, 100_000, 2_000


def python_loop(eqs, params, q0, v0, steps):
    """Plain loop: fsolve on the explicit residual each step (p_0 = dL/dv(q0, v0), state (q, p))."""
    ex = eqs.explicit()
    sub = {s: params[s] for s in eqs.params}
    x, z = ex.state.flat(), ex.unknowns.flat()
    r = sp.lambdify([z, x, ex.h], list(ex.residual.xreplace(sub)), "numpy")
    J = sp.lambdify([z, x, ex.h], ex.residual.xreplace(sub).jacobian(z), "numpy")
    upd = sp.lambdify([z, x, ex.h], list(sp.Matrix(ex.update.flat()).xreplace(sub)), "numpy")
    d = ex.initial_data.flat()
    x0 = sp.lambdify([d], list(sp.Matrix(ex.initial_state.flat()).xreplace(sub)), "numpy")(np.concatenate([q0, v0]))
    state = np.array(x0, float)
    n = len(q0)
    zk = np.concatenate([np.asarray(q0) + H * np.asarray(v0), np.zeros(len(z) - n)])
    Q = [state[:n].copy()]
    t0 = time.perf_counter()
    for _ in range(steps):
        zk = scipy.optimize.fsolve(lambda zz: r(zz, state, H), zk, fprime=lambda zz: np.array(J(zz, state, H), float),
                                   xtol=1e-12)
        q_old = state[:n].copy()
        state = np.array(upd(zk, state, H), float)
        Q.append(state[:n].copy())
        zk = np.concatenate([2 * state[:n] - q_old, zk[n:]])
    return (time.perf_counter() - t0) / steps, np.array(Q)


def main() -> None:
    # fsolve cannot reach xtol=1e-12 on every sled step and says so; its accuracy is in the last column.
    warnings.filterwarnings("ignore", message="The iteration is not making good progress")
    print(f"dmech Dirac benchmark, {time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}")
    print(f"{'system':16s} {'scheme':28s} {'C us/step':>10s} {'VM us/step':>11s} {'py us/step':>11s} "
          f"{'VM/C':>7s} {'py/C':>8s} {'|q_C - q_py|':>13s}")
    for name, (make, q0, v0) in CASES.items():
        ex = make()
        for variant, cs in (("+", "+"), ("-", "-"), ("+", "midpoint")):
            eqs = derive.lagrange_dirac(ex.model, "midpoint", variant, cs)
            run = dict(q0=q0, v0=v0, h=H, params=ex.params)
            c = solvers.compile(eqs, tol=1e-10)
            vm = solvers.compile(eqs, backend="vm", tol=1e-10)
            c.run(steps=10, **run)
            vm.run(steps=N_COMPILED // 10, **run)  # builds the VM's 1000-step mapaccum chunk once
            tc = min(c.run(steps=N_COMPILED, **run).wall_time for _ in range(3)) / N_COMPILED
            tv = min(vm.run(steps=N_COMPILED // 10, **run).wall_time for _ in range(2)) / (N_COMPILED // 10)
            tp, Qp = python_loop(eqs, ex.params, q0, v0, N_PYTHON)
            dq = np.max(np.abs(c.run(steps=N_PYTHON, **run)["q"] - Qp))
            print(f"{name:16s} {eqs.scheme:28s} {tc * 1e6:10.2f} {tv * 1e6:11.2f} {tp * 1e6:11.1f} "
                  f"{tv / tc:7.1f} {tp / tc:8.0f} {dq:13.1e}")


if __name__ == "__main__":
    main()
