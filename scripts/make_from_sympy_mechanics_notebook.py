"""Builds notebooks/from_sympy_mechanics.ipynb (executed, with outputs). Run from the repository root."""
import nbformat as nbf
from nbclient import NotebookClient

cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# From sympy.physics.mechanics to dmech

A three-joint robot arm in 3D, built the way a sympy.physics.mechanics user builds it — frames,
points, rigid bodies, joint torques as loads — is handed to `derive.from_mechanics`, which turns it
into a dmech `Model` (generalised forces by virtual work, your names kept for display). dmech then
derives the discrete Euler–Lagrange equations, compiles them to C, simulates, checks the result
against `LagrangesMethod`'s equations integrated by scipy, and plans a motion by trajectory
optimisation (DMOC).""")
code("""import numpy as np, sympy as sp, matplotlib.pyplot as plt
from sympy.physics.mechanics import (dynamicsymbols, ReferenceFrame, Point, RigidBody, inertia,
                                     Lagrangian, LagrangesMethod)
from dmech import derive, solvers""")
md("""## 1. The arm

A turntable turns by q1 about the vertical; the upper arm pitches by q2 about the turntable's x
axis, the forearm by q3 (relative) about the upper arm's x axis. The links are uniform rods, the
motors apply torques τ1, τ2, τ3 between neighbouring bodies (equal and opposite).""")
code("""q1, q2, q3 = q = dynamicsymbols("q1 q2 q3")
tau = dynamicsymbols("tau1 tau2 tau3")
m1, m2, l1, l2, Ib, g = sp.symbols("m1 m2 l1 l2 I_b g", positive=True)

N = ReferenceFrame("N")
A = N.orientnew("A", "Axis", [q1, N.z])      # turntable
B = A.orientnew("B", "Axis", [q2, A.x])      # upper arm
C = B.orientnew("C", "Axis", [q3, B.x])      # forearm
O = Point("O"); O.set_vel(N, 0)              # shoulder, on the turntable's axis
G1 = O.locatenew("G1", l1 / 2 * B.z); G1.v2pt_theory(O, N, B)
E = O.locatenew("E", l1 * B.z); E.v2pt_theory(O, N, B)
G2 = E.locatenew("G2", l2 / 2 * C.z); G2.v2pt_theory(E, N, C)

rod = lambda frame, m, l: inertia(frame, m * l**2 / 12, m * l**2 / 12, 0)
table = RigidBody("table", O, A, 0, (inertia(A, 0, 0, Ib), O))
upper = RigidBody("upper", G1, B, m1, (rod(B, m1, l1), G1))
fore = RigidBody("fore", G2, C, m2, (rod(C, m2, l2), G2))
for body in (upper, fore):
    body.potential_energy = body.mass * g * body.masscenter.pos_from(O).dot(N.z)

loads = [(A, tau[0] * N.z - tau[1] * A.x), (B, tau[1] * A.x - tau[2] * B.x), (C, tau[2] * B.x)]
L = Lagrangian(N, table, upper, fore)""")
md("""`from_mechanics` converts q(t), q̇(t) to symbols of the same names and the loads to generalised
forces by virtual work — here exactly the joint torques:""")
code("""arm = derive.from_mechanics(L, q, forces=loads, frame=N, inputs=tau, params=[m1, m2, l1, l2, Ib, g], name="arm3d")
values = {m1: 1.0, m2: 0.6, l1: 0.5, l2: 0.4, Ib: 0.05, g: 9.81}
print("coordinates", arm.q, " velocities", arm.v)
print("generalised forces", [sp.simplify(f) for f in arm.forces])""")
code("""eqs = derive.euler_lagrange(arm, "midpoint")
eqs""")
md("""## 2. Free motion, checked against LagrangesMethod

With the motors off the arm falls and swings; the midpoint rule keeps the energy error bounded.
The reference is the continuous equations from `LagrangesMethod`, integrated by scipy's DOP853.""")
code("""sim = solvers.compile(eqs)
q0, v0, T, h = [0.0, 0.4, 0.6], [1.0, 0.0, 0.0], 4.0, 0.002
free = sim.run(q0=q0, v0=v0, h=h, steps=int(T / h), params=values, u=[0, 0, 0])

from scipy.integrate import solve_ivp
lm = LagrangesMethod(L, q, forcelist=loads, frame=N); lm.form_lagranges_equations()
t = dynamicsymbols._t
a, b = sp.symbols("a0:3"), sp.symbols("b0:3")
sub = {**dict(zip([x.diff(t) for x in q], b)), **dict(zip(q, a)), **{u: 0 for u in tau}, **values}
M = sp.lambdify([*a, *b], lm.mass_matrix_full.subs(sub)); F = sp.lambdify([*a, *b], lm.forcing_full.subs(sub))
ref = solve_ivp(lambda _, y: np.linalg.solve(M(*y), F(*y)).ravel(), (0, T), q0 + v0, method="DOP853",
                rtol=1e-11, atol=1e-11, t_eval=free.t)
print("max |q_dmech - q_reference| over 4 s, h = 0.002:", np.abs(free["q"] - ref.y[:3].T).max())""")
md("""The difference is the midpoint rule's O(h²) error (the motion is sensitive, so it grows
with time). Halving h divides it by four:""")
code("""errs = []
for hh in (0.004, 0.002, 0.001):
    tr = sim.run(q0=q0, v0=v0, h=hh, steps=int(round(2.0 / hh)), params=values, u=[0, 0, 0])
    errs.append(np.abs(tr["q"][-1] - ref.y[:3, np.searchsorted(ref.t, 2.0)]).max())
print("error at t = 2 s for h = 0.004, 0.002, 0.001:", np.array(errs))
print("observed order", np.log2(np.array(errs[:-1]) / errs[1:]), "(midpoint rule: 2)")""")
code("""E = free.invariants["energy"]
dE = E - E[0]
k = 20  # envelope: min and max of the energy error over windows of k steps
env_t = free.t[:-1][: len(dE) // k * k].reshape(-1, k).mean(1)
lo, hi = (f(dE[: len(dE) // k * k].reshape(-1, k), axis=1) for f in (np.min, np.max))
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
for i in range(3):
    ax[0].plot(free.t, free["q"][:, i], label=f"q{i + 1} (dmech)")
    ax[0].plot(ref.t[::100], ref.y[i, ::100], "k.", ms=3, label="LagrangesMethod + DOP853" if i == 0 else None)
ax[0].set(xlabel="t [s]", ylabel="joint angle [rad]"); ax[0].legend(fontsize=8)
ax[1].fill_between(env_t, lo, hi, alpha=0.5, label="energy error (min–max per 20 steps)")
ax[1].set(xlabel="t [s]", ylabel="E - E(0) [J]"); ax[1].legend(fontsize=8)
fig.tight_layout()""")
md("""## 3. Planning a motion (DMOC)

Bring the arm from rest at one pose to rest at another in 1.5 s with the least squared torque,
each motor limited to ±8 N m. The optimum satisfies the same discrete equations, so replaying its
torques through the simulator reproduces it.""")
code("""u = eqs.inputs["u"]
start, goal = [0.0, 0.4, 0.6], [np.pi / 2, -0.5, 1.0]
ocp = solvers.TrajectoryProblem(eqs, N=60, T=1.5, running_cost=sum(ui**2 for ui in u),
                                initial={"q": start, "v": [0, 0, 0]}, final={"q": goal, "v": [0, 0, 0]},
                                bounds={ui: (-8, 8) for ui in u})
sol = ocp.solve(values)
print(sol)
replay = sim.run(q0=start, v0=[0, 0, 0], h=1.5 / 60, steps=60, params=values, u=sol["u"])
print("replayed through the simulator: max |q - q_opt| =", np.abs(replay["q"] - sol["q"]).max())""")
code("""fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
for i in range(3):
    ax[0].plot(sol.t, sol["q"][:, i], label=f"q{i + 1}")
    ax[1].step(sol.t[:-1], sol["u"][:, i], where="post", label=f"τ{i + 1}")
ax[0].set(xlabel="t [s]", ylabel="joint angle [rad]"); ax[0].legend()
ax[1].set(xlabel="t [s]", ylabel="torque [N m]"); ax[1].legend()
fig.tight_layout()""")
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                               "language": "python"}})
NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": "notebooks"}}).execute()
nbf.write(nb, "notebooks/from_sympy_mechanics.ipynb")
