"""Demo section: linear delay equations (mild solutions, variation of constants, stability)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dmech import solvers
from dmech.derive import History, LinearRFDE, method_of_steps
from dmech.derive.models import delayed_oscillator, hayes, hutchinson, negative_feedback

TITLE = "Linear delay equations: mild solutions in M^p, variation of constants, stability"
ORDER = 70


def run(outdir: Path) -> list[str]:
    import matplotlib.pyplot as plt


    lines = []
    ex = negative_feedback()
    a = ex.model.params[0]
    # 1. x' = -a x(t-1) across a = pi/2: compiled collocation vs the exact method of steps
    exact = method_of_steps(ex.model, ex.history, 6, params={a: 1.2}).numeric()
    t0 = time.perf_counter()
    sol = solvers.solve_rfde(ex.model, ex.history, 6, 1 / 32, {a: 1.2})
    dt = time.perf_counter() - t0
    tt = np.linspace(0, 6, 2001)
    lines.append(f"x' = -1.2 x(t-1), h = 1/32, 3-stage Gauss (order 6): max error vs exact method of steps "
                 f"{np.abs(sol.x - exact(sol.t)).max():.1e} at mesh points, "
                 f"{np.abs(sol(tt) - exact(tt)).max():.1e} dense ({dt * 1e3:.1f} ms incl. setup)")
    a_star = solvers.stability_boundary(ex.model, a, (1.0, 2.0), method="pseudospectral")
    lines.append(f"stability boundary (pseudospectral + Newton): a* - pi/2 = {a_star - np.pi / 2:.1e}")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for av in (1.2, np.pi / 2, 1.75):
        s = solvers.solve_rfde(ex.model, ex.history, 40, 1 / 16, {a: av})
        t = np.linspace(-1, 40, 3000)
        alpha = solvers.stability(ex.model, {a: av}).abscissa
        ax.plot(t, s(t)[:, 0], label=f"a = {av:.4g}, max Re lambda = {alpha:+.3f}")
    ax.set_xlabel("t"); ax.set_ylabel("x"); ax.legend(fontsize=8); ax.set_title("x' = -a x(t-1), x = 1 on [-1, 0]")
    fig.tight_layout(); fig.savefig(outdir / "delay_negative_feedback.png", dpi=110); plt.close(fig)

    # 2. Hayes chart (Lambert W) with the analytic boundary
    hy = hayes()
    pa, pb = hy.model.params
    chart = solvers.stability_chart(hy.model, (pa, np.linspace(-3, 1.5, 91)), (pb, np.linspace(-4, 2, 91)))
    fig, ax = plt.subplots(figsize=(5, 4.5))
    chart.plot(ax, "Hayes x' = a x + b x(t-1)")
    w = np.linspace(1e-3, np.pi - 0.2, 300)
    ax.plot(w / np.tan(w), -w / np.sin(w), "b--", lw=1, label="a = w cot w, b = -w / sin w")
    ax.plot([-3, 1], [3, -1], "b:", lw=1, label="b = -a")
    ax.set_xlim(-3, 1.5); ax.set_ylim(-4, 2); ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout(); fig.savefig(outdir / "delay_hayes_chart.png", dpi=110); plt.close(fig)
    lines.append(f"Hayes chart: {chart.stable.mean() * 100:.1f}% of the 91 x 91 grid stable (Lambert W, principal branch)")

    # 3. 2-D distributed delay: roots, forced solution and the M^p variation-of-constants formula
    osc = delayed_oscillator(forced=True)
    spec = solvers.characteristic_roots(osc.model, osc.params, count=6)
    lines.append(f"oscillator with distributed delay: rightmost roots {np.round(spec.roots[:2], 6)}, {spec.verdict}")
    h, T = 1 / 16, 2.0
    direct = solvers.solve_rfde(osc.model, osc.history, 8, h, osc.params)
    grid = solvers.mp_grid(1.0, h / 8)
    target = solvers.segment(direct, T, grid)
    X = solvers.fundamental_matrix(osc.model, T, h, osc.params)
    hom = solvers.solve_rfde(osc.model, osc.history, T, h, osc.params, forced=False)
    errs = [(solvers.voc_mp(osc.model, osc.history, T, h, Q, osc.params, grid=grid, X=X, hom=hom) - target).norm(2)
            for Q in (32, 64, 128, 256)]
    lines.append("M^2 error of the Riemann sums for x_2 (Q = 32..256): " + ", ".join(f"{e:.2e}" for e in errs)
                 + f"; observed order {np.log2(errs[-2] / errs[-1]):.2f} (1 expected: X jumps at 0)")
    pw = solvers.voc_pointwise(osc.model, osc.history, [1.0, 2.0], h, osc.params)
    lines.append(f"pointwise formula vs direct solve at t = 1, 2: {np.abs(pw - direct(np.array([1.0, 2.0]))).max():.1e}")
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
    t = np.linspace(-1, 8, 2000)
    axs[0].plot(t, direct(t)); axs[0].set_xlabel("t"); axs[0].legend(["x", "v"]); axs[0].set_title("forced, jumping history")
    roots = solvers.characteristic_roots(osc.model, osc.params, count=20).roots
    axs[1].plot(roots.real, roots.imag, "o"); axs[1].axvline(0, color="k", lw=0.8)
    axs[1].set_xlabel("Re lambda"); axs[1].set_ylabel("Im lambda"); axs[1].set_title("characteristic roots")
    fig.tight_layout(); fig.savefig(outdir / "delay_oscillator.png", dpi=110); plt.close(fig)

    # 4. multiple roots, incommensurate delays, a nonlinear equation
    import sympy as sp

    spec = solvers.characteristic_roots(hy.model, {pa: -2.0, pb: -np.exp(-3.0)}, count=3)
    lines.append(f"Hayes a = -2, b = -e^-3: rightmost root {spec.roots[0].real:+.15f} with multiplicity "
                 f"{spec.multiplicities[0]} (exact: -3, double)")
    th, a3 = sp.Symbol("theta", real=True), sp.Symbol("a", real=True)
    p3 = LinearRFDE(A0=[[0]], delays=[(1, [[-a3]]), (sp.sqrt(2), [[-sp.Rational(3, 10)]])], params=[a3], name="demo_incomm")
    a_star = solvers.stability_boundary(p3, a3, (0.5, 1.5), method="pseudospectral")
    w = abs(solvers.characteristic_roots(p3, {a3: a_star}, count=1).roots[0].imag)
    s3 = solvers.solve_rfde_general(p3, History.continuous([sp.cos(sp.Float(w, 17) * th)], th), 40, 1 / 32, {a3: a_star})
    lines.append(f"delays 1 and sqrt 2 at a* = {a_star:.12f}: max error vs cos(w t) over T = 40 "
                 f"{np.abs(s3.x[:, 0] - np.cos(w * s3.t)).max():.1e} ({len(s3.breaks)} breaking points tracked)")
    hu = hutchinson()
    r_, tau_, K_ = hu.model.params
    tau_star = solvers.stability_boundary(hu.model.linearisation([K_]), tau_, (1.2, 2.0), {r_: 1.0})
    verdicts = [(float(e.equilibrium[0]), e.verdict) for e in solvers.linearised_stability(hu.model, hu.params)]
    lines.append(f"Hutchinson x' = x (1 - x(t - tau)/2): equilibria {verdicts} at tau = 1; x* = K loses "
                 f"stability at tau* = {tau_star:.15f} (pi/2 = {np.pi / 2:.15f})")
    return lines
