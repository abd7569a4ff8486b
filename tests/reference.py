"""Independent references for the tests: continuous equations integrated with scipy DOP853,
hand-written discrete Lagrangians differentiated directly in sympy, and a plain numpy Newton."""
from __future__ import annotations

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp


def continuous_rhs(model, params: dict, u=None):
    """f(t, [q, v]) for M(q) v' = dL/dq - (d2L/dv dq) v + F, built directly with sympy."""
    q, v = sp.Matrix(model.q), sp.Matrix(model.v)
    L = model.lagrangian.xreplace({k: sp.Float(val) for k, val in params.items()})
    Lv = sp.Matrix([L]).jacobian(v).T
    M = Lv.jacobian(v)
    rhs = sp.Matrix([L]).jacobian(q).T - Lv.jacobian(q) * v
    if model.forces:
        F = sp.Matrix(model.forces).xreplace({k: sp.Float(val) for k, val in params.items()})
        if model.inputs:
            F = F.xreplace({s: sp.Float(x) for s, x in zip(model.inputs, u)})
        rhs += F
    fM = sp.lambdify([*q, *v], M, "numpy")
    fr = sp.lambdify([*q, *v], rhs, "numpy")
    n = len(q)

    def f(t, y):
        return np.concatenate([y[n:], np.linalg.solve(np.array(fM(*y), float), np.array(fr(*y), float).ravel())])

    return f


def reference_solution(model, params, q0, v0, T, u=None, t_eval=None):
    f = continuous_rhs(model, params, u)
    sol = solve_ivp(f, (0, T), np.concatenate([q0, v0]), method="DOP853", rtol=1e-12, atol=1e-12,
                    t_eval=t_eval, dense_output=t_eval is None)
    return sol


def fit_order(hs, errs) -> float:
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])
