"""Trajectory optimisation (DMOC with Ipopt): optimality, boundary conditions, convergence to a
direct-collocation limit, transcriptions agreeing, free final time, nonholonomic parking, errors."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from benchmarks.bench_optimal_control import KELLY, legendre_collocation
from dmech.derive.models.optimal_control import steered_knife_edge


@pytest.fixture(scope="module")
def cart():
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    return ex, eqs


def swing_up(eqs, ex, N, **kw):
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    T = kw.pop("T", KELLY["T"])
    args = dict(running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                final={"q": [KELLY["d"], np.pi], "v": [0, 0]},
                bounds={u: (-KELLY["umax"], KELLY["umax"]), x: (-KELLY["xmax"], KELLY["xmax"])}) | kw
    return solvers.TrajectoryProblem(eqs, N=N, T=T, **args)


def test_swing_up_is_optimal_and_satisfies_dynamics_and_boundary(cart):
    ex, eqs = cart
    sol = swing_up(eqs, ex, 100).solve(ex.params)
    assert sol.success and sol.status == "Solve_Succeeded"
    q, p, u = sol["q"], sol["p"], sol["u"]
    assert q.shape == (101, 2) and u.shape == (100, 1)
    # configurations and (through the Legendre transforms) velocities at both ends
    assert np.abs(q[0] - [0, 0]).max() <= 1e-8 and np.abs(q[-1] - [1, np.pi]).max() <= 1e-8
    assert np.abs(p[0]).max() <= 1e-8 and np.abs(p[-1]).max() <= 1e-8
    assert sol.trajectory.max_residual <= 1e-8 and sol.max_violation <= 1e-8
    assert np.all(np.abs(u) <= 20 + 1e-8) and np.all(np.abs(q[:, 0]) <= 2 + 1e-8)
    # an independent replay: the Newton stepper driven by the optimal inputs retraces the optimum
    sim = solvers.compile(eqs, backend="vm")
    replay = sim.run(q0=[0, 0], v0=[0, 0], h=sol.trajectory.h, steps=100, params=ex.params, u=u)
    assert np.abs(replay["q"] - q).max() <= 1e-7
    # the cost is the discrete integral of u^2
    assert sol.cost == pytest.approx(sol.trajectory.h * float(np.sum(u**2)), rel=1e-12)


@pytest.mark.slow
def test_cost_converges_at_order_two_to_collocation_limit(cart):
    """As N doubles 50 -> 1600, |J_N - J*| falls 4x; J* from Legendre collocation (CasADi Opti)
    of Kelly's closed-form continuous dynamics, with collocated controls (high order)."""
    ex, eqs = cart
    ref = legendre_collocation(100, controls="collocated")
    coarse = legendre_collocation(50, controls="collocated")
    J_star = ref["cost"]
    assert abs(coarse["cost"] - J_star) < 1e-5      # the limit itself is converged
    Ns = [50, 100, 200, 400, 800, 1600]
    errors = []
    for N in Ns:
        sol = swing_up(eqs, ex, N).solve(ex.params)
        assert sol.success
        errors.append(abs(sol.cost - J_star))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 1.9) & (orders < 2.1)), (errors, orders)
    assert errors[-1] < 1e-3


def test_generic_transcription_agrees_with_position_only(cart):
    ex, eqs = cart
    a = swing_up(eqs, ex, 40, transcription="dmoc")
    b = swing_up(eqs, ex, 40, transcription="generic")
    assert a.transcription == "dmoc" and b.transcription == "generic"
    assert b.n_variables > a.n_variables
    sa, sb = a.solve(ex.params), b.solve(ex.params)
    assert sa.cost == pytest.approx(sb.cost, rel=1e-10)
    assert np.abs(sa["q"] - sb["q"]).max() <= 1e-7 and np.abs(sa["u"] - sb["u"]).max() <= 1e-6
    assert sb.trajectory.max_residual <= 1e-8


def test_infeasible_problem_raises_clear_error(cart):
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    ocp = swing_up(eqs, ex, 50, bounds={u: (-0.1, 0.1)})
    with pytest.raises(solvers.OptimizationError) as info:
        ocp.solve(ex.params)
    err = info.value
    assert err.status != "Solve_Succeeded" and err.status in str(err)
    assert "largest constraint violation" in str(err) and err.max_violation > 1e-3
    assert not err.solution.success


def test_free_final_time_is_stationary(cart):
    """min T + 0.02 int u^2 with T free: fixed-T solves on either side cost more."""
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    cost = 1 + sp.Rational(1, 50) * u**2
    free = swing_up(eqs, ex, 60, T=(0.5, 5.0), running_cost=cost).solve(ex.params)
    assert free.success and 0.6 < free.T < 4.9
    assert free.trajectory.h == pytest.approx(free.T / 60)
    for dT, sign in ((0.0, 0), (0.05, 1), (-0.05, 1)):
        fixed = swing_up(eqs, ex, 60, T=free.T + dT, running_cost=cost).solve(ex.params, guess=free)
        if sign == 0:
            assert fixed.cost == pytest.approx(free.cost, rel=1e-8)
        else:
            assert fixed.cost > free.cost + 1e-6


def test_nonholonomic_parking():
    """Sideways parking of a steered knife edge (discrete Lagrange–d'Alembert, midpoint)."""
    ex = steered_knife_edge()
    eqs = derive.lagrange_dalembert(ex.model, "midpoint", discrete_constraint="midpoint")
    F, tau = eqs.inputs["u"]
    N = 80
    ocp = solvers.TrajectoryProblem(eqs, N=N, T=4.0, running_cost=F**2 + tau**2,
                                    initial={"q": [0, 0, 0], "v": [0, 0, 0]},
                                    final={"q": [0, 1, 0], "v": [0, 0, 0]}, bounds={F: (-5, 5), tau: (-2, 2)})
    s = 2 * np.pi * np.arange(N) / N
    sol = ocp.solve(ex.params, guess="simulate", u=np.c_[0.3 * np.sin(s), 0.2 * np.cos(s)])
    assert sol.success and sol.transcription == "dmoc"
    q = sol["q"]
    assert np.abs(q[-1] - [0, 1, 0]).max() <= 1e-8
    assert np.abs(sol.trajectory.invariants["nonholonomic_violation"]).max() <= 1e-8
    assert sol.trajectory.max_residual <= 1e-8
    assert np.abs(q[:, 2]).max() > 0.5     # it must turn to move sideways
    sim = solvers.compile(eqs, backend="vm")
    replay = sim.run(q0=[0, 0, 0], v0=[0, 0, 0], h=sol.trajectory.h, steps=N, params=ex.params, u=sol["u"])
    assert np.abs(replay["q"] - q).max() <= 1e-7


def test_compiled_nlp_matches_vm(cart, tmp_path, monkeypatch):
    monkeypatch.setenv("DMECH_CACHE", str(tmp_path))
    ex, eqs = cart
    a = swing_up(eqs, ex, 10).solve(ex.params)
    ocp = swing_up(eqs, ex, 10, backend="c")
    assert ocp.library is not None and ocp.library.path.exists()
    b = ocp.solve(ex.params)
    assert b.trajectory.backend == "ipopt+c"
    assert b.cost == pytest.approx(a.cost, rel=1e-12) and np.abs(a["u"] - b["u"]).max() <= 1e-9


@pytest.mark.parametrize("change, match", [
    (dict(N=0), "positive integer"),
    (dict(T=-1.0), r"T \(the final time.*must be a positive finite number"),
    (dict(initial={"q": [0, 0, 0]}), "has 3 entries, expected 2"),
    (dict(final={"qq": [0, 0]}), "unknown blocks"),
    (dict(bounds={sp.Symbol("zz"): (0, 1)}), "unknown symbols"),
    (dict(bounds={sp.Symbol("u", real=True): (1, 0)}), "empty"),
    (dict(running_cost=sp.Symbol("w") ** 2), "running_cost uses symbols"),
    # look-alikes: a new Symbol('h') is not the internal step size, Symbol('x') without the
    # model's assumptions not its coordinate; the error says so instead of listing 'h' as allowed
    (dict(running_cost=sp.Symbol("h") ** 2), r"'h': same name as the problem's.*problem\.eqs\.h"),
    (dict(bounds={sp.Symbol("x"): (-1, 1)}), r"'x': same name as the problem's"),
    (dict(transcription="shooting"), "transcription must be"),
    # numbers only: "0" and True were read as 0.0 and 1.0
    (dict(initial={"q": ["0", 0], "v": [0, 0]}), r"initial condition 'q' must be numbers, got strings"),
    (dict(final={"q": [1, np.pi], "v": [True, 0]}), r"final condition 'v' must be numbers, got booleans"),
    (dict(T=True), r"T \(the final time, or a pair \(T_min, T_max\) for a free final time\) must be a positive"),
    (dict(T="2.0"), r"T \(the final time, or a pair \(T_min, T_max\) for a free final time\) must be a positive"),
    (dict(bounds={sp.Symbol("u", real=True): ("-1", "1")}), r"must be a pair \(lo, hi\) of numbers"),
    # an unbounded free final time: Ipopt failed at iteration 0 on a NaN guess (reported as infeasible?)
    (dict(T=(1.0, np.inf)), "T_max must be finite"),
    (dict(T=(1.0, None)), "T_max must be finite"),
])
def test_bad_input_gives_clear_error(cart, change, match):
    ex, eqs = cart
    kw = dict(change)
    N = kw.pop("N", 10)
    with pytest.raises(ValueError, match=match):
        swing_up(eqs, ex, N, **kw)


def test_bad_solve_input_gives_clear_error(cart):
    """Input guesses that are not finite numbers, and a fractional N for refine(), are refused with
    the reason (a NaN guess ended in Ipopt's Invalid_Number_Detected, 20.5 was refined as 20)."""
    ex, eqs = cart
    ocp = swing_up(eqs, ex, 10)
    with pytest.raises(TypeError, match="u guess must be numbers, got strings"):
        ocp.solve(ex.params, u=["a"] * 10)
    with pytest.raises(ValueError, match="u guess is not finite"):
        ocp.solve(ex.params, u=np.full((10, 1), np.nan))
    sol = ocp.solve(ex.params)
    with pytest.raises(ValueError, match=r"N \(the number of steps\) must be a positive integer, got 20.5"):
        sol.refine(20.5)


def test_moving_boundary_terminal_cost_path_constraint_and_velocity_bound(cart):
    """Nonzero boundary velocities enter through the Legendre transforms p = dL/dv(q, v) (checked
    against Kelly's momenta, and by a replay from (q0, v0)); a terminal cost on a free final x;
    a path constraint and a velocity bound hold at every step."""
    ex, eqs = cart
    (u,) = eqs.inputs["u"]
    x, xd = ex.model.q[0], ex.model.v[0]
    v0, vN, N = [0.5, -1.0], [np.nan, 0.3], 40
    ocp = swing_up(eqs, ex, N, initial={"q": [0, 0], "v": v0}, final={"q": [np.nan, np.pi], "v": vN},
                   terminal_cost=50 * (x - 1) ** 2 + xd**2, path_constraints=[(u + 5 * x, -10, 10)],
                   bounds={u: (-20, 20), x: (-2, 2), xd: (-1.5, 1.5)})
    sol = ocp.solve(ex.params)
    assert sol.success and sol.trajectory.max_residual <= 1e-8
    q, p, U, h = sol["q"], sol["p"], sol["u"][:, 0], sol.trajectory.h
    m1, m2, l = KELLY["m1"], KELLY["m2"], KELLY["l"]

    def momentum(q, v):   # Kelly's cart-pole: dL/dv
        return np.array([(m1 + m2) * v[0] + m2 * l * np.cos(q[1]) * v[1],
                         m2 * l * np.cos(q[1]) * v[0] + m2 * l**2 * v[1]])

    vN_opt = sol.w[ocp._guess_index["DN"].reshape(-1)][2:]    # the final velocity data d_N
    assert vN_opt[1] == pytest.approx(0.3, abs=1e-12) and abs(vN_opt[0]) > 1e-3
    assert np.abs(p[0] - momentum(q[0], v0)).max() <= 1e-8
    assert np.abs(p[-1] - momentum(q[-1], vN_opt)).max() <= 1e-8
    assert abs(q[-1, 0] - 1) > 1e-3 and abs(q[-1, 1] - np.pi) <= 1e-8     # free x_N, pulled towards 1
    assert sol.cost == pytest.approx(h * np.sum(U**2) + 50 * (q[-1, 0] - 1) ** 2 + vN_opt[0] ** 2, rel=1e-12)
    assert np.all(np.abs(U + 5 * (q[:-1, 0] + q[1:, 0]) / 2) <= 10 + 1e-8)
    assert np.all(np.abs(np.diff(q[:, 0]) / h) <= 1.5 + 1e-8)
    assert np.abs(U + 5 * (q[:-1, 0] + q[1:, 0]) / 2).max() >= 10 - 1e-6   # the path constraint is active
    replay = solvers.compile(eqs, backend="vm").run(q0=[0, 0], v0=v0, h=h, steps=N, params=ex.params, u=sol["u"])
    assert np.abs(replay["q"] - q).max() <= 1e-7
