"""Demo section: the underwater vehicle on SO(3) x R^3 (discrete Euler–Poincaré, Cayley map)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dmech import derive
from dmech import solvers

TITLE = "Lie groups: underwater vehicle, rigid body and the Munk moment (discrete Euler–Poincaré)"
ORDER = 20


def run(outdir: Path) -> list[str]:
    import matplotlib.pyplot as plt


    lines = []
    ex = derive.models.underwater_vehicle()
    G = ex.model.group
    t0 = time.perf_counter()
    eqs = derive.euler_poincare(ex.model, derive.cayley(G), rule="trapezoid")
    t_derive = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim = solvers.compile(eqs)
    t_compile = time.perf_counter() - t0
    start = dict(g0=np.eye(3), omega0=[0.3, -0.4, 0.6], eta0=[0.0, 0.0, 0.0], nu0=[1.0, 0.0, 0.2])
    steps, h = 100_000, 0.001
    sim.run(**start, h=h, steps=100, params=ex.params)                     # warm the library
    tr = sim.run(**start, h=h, steps=steps, params=ex.params)
    R = tr["g"].reshape(-1, 3, 3)
    orth = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max()
    anorm = np.abs(np.linalg.norm(tr["a"], axis=1) - 1).max()
    lines += [f"{eqs.scheme}/{eqs.rule} (order {eqs.order}): derived in {t_derive:.2f} s, compiled in {t_compile:.2f} s",
              f"{steps} steps of h = {h}: {tr.wall_time / steps * 1e6:.2f} us/step (compiled C loop)",
              f"max |R^T R - I| = {orth:.1e}, max ||a| - 1| = {anorm:.1e}, largest Newton residual {tr.max_residual:.1e}",
              f"depth after {steps * h:.0f} s: {tr.invariants['position'][-1, 2]:.2f} m (sinks: m g > rho|V| g)"]
    q = tr.invariants["position"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(tr.t[:-1], q)
    ax[0].set(xlabel="t [s]", ylabel="q [m] (z down)", title="underwater vehicle: position")
    ax[0].legend(["x", "y", "z"])
    ax[1].plot(tr.t[:-1], tr["omega"])
    ax[1].set(xlabel="t [s]", ylabel="omega [rad/s]", title="body angular velocity")
    fig.tight_layout()
    fig.savefig(outdir / "underwater_vehicle.png", dpi=90)
    plt.close(fig)

    # Munk moment: neutral vehicle translating along its axis of smallest / largest mass.
    P = {str(k): k for k in ex.params}
    neutral = dict(ex.params) | {P["rhoV"]: ex.params[P["m"]], P["r1"]: 0.0, P["r2"]: 0.0, P["r3"]: 0.0}
    fig, ax = plt.subplots(figsize=(6, 4))
    for axis, label in ((0, "along x (smallest m_i)"), (2, "along z (largest m_i)")):
        nu0 = np.zeros(3)
        nu0[axis] = 1.0
        m = sim.run(g0=np.eye(3), omega0=[1e-6] * 3, eta0=[0, 0, 0], nu0=nu0, h=0.01, steps=3000, params=neutral)
        amp = np.linalg.norm(m["omega"], axis=1)
        ax.semilogy(m.t[:-1], amp, label=label)
        lines.append(f"Munk moment, steady translation {label}: |omega| grows from 1.7e-6 to max {amp.max():.1e}")
    ax.set(xlabel="t [s]", ylabel="|omega| [rad/s]", title="Munk moment: 1e-6 perturbation")
    ax.legend()
    fig.tight_layout()
    fig.savefig(outdir / "munk_moment.png", dpi=90)
    plt.close(fig)

    # Free rigid body: exact conservation of the spatial angular momentum.
    rb = derive.models.free_rigid_body()
    sim_rb = solvers.compile(derive.euler_poincare(rb.model, derive.cayley(rb.model.group), rule="left"), tol=1e-14)
    t = sim_rb.run(g0=np.eye(3), omega0=[0.2, 1.1, 0.1], h=0.01, steps=100_000, params=rb.params)
    S = t.invariants["spatial_momentum"]
    E = t.invariants["energy"]
    lines.append(f"free rigid body, 1e5 steps: spatial momentum rel. error {np.abs(S - S[0]).max() / np.linalg.norm(S[0]):.1e}, "
                 f"energy rel. error {np.abs(E - E[0]).max() / E[0]:.1e} (bounded), {t.wall_time / 1e5 * 1e6:.2f} us/step")
    lines.append(f"plots: {outdir / 'underwater_vehicle.png'}, {outdir / 'munk_moment.png'}")
    return lines
