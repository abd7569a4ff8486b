"""Accuracy vs time for linear DDEs: dmech (compiled Gauss collocation) vs jitcdde and ddeint.

Run: ``python benchmarks/bench_delay.py [--quick]`` (needs ``pip install -r benchmarks/requirements.txt`` or ``pip install -e '.[bench]'``).
Not a test. All solvers run in this one process, on the same problems, against exact solutions:

* P1  x' = -(pi/2) x(t-1), history cos(pi theta/2): the exact solution is cos(pi t/2) for all t
      (a = pi/2 is the stability boundary, so nothing decays and errors accumulate).
* P2  x' = v, v' = -x - c v - g x(t-1) (c = 0.3) at the g* where a root pair crosses the imaginary
      axis (located by ``solvers.stability_boundary``); history Re(e^{i w theta} u) with
      Delta(i w) u = 0, so the exact solution is Re(e^{i w t} u) (|det Delta| is printed).
* P3  x' = -a x(t-1) - 0.3 x(t-sqrt 2), incommensurate delays (``solvers.solve_rfde_general``), at
      the a* where a root pair +-i w crosses the axis: exact solution cos(w t).

Error: max over the integer times in [0, T] of |x_numeric - x_exact|. Time: wall time of one
solve (best of 3) after compilation, including dmech's Python set-up (parameter binding, history
term); jitcdde's C compilation and its fit of the history anchors are printed separately and not
timed (the timed part resets the past from the saved anchors and integrates). ddeint runs once.
"""
from __future__ import annotations

import argparse
import math
import platform
import time
import warnings

import numpy as np
import sympy as sp

from dmech import solvers
from dmech.derive import History, LinearRFDE


def best_of(f, k=3):
    best, out = np.inf, None
    for _ in range(k):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def problems():
    th = sp.Symbol("theta", real=True)
    a = sp.Symbol("a", real=True)
    p1 = LinearRFDE(A0=[[0]], delays=[(1, [[-a]])], params=[a], name="bench_p1")
    h1 = History.continuous([sp.cos(sp.pi * th / 2)], th)
    ex1 = lambda t: np.cos(np.pi * t / 2)[:, None]  # noqa: E731
    g = sp.Symbol("g", real=True)
    p2 = LinearRFDE(A0=[[0, 1], [-1, sp.Rational(-3, 10)]], delays=[(1, [[0, 0], [-g, 0]])], params=[g], name="bench_p2")
    g_star = solvers.stability_boundary(p2, g, (0.0, 1.5), method="pseudospectral")
    spec = solvers.characteristic_roots(p2, {g: g_star}, count=2)
    lam = spec.roots[0] if spec.roots[0].imag > 0 else spec.roots[1]
    D, _ = solvers.CharacteristicFunction(p2, {g: g_star})(lam)
    u = np.linalg.svd(D)[2].conj()[-1]
    u = u / u[0]
    w = lam.imag
    seg = [sp.Float(ui.real, 17) * sp.cos(sp.Float(w, 17) * th) - sp.Float(ui.imag, 17) * sp.sin(sp.Float(w, 17) * th)
           for ui in u]
    h2 = History.continuous(seg, th)
    ex2 = lambda t: np.real(np.exp(1j * w * t)[:, None] * u[None, :])  # noqa: E731
    info2 = f"g* = {g_star:.15f}, omega = {w:.15f}, Re lambda = {lam.real:.1e}, |det Delta| = {abs(np.linalg.det(D)):.1e}"
    return [("P1 x' = -(pi/2) x(t-1)", p1, {a: np.pi / 2}, h1, ex1, "cos(pi t / 2)", ""),
            ("P2 2-D delayed feedback", p2, {g: g_star}, h2, ex2, (u, w), info2)]


def run_dmech(model, params, hist, exact, T, hs):
    rows = []
    t0 = time.perf_counter()
    solver = solvers.compile_rfde(model, 3)
    setup = time.perf_counter() - t0
    tt = np.arange(0, T + 1e-9, 1.0)
    for h in hs:
        dt, sol = best_of(lambda: solver.solve(hist, T, h, params))
        rows.append((f"dmech h=1/{round(1 / h)}", dt, np.abs(sol(tt) - exact(tt)).max()))
    return setup, rows


def run_jitcdde(kind, u_w, params_value, T, tols):
    from jitcdde import jitcdde, t, y
    import symengine

    if kind == 1:
        f = [-params_value * y(0, t - 1)]
        past = [symengine.cos(symengine.pi * t / 2)]
    elif kind == 3:   # incommensurate delays 1 and sqrt 2
        f = [-params_value * y(0, t - 1) - 0.3 * y(0, t - symengine.sqrt(2))]
        past = [symengine.cos(float(u_w) * t)]
    else:
        u, w = u_w
        f = [y(1), -y(0) - 0.3 * y(1) - params_value * y(0, t - 1)]
        past = [float(ui.real) * symengine.cos(w * t) - float(ui.imag) * symengine.sin(w * t) for ui in u]
    t0 = time.perf_counter()
    dde = jitcdde(f, verbose=False, max_delay=math.sqrt(2) if kind == 3 else None)  # sqrt 2: not auto-detected
    dde.compile_C(verbose=False)
    setup = time.perf_counter() - t0
    tt = np.arange(0, T + 1e-9, 1.0)
    rows = []
    t0 = time.perf_counter()
    dde.past_from_function(past, max_anchors=400, tol=14)  # Hermite anchors of the exact history (slow: once)
    anchors = [(a.time, np.array(a.state), np.array(a.diff)) for a in dde.get_state()]
    setup_past = time.perf_counter() - t0
    for tol in tols:
        def once():
            dde.purge_past()
            dde.add_past_points(anchors)
            dde.set_integration_parameters(atol=tol, rtol=tol)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dde.adjust_diff()
            return np.array([dde.integrate(ti) for ti in tt])
        dt, X = best_of(once)
        rows.append((f"jitcdde tol={tol:.0e}", dt, X))
    return setup, setup_past, rows


def run_ddeint(kind, u_w, params_value, T, dts):
    from ddeint import ddeint

    if kind == 1:
        model = lambda Y, t: -params_value * Y(t - 1)  # noqa: E731  (ddeint wants scalars here)
        hist = lambda t: np.cos(np.pi * t / 2)  # noqa: E731
    else:
        u, w = u_w
        model = lambda Y, t: [Y(t)[1], -Y(t)[0] - 0.3 * Y(t)[1] - params_value * Y(t - 1)[0]]  # noqa: E731
        hist = lambda t: list(np.real(np.exp(1j * w * t) * u))  # noqa: E731
    rows = []
    for dt_grid in dts:
        tt = np.arange(0, T + 1e-9, dt_grid)
        dt, X = best_of(lambda: ddeint(model, hist, tt), k=1)
        step = round(1 / dt_grid)
        X = np.asarray(X, dtype=float).reshape(len(tt), -1)
        rows.append((f"ddeint dt=1/{step}", dt, (X[::step], tt[::step])))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    T_long = 200 if args.quick else 1000
    T_ddeint = 50 if args.quick else 100
    print(f"machine: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores, "
          f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    try:
        import jitcdde
        jit_version = getattr(jitcdde, "__version__", "?")
    except ImportError:
        jit_version = None
    print(f"jitcdde {jit_version}, casadi {__import__('casadi').__version__}")
    summary = []
    for kind, (title, model, params, hist, exact, extra, info) in enumerate(problems(), start=1):
        pv = float(next(iter(params.values())))
        print(f"\n== {title}  (long run T = {T_long}) {info}")
        setup, rows = run_dmech(model, params, hist, exact, T_long, [1 / 4, 1 / 8, 1 / 16, 1 / 32, 1 / 64])
        print(f"  dmech compile (cached after the first time): {setup:.2f} s")
        for name, dt, err in rows:
            print(f"  {name:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}")
        if jit_version:
            jsetup, jpast, jrows = run_jitcdde(kind, extra, pv, T_long, [1e-6, 1e-8, 1e-10, 1e-12])
            print(f"  jitcdde compile: {jsetup:.2f} s, history anchors (past_from_function, untimed below): {jpast:.2f} s")
            tt = np.arange(0, T_long + 1e-9, 1.0)
            ex = exact(tt)
            for name, dt, X in jrows:
                err = np.abs(X - ex).max()
                match = [r for r in rows if r[2] <= err]
                speed = f"   dmech at <= this error: {min(match, key=lambda r: r[1])[0]}, {dt / min(r[1] for r in match):.1f}x faster" if match else ""
                print(f"  {name:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}{speed}")
                if match:
                    summary.append((title, name, err, dt / min(r[1] for r in match)))
        print(f"  -- ddeint (Python right-hand side, linear interpolation of the past), T = {T_ddeint}:")
        _, rows_short = run_dmech(model, params, hist, exact, T_ddeint, [1 / 4, 1 / 8, 1 / 16])
        for name, dt, err in rows_short:
            print(f"  {name:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}")
        for name, dt, (X, tt) in run_ddeint(kind, extra, pv, T_ddeint, [1 / 10, 1 / 20, 1 / 40]):
            err = np.abs(X - exact(tt)).max()
            match = [r for r in rows_short if r[2] <= err]
            speed = f"   dmech {dt / min(r[1] for r in match):.0f}x faster at <= this error" if match else ""
            print(f"  {name:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}{speed}")
    # -- P3: incommensurate delays (solve_rfde_general) ----------------------------------------
    th, a = sp.Symbol("theta", real=True), sp.Symbol("a", real=True)
    p3 = LinearRFDE(A0=[[0]], delays=[(1, [[-a]]), (sp.sqrt(2), [[-sp.Rational(3, 10)]])], params=[a], name="bench_p3")
    a_star = solvers.stability_boundary(p3, a, (0.5, 1.5), method="pseudospectral")
    w = abs(solvers.characteristic_roots(p3, {a: a_star}, count=1).roots[0].imag)
    h3 = History.continuous([sp.cos(sp.Float(w, 17) * th)], th)
    T3 = T_long // 5
    tt = np.arange(0, T3 + 1e-9, 1.0)
    print(f"\n== P3 x' = -a x(t-1) - 0.3 x(t-sqrt2) at a* = {a_star:.15f} (root pair +-i{w:.12f}), exact cos(w t), T = {T3}")
    rows = []
    for h in (1 / 8, 1 / 16, 1 / 32, 1 / 64):
        dt, sol = best_of(lambda: solvers.solve_rfde_general(p3, h3, T3, h, {a: a_star}))
        err = np.abs(sol(tt)[:, 0] - np.cos(w * tt)).max()
        rows.append((f"dmech general h=1/{round(1 / h)}", dt, err))
        print(f"  {rows[-1][0]:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}   ({len(sol.t) - 1} steps, "
              f"{len(sol.breaks)} breaking points)")
    if jit_version:
        jsetup, jpast, jrows = run_jitcdde(3, w, a_star, T3, [1e-6, 1e-8, 1e-10, 1e-12])
        print(f"  jitcdde compile: {jsetup:.2f} s, history anchors (untimed): {jpast:.2f} s")
        for name, dt, X in jrows:
            err = np.abs(X[:, 0] - np.cos(w * tt)).max()
            match = [r for r in rows if r[2] <= err]
            speed = (f"   dmech at <= this error: {min(match, key=lambda r: r[1])[0]}, "
                     f"{dt / min(r[1] for r in match):.1f}x faster") if match else ""
            print(f"  {name:24s} time {dt * 1e3:9.2f} ms   max error {err:.2e}{speed}")
            if match:
                summary.append(("P3 incommensurate delays", name, err, dt / min(r[1] for r in match)))
    # -- per-call overhead of solve_rfde on a short history -----------------------------------------
    import timeit
    p1, hist1 = problems()[0][1], problems()[0][3]
    solver = solvers.compile_rfde(p1)
    pa = {sp.Symbol("a", real=True): np.pi / 2}
    solvers.solve_rfde(p1, hist1, 1.0, 0.25, pa)
    t_call = min(timeit.repeat(lambda: solvers.solve_rfde(p1, hist1, 1.0, 0.25, pa), number=500, repeat=7)) / 500
    print(f"\nsolve_rfde per-call time, T = 1, h = 1/4 (4 steps), repeated history: {t_call * 1e6:.1f} us "
          f"(target <= 30 us); load: {open('/proc/loadavg').read().split()[0]}")
    if summary:
        print("\nsummary (long runs): speed-up of dmech over jitcdde at equal or better accuracy")
        for title, name, err, ratio in summary:
            print(f"  {title:26s} {name:18s} error {err:.1e}: {ratio:.1f}x")


if __name__ == "__main__":
    main()
