"""Benchmark: the underwater vehicle's discrete Euler–Poincaré step (Cayley map, left rule).

Side by side in one run:
  * dmech compiled C loop (``solvers.compile(eqs)``; the whole run in C),
  * dmech in CasADi's VM (``backend="vm"``, mapaccum chunks),
  * a plain Python/numpy loop solving the same equations (DESIGN.md §1.2, typed in numpy) with
    scipy.optimize.fsolve given the analytic Jacobian of the residual, one call per step.
The trajectories are compared to check that the loops solve the same equations.

Run: ``python benchmarks/bench_euler_poincare.py [steps]``. Not a test.

``python benchmarks/bench_euler_poincare.py --maps`` (about 2 min under load) instead times how long group
difference maps take to become usable (target <= 1 s each on SO(3) and SE(3)): for each
case, in a fresh Python process (so no case inherits another's sympy caches) after ``import
derive`` and building the model, the timer covers creating the map (``derive.group_map`` of a
user-written tau, or ``derive.expmap``), for the ``g.inv().T`` case also the representation and
the ReducedModel, and ``derive.euler_poincare(model, tau, "trapezoid")``. It prints CPU time
(time.process_time, robust to load) and wall time, best of ``--repeat`` fresh processes (default 2).

``python benchmarks/bench_euler_poincare.py --against /work/main`` (about 1 min) compares the
per-step CPU time of the vehicle's compiled step (left and trapezoid rules) built by this checkout
with the one built by the code at the given path, both run alternately in one process.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import time

import numpy as np
from scipy.optimize import fsolve

from dmech import derive
from dmech import solvers


def hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def cross(a, b):
    """a x b (np.cross costs ~50 us per call on 3-vectors; this is the fair baseline)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def cay(w):
    return np.linalg.solve(np.eye(3) - hat(w) / 2, np.eye(3) + hat(w) / 2)


def python_loop(p, R0, w0, eta0, nu0, h, steps, tol=1e-12, solver="fsolve"):
    """The printed equations of DESIGN.md §1.2 stepped in Python (unknowns omega_k, nu_k), each step
    solved by scipy's fsolve (MINPACK hybrj, analytic Jacobian) or by a numpy Newton loop, to
    max|residual| <= tol as dmech does."""
    M, J = np.diag([p["m1"], p["m2"], p["m3"]]), np.diag([p["J1"], p["J2"], p["J3"]])
    r, W, B = np.array([p["r1"], p["r2"], p["r3"]]), (p["m"] - p["rhoV"]) * p["g"], p["rhoV"] * p["g"]
    R, a, eta = R0.copy(), R0.T @ np.array([0.0, 0.0, 1.0]), np.array(eta0, float)
    mu, pi = J @ w0, M @ nu0                    # continuous Legendre transform, as dmech does
    z = np.concatenate([w0, nu0])
    Rs = np.empty((steps + 1, 3, 3))
    Rs[0] = R

    def res(z):
        w, nu = z[:3], z[3:]
        Jw = J @ w
        r1 = Jw + h / 2 * cross(w, Jw) + h**2 / 4 * w * (w @ Jw) + h * B * cross(r, a) \
            - h * cross(M @ nu, nu) - mu
        r2 = h * W * a + pi - M @ nu
        return np.concatenate([r1, r2])

    def jac(z):
        w, nu = z[:3], z[3:]
        Jw = J @ w
        d1w = J + h / 2 * (hat(w) @ J - hat(Jw)) + h**2 / 4 * ((w @ Jw) * np.eye(3) + np.outer(w, 2 * Jw))
        d1n = -h * (hat(M @ nu) - hat(nu) @ M)          # d/dnu of -h (M nu) x nu
        top = np.hstack([d1w, d1n])
        bot = np.hstack([np.zeros((3, 3)), -M])
        return np.vstack([top, bot])

    for k in range(steps):
        if solver == "fsolve":
            z = fsolve(res, z, fprime=jac, xtol=1e-13)
        else:
            for _ in range(50):
                rz = res(z)
                if np.abs(rz).max() <= tol:
                    break
                z = z - np.linalg.solve(jac(z), rz)
        if np.abs(res(z)).max() > tol:
            raise RuntimeError(f"fsolve failed at step {k}: residual {np.abs(res(z)).max():.2e}")
        w, nu = z[:3], z[3:]
        T = cay(h * w)
        Jw = J @ w
        mu = Jw - h / 2 * cross(w, Jw) + h**2 / 4 * w * (w @ Jw)
        pi = T.T @ (M @ nu)
        R = R @ T
        a = T.T @ a
        eta = T.T @ (eta + h * nu)
        Rs[k + 1] = R
    return Rs


def main(steps: int = 20_000) -> None:
    ex = derive.models.underwater_vehicle()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="left")
    # Neutral buoyancy (rhoV = m) keeps the long runs bounded: a sinking vehicle reaches ~1e3 m/s
    # after 10^3 s (no drag), where an absolute Newton tolerance of 1e-12 is below round-off.
    P = {str(k): k for k in ex.params}
    params = dict(ex.params) | {P["rhoV"]: ex.params[P["m"]]}
    p = {str(k): v for k, v in params.items()}
    start = dict(g0=np.eye(3), omega0=[0.3, -0.4, 0.6], eta0=[0.0, 0.0, 0.0], nu0=[1.0, 0.0, 0.2])
    h = 0.005
    t0 = time.perf_counter()
    sim_c = solvers.compile(eqs)
    t_build = time.perf_counter() - t0
    sim_vm = solvers.compile(eqs, backend="vm")
    sim_c.run(**start, h=h, steps=100, params=params)
    n_c = steps * 10
    tc = min(sim_c.run(**start, h=h, steps=n_c, params=params).wall_time for _ in range(3)) / n_c
    tr_c = sim_c.run(**start, h=h, steps=steps, params=params)
    t0 = time.perf_counter()
    tr_vm = sim_vm.run(**start, h=h, steps=steps, params=params)
    tvm = (time.perf_counter() - t0) / steps
    n_py = steps // 10
    py = {}
    for solver in ("fsolve", "newton"):
        t0 = time.perf_counter()
        Rs = python_loop(p, np.eye(3), np.array(start["omega0"]), start["eta0"], np.array(start["nu0"]), h, n_py,
                         solver=solver)
        py[solver] = ((time.perf_counter() - t0) / n_py, np.abs(Rs.reshape(n_py + 1, 9) - tr_c["g"][:n_py + 1]).max(),
                      np.abs(Rs.reshape(n_py + 1, 9) - tr_vm["g"][:n_py + 1]).max())
    agree_vm = np.abs(tr_vm["g"][:n_py + 1] - tr_c["g"][:n_py + 1]).max()
    print(f"underwater vehicle, discrete Euler–Poincaré (Cayley, left rule), h = {h}, Newton tol 1e-12")
    print(f"machine: {platform.processor() or platform.machine()}, python {sys.version.split()[0]}, "
          f"2 cores (shared); compile (cached or not) {t_build:.2f} s")
    from dmech.solvers._functions import build_functions
    fns = build_functions(eqs)
    print("  step work (CasADi instructions, load-independent): "
          + ", ".join(f"{k} {getattr(fns, k).n_instructions()}" for k in ("newton_residual", "jacobian", "invariants")))
    print(f"  compiled C loop        : {tc * 1e6:8.2f} us/step  ({n_c} steps, best of 3)")
    print(f"  CasADi VM              : {tvm * 1e6:8.2f} us/step  ({steps} steps)   max |R_VM - R_C| over {n_py} steps {agree_vm:.1e}")
    for solver, label in (("fsolve", "Python + scipy fsolve"), ("newton", "Python + numpy Newton")):
        t, d, dvm = py[solver]
        print(f"  {label:23s}: {t * 1e6:8.2f} us/step  ({n_py} steps)    max |R_py - R_C| {d:.1e}, "
              f"|R_py - R_VM| {dvm:.1e}")
    print("  (C and VM stop Newton at different points below tol = 1e-12: the C step's median residual is "
          f"{np.median(tr_c.residual):.0e}, the VM's {np.median(tr_vm.residual):.0e}; they drift apart by ~1e-13 per step)")
    print(f"  ratios to C: VM {tvm / tc:.0f}x, fsolve loop {py['fsolve'][0] / tc:.0f}x, "
          f"numpy Newton loop {py['newton'][0] / tc:.0f}x")


# -- group maps: time to a derived scheme ------------------------------------------------------------
MAP_CASES = {
    "rodrigues_sinc": "SO(3) user map: Rodrigues exp with sp.sinc (removable singularity), heavy top",
    "rodrigues": "SO(3) user map: textbook Rodrigues sin(t)/t, (1-cos t)/t^2, heavy top",
    "pade22": "SO(3) user map: (2,2) Pade approximant of exp, heavy top",
    "cayley_by_hand": "SO(3) user map: hand-written Cayley (I - X/2)^-1 (I + X/2), heavy top",
    "expmap_se3": "derive.expmap(SE3()) closed form, rigid_body_se3 under gravity",
    "inv_T_se3": "representation lambda g: g.inv().T + ReducedModel + expmap(SE3()), SE(3) body",
}


def _map_case(case: str) -> tuple[float, float]:
    """(CPU s, wall s) of one case in this process; see the module docstring for what is timed."""
    import sympy as sp
    from dmech.derive._groups import hat3

    def norm(v):
        return sp.sqrt(v[0]**2 + v[1]**2 + v[2]**2)

    taus = {
        "rodrigues_sinc": lambda v: sp.eye(3) + sp.sinc(norm(v)) * hat3(v) + (1 - sp.cos(norm(v))) / norm(v)**2 * hat3(v)**2,
        "rodrigues": lambda v: sp.eye(3) + sp.sin(norm(v)) / norm(v) * hat3(v) + (1 - sp.cos(norm(v))) / norm(v)**2 * hat3(v)**2,
        "pade22": lambda v: (sp.eye(3) - hat3(v) / 2 + hat3(v)**2 / 12).inv() * (sp.eye(3) + hat3(v) / 2 + hat3(v)**2 / 12),
        "cayley_by_hand": lambda v: (sp.eye(3) - hat3(v) / 2).inv() * (sp.eye(3) + hat3(v) / 2),
    }
    if case in taus:
        model = derive.models.heavy_top().model
        c0, w0 = time.process_time(), time.perf_counter()
        tau = derive.group_map(model.group, taus[case], name=case)
    elif case == "expmap_se3":
        model = derive.models.rigid_body_se3().model
        c0, w0 = time.process_time(), time.perf_counter()
        tau = derive.expmap(model.group)
    else:
        G = derive.SE3()
        x, w = sp.symbols("x1:5", real=True), sp.symbols("w1:7", real=True)
        c0, w0 = time.process_time(), time.perf_counter()
        rep = derive.representation(G, lambda g: g.inv().T, name="inv_T")
        model = derive.ReducedModel(G, w, sum(wi**2 for wi in w) / 2 - x[2] / 10,
                                    advected=[derive.Advected("a", x, rep, (0, 0, 1, 0))], name="inv_t_body")
        tau = derive.expmap(G)
    derive.euler_poincare(model, tau, "trapezoid")
    return time.process_time() - c0, time.perf_counter() - w0


def maps_main(repeat: int = 2) -> None:
    print(f"group difference maps: map creation + euler_poincare derive (trapezoid), fresh process per run, "
          f"best of {repeat}; target <= 1 s")
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (uptime), "
          f"{os.cpu_count()} cores")
    print(f"  {'case':16s} {'CPU s':>6s} {'wall s':>7s}  what")
    for case, what in MAP_CASES.items():
        runs = []
        for _ in range(repeat):
            out = subprocess.run([sys.executable, __file__, "--map-case", case], capture_output=True, text=True,
                                 timeout=120, check=True)
            runs.append(tuple(float(v) for v in out.stdout.split()[-2:]))
        cpu, wall = min(r[0] for r in runs), min(r[1] for r in runs)
        print(f"  {case:16s} {cpu:6.2f} {wall:7.2f}  {what}", flush=True)


# -- per-step time against another checkout, side by side in one process ------------------------------
def _vehicle_simulators(path: str) -> None:
    """Compile the vehicle's left and trapezoid steps with the derive/solvers on sys.path and pickle
    them (with the parameters) to ``path``."""
    import pickle
    ex = derive.models.underwater_vehicle()
    P = {str(k): k for k in ex.params}
    params = {str(k): v for k, v in (dict(ex.params) | {P["rhoV"]: ex.params[P["m"]]}).items()}
    sims = {rule: solvers.compile(derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule=rule))
            for rule in ("left", "trapezoid")}
    with open(path, "wb") as f:
        pickle.dump((sims, params), f)


def against_main(root: str, steps: int = 100_000, repeat: int = 7) -> None:
    """Per-step CPU time of this checkout's compiled vehicle step against the one built by the code
    at ``root`` (e.g. /work/main): both pickled compiled simulators are loaded into this process and
    run alternately, best of ``repeat`` (interleaving cancels most of a varying load)."""
    import pickle
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        paths = {"this": os.path.join(tmp, "this.pkl"), "other": os.path.join(tmp, "other.pkl")}
        for key, pythonpath in (("this", os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), ("other", root)):
            env = dict(os.environ, PYTHONPATH=pythonpath)
            subprocess.run([sys.executable, __file__, "--pickle-vehicle", paths[key]], env=env, check=True, timeout=600)
        sims = {}
        for k, path in paths.items():
            with open(path, "rb") as f:
                sims[k] = pickle.load(f)
    start = dict(g0=np.eye(3), omega0=[0.3, -0.4, 0.6], eta0=[0.0, 0.0, 0.0], nu0=[1.0, 0.0, 0.2])
    print(f"underwater vehicle, compiled C loop, {steps} steps, best of {repeat} interleaved runs (CPU time); "
          f"load {os.getloadavg()[0]:.2f}; 'other' = {root}")
    for rule in ("left", "trapezoid"):
        best = {k: float("inf") for k in sims}
        for _ in range(repeat):
            for k, (s, params) in sims.items():
                c0 = time.process_time()
                s[rule].run(**start, h=0.005, steps=steps, params=params)
                best[k] = min(best[k], time.process_time() - c0)
        print(f"  {rule:9s}: this {best['this'] / steps * 1e6:6.3f} us/step, other {best['other'] / steps * 1e6:6.3f} "
              f"us/step, this/other {best['this'] / best['other']:.3f}")


if __name__ == "__main__":
    if "--against" in sys.argv:
        against_main(sys.argv[sys.argv.index("--against") + 1])
    elif "--pickle-vehicle" in sys.argv:
        _vehicle_simulators(sys.argv[sys.argv.index("--pickle-vehicle") + 1])
    elif "--maps" in sys.argv:
        rep = sys.argv[sys.argv.index("--repeat") + 1] if "--repeat" in sys.argv else 2
        maps_main(int(rep))
    elif "--map-case" in sys.argv:
        print(*_map_case(sys.argv[sys.argv.index("--map-case") + 1]))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 20_000)
