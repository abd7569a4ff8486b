"""Demo section: (±) discrete Lagrange–Dirac systems — Chaplygin sled, rolling disk, LC circuit."""
from __future__ import annotations

import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dmech import derive
from dmech import solvers
from dmech.derive import models as M

TITLE = "Nonholonomic and degenerate systems: (±) discrete Lagrange–Dirac"
ORDER = 30


def run(outdir: Path) -> list[str]:

    lines: list[str] = []
    h, steps = 0.01, 100_000

    # Chaplygin sled: energy, constraint and the decay of the rotation, for the three Delta^d.
    ex = M.chaplygin_sled()
    q0, v0 = [0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 1.0]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for cs in ("+", "-", "midpoint"):
        t0 = time.perf_counter()
        eqs = derive.lagrange_dirac(ex.model, "midpoint", "+", constraint_set=cs)
        sim = solvers.compile(eqs, tol=1e-10)
        prep = time.perf_counter() - t0
        tr = sim.run(q0=q0, v0=v0, h=h, steps=steps, params=ex.params)
        E = tr.invariants["energy"]
        lines.append(f"sled {eqs.scheme}/{eqs.rule}: {steps} steps, {tr.wall_time / steps * 1e6:.2f} us/step "
                     f"(derive+compile {prep:.1f} s), |E - E0| max {np.max(np.abs(E - E[0])):.2e}, "
                     f"constraint max {np.max(np.abs(tr.invariants['constraint'])):.1e}, "
                     f"largest residual {tr.max_residual:.1e}")
        ax[0].plot(tr["q"][:, 0], tr["q"][:, 1], label=f"Delta^d {cs}")
        ax[1].semilogy(tr.t[1:], np.abs(E - E[0]) + 1e-16, label=f"Delta^d {cs}")
        ax[2].semilogy(tr.t[1:], np.abs(tr.invariants["constraint"]) + 1e-18, label=f"Delta^d {cs}")
    ax[0].set(title="Chaplygin sled contact point", xlabel="x", ylabel="y")
    ax[1].set(title="|E_k - E_0|", xlabel="t")
    ax[2].set(title="discrete constraint residual / h", xlabel="t")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(outdir / "dirac_chaplygin_sled.png", dpi=90)
    plt.close(fig)

    # Vertical rolling disk: the rolling rate theta_dot by constraint set (hand-derived factor r).
    ex = M.rolling_disk()
    m, I, J, R = (ex.params[s] for s in ex.model.params)
    r = (I + m * R**2 * np.cos(h * 1.0)) / (I + m * R**2)
    fig, ax = plt.subplots(figsize=(6, 4))
    for cs, variant in (("+", "+"), ("-", "-"), ("midpoint", "+")):
        tr = solvers.compile(derive.lagrange_dirac(ex.model, "midpoint", variant, cs)).run(
            q0=[0, 0, 0, 0], v0=[1.0, 0, 2.0, 1.0], h=h, steps=10_000, params=ex.params)
        rate = np.diff(tr["q"][:, 2]) / h
        ax.plot(tr.t[1:], rate, label=f"({variant}) Delta^d {cs}")
        lines.append(f"rolling disk ({variant}) Delta^d {cs}: theta_dot {rate[0]:.6f} -> {rate[-1]:.6f} over "
                     f"10^4 steps (hand-derived factor per step for Delta^d+: r = {r:.10f}, r^N = {r**9999:.6f})")
    ax.set(title="rolling disk: rolling rate (exact: constant)", xlabel="t", ylabel="theta_dot")
    ax.legend()
    fig.tight_layout()
    fig.savefig(outdir / "dirac_rolling_disk.png", dpi=90)
    plt.close(fig)

    # LC circuit (degenerate Lagrangian, KCL as the constraint distribution).
    ex = M.lc_circuit()
    l, C = (ex.params[s] for s in ex.model.params)
    eqs = derive.lagrange_dirac(ex.model, "midpoint", "-")
    tr = solvers.compile(eqs).run(q0=[0.0, 1.0], v0=[0.0, 0.0], h=h, steps=steps, params=ex.params)
    wd = 2 / h * np.arctan(h / np.sqrt(l * C) / 2)
    err = np.max(np.abs(tr["q"][:, 1] - np.cos(wd * tr.t)))
    E = tr.invariants["energy"]
    lines.append(f"LC circuit {eqs.scheme}/{eqs.rule} (degenerate L): {steps} steps, "
                 f"{tr.wall_time / steps * 1e6:.2f} us/step, |q_C - cos(w~ t)| max {err:.1e}, "
                 f"energy spread {np.ptp(E):.1e}, KCL max {np.max(np.abs(tr.invariants['constraint'])):.1e}, "
                 f"largest residual {tr.max_residual:.1e}")
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    n = 600
    ax[0].plot(tr.t[:n], tr["q"][:n, 1], label="q_C (Dirac)")
    ax[0].plot(tr.t[:n], np.cos(tr.t[:n] / np.sqrt(l * C)), "--", label="exact cos(t/sqrt(lC))")
    ax[0].plot(tr.t[1:n], tr["lam"][:n - 1, 0], label="multiplier lam")
    ax[0].legend()
    ax[0].set(title="LC circuit", xlabel="t")
    ax[1].semilogy(tr.t[1:], np.abs(E - E[0]) + 1e-17)
    ax[1].set(title="|E_k - E_0| (midpoint: exact for linear circuits)", xlabel="t")
    fig.tight_layout()
    fig.savefig(outdir / "dirac_lc_circuit.png", dpi=90)
    plt.close(fig)
    lines.append("plots: dirac_chaplygin_sled.png, dirac_rolling_disk.png, dirac_lc_circuit.png")
    return lines
