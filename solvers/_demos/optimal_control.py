"""Demo section: cart-pole swing-up by DMOC with Ipopt, then LQR tracking from a perturbed start."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dmech import derive
from dmech import solvers

TITLE = "Trajectory optimisation: cart-pole swing-up (DMOC + Ipopt) and LQR tracking"
ORDER = 40


def run(outdir: Path) -> list[str]:
    import matplotlib.pyplot as plt


    t0 = time.perf_counter()
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    N, T = 100, 2.0
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=T, running_cost=u**2,
                                    initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]},
                                    bounds={u: (-20, 20), x: (-2, 2)})
    sol = ocp.solve(ex.params)
    first = time.perf_counter() - t0
    lines = [f"Kelly's swing-up, midpoint DMOC, N = {N}, T = {T} s: cost int u^2 = {sol.cost:.6f}, "
             f"{sol.iterations} Ipopt iterations, status {sol.status}",
             f"solve {sol.solve_time * 1e3:.1f} ms, time to first solution {first:.2f} s "
             f"(derivation + NLP build + solve), max constraint violation {sol.max_violation:.1e}, "
             f"max dynamics residual {sol.trajectory.max_residual:.1e}"]

    sim = solvers.compile(eqs, backend="vm")
    t1 = time.perf_counter()
    lqr = solvers.tracking_lqr(sim, sol, Q=np.diag([10.0, 10.0, 1.0, 1.0]), R=[0.1])
    t_lqr = time.perf_counter() - t1
    q0 = [0.05, 0.1]
    closed = lqr.simulate(sim, q0=q0, v0=[0, 0], u_bounds=(-20, 20))
    open_ = lqr.simulate(sim, q0=q0, v0=[0, 0], feedback=False)
    err = lambda tr: np.abs(tr["q"][-1] - sol["q"][-1]).max()  # noqa: E731
    lines.append(f"LQR along the optimum ({N} linearisations + Riccati: {t_lqr:.2f} s); start perturbed by "
                 f"(x, theta) = {q0}: final error {err(closed):.2e} closed loop vs {err(open_):.2e} open loop")

    fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    t = sol.t
    for j, name in enumerate(("x [m]", "theta [rad]")):
        ax[j].plot(t, sol["q"][:, j], "k", label="optimum")
        ax[j].plot(t, closed["q"][:, j], "C0--", label="LQR, perturbed start")
        ax[j].plot(t, open_["q"][:, j], "C3:", label="open loop, perturbed start")
        ax[j].set_ylabel(name)
    ax[2].step(t[:-1], sol["u"][:, 0], "k", where="post", label="optimal u")
    ax[2].step(t[:-1], closed["u"][:, 0], "C0--", where="post", label="LQR u")
    ax[2].set_ylabel("u [N]")
    ax[2].set_xlabel("t [s]")
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    fig.suptitle("Cart-pole swing-up (Kelly 2017): DMOC optimum and LQR tracking")
    fig.tight_layout()
    path = Path(outdir) / "optimal_control_cart_pole.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    lines.append(f"plot: {path.name}")
    return lines
