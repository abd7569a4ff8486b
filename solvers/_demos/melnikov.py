"""Demo section: Melnikov analysis of the forced, damped Duffing oscillator in one well."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from dmech.derive import models
from dmech.solvers import melnikov

TITLE = "Melnikov analysis: subharmonics and non-integrability (Duffing well)"
ORDER = 60


def run(outdir: Path) -> list[str]:
    import matplotlib.pyplot as plt
    from scipy.special import ellipk


    ex = models.duffing_well()
    t0 = time.perf_counter()
    A = melnikov(ex.model, ex.params, ex.centre)
    t_setup = time.perf_counter() - t0
    k = np.array([0.3, 0.8, 0.99])
    h = (k**2 - 1) / (2 - k**2) ** 2
    errT = np.max(np.abs(A.period(h) / (2 * ellipk(k**2) * np.sqrt(2 - k**2)) - 1))
    t0 = time.perf_counter()
    res = A.resonances(20, 20)
    t_scan = time.perf_counter() - t0
    z = next(r for r in res if (r.l, r.m) == (2, 1))
    t0 = time.perf_counter()
    sub = A.subharmonic(z)
    t_sub = time.perf_counter() - t0
    shots = [A.shoot(sub, sub.zeros[0], eps) for eps in (4e-3, 2e-3, 1e-3)]
    v = A.verdict(l_max=5, m_max=5)
    t0 = time.perf_counter()
    hm = A.homoclinic()
    t_hom = time.perf_counter() - t0
    amp = math.sqrt(2) * 0.1 * math.pi * 2.0 / math.cosh(math.pi)     # G&H 4.5 closed form, gamma = 0.1, nu = 2
    errh = max(abs(hm.coefficients[0].real + 4 * 0.01 / 3), abs(hm.coefficients[1] + 0.5j * amp))
    split = A.manifold_splitting(hm, [hm.zeros[0] - 0.3, hm.zeros[0] + 0.3], 1e-3)

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for a in np.linspace(*A.alpha_range, 7):
        _, X = A.orbit(a)
        ax[0].plot(X[0], X[1], lw=0.8)
    _, X = A.orbit(z.alpha)
    ax[0].plot(X[0], X[1], "k", lw=2, label="2/1 resonance")
    ax[0].set(xlabel="x1", ylabel="x2", title="orbit family (right well)"); ax[0].legend()
    al = np.linspace(*A.alpha_range, 200)
    ax[1].semilogy(al, A.period(al))
    ax[1].set(xlabel="H", ylabel="T(H)", title="period function (T -> inf at the separatrix)")
    tau = np.linspace(0, 2 * np.pi, 400)
    ax[2].plot(tau, sub(tau)); ax[2].axhline(0, color="k", lw=0.5)
    ax[2].plot(sub.zeros, 0 * sub.zeros, "ro", label="simple zeros")
    ax[2].set(xlabel="tau", ylabel="M^{1/2}(tau)", title="subharmonic Melnikov function"); ax[2].legend()
    fig.tight_layout()
    fig.savefig(outdir / "melnikov_duffing.png", dpi=110)
    plt.close(fig)
    return [
        f"setup (compile or cache, centre, family end) {t_setup:.2f} s; end: {A.end.note}",
        f"T(H) vs elliptic closed form: max rel. error {errT:.1e}",
        f"resonance scan l, m <= 20: {len(res)} orbits in {t_scan:.2f} s, worst |T - 2 pi l/(m nu)|/T = "
        f"{max(r.residual for r in res):.1e}",
        f"M^(1/2)(tau) in {1e3 * t_sub:.1f} ms: c0 = {sub.coefficients[0].real:.6g}, |c1| = {abs(sub.coefficients[1]):.6g}, "
        f"zeros tau = {np.round(sub.zeros, 6).tolist()}",
        "shooting at eps = 4e-3, 2e-3, 1e-3: distance to the predicted orbit "
        + ", ".join(f"{s.distance:.2e}" for s in shots),
        f"verdict: {v.status} -- {v.statement[:110]}...",
        f"first integrals (Motonaga & Yagasaki): {v.first_integral.status} -- {v.first_integral.statement[:100]}...",
        f"homoclinic M(tau) in {1e3 * t_hom:.0f} ms: |c - closed form (G&H 4.5)| = {errh:.1e}, simple zeros "
        f"{np.round(hm.zeros, 6).tolist()}; {A.homoclinic_verdict(hm).status} (Yagasaki 2205.04803)",
        "perturbed manifolds at tau* -+ 0.3 (eps = 1e-3): signed distance "
        + ", ".join(f"{d:+.3e}" for d in split.distance) + " vs eps M/|grad H| "
        + ", ".join(f"{d:+.3e}" for d in split.predicted),
        "plot: melnikov_duffing.png",
    ]
