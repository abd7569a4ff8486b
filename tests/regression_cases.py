"""A fixed set of public calls whose results must not change when the code is reorganised.

``scripts/record_regression.py`` ran these once before the numeric layer was restructured and
stored the results in ``tests/data/regression_before_restructure.npz``;
``tests/test_regression_bitwise.py`` runs them again and compares bit for bit (trajectories,
batches, compositions) or to the solver's reproducibility (OCP optima). Each case takes the
``derive`` and ``solvers`` modules as arguments, so the same code ran under the old import names.
"""
from __future__ import annotations

import numpy as np


def _traj(prefix, tr):
    out = {f"{prefix}/t": np.asarray(tr.t), f"{prefix}/max_residual": np.asarray(tr.max_residual)}
    for k in ("q", "p"):
        out[f"{prefix}/{k}"] = np.asarray(tr[k])
    for k, v in sorted(tr.invariants.items()):
        out[f"{prefix}/inv/{k}"] = np.asarray(v)
    return out


def double_pendulum(derive, solvers):
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    out = {}
    for backend in ("c", "vm"):
        sim = solvers.compile(eqs, backend=backend)
        tr = sim.run(q0=[1.0, 0.5], v0=[0.0, 0.3], h=0.01, steps=400, params=ex.params)
        out |= _traj(f"dp_{backend}", tr)
    return out


def pendulum_gauss2_store_every(derive, solvers):
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model, "gauss2")
    tr = solvers.compile(eqs).run(q0=[2.5], v0=[0.1], h=0.05, steps=294, params=ex.params, store_every=7)
    return _traj("pend_g2", tr)


def knife_edge(derive, solvers):
    ex = derive.models.knife_edge()
    eqs = derive.lagrange_dalembert(ex.model, "midpoint")
    n = len(ex.model.q)
    tr = solvers.compile(eqs).run(q0=[0.0] * n, v0=[1.0, 0.0, 0.5][:n] + [0.0] * max(0, n - 3), h=0.02,
                                  steps=200, params=ex.params)
    return _traj("knife", tr) | {"knife/lam": np.asarray(tr["lam"])}


def chaplygin_dirac(derive, solvers):
    ex = derive.models.chaplygin_sled()
    eqs = derive.lagrange_dirac(ex.model, "midpoint", variant="+")
    n = len(ex.model.q)
    v0 = [1.0, 0.0, 0.3][:n] + [0.0] * max(0, n - 3)
    tr = solvers.compile(eqs).run(q0=[0.0] * n, v0=v0, h=0.02, steps=200, params=ex.params)
    return _traj("sled", tr)


def underwater(derive, solvers):
    ex = derive.models.underwater_vehicle()
    eqs = derive.euler_poincare(ex.model, derive.cayley(ex.model.group), rule="trapezoid")
    sim = solvers.compile(eqs)
    tr = sim.run(g0=np.eye(3), omega0=[0.3, -0.4, 0.6], eta0=[0.0, 0.0, 0.0], nu0=[1.0, 0.0, 0.2], h=0.05,
                 steps=200, params=ex.params)
    out = {"auv/t": np.asarray(tr.t)}
    for name in ("g", "omega", "eta", "nu"):
        out[f"auv/{name}"] = np.asarray(tr[name])
    for k, v in sorted(tr.invariants.items()):
        out[f"auv/inv/{k}"] = np.asarray(v)
    return out


def triple_jump(derive, solvers):
    ex = derive.models.pendulum()
    eqs = derive.compose(derive.euler_lagrange(ex.model, "midpoint"), derive.triple_jump(4))
    tr = solvers.compile(eqs).run(q0=[1.0], v0=[0.0], h=0.1, steps=100, params=ex.params)
    return _traj("tj", tr)


def batch(derive, solvers):
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    rng = np.random.default_rng(7)
    q0 = rng.uniform(-1, 1, (16, 2))
    bt = solvers.compile(eqs).run_batch(q0=q0, v0=np.zeros((16, 2)), h=0.01, steps=150, params=ex.params,
                                        threads=2)
    return {"batch/q": np.asarray(bt["q"]), "batch/p": np.asarray(bt["p"]),
            "batch/energy": np.asarray(bt.invariants["energy"])}


def cart_pole_ocp(derive, solvers):
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    out = {}
    for rule, N in (("midpoint", 40), ("gauss2", 15)):
        src = eqs if rule == "midpoint" else ex.model
        kw = {} if rule == "midpoint" else {"rule": rule}
        prob = solvers.TrajectoryProblem(src, N=N, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                         final={"q": [1.0, np.pi], "v": [0, 0]},
                                         bounds={u: (-20, 20), x: (-2, 2)}, **kw)
        sol = prob.solve(ex.params)
        out[f"ocp_{rule}/cost"] = np.asarray(sol.cost)
        out[f"ocp_{rule}/q"] = np.asarray(sol["q"])
        out[f"ocp_{rule}/u"] = np.asarray(sol["u"])
        out[f"ocp_{rule}/iterations"] = np.asarray(sol.iterations)
    return out


def melnikov(derive, solvers):
    ex = derive.models.duffing_well()
    A = solvers.melnikov(ex.model, ex.params, ex.centre)
    al = np.linspace(A.alpha_range[0], A.alpha_range[1], 9)[1:-1]
    res = A.resonances(6, 6)
    z = next(r for r in res if (r.l, r.m) == (2, 1))
    sub = A.subharmonic(z)
    tau = np.linspace(0, 2 * np.pi, 17)
    return {"mel/T": A.period(al), "mel/dT": A.period_derivative(al), "mel/res_alpha": np.array([r.alpha for r in res]),
            "mel/sub": np.asarray(sub(tau)), "mel/zeros": np.asarray(sub.zeros)}


def rfde(derive, solvers):
    ex = derive.models.negative_feedback()
    a = ex.model.params[0]
    sol = solvers.solve_rfde(ex.model, ex.history, 6, 1 / 32, {a: 1.2})
    spec = solvers.characteristic_roots(derive.models.delayed_oscillator(forced=True).model,
                                        derive.models.delayed_oscillator(forced=True).params, count=4)
    return {"rfde/t": np.asarray(sol.t), "rfde/x": np.asarray(sol.x), "rfde/roots": np.asarray(spec.roots)}


CASES = [double_pendulum, pendulum_gauss2_store_every, knife_edge, chaplygin_dirac, underwater, triple_jump, batch,
         cart_pole_ocp, melnikov, rfde]


