"""Demo section: variational integrators on vector spaces (core pipeline)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dmech import derive
from dmech import solvers

TITLE = "Discrete Euler–Lagrange / Lagrange–d'Alembert on R^n"
ORDER = 10


def run(outdir: Path) -> list[str]:
    import matplotlib.pyplot as plt


    lines = []

    def timed(sim, **kw):
        sim.run(**(kw | {"steps": 10}))  # warm up (loads the library)
        t0 = time.perf_counter()
        tr = sim.run(**kw)
        return tr, (time.perf_counter() - t0) / kw["steps"] * 1e6

    # double pendulum, midpoint rule, 10^5 steps
    ex = derive.models.double_pendulum()
    t0 = time.perf_counter()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    sim = solvers.compile(eqs)
    t_build = time.perf_counter() - t0
    dp, us = timed(sim, q0=[1.5, 0.5], v0=[0.0, 0.0], h=0.01, steps=100_000, params=ex.params)
    E = dp.invariants["energy"]
    lines.append(f"double pendulum  {eqs.scheme}/{eqs.rule}: {dp.steps} steps, {us:.2f} us/step (compiled C), "
                 f"derive+compile {t_build:.2f} s, energy error max {np.abs(E - E[0]).max():.2e} (relative "
                 f"{np.abs(E - E[0]).max() / abs(E[0]):.1e}), largest residual {dp.max_residual:.1e}")

    # spherical pendulum (holonomic constraint)
    ex_s = derive.models.spherical_pendulum()
    sim_s = solvers.compile(derive.euler_lagrange(ex_s.model, "midpoint"), tol=1e-13)
    sp_, us_s = timed(sim_s, q0=[np.sin(0.9), 0, -np.cos(0.9)], v0=[0, 1.7, 0], h=0.01, steps=100_000,
                      params=ex_s.params)
    q, p = sp_["q"], sp_["p"]
    Lz = q[:, 0] * p[:, 1] - q[:, 1] * p[:, 0]
    lines.append(f"spherical pendulum (|q| = l): {sp_.steps} steps, {us_s:.2f} us/step, constraint "
                 f"max {np.abs(sp_.invariants['holonomic_violation']).max():.1e}, vertical angular momentum "
                 f"drift {np.abs(Lz - Lz[0]).max() / abs(Lz[0]):.1e} (relative)")

    # knife edge on an inclined plane against its closed form
    ex_k = derive.models.knife_edge()
    m, J, g, alpha = ex_k.model.params
    sim_k = solvers.compile(derive.lagrange_dalembert(ex_k.model, "midpoint", "midpoint"))
    w = 1.3
    kn, us_k = timed(sim_k, q0=[0, 0, 0], v0=[0, 0, w], h=0.01, steps=2000, params=ex_k.params)
    c = ex_k.params[g] * np.sin(ex_k.params[alpha]) / (2 * w**2)
    t = kn.t
    exact = np.stack([c * np.sin(w * t) ** 2, c * (w * t - np.sin(2 * w * t) / 2), w * t], axis=1)
    lines.append(f"knife edge (discrete Lagrange–d'Alembert, midpoint constraint): {kn.steps} steps, "
                 f"{us_k:.2f} us/step, error vs closed form {np.abs(kn['q'] - exact).max():.1e}, "
                 f"constraint max {np.abs(kn.invariants['nonholonomic_violation']).max():.1e}")

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    n = 3000
    ax[0].plot(dp.t[:n], dp["q"][:n])
    ax[0].set(title="double pendulum angles", xlabel="t")
    dE, k = E - E[0], 200  # too fast an oscillation to draw over 10^5 steps: its envelope per k steps
    m = len(dE) // k * k
    t_env = dp.t[:m].reshape(-1, k).mean(axis=1)
    ax[1].plot(t_env, dE[:m].reshape(-1, k).max(axis=1), label=f"largest in each {k} steps")
    ax[1].plot(t_env, dE[:m].reshape(-1, k).min(axis=1), label=f"smallest in each {k} steps")
    ax[1].set(title="double pendulum energy error E - E(0)", xlabel="t")
    ax[1].legend(fontsize=8)
    ax[2].plot(kn["q"][:, 0], kn["q"][:, 1], label="dmech")
    ax[2].plot(exact[::50, 0], exact[::50, 1], "k.", ms=3, label="closed form")
    ax[2].set(title="knife edge path", xlabel="x", ylabel="y")
    ax[2].legend()
    fig.tight_layout()
    path = outdir / "core_pendulums_knife_edge.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    lines.append(f"plot: {path.name}")
    return lines
