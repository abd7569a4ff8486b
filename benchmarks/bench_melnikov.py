"""Melnikov analysis timings (printed; not a test). Run: python benchmarks/bench_melnikov.py

Issue 6 targets: one M^{m/l} with all its tau-dependence in < 0.2 s after compilation; a resonance
scan over l, m <= 20 in < 10 s.
"""
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from dmech.derive import models  # noqa: E402
from dmech.solvers import melnikov  # noqa: E402


def best(f, n=5):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); out = f(); ts.append(time.perf_counter() - t0)
    return min(ts), out


def main():
    print(f"machine: {os.cpu_count()} cores; {time.strftime('%Y-%m-%d')}; load {os.getloadavg()[0]:.1f}")
    for name in ("duffing_well", "forced_pendulum"):
        ex = getattr(models, name)()
        t0 = time.perf_counter()
        A = melnikov(ex.model, ex.params, ex.centre)
        t_setup = time.perf_counter() - t0
        z = A.resonance(2, 1) if name == "duffing_well" else A.resonance(3, 1)
        t_sub, sub = best(lambda: A.subharmonic(z))
        t_sub_lm, _ = best(lambda: A.subharmonic((z.l, z.m)), 3)
        t_scan, res = best(lambda: A.resonances(20, 20), 3)
        al = np.linspace(*A.alpha_range, 1000)
        t_T, _ = best(lambda: A.period(al), 3)
        print(f"\n{name}: setup (build + compile/cache load + centre + family end) {t_setup:.2f} s")
        print(f"  M^{z.m}/{z.l}(tau) at a known resonance: {1e3 * t_sub:.2f} ms (target < 200 ms)")
        print(f"  M^{z.m}/{z.l} from (l, m) incl. locating the resonance: {1e3 * t_sub_lm:.1f} ms")
        print(f"  resonance scan l, m <= 20: {len(res)} resonances in {t_scan:.2f} s (target < 10 s)")
        print(f"  T(alpha) for 1000 orbits (800 RK8 steps each, compiled): {t_T:.3f} s = {1e3 * t_T / 1000:.3f} ms/orbit")
        # the homoclinic / heteroclinic Melnikov function, against the G&H 4.5 closed forms
        g, d, w = (float(ex.params[s]) for s in ex.model.params)
        direction = None if name == "duffing_well" else (0, 1)
        t_h, hm = best(lambda: A.homoclinic(direction=direction), 3)
        if name == "duffing_well":
            c0, c1 = -4 * d / 3, -0.5j * np.sqrt(2) * g * np.pi * w / np.cosh(np.pi * w / 2)
        else:
            c0, c1 = -8 * d, g * np.pi / np.cosh(np.pi * w / 2)
        err = max(abs(hm.coefficients[0].real - c0), abs(hm.coefficients[1] - c1))
        print(f"  {hm.kind} M(tau) (2 x 4000 RK8 steps in time, compiled): {1e3 * t_h:.1f} ms, "
              f"|c0, c1 - closed form| = {err:.1e}, {int(hm.simple.sum())} simple zeros")
        if hm.kind == "homoclinic":
            t_s, ms = best(lambda: A.manifold_splitting(hm, [hm.zeros[0] - 0.3, hm.zeros[0] + 0.3], 1e-3), 1)
            print(f"  manifold splitting at 2 tau values (eps = 1e-3): {t_s:.2f} s; distance/prediction - 1 = "
                  f"{np.abs(ms.distance / ms.predicted - 1).max():.1e}")
    # compiled C vs CasADi VM, same functions
    ex = models.duffing_well()
    V = melnikov(ex.model, ex.params, ex.centre, backend="vm")
    C = melnikov(ex.model, ex.params, ex.centre)
    al = np.linspace(*C.alpha_range, 50)
    tv, _ = best(lambda: V.period(al), 2)
    tc, _ = best(lambda: C.period(al), 3)
    print(f"\nper orbit, 50 orbits: C {1e3 * tc / 50:.3f} ms, CasADi VM {1e3 * tv / 50:.3f} ms (x{tv / tc:.1f})")


if __name__ == "__main__":
    main()
