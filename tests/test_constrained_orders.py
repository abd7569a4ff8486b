"""Declared order = measured order for every rule x constraint kind.

Tiny models, short runs, three step sizes; references are DOP853 integrations of the continuous
equations or closed forms (independent of derive).
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import models as M

G_ACC, T_END = 9.81, 1.0


def _dop853(rhs, y0, T):
    return scipy.integrate.solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def _fit(errs, hs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


def cartesian_pendulum():
    x, y, vx, vy = sp.symbols("x y vx vy", real=True)
    return derive.Model([x, y], [vx, vy], lagrangian=(vx**2 + vy**2) / 2 - G_ACC * y,
                        holonomic=[x**2 + y**2 - 1], name="cartesian_pendulum")


@pytest.fixture(scope="module")
def pendulum_reference():
    th = _dop853(lambda t, z: [z[1], -G_ACC * np.sin(z[0])], [1.0, 0.0], T_END)[0]
    return np.array([np.sin(th), -np.cos(th)])


@pytest.mark.parametrize("rule", ["midpoint", "trapezoid", "left", "gauss2", "gauss3"])
def test_holonomic_declared_order_is_measured(rule, pendulum_reference):
    """Planar pendulum in Cartesian coordinates, phi = x^2 + y^2 - 1: constraints at every Galerkin
    control point (multipliers per point) give gauss2 order 4 (was 2 = the midpoint errors while
    declaring 4); gauss3 measures 4 and declares 4."""
    eqs = derive.euler_lagrange(cartesian_pendulum(), rule)
    sim = solvers.compile(eqs, backend="vm")
    hs = (0.1, 0.05, 0.025)
    errs = [np.max(np.abs(sim.run(q0=[np.sin(1.0), -np.cos(1.0)], v0=[0.0, 0.0], h=h, steps=int(round(T_END / h)),
                                  params={})["q"][-1] - pendulum_reference)) for h in hs]
    assert abs(_fit(errs, hs) - eqs.order) <= 0.25, (rule, eqs.order, errs)


def _nonholonomic_ode(model, params):
    """M qdd = dL/dq - (d2L/dv dq) qd + A^T lam with A qdd + d(A qd)/dq qd = 0 (independent of derive's schemes)."""
    q, v, n = model.q, model.v, model.n
    L = model.lagrangian.xreplace(params)
    b = sp.Matrix([sp.diff(L, x) for x in q]) - sp.Matrix([sp.diff(L, x) for x in v]).jacobian(q) * sp.Matrix(v)
    A = model.constraint_matrix().xreplace(params)
    fM, fb, fA, fc = (sp.lambdify([q, v], e, "numpy") for e in
                      (sp.hessian(L, v), b, A, -(A * sp.Matrix(v)).jacobian(q) * sp.Matrix(v)))

    def rhs(t, y):
        qq, vv = y[:n], y[n:]
        Am = np.array(fA(qq, vv), float).reshape(A.rows, n)
        K = np.block([[np.array(fM(qq, vv), float), -Am.T], [Am, np.zeros((A.rows, A.rows))]])
        r = np.concatenate([np.array(fb(qq, vv), float).ravel(), np.array(fc(qq, vv), float).ravel()])
        return np.concatenate([vv, np.linalg.solve(K, r)[:n]])
    return rhs


@pytest.fixture(scope="module")
def sled():
    ex = M.chaplygin_sled()
    q0, v0 = [0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 1.0]
    ref = _dop853(_nonholonomic_ode(ex.model, ex.params), np.concatenate([q0, v0]), T_END)[:3]
    return ex, q0, v0, ref


def _two_loops():
    ex = M.lc_two_loops()
    l1, l2, C1, C2, Cc = (ex.params[s] for s in ex.model.params)
    K = np.array([[1 / C1 + 1 / Cc, -1 / Cc], [-1 / Cc, 1 / C2 + 1 / Cc]])
    B = np.array([[1, 0], [1, 0], [0, 1], [0, 1], [1, -1]], float)   # branch charges from loop charges
    Q0, I0 = np.array([1.0, -0.5]), np.array([0.3, 0.0])
    Gm = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(np.diag([l1, l2]), K), np.zeros((2, 2))]])
    exact = scipy.linalg.expm(Gm * T_END) @ np.concatenate([Q0, I0])
    return ex, B @ Q0, B @ I0, B @ exact[:2]


#: (route, rule, constraint set) -> the order the scheme must declare and show. Chaplygin sled:
#: A(q) depends on q; LC two loops: constant A (KCL), where every set keeps the rule's order (13.3).
NONHOLONOMIC = [
    ("sled", "dirac+", "midpoint", "+", 1), ("sled", "dirac-", "midpoint", "-", 1),
    ("sled", "dirac-", "midpoint", "midpoint", 2), ("sled", "dalembert", "trapezoid", "+", 1),
    ("sled", "dirac+", "midpoint", "nodes", 2), ("sled", "dirac+", "gauss2", None, 4),
    ("sled", "dirac-", "gauss2", None, 4), ("sled", "dalembert", "gauss2", None, 4),
    ("sled", "dirac+", "gauss3", None, 6), ("sled", "dalembert", "gauss3", "nodes", 6),
    ("loops", "dirac+", "midpoint", "+", 2), ("loops", "dirac-", "trapezoid", "-", 2),
    ("loops", "dirac+", "left", "+", 1), ("loops", "dirac-", "gauss2", None, 4),
]


@pytest.mark.parametrize("case,route,rule,cs,order", NONHOLONOMIC)
def test_nonholonomic_declared_order_is_measured(case, route, rule, cs, order, sled):
    """Gauss rules with the constraints at the quadrature nodes (constrained Galerkin) reach 2s; the
    declared order equals the measured one for every listed combination."""
    ex, q0, v0, ref = sled if case == "sled" else _two_loops()
    if route == "dalembert":
        eqs = derive.lagrange_dalembert(ex.model, rule, cs)
    else:
        eqs = derive.lagrange_dirac(ex.model, rule, route[-1], cs)
    assert eqs.order == order, eqs.scheme
    sim = solvers.compile(eqs, backend="vm")
    hs = (0.2, 0.1) if order == 6 else (0.2, 0.1, 0.05)
    errs = [np.max(np.abs(sim.run(q0=q0, v0=v0, h=h, steps=int(round(T_END / h)), params=ex.params)["q"][-1] - ref))
            for h in hs]
    assert abs(_fit(errs, hs) - order) <= 0.3, (eqs.scheme, errs)


@pytest.mark.parametrize("variant", ["+", "-"])
def test_lc_circuit_gauss_against_exact(variant):
    """The reported case: gauss2 kept q_C = 1.0 over 200 steps (exact cos(2/sqrt(l C)) ~ -0.654)."""
    ex = M.lc_circuit()
    l, C = (ex.params[s] for s in ex.model.params)
    for rule, tol in (("gauss2", 1e-8), ("gauss3", 1e-11)):
        tr = solvers.compile(derive.lagrange_dirac(ex.model, rule, variant), backend="vm").run(
            q0=[0.0, 1.0], v0=[0.0, 0.0], h=0.01, steps=200, params=ex.params)
        assert abs(tr["q"][-1, 1] - np.cos(2.0 / np.sqrt(l * C))) <= tol, rule
        assert np.max(np.abs(tr.invariants["constraint"])) <= 1e-10


def test_end_point_constraint_sets_with_galerkin_rules_are_refused():
    """Delta^d at the end points leaves the interior control points free: a clear error, not a wrong run."""
    ex = M.chaplygin_sled()
    for call in (lambda: derive.lagrange_dirac(ex.model, "gauss2", "+", "+"),
                 lambda: derive.lagrange_dalembert(ex.model, "gauss3", "midpoint"),
                 lambda: derive.dirac_principle(ex.model, "gauss2", "-")):
        with pytest.raises(derive.ModelError, match="nodes"):
            call()
    with pytest.raises(derive.ModelError, match="inside the step"):
        derive.lagrange_dirac(ex.model, "trapezoid", "+", "nodes")
