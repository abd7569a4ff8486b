"""Builds notebooks/getting_started.ipynb (executed, with outputs). Run from the repository root."""
import nbformat as nbf
from nbclient import NotebookClient
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))
code = lambda s: cells.append(nbf.v4.new_code_cell(s))
md("""# Getting started with dmech

A pendulum and a knife edge on an inclined plane: write the Lagrangian in sympy, derive the
discrete equations, compile them to C, run, and check the results against exact facts.""")
code("""import numpy as np, sympy as sp, matplotlib.pyplot as plt
from dmech import derive, solvers""")
md("""## 1. The pendulum

`coordinates` gives configuration symbols and their velocities; the model is validated when it is built.""")
code("""q, v = derive.coordinates("theta")
m, l, g = sp.symbols("m l g", positive=True)
L = m * l**2 * v[0]**2 / 2 + m * g * l * sp.cos(q[0])
pendulum = derive.Model(q, v, lagrangian=L, params=[m, l, g], name="pendulum_nb")
eqs = derive.euler_lagrange(pendulum, rule="midpoint")
eqs""")
md("""The waist keeps the derivatives of L as named functions (CasADi differentiates them at compile
time, which scales to large systems). `explicit()` expands them in sympy:""")
code("""eqs.explicit()""")
code("""sim = solvers.compile(eqs)           # generated C, compiled and cached
params = {m: 1.0, l: 1.0, g: 9.81}
traj = sim.run(q0=[2.0], v0=[0.0], h=0.05, steps=20_000, params=params)
print(traj, f"{traj.wall_time / traj.steps * 1e6:.2f} us/step")""")
md("""The midpoint rule is symplectic: the energy error oscillates at O(h²) (once per swing) and does
not drift. Over 20 000 steps the oscillation is too fast to draw, so the right plot shows its
envelope: the largest and smallest error in each window of 50 steps.""")
code("""E = traj.invariants["energy"]
dE = (E - E[0]) / abs(E[0])
k = 50  # the error oscillates every few steps: show its min-max envelope over windows of k steps
n = len(dE) // k * k
t_env = traj.t[:n].reshape(-1, k).mean(axis=1)
lo, hi = dE[:n].reshape(-1, k).min(axis=1), dE[:n].reshape(-1, k).max(axis=1)
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
ax[0].plot(traj.t[:400], traj["q"][:400, 0], label="theta (midpoint rule, h = 0.05)")
ax[0].set(xlabel="t", ylabel="theta [rad]", title="the first 20 s"); ax[0].legend(loc="lower left", fontsize=8)
ax[1].plot(t_env, hi, color="C1", label=f"largest error in each window of {k} steps")
ax[1].plot(t_env, lo, color="C3", label=f"smallest error in each window of {k} steps")
ax[1].axhline(0, color="k", lw=0.5)
ax[1].set_ylim(1.3 * lo.min(), -0.3 * lo.min())
ax[1].set(xlabel="t", ylabel="(E - E(0)) / |E(0)|", title="1000 s: bounded, no drift"); ax[1].legend(loc="center right", fontsize=8)
fig.tight_layout()
print("relative energy error range", np.ptp(dE), " largest Newton residual", traj.max_residual)""")
md("""### Convergence order

Against a high-accuracy scipy DOP853 solution of the continuous equation θ'' = −(g/l) sin θ:""")
code("""from scipy.integrate import solve_ivp
T = 2.0
ref = solve_ivp(lambda t, y: [y[1], -9.81 * np.sin(y[0])], (0, T), [2.0, 0.0], method="DOP853",
                rtol=1e-12, atol=1e-12).y[0, -1]
for rule in ["left", "midpoint", "gauss2"]:
    s = solvers.compile(derive.euler_lagrange(pendulum, rule))
    hs = np.array([0.04, 0.02, 0.01])
    errs = [abs(s.run(q0=[2.0], v0=[0.0], h=h, steps=int(round(T / h)), params=params)["q"][-1, 0] - ref) for h in hs]
    print(f"{rule:9s} observed order {np.polyfit(np.log(hs), np.log(errs), 1)[0]:.2f}  (rule says {derive.get_rule(rule).order})")""")
md("""## 2. Knife edge on an inclined plane (nonholonomic)

L = m/2 (ẋ² + ẏ²) + J/2 φ̇² + m g sin α x with the constraint sin φ ẋ − cos φ ẏ = 0. From rest with
φ̇ = ω the exact motion is x = g sinα/(2ω²) sin²(ωt), y = g sinα/(2ω²)(ωt − ½ sin 2ωt), φ = ωt.""")
code("""ex = derive.models.knife_edge()
knife = derive.lagrange_dalembert(ex.model, "midpoint", discrete_constraint="midpoint")
knife.explicit()""")
code("""sim_k = solvers.compile(knife)
w = 1.3
tr = sim_k.run(q0=[0, 0, 0], v0=[0, 0, w], h=0.01, steps=1500, params=ex.params)
mm, J, gg, alpha = ex.model.params
c = ex.params[gg] * np.sin(ex.params[alpha]) / (2 * w**2)
exact = np.stack([c * np.sin(w * tr.t)**2, c * (w * tr.t - np.sin(2 * w * tr.t) / 2), w * tr.t], axis=1)
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
ax[0].plot(tr["q"][:, 0], tr["q"][:, 1], label="dmech"); ax[0].plot(exact[::40, 0], exact[::40, 1], "k.", label="exact")
ax[0].set(xlabel="x", ylabel="y"); ax[0].legend()
ax[1].semilogy(tr.t[:-1], np.abs(tr.invariants["nonholonomic_violation"]) + 1e-18)
ax[1].set(xlabel="t", ylabel="|A(q) dq/h|")
plt.tight_layout()
print("max error vs closed form:", np.abs(tr["q"] - exact).max(), " multiplier range:", np.ptp(tr["lam"]))""")
md("""Bad input gets a clear error that names the problem and the fix:""")
code("""try:
    derive.euler_lagrange(ex.model)
except derive.ModelError as e:
    print(e)""")
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": "notebooks"}}).execute()
nbf.write(nb, "notebooks/getting_started.ipynb")
