"""Linear RFDEs: model validation, exact method of steps, the compiled collocation solver."""
import math
import os
import pickle
import sys

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import History, LinearRFDE, ModelError, method_of_steps
from dmech.derive.models import delayed_oscillator, hayes, negative_feedback, step_history

a, b, t, th = sp.symbols("a b t theta", real=True)


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, message", [
    (dict(A0=[[0]], delays=[(0, [[1]])]), "must be a positive real number"),
    (dict(A0=[[0]], delays=[(-1, [[1]])]), "must be a positive real number"),
    (dict(A0=[[0, 1]], delays=[(1, [[1]])]), "square n x n"),
    (dict(A0=[[0]], delays=[(1, [[1, 2], [3, 4]])]), "expected (1, 1) to match A0"),
    (dict(A0=[[0]], distributed=[(1 / th, th, 1)]), "not integrable"),
    (dict(A0=[[0]], distributed=[(1, th, -2)]), "width w = -2 must be a positive"),
    (dict(A0=[[0]]), "this is an ODE"),
    (dict(A0=[[a]], delays=[(1, [[1]])]), "undeclared symbols ['a']"),
    (dict(A0=[[t]], delays=[(1, [[1]])], t=t), "depends on t; only constant coefficients"),
    (dict(A0=[[0]], delays=[(1, [[1]])], forcing=[1, 2]), "forcing has 2 entries; expected 1"),
])
def test_bad_models_are_rejected_with_the_problem_named(kwargs, message):
    with pytest.raises(ModelError) as e:
        LinearRFDE(**kwargs)
    assert message in str(e.value)


def test_every_problem_is_reported_at_once():
    with pytest.raises(ModelError) as e:
        LinearRFDE(A0=[[a]], delays=[(-1, [[1, 0]])], forcing=[1, 2])
    assert len(e.value.problems) == 4  # undeclared a, r <= 0, A_1 shape, forcing size


def test_history_needs_its_value_at_zero_and_the_right_size():
    with pytest.raises(ModelError, match="value at 0 is missing"):
        History(value0=None, segment=[1], theta=th)
    with pytest.raises(ModelError, match="value0 has 1 entries but segment has 2"):
        History(value0=[1], segment=[1, 2], theta=th)
    model = negative_feedback().model
    with pytest.raises(ModelError, match="2 components but the model has n = 1"):
        model.check_history(History(value0=[1, 0], segment=[0, 0], theta=th))
    with pytest.raises(ModelError, match="expected a derive.History"):
        model.check_history([1.0])


def test_mesh_must_align_with_delays_and_jumps():
    ex = hayes()
    with pytest.raises(ModelError, match=r"not a multiple of h: delay r_1 = 1.*use h = 1/2/N"):
        solvers.solve_rfde(ex.model, ex.history, 2, 0.3, ex.params)
    with pytest.raises(ModelError, match="history jump at theta = -1/2"):
        solvers.solve_rfde(ex.model, ex.history, 2, 1.0, ex.params)
    two = LinearRFDE(A0=[[0]], delays=[(1, [[-1]]), (sp.sqrt(2), [[0.1]])], name="incommensurate")
    with pytest.raises(ModelError, match="needs commensurate delays.*solve_rfde_general"):
        solvers.compile_rfde(two).mesh(History.continuous([1], th), 0.01, {})


def test_parameter_values_are_checked():
    r = sp.Symbol("r", real=True)
    m = LinearRFDE(A0=[[0]], delays=[(r, [[-a]])], params=[a, r], name="sym_delay")
    hist = History.continuous([1], th)
    with pytest.raises(ModelError, match=r"missing values for parameters \['r'\]"):
        solvers.solve_rfde(m, hist, 1, 0.25, {a: 1})
    with pytest.raises(ModelError, match="evaluates to -1; it must be positive"):
        solvers.solve_rfde(m, hist, 1, 0.25, {a: 1, r: -1})
    with pytest.raises(ModelError, match="h must be a positive"):
        solvers.solve_rfde(m, hist, 1, -0.25, {a: 1, r: 1})
    sing = LinearRFDE(A0=[[0]], distributed=[(1 / (th + a), th, 1)], params=[a], name="param_kernel")
    with pytest.raises(ModelError, match=r"1/\(theta \+ 1/2\) is not integrable"):  # singular only at a = 1/2
        solvers.solve_rfde(sing, hist, 1, 0.25, {a: 0.5})


# -- exact method of steps -----------------------------------------------------------------------
def test_method_of_steps_negative_feedback_closed_form():
    ex = negative_feedback()
    sol = method_of_steps(ex.model, ex.history, 3)
    x1, x2 = sol.pieces[0][2][0], sol.pieces[1][2][0]
    assert sp.expand(x1 - (1 - a * t)) == 0
    assert sp.expand(x2 - (1 - a * t + a**2 * (t - 1)**2 / 2)) == 0
    assert [p[:2] for p in sol.pieces] == [(0, 1), (1, 2), (2, 3)]


def test_method_of_steps_solves_the_equation_with_a_jumping_history():
    """Independent identity: each piece satisfies x' = a x + b x(t-1) + f, x is continuous, x(0) = phi(0)."""
    ex = hayes(forced=True)
    vals = {a: sp.Rational(-1, 2), b: -1}
    sol = method_of_steps(ex.model, ex.history, 3, params=vals)
    cuts = [p[0] for p in sol.pieces]
    assert {sp.Rational(1, 2), 1, sp.Rational(3, 2), 2, sp.Rational(5, 2)} <= set(cuts)  # breaking points
    assert sol.at(0)[0] == 1
    f = ex.model.forcing[0]
    for lo, hi, x in sol.pieces:
        for tt in (lo + (hi - lo) / 3, lo + 2 * (hi - lo) / 3):
            res = sp.diff(x[0], t).subs(t, tt) - (vals[a] * x[0].subs(t, tt) + vals[b] * sol.at(tt - 1)[0]
                                                   + f.subs(t, tt))
            assert abs(float(res)) < 1e-13
        assert abs(float(sol.at(hi)[0] - x[0].subs(t, hi))) < 1e-14
    for (_, b1, x), (a2, _, y) in zip(sol.pieces[:-1], sol.pieces[1:]):
        assert abs(float(x[0].subs(t, b1) - y[0].subs(t, a2))) < 1e-14


def test_method_of_steps_rejects_distributed_delays():
    ex = delayed_oscillator()
    with pytest.raises(ModelError, match="point delays only"):
        method_of_steps(ex.model, ex.history, 1, params=ex.params)


# -- the compiled solver against exact solutions --------------------------------------------------
def test_numeric_equals_exact_on_piecewise_polynomial_solution():
    ex = negative_feedback()
    exact = method_of_steps(ex.model, ex.history, 4, params={a: 1.3}).numeric()
    sol = solvers.solve_rfde(ex.model, ex.history, 4, 1 / 8, {a: 1.3})
    assert np.abs(sol.x - exact(sol.t)).max() < 1e-13  # Gauss quadrature is exact on these polynomials
    tt = np.linspace(0, 4, 997)
    assert np.abs(sol(tt) - exact(tt)).max() < 1e-6  # dense output: degree-3 collocation polynomial
    assert np.allclose(sol(np.array([-0.7, -0.1])), 1.0)  # history


def test_numeric_matches_exact_with_discontinuous_history_and_forcing():
    ex = hayes(forced=True)
    exact = method_of_steps(ex.model, ex.history, 4, params=ex.params).numeric()
    sol = solvers.solve_rfde(ex.model, ex.history, 4, 1 / 16, ex.params)
    assert np.abs(sol.x - exact(sol.t)).max() < 1e-11
    tt = np.linspace(0, 4, 1001)
    assert np.abs(sol(tt) - exact(tt)).max() < 1e-7  # measured 3.1e-8: O(h^4) dense output, h = 1/16
    # the history is an element of M^p: its value at 0 is not the limit of its L^p part
    assert sol(np.array([0.0]))[0, 0] == 1.0 and sol(np.array([-1e-9]))[0, 0] == 0.5


@pytest.mark.parametrize("stages", [2, 3])
def test_convergence_order(stages):
    """Order 2s at mesh points, s + 1 for the dense output (Hayes, jumping history: exponentials)."""
    ex = hayes()
    exact = method_of_steps(ex.model, ex.history, 3, params=ex.params).numeric()
    tt = np.linspace(0, 3, 1201)
    hs = [1 / 4, 1 / 8, 1 / 16] if stages == 3 else [1 / 4, 1 / 8, 1 / 16, 1 / 32]
    en, ed = [], []
    for h in hs:
        sol = solvers.solve_rfde(ex.model, ex.history, 3, h, ex.params, stages=stages)
        en.append(np.abs(sol.x - exact(sol.t)).max())
        ed.append(np.abs(sol(tt) - exact(tt)).max())
    pn, pd = np.log2(np.array(en[:-1]) / en[1:]), np.log2(np.array(ed[:-1]) / ed[1:])
    assert np.all(pn > 2 * stages - 0.4) and np.all(pn < 2 * stages + 1.0), pn
    assert np.all(pd > stages + 1 - 0.3) and np.all(pd < stages + 2.0), pd


def test_distributed_delay_eigensolution_and_order():
    """x(t) = Re(e^{lambda t} v) solves x' = L x_t exactly when Delta(lambda) v = 0 (any kernel)."""
    ex = delayed_oscillator()
    spec = solvers.characteristic_roots(ex.model, ex.params, count=3)
    lam = spec.roots[0]
    D, _ = solvers.CharacteristicFunction(ex.model, ex.params)(lam)
    v = np.linalg.svd(D)[2].conj()[-1]
    assert np.abs(D @ v).max() < 1e-12
    hist = History.continuous([sp.re(sp.exp(sp.nsimplify(lam) * th) * sp.nsimplify(complex(vi))) for vi in v], th)
    tt = np.linspace(0, 4, 801)
    exact = np.real(np.exp(lam * tt)[:, None] * v[None, :])
    errs = []
    for h in (1 / 4, 1 / 8, 1 / 16):
        sol = solvers.solve_rfde(ex.model, hist, 4, h, ex.params)
        errs.append(np.abs(sol(tt) - exact).max())
    orders = np.log2(np.array(errs[:-1]) / errs[1:])
    assert errs[-1] < 1e-7 and np.all(orders > 3.7), (errs, orders)


def test_fundamental_matrix_closed_form():
    """x' = -a x(t-1): X(t) = sum_k (-a)^k (t-k)^k / k! for t >= k (X(0) = 1, X = 0 before 0)."""
    ex = negative_feedback()
    X = solvers.fundamental_matrix(ex.model, 4, 1 / 8, {a: 0.9})
    tt = np.linspace(-1, 4, 1001)
    ref = sum(np.where(tt >= k, (-0.9) ** k * np.maximum(tt - k, 0) ** k / math.factorial(k), 0.0) for k in range(5))
    assert np.abs(X(tt)[:, 0, 0] - ref).max() < 1e-6
    assert X(np.array([0.0]))[0, 0, 0] == 1.0 and X(np.array([-1e-12]))[0, 0, 0] == 0.0


def test_fundamental_matrix_two_dimensional_identity_at_zero():
    ex = delayed_oscillator()
    X = solvers.fundamental_matrix(ex.model, 2, 1 / 8, ex.params)
    assert np.array_equal(X(np.array([0.0]))[0], np.eye(2))
    # column i is the solution with history (e_i, 0): compare with solve_rfde directly
    hist = History(value0=[0, 1], segment=[0, 0], theta=th)
    sol = solvers.solve_rfde(ex.model, hist, 2, 1 / 8, ex.params)
    assert np.abs(X(sol.t)[:, :, 1] - sol.x).max() < 1e-15


def test_compiled_once_for_all_steps_and_parameters():
    ex = negative_feedback()
    s1 = solvers.compile_rfde(ex.model)
    lib = s1.library.path
    solvers.solve_rfde(ex.model, ex.history, 2, 1 / 4, {a: 0.5})
    solvers.solve_rfde(ex.model, ex.history, 2, 1 / 64, {a: 2.0})
    assert solvers.compile_rfde(ex.model).library.path == lib
    assert derive.LinearRFDE is LinearRFDE and step_history().value0[0] == 1


# -- strings, pickling, per-call overhead ------------------------------
def test_strings_are_refused_not_evaluated(tmp_path):
    target = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(target)!r}).write_text('x')"
    for kwargs in (dict(A0=payload, delays=[(1, [[1]])]), dict(A0=[[0]], delays=[(payload, [[1]])]),
                   dict(A0=[[0]], delays=[(1, [[payload]])]), dict(A0=[[0]], delays=[(1, [[1]])], forcing=[payload])):
        with pytest.raises(TypeError, match="does not evaluate strings"):
            LinearRFDE(**kwargs)
    with pytest.raises(TypeError, match="does not evaluate strings"):
        History(value0=[payload], segment=[0], theta=th)
    with pytest.raises(TypeError, match="does not evaluate strings"):   # it ran the payload (sp.Matrix first)
        History.continuous([payload], th)
    ex = negative_feedback()
    with pytest.raises(TypeError, match="does not evaluate strings"):
        solvers.solve_rfde(ex.model, ex.history, 1, 0.25, {a: payload})
    with pytest.raises(TypeError, match="does not evaluate strings"):
        method_of_steps(ex.model, ex.history, 1, params={a: payload})
    assert not target.exists()
    sol = solvers.solve_rfde(ex.model, ex.history, 1, 0.25, {"a": 1.0})  # parameter *names* as keys stay allowed
    # numbers only: h=True and T=True ran as 1.0, a time "0.5" was read as 0.5
    for h, T in ((True, 1), (0.25, True)):
        with pytest.raises(derive.ModelError, match="must be a positive"):
            solvers.solve_rfde(ex.model, ex.history, T, h, {a: 1.0})
    with pytest.raises(TypeError, match="t must be numbers, got strings"):
        sol(["0.5"])


def test_errors_and_compiled_solvers_pickle():
    e = solvers.RFDEError("non-finite values at step 3")
    e2 = pickle.loads(pickle.dumps(e))
    assert type(e2) is solvers.RFDEError and str(e2) == str(e)
    ex = negative_feedback()
    s = solvers.compile_rfde(ex.model)
    s2 = pickle.loads(pickle.dumps(s))  # re-opened from the cache by content hash
    x1 = s.solve(ex.history, 3, 1 / 8, {a: 1.1}).x
    assert np.array_equal(s2.solve(ex.history, 3, 1 / 8, {a: 1.1}).x, x1)
    sol = pickle.loads(pickle.dumps(s.solve(ex.history, 3, 1 / 8, {a: 1.1})))
    assert np.array_equal(sol.x, x1) and np.allclose(sol(np.array([0.3, 2.7])), s2.solve(ex.history, 3, 1 / 8, {a: 1.1})(np.array([0.3, 2.7])))


def _sympy_frames(f):
    """Calls into sympy (by source file) while f() runs."""
    hits = []
    tag = os.sep + "sympy" + os.sep

    def prof(frame, event, arg):
        if event == "call" and tag in frame.f_code.co_filename:
            hits.append(frame.f_code.co_name)
    sys.setprofile(prof)
    try:
        f()
    finally:
        sys.setprofile(None)
    return hits


def test_repeated_solve_runs_no_sympy():
    """The binding, mesh and history term are prepared once; a repeated solve is the C loop."""
    ex = hayes(forced=True)
    solvers.solve_rfde(ex.model, ex.history, 2, 1 / 8, ex.params)
    assert _sympy_frames(lambda: solvers.solve_rfde(ex.model, ex.history, 2, 1 / 8, ex.params)) == []
    assert _sympy_frames(lambda: solvers.solve_rfde(ex.model, ex.history, 5, 1 / 8, ex.params)) == []  # other T


# -- incommensurate delays -----------------------------------------------------------
def test_incommensurate_delays_order_six_with_breaking_points():
    """x' = -x(t-1) - x(t-sqrt2)/2, history (1 at 0, e^theta/2 before): x jumps at 0, so x' jumps at 1 and sqrt2,
    x'' at 2, 1 + sqrt2, 2 sqrt2, ...; all are mesh points. Against the exact method of steps (sympy, with sqrt 2)."""
    m = LinearRFDE(A0=[[0]], delays=[(1, [[-1]]), (sp.sqrt(2), [[-sp.Rational(1, 2)]])], name="incommensurate_t")
    hist = History(value0=[1], segment=[sp.exp(th) / 2], theta=th)
    with pytest.raises(ModelError, match="solve_rfde_general"):
        solvers.solve_rfde(m, hist, 3, 1 / 16)
    exact = method_of_steps(m, hist, 3).numeric()
    errs = []
    for h in (1 / 24, 1 / 48):
        sol = solvers.solve_rfde_general(m, hist, 3, h)
        errs.append(np.abs(sol.x - exact(sol.t)).max())
    assert errs[1] < 1e-12 and np.log2(errs[0] / errs[1]) > 5.5, errs   # measured 5.2e-11, 4.5e-13: 6.8
    got = {round(p, 12): o for p, o in sol.breaks}
    for p, o in ((0, 0), (1, 1), (math.sqrt(2), 1), (2, 2), (1 + math.sqrt(2), 2), (2 * math.sqrt(2), 2)):
        assert got[round(p, 12)] == o and np.isclose(sol.t, p, atol=1e-13).any()
    tt = np.linspace(0, 3, 601)
    assert np.abs(sol(tt) - exact(tt)).max() < 1e-8 and np.allclose(sol(np.array([-0.5])), np.exp(-0.5) / 2)
    with pytest.raises(ValueError, match=r"outside \[-r, T\]"):   # before the history: it returned 0
        sol(np.array([-1.5]))
    with pytest.raises(ModelError, match="min r_j / 2"):
        solvers.solve_rfde_general(m, hist, 3, 0.9)
    with pytest.raises(ModelError, match="distributed delays are not supported"):
        solvers.solve_rfde_general(delayed_oscillator().model, delayed_oscillator().history, 1, 1 / 8,
                                   delayed_oscillator().params)


def test_incommensurate_delays_on_the_stability_boundary():
    """x' = -a x(t-1) - 0.3 x(t-sqrt2) at the a* where a root pair +- i w crosses (pseudospectral + Newton):
    cos(w t) is an exact solution for all t; nothing decays over T = 60."""
    m = LinearRFDE(A0=[[0]], delays=[(1, [[-a]]), (sp.sqrt(2), [[-sp.Rational(3, 10)]])], params=[a], name="incomm_bd")
    a_star = solvers.stability_boundary(m, a, (0.5, 1.5), method="pseudospectral")
    w = abs(solvers.characteristic_roots(m, {a: a_star}, count=1).roots[0].imag)
    hist = History.continuous([sp.cos(sp.Float(w, 17) * th)], th)
    sol = solvers.solve_rfde_general(m, hist, 60, 1 / 32, {a: a_star})
    assert np.abs(sol.x[:, 0] - np.cos(w * sol.t)).max() < 1e-8
    # the preparation is memoised: a repeated solve runs no sympy; solutions pickle
    pv = {a: a_star}  # (building a dict keyed by a Symbol calls sympy's __hash__)
    assert _sympy_frames(lambda: solvers.solve_rfde_general(m, hist, 60, 1 / 32, pv)) == []
    back = pickle.loads(pickle.dumps(sol))
    tt = np.array([-0.7, 0.3, 59.9])
    assert np.array_equal(back(tt), sol(tt))
