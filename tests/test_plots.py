"""Figures and animations of results (solvers._plots, solvers._animation, solvers.ocp._plotting).

Images are checked for content: rendered with Agg, not blank (pixel variance), and every drawn
line's finite data inside its axes' limits (an axis that clips its own curve is a failure).
Animations: the artists of a drawn frame hold the points of q at that frame's step, computed
here independently; a gif is written with pillow. Without matplotlib every call names the extra.
"""
from __future__ import annotations

import builtins

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dmech import derive, solvers  # noqa: E402

# animations built only to read their frames are never rendered as a whole: matplotlib says so
pytestmark = pytest.mark.filterwarnings("ignore:Animation was deleted without rendering:UserWarning")


def _outside(fig) -> list[str]:
    """Lines and filled bands whose finite data leave their axes' limits."""
    bad = []
    for k, ax in enumerate(fig.axes):
        (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
        tx, ty = 1e-9 * max(x1 - x0, 1e-300), 1e-9 * max(y1 - y0, 1e-300)
        pts = []
        for line in ax.get_lines():
            x, y = (np.asarray(a, dtype=float) for a in line.get_data())
            if line.get_transform() == ax.get_yaxis_transform():    # axhline: x in axes coordinates
                x = np.array([x0, x1])
            elif line.get_transform() == ax.get_xaxis_transform():  # axvline
                y = np.array([y0, y1])
            pts.append((line.get_label(), x, y))
        for coll in ax.collections:
            for path in coll.get_paths():
                v = path.vertices
                pts.append((coll.get_label(), v[:, 0], v[:, 1]))
        for label, x, y in pts:
            ok = np.isfinite(x) & np.isfinite(y)
            x, y = x[ok], y[ok]
            if x.size and (x.min() < x0 - tx or x.max() > x1 + tx or y.min() < y0 - ty or y.max() > y1 + ty):
                bad.append(f"axes {k} ({ax.get_ylabel()}): {label} spans x [{x.min():.3g}, {x.max():.3g}], "
                           f"y [{y.min():.3g}, {y.max():.3g}], limits x [{x0:.3g}, {x1:.3g}], y [{y0:.3g}, {y1:.3g}]")
    return bad


def _not_blank(fig) -> float:
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float)
    return float(rgb.std())


@pytest.fixture(scope="module")
def chain():
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    return ex, sim, sim.run(q0=[1.5, 0.5], v0=[0.0, 0.0], h=0.01, steps=400, params=ex.params)


@pytest.fixture(scope="module")
def swing_up():
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    x, xdot = ex.model.q[0], ex.model.v[0]
    ocp = solvers.TrajectoryProblem(eqs, N=40, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [1, np.pi], "v": [0, 0]}, bounds={u: (-20, 20), x: (-2, 2)},
                                    path_constraints=[(xdot, -2.5, 2.5)])
    return ex, ocp.solve(ex.params)


@pytest.fixture(scope="module")
def top():
    ex = derive.models.heavy_top()
    sim = solvers.compile(derive.euler_poincare(ex.model, derive.cayley(derive.SO3()), rule="trapezoid"), backend="vm")
    return ex, sim.run(g0=np.eye(3), omega0=[0.5, 0.2, 6.0], h=0.01, steps=150, params=ex.params)


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_the_axes_check_can_fail():
    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [0, 5, 1])
    assert _outside(fig) == []
    ax.set_ylim(0, 1)          # clips its own curve, as the getting-started panel did
    assert len(_outside(fig)) == 1
    assert _not_blank(fig) > 1.0
    assert _not_blank(plt.figure()) == 0.0


def test_trajectory_plot_shows_all_its_data(chain):
    _, _, traj = chain
    fig = traj.plot()
    assert isinstance(fig, matplotlib.figure.Figure)
    assert _outside(fig) == [] and _not_blank(fig) > 10
    q_ax, p_ax, e_ax, r_ax = fig.axes
    E = traj.invariants["energy"]
    (line,) = [ln for ln in e_ax.get_lines() if np.size(ln.get_ydata()) == len(E)]
    np.testing.assert_array_equal(line.get_ydata(), E - E[0])          # the error, not E
    lo, hi = e_ax.get_ylim()
    assert lo <= np.min(E - E[0]) and np.max(E - E[0]) <= hi
    assert np.ptp(E - E[0]) > 0.3 * (hi - lo)                           # the axis fits the error, not E itself
    assert r_ax.get_yscale() == "log"
    assert len(q_ax.get_lines()) == 2 and len(p_ax.get_lines()) == 2


def test_trajectory_plot_draws_constraint_residuals_and_into_given_axes():
    ex = derive.models.chaplygin_sled()
    sim = solvers.compile(derive.lagrange_dalembert(ex.model, "midpoint", discrete_constraint="midpoint"), backend="vm")
    traj = sim.run(q0=[0, 0, 0], v0=[1.0, 0, 1.0], h=0.02, steps=100, params=ex.params)
    fig, axes = plt.subplots(4, 1)
    out = traj.plot(axes=axes)
    assert out is fig and _outside(fig) == []
    labels = [ln.get_label() for ln in axes[3].get_lines()]
    assert "nonholonomic_violation" in labels and "Newton residual" in labels
    with pytest.raises(ValueError, match="needs 4 axes"):
        traj.plot(axes=axes[:2])


def test_batch_plot_bands(chain):
    ex, sim, _ = chain
    rng = np.random.default_rng(0)
    batch = sim.run_batch(q0=np.array([1.5, 0.5]) + 0.02 * rng.standard_normal((16, 2)), v0=[0.0, 0.0], h=0.01,
                          steps=200, params=ex.params)
    fig = batch.plot()
    assert _outside(fig) == [] and _not_blank(fig) > 10
    ax = fig.axes[0]
    (median,) = [ln for ln in ax.get_lines() if ln.get_label() == "median"]
    np.testing.assert_allclose(median.get_ydata(), np.median(batch["q"][:, :, 0], axis=0))
    bands = [c for c in ax.collections if c.get_label() in ("min-max", "5-95 %")]
    assert len(bands) == 2
    top_edge = bands[0].get_paths()[0].vertices[:, 1].max()
    assert top_edge == pytest.approx(batch["q"][:, :, 0].max())


def test_solution_plot_bounds_margins_and_mesh(swing_up):
    _, sol = swing_up
    fig = sol.plot()
    assert _outside(fig) == [] and _not_blank(fig) > 10
    by_label = {ax.get_ylabel(): ax for ax in fig.axes}
    assert set(by_label) >= {"x", "theta", "u", "margin"}
    u_ax = by_label["u"]
    levels = sorted(float(ln.get_ydata()[0]) for ln in u_ax.get_lines() if "bound" in ln.get_label())
    assert levels == [-20.0, 20.0]
    (x_line,) = [ln for ln in by_label["x"].get_lines() if "mesh points" in ln.get_label()]
    np.testing.assert_array_equal(x_line.get_xdata(), sol.t)               # one marker per mesh point
    (margin,) = [ln for ln in by_label["margin"].get_lines() if "x_dot" in ln.get_label()]
    xdot = np.diff(sol["q"][:, 0]) / sol.trajectory.h
    np.testing.assert_allclose(margin.get_ydata(), np.minimum(xdot + 2.5, 2.5 - xdot), atol=1e-12)
    assert margin.get_ydata().min() > -1e-6                               # the constraint holds


def test_planar_animation_frames_hold_the_points_of_q(chain):
    ex, _, traj = chain
    anim = solvers.animate(traj, ex, frames=25)
    assert len(anim.steps) == 25 and anim.steps[0] == 0 and anim.steps[-1] == traj.steps
    l1, l2 = 1.0, 1.0   # the example's lengths
    for i in (0, 7, 24):
        anim.update_frame(i)
        th1, th2 = traj["q"][anim.steps[i]]
        want = np.array([[0, 0], [l1 * np.sin(th1), -l1 * np.cos(th1)],
                         [l1 * np.sin(th1) + l2 * np.sin(th2), -l1 * np.cos(th1) - l2 * np.cos(th2)]])
        x, y = anim.lines[0].get_data()
        np.testing.assert_allclose(np.column_stack([x, y]), want, atol=1e-12)
    fig = anim.lines[0].figure
    fig.canvas.draw()
    assert _outside(fig) == [] and _not_blank(fig) > 5


def test_user_points_as_function_or_sympy_agree(chain):
    ex, _, traj = chain
    th1, th2 = ex.model.q

    def pts(q):
        return [(0, 0), (np.sin(q[0]), -np.cos(q[0])), (np.sin(q[0]) + np.sin(q[1]), -np.cos(q[0]) - np.cos(q[1]))]

    a = solvers.animate(traj, points=pts, frames=10)
    import sympy as sp
    b = solvers.animate(traj, points=[(0, 0), (sp.sin(th1), -sp.cos(th1)),
                                      (sp.sin(th1) + sp.sin(th2), -sp.cos(th1) - sp.cos(th2))],
                        coordinates=ex.model.q, frames=10)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-12)
    np.testing.assert_allclose(a.positions, solvers.animate(traj, ex, frames=10).positions, atol=1e-12)
    with pytest.raises(ValueError, match="coordinates"):
        solvers.animate(traj, points=[(sp.sin(th1), 0)])


def test_ready_models_have_points():
    for name in ("pendulum", "double_pendulum", "cart_pole", "chaplygin_sled"):
        ex = getattr(derive.models, name)()
        assert ex.points and all(len(p) == 2 for p in ex.points)
        assert set().union(*(sp_free(c) for p in ex.points for c in p)) <= set(ex.model.q) | set(ex.model.params)
    assert len(derive.models.pendulum_chain(4).points) == 5


def sp_free(c):
    import sympy as sp
    return sp.sympify(c).free_symbols


def test_cart_pole_animation_of_a_solution_and_gif(swing_up, tmp_path):
    ex, sol = swing_up
    anim = solvers.animate(sol, ex, frames=8, trace=1)
    anim.update_frame(7)
    x, th = sol["q"][-1]
    np.testing.assert_allclose(anim.positions[-1], [[x, 0], [x + 0.5 * np.sin(th), -0.5 * np.cos(th)]], atol=1e-12)
    path = tmp_path / "cart_pole.gif"
    anim.save(path, writer="pillow", dpi=40)
    from PIL import Image
    with Image.open(path) as im:
        assert im.n_frames == 8 and im.size[0] > 50


def test_rigid_body_animation_axes_are_the_rotation(top):
    ex, traj = top
    anim = solvers.animate(traj, ex, frames=12)          # an SO(3) example: its body frame in 3-D
    R = traj["g"].reshape(-1, 3, 3)
    c = np.array([ex.params[s] for s in ex.model.params[3:6]])
    for i in (0, 5, 11):
        anim.update_frame(i)
        k = anim.steps[i]
        for j, line in enumerate(anim.lines[:3]):
            xs, ys, zs = line.get_data_3d()
            np.testing.assert_allclose([xs[1], ys[1], zs[1]], R[k][:, j], atol=1e-12)
        xs, ys, zs = anim.lines[3].get_data_3d()
        np.testing.assert_allclose([xs[1], ys[1], zs[1]], R[k] @ c, atol=1e-12)
    assert np.allclose(R[anim.steps[-1]].T @ R[anim.steps[-1]], np.eye(3), atol=1e-9)
    assert _not_blank(anim.lines[0].figure) > 5
    assert "<script" in solvers.animate_rigid_body(traj, frames=3).to_jshtml()


@pytest.mark.parametrize("call", ["traj.plot", "batch.plot", "sol.plot", "animate", "animate_rigid_body"])
def test_without_matplotlib_the_error_names_the_extra(call, chain, swing_up, top, monkeypatch):
    ex, sim, traj = chain
    batch = sim.run_batch(q0=[[1.0, 0.0], [1.1, 0.0]], v0=[0.0, 0.0], h=0.01, steps=5, params=ex.params)
    real = builtins.__import__

    def no_matplotlib(name, *args, **kw):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    calls = {"traj.plot": traj.plot, "batch.plot": batch.plot, "sol.plot": swing_up[1].plot,
             "animate": lambda: solvers.animate(traj, ex), "animate_rigid_body": lambda: solvers.animate_rigid_body(top[1])}
    with pytest.raises(ImportError, match=r"pip install 'dmech\[plot\]'"):
        calls[call]()


def test_galerkin_solution_plot_uses_the_quadrature_nodes():
    ex = derive.models.cart_pole()
    (u,) = ex.model.inputs
    x, xdot = ex.model.q[0], ex.model.v[0]
    sol = solvers.TrajectoryProblem(ex.model, rule="gauss2", N=12, T=2.0, running_cost=u**2,
                                    initial={"q": [0, 0], "v": [0, 0]}, final={"q": [1, np.pi], "v": [0, 0]},
                                    bounds={u: (-20, 20), x: (-2, 2)}, path_constraints=[(xdot, -2.5, 2.5)]
                                    ).solve(ex.params)
    fig = sol.plot()
    assert _outside(fig) == [] and _not_blank(fig) > 10
    by_label = {ax.get_ylabel(): ax for ax in fig.axes}
    (u_line,) = [ln for ln in by_label["u"].get_lines() if "quadrature nodes" in ln.get_label()]
    assert len(u_line.get_xdata()) == sol.nodes["u"].size == 24
    (margin,) = [ln for ln in by_label["margin"].get_lines() if "x_dot" in ln.get_label()]
    order = np.argsort(sol.nodes["t"].ravel(), kind="stable")
    v = sol.nodes["v"][..., 0].ravel()[order]
    np.testing.assert_allclose(margin.get_ydata(), np.minimum(v + 2.5, 2.5 - v), atol=1e-12)


def test_frames_are_checked(chain):
    _, _, traj = chain
    with pytest.raises(ValueError, match="at least 2"):
        solvers.animate(traj, derive.models.double_pendulum(), frames=1)
    assert len(solvers.animate(traj, derive.models.double_pendulum(), frames=None).steps) == traj.steps + 1


def test_acrobot_model_animates_from_its_points_and_conserves_energy_unforced():
    """derive.models.acrobot: u = 0 conserves the energy (midpoint, bounded error); the animation
    from the example's points puts the tip at the closed-form position of the relative-angle chain."""
    ex = derive.models.acrobot()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    tr = sim.run(q0=[0.5, 0.3], v0=[0.0, 0.0], h=0.01, steps=300, params=ex.params, u=[0.0])
    E = np.ravel(tr.invariants["energy"])
    assert np.ptp(E) <= 1e-3 * abs(E).max()
    anim = solvers.animate(tr, ex, frames=5)
    q = np.asarray(tr["q"])[anim.steps]
    tip = np.stack([np.sin(q[:, 0]) + np.sin(q[:, 0] + q[:, 1]), -np.cos(q[:, 0]) - np.cos(q[:, 0] + q[:, 1])], axis=1)
    np.testing.assert_allclose(anim.positions[:, -1, :], tip, atol=1e-12)
