"""Unusual but legal model inputs: refused up front with a message that names the fix, or
accepted and judged correctly (never a wrong model, a raw numpy/sympy error or a CasADi crash)."""
import dataclasses
import warnings

import pytest
import sympy as sp

from dmech import derive
from dmech.derive import ModelError


def _model(L, params=(), q=None, v=None, **kw):
    if q is None:
        q, v = derive.coordinates("x")
    return derive.Model(q, v, lagrangian=L, params=list(params), name=kw.pop("name", "m"), **kw)


# -- coordinates with sign or integer assumptions (sympy simplifies L with them) --------------
def test_coordinates_velocities_and_inputs_must_be_plain_real():
    x = sp.Symbol("x", positive=True)        # sqrt(x**2) is x already: L = v**2/2 - k*x
    xd = sp.Symbol("x_dot", real=True)
    k = sp.Symbol("k", positive=True)        # a parameter may keep its assumptions
    with pytest.raises(ModelError, match=r"coordinates must be declared real.*x \(positive=True\).*real=True"):
        derive.Model((x,), (xd,), lagrangian=xd**2 / 2 - k * sp.sqrt(x**2), params=[k])
    (y,), _ = derive.coordinates("y")
    for v in (sp.Symbol("y_dot", nonnegative=True), sp.Symbol("y_dot", integer=True)):
        with pytest.raises(ModelError, match="velocities must be declared real"):
            derive.Model((y,), (v,), lagrangian=v**2 / 2 - k * y**2, params=[k])
    (y,), (w,) = derive.coordinates("y")
    u = sp.Symbol("u", negative=True)
    with pytest.raises(ModelError, match=r"inputs must be declared real.*derive\.inputs\('u'\)"):
        derive.Model((y,), (w,), lagrangian=w**2 / 2, forces=[u], inputs=[u])
    with pytest.raises(ModelError, match="coordinates must be declared real"):
        derive.coordinates("r", positive=True)
    m = derive.Model((y,), (w,), lagrangian=k * w**2 / 2 - k * sp.sqrt(y**2), params=[k])   # real: kept
    assert m.lagrangian.has(sp.Abs)


# -- the velocity-Hessian degeneracy test ---------------------------------------------------
def test_degeneracy_is_judged_against_the_hessian_not_the_size_of_L():
    q, v = derive.coordinates("x")
    q2, v2 = derive.coordinates("a b")
    k = sp.Symbol("k", positive=True)
    regular = [
        (v[0]**2 / 2 - q[0]**2 / 2 + 10**7, ()),                    # a constant changes no dynamics
        (v[0]**2 / 2 + 1e7 * sp.cos(q[0]), ()),
        (1e-7 * k * v[0]**2 / 2 - q[0]**2 / 2, (k,)),               # a small mass
        (v[0]**2 / 2 - k * sp.exp(30 * q[0]), (k,)),
        (sp.exp(30 * q[0]) * v[0]**2 / 2, ()),
        (-sp.sqrt(1 - v[0]**2), ()),                                # not quadratic in v
    ]
    for L, params in regular:
        assert not _model(L, params).degenerate, L
    ratio = v2[0]**2 / 2 + sp.Float(1e-7) * v2[1]**2 / 2            # mass ratio 1e-7
    assert not _model(ratio, q=q2, v=v2).degenerate
    degenerate = [
        q2[1] * v2[0] - q2[0]**2 / 2 - q2[1]**2 / 2 + 10**7,        # linear in v
        v2[0]**2 / 2 - q2[1]**2 / 2 + 1e7 * sp.cos(q2[0]),          # b has no kinetic term
        sp.cos(v2[0] - 2 * v2[1]) + sp.exp(30 * q2[0]),             # rank 1, not quadratic
        sp.sqrt(v2[0]**2 + v2[1]**2),                               # homogeneous of degree 1
        (v2[0] + 1)**2 - v2[0]**2 - 2 * v2[0] + q2[0] * q2[1],      # zero Hessian, unexpanded
    ]
    for L in degenerate:
        with pytest.raises(ModelError, match="singular"):
            _model(L, q=q2, v=v2)
        assert _model(L, q=q2, v=v2, allow_degenerate=True).degenerate, L


def test_hessian_test_samples_inside_the_domain_of_L_without_warnings():
    q, v = derive.coordinates("x")
    k = sp.Symbol("k", positive=True)
    n = sp.Symbol("n", integer=True)
    cases = [
        (v[0]**2 / 2 - k * sp.sqrt(q[0] - 2), (k,)),       # not real at the old samples 0.3..1.7
        (v[0]**2 / 2 - k * sp.log(q[0] - 5), (k,)),
        (sp.sqrt(k - 2) * v[0]**2 / 2 - q[0]**2, (k,)),
        (sp.sqrt(q[0] - 2) * v[0]**2 / 2, ()),
        (sp.log(q[0] - 5) * v[0]**2 / 2, ()),
        (v[0]**2 / 2 - sp.cos(n * sp.pi) * q[0]**2 / 2, (n,)),   # (-1)**n: needs an integer n
        (sp.cos(n * sp.pi) * v[0]**2 / 2 + q[0], (n,)),
        (v[0]**2 / 2 - k * sp.exp(1000 * q[0]), (k,)),     # overflows at the old samples
        (sp.exp(1000 * q[0]) * v[0]**2 / 2, ()),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for L, params in cases:
            assert not _model(L, params).degenerate, L
        # nowhere finite: cannot be decided, so accepted (stepping it would report the failure)
        assert not _model(sp.sqrt(-q[0]**2 - 1) * v[0]**2, ()).degenerate


# -- model names: CasADi's rule, checked where the model is built ----------------------------
BAD_NAMES = ["pend_", "a__b", "_pend", "Ωmega", "pendel_ü", "null", "jac", "hess", "pend" * 60, "1pend", "a-b"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_names_casadi_refuses_are_refused_by_every_model(name):
    ex = derive.models.pendulum()
    rule = r"must start with an ASCII letter.*single underscores.*not end with an underscore.*'null'.*64"
    with pytest.raises(ModelError, match=rule):
        dataclasses.replace(ex.model, name=name)
    others = [derive.models.free_rigid_body().model, derive.models.duffing_well().model,
              derive.models.negative_feedback().model, derive.models.hutchinson().model]
    for model in others:   # ReducedModel, PlanarHamiltonian, LinearRFDE, NonlinearRFDE
        with pytest.raises(ModelError, match="must start with an ASCII letter"):
            dataclasses.replace(model, name=name)
    # a group map's name names its generated functions too (it had isidentifier() only)
    from dmech.derive._groups import SO2

    w = sp.Symbol("w")
    rotation = sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]])
    with pytest.raises(ModelError, match="must start with an ASCII letter"):
        derive.group_map(SO2(), rotation, [w], name=name)


def test_name_rule_agrees_with_casadi():
    import casadi as ca

    from dmech.derive._errors import MAX_NAME_LENGTH, RESERVED_NAMES, name_problem

    names = [*BAD_NAMES, "pend", "p", "P1", "a_b_c", "x2_y3", "double_pendulum", "Jac", "NULL", "jac_x",
             "x" * MAX_NAME_LENGTH, "x" * (MAX_NAME_LENGTH + 1), "", "a b", "a.b", "é"]
    for name in names:
        # CasADi allows a trailing underscore, but dmech appends "_<suffix>", which makes "__"
        expected = ca.Function.check_name(name) and not name.endswith("_") and len(name) <= MAX_NAME_LENGTH
        assert (name_problem(name) is None) == expected, name
    assert not any(ca.Function.check_name(w) for w in RESERVED_NAMES)
    assert "is of type int" in name_problem(3)


# -- expressions that cannot be evaluated ----------------------------------------------------
def test_undefined_functions_and_non_finite_constants_are_named():
    q, v = derive.coordinates("x")
    k = sp.Symbol("k", positive=True)
    f = sp.Function("f")
    with pytest.raises(ModelError, match=r"the Lagrangian uses the undefined function f .*explicit expression"):
        _model(v[0]**2 / 2 - k * f(q[0]), (k,))
    with pytest.raises(ModelError, match="the Lagrangian contains the non-finite constant zoo"):
        _model(v[0]**2 / 2 - sp.zoo * k * q[0]**2, (k,))
    with pytest.raises(ModelError, match="the Lagrangian contains the non-finite constant nan") as e:
        _model(v[0]**2 / 2 - sp.nan * k * q[0]**2, (k,))
    assert "does not depend on the velocities" not in str(e.value)
    with pytest.raises(ModelError, match="non-finite constant oo"):
        _model(v[0]**2 / 2 + sp.oo * q[0], ())
    with pytest.raises(ModelError, match=r"forces\[0\] contains the non-finite constant -oo"):
        _model(v[0]**2 / 2, (), forces=[-sp.oo * v[0]])
    q2, v2 = derive.coordinates("x y")
    with pytest.raises(ModelError, match=r"holonomic\[0\] uses the undefined function g"):
        _model((v2[0]**2 + v2[1]**2) / 2, (), q=q2, v=v2, holonomic=[sp.Function("g")(q2[0]) - q2[1]])
    with pytest.raises(ModelError, match=r"nonholonomic\[0\] contains the non-finite constant nan"):
        _model((v2[0]**2 + v2[1]**2) / 2, (), q=q2, v=v2, nonholonomic=[sp.nan * v2[0]])


# -- constraints that constrain nothing ------------------------------------------------------
def test_constraints_free_of_q_or_v_are_refused_with_the_reason():
    q, v = derive.coordinates("x y")
    m, g, l = sp.symbols("m g l", positive=True)
    L = m * (v[0]**2 + v[1]**2) / 2 - m * g * q[1]
    with pytest.raises(ModelError, match=r"holonomic\[0\] = l - 2 does not depend on the coordinates q"):
        _model(L, (m, g, l), q=q, v=v, holonomic=[l - 2])
    with pytest.raises(ModelError, match=r"holonomic\[0\] = 0 does not depend on .*identically zero"):
        _model(L, (m, g, l), q=q, v=v, holonomic=[sp.S.Zero])
    with pytest.raises(ModelError, match=r"nonholonomic\[0\] is identically zero") as e:
        _model(L, (m, g), q=q, v=v, nonholonomic=[0 * v[0]])
    assert "not linear and homogeneous" not in str(e.value)
    with pytest.raises(ModelError, match=r"nonholonomic\[0\] = x - 1 does not depend on the velocities.*holonomic="):
        _model(L, (m, g), q=q, v=v, nonholonomic=[q[0] - 1])


def test_time_and_reduced_model_variables_must_be_plain_real():
    """As for coordinates: the time symbol, a reduced model's algebra velocities xi, inputs,
    advected quantities and shape variables range over R; a sign assumption let sympy simplify
    with it (a time declared positive while a run may start at t0 < 0)."""
    ex = derive.models.free_rigid_body()
    m = ex.model
    xi = tuple(sp.Symbol(str(s), positive=True) for s in m.xi)
    with pytest.raises(ModelError, match=r"algebra velocities xi must be declared real.*omega1 \(positive=True\)"):
        dataclasses.replace(m, xi=xi, lagrangian=m.lagrangian.xreplace(dict(zip(m.xi, xi))))
    top = derive.models.heavy_top().model
    adv = top.advected[0]
    pos = tuple(sp.Symbol(str(s), positive=True) for s in adv.symbols)
    swap = dict(zip(adv.symbols, pos))
    with pytest.raises(ModelError, match="advected quantities must be declared real"):
        dataclasses.replace(top, lagrangian=top.lagrangian.xreplace(swap),
                            advected=(dataclasses.replace(adv, symbols=pos),))
    drv = derive.models.driven_pendulum().model
    t = sp.Symbol("t", positive=True)
    with pytest.raises(ModelError, match=r"the time must be declared real.*t \(positive=True\)"):
        derive.Model(drv.q, drv.v, lagrangian=drv.lagrangian, params=drv.params,
                     forces=[f.xreplace({drv.time: t}) for f in drv.forces], time=t, name="driven_t")
