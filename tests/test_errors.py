"""Bad input gives a clear error that names the problem (messages are tested)."""
import warnings

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import ModelError


def test_model_reports_every_problem_at_once():
    q, v = derive.coordinates("x y")
    k = sp.Symbol("k")
    with pytest.raises(ModelError) as e:
        derive.Model(q, v[:1], lagrangian=v[0] ** 2 / 2 - k * q[0] ** 2, nonholonomic=[v[0] ** 2 - v[1]])
    msg = str(e.value)
    assert "4 problems found" in msg
    assert "q has 2 symbols but v has 1" in msg
    assert "undeclared symbols ['k']" in msg and "params=" in msg
    assert "not linear and homogeneous in the velocities" in msg


def test_lagrangian_without_velocities():
    q, v = derive.coordinates("x")
    with pytest.raises(ModelError, match="does not depend on the velocities"):
        derive.Model(q, v, lagrangian=q[0] ** 2)


def test_degenerate_lagrangian_points_to_lagrange_dirac():
    q, v = derive.coordinates("x y")
    L = q[1] * v[0] - q[0] ** 2 / 2 - q[1] ** 2 / 2   # linear in velocities
    with pytest.raises(ModelError, match=r"singular.*lagrange_dirac.*allow_degenerate=True"):
        derive.Model(q, v, lagrangian=L)
    m = derive.Model(q, v, lagrangian=L, allow_degenerate=True)
    assert m.degenerate
    with pytest.raises(ModelError, match="degenerate"):
        derive.euler_lagrange(m)


def test_holonomic_constraint_must_not_use_velocities_and_forces_sizes():
    q, v = derive.coordinates("x y")
    (u,) = derive.inputs("u")
    with pytest.raises(ModelError) as e:
        derive.Model(q, v, lagrangian=(v[0] ** 2 + v[1] ** 2) / 2, holonomic=[q[0] + v[1]], forces=[u], inputs=[u])
    assert "holonomic[0] depends on velocities" in str(e.value)
    assert "forces has 1 entries but there are 2 coordinates" in str(e.value)


def test_nonholonomic_model_needs_lagrange_dalembert():
    ex = derive.models.knife_edge()
    with pytest.raises(ModelError, match="lagrange_dalembert"):
        derive.euler_lagrange(ex.model)
    with pytest.raises(ValueError, match="discrete_constraint must be one of"):
        derive.lagrange_dalembert(ex.model, discrete_constraint="mid")
    # with a Galerkin rule a misspelt choice was reported as "a constraint set at the end points"
    with pytest.raises(ValueError, match="discrete_constraint must be one of"):
        derive.lagrange_dalembert(ex.model, "gauss2", discrete_constraint="mid")
    with pytest.raises(ModelError, match="constraint_set must be one of"):
        derive.lagrange_dirac(ex.model, "gauss2", constraint_set="mid")


def test_unknown_rule():
    with pytest.raises(ValueError, match="unknown rule 'simpson'"):
        derive.get_rule("simpson")
    with pytest.raises(ValueError, match="s must be 1, 2 or 3"):
        derive.get_rule("gauss4")


@pytest.fixture(scope="module")
def pendulum_vm():
    ex = derive.models.pendulum()
    return ex, solvers.compile(derive.euler_lagrange(ex.model), backend="vm")


def test_run_argument_errors(pendulum_vm):
    ex, sim = pendulum_vm
    ok = dict(q0=[0.1], v0=[0.0], h=0.01, steps=10, params=ex.params)
    with pytest.raises(ValueError, match=r"missing values for parameters \['g'\]"):
        sim.run(**(ok | {"params": {k: v for k, v in ex.params.items() if str(k) != "g"}}))
    with pytest.raises(ValueError, match=r"unknown parameters \['mass'\]"):
        sim.run(**(ok | {"params": ex.params | {"mass": 1.0}}))
    with pytest.raises(ValueError, match="non-finite values for"):
        sim.run(**(ok | {"params": {k: (np.nan if str(k) == "l" else v) for k, v in ex.params.items()}}))
    with pytest.raises(ValueError, match="q0 has 2 entries, expected 1"):
        sim.run(**(ok | {"q0": [0.1, 0.2]}))
    with pytest.raises(ValueError, match=r"missing \['v0'\]"):
        sim.run(q0=[0.1], h=0.01, steps=10, params=ex.params)
    with pytest.raises(ValueError, match="h must be a positive finite number"):
        sim.run(**(ok | {"h": -0.1}))
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        sim.run(**(ok | {"steps": 0}))
    with pytest.raises(ValueError, match="not finite"):
        sim.run(**(ok | {"q0": [np.inf]}))


def test_inputs_required_when_model_has_them():
    ex = derive.models.cart_pole()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend="vm")
    with pytest.raises(ValueError, match=r"have 1 inputs \[u\]; pass u="):
        sim.run(q0=[0, 0], v0=[0, 0], h=0.01, steps=10, params=ex.params)
    with pytest.raises(ValueError, match=r"u has shape \(3, 1\)"):
        sim.run(q0=[0, 0], v0=[0, 0], h=0.01, steps=10, params=ex.params, u=np.zeros((3, 1)))


@pytest.mark.parametrize("backend", ["vm", "c"])
def test_newton_failure_names_the_step(backend):
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend=backend, tol=1e-14, max_iter=1)
    with pytest.raises(solvers.SolverError, match=r"Newton failed at step 0 .*above tol = 1.0e-14 after 1 iter.*smaller h") as e:
        sim.run(q0=[1.0, 0.5], v0=[0, 0], h=0.05, steps=100, params=ex.params)
    assert e.value.step == 0 and e.value.trajectory.steps == 1


@pytest.mark.parametrize("backend", ["vm", "c"])
def test_singular_newton_system_is_a_clear_error(backend):
    """The spherical pendulum at the origin has Dphi = 0: the Newton matrix is singular."""
    ex = derive.models.spherical_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model), backend=backend)
    with pytest.raises(solvers.SolverError, match=r"step 0 .*(not finite: the Newton system is singular|Newton matrix .* is singular)"):
        sim.run(q0=[0, 0, 0], v0=[0, 0, 0], h=0.01, steps=10, params=ex.params, check_initial=False)


def test_no_compiler(monkeypatch):
    import dmech.solvers.native._codegen as cg
    import dmech.solvers._simulate as simmod

    monkeypatch.setattr(cg, "find_compiler", lambda: None)
    monkeypatch.setattr(simmod, "find_compiler", lambda: None)
    eqs = derive.euler_lagrange(derive.models.pendulum().model)
    with pytest.raises(solvers.CompileError, match="no C compiler found.*backend='vm'"):
        solvers.compile(eqs, backend="c")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        sim = solvers.compile(eqs, backend="auto")
    assert sim.backend == "vm" and any("falling back" in str(x.message) for x in w)


def test_untranslatable_function():
    q, v = derive.coordinates("x")
    m = derive.Model(q, v, lagrangian=v[0] ** 2 / 2 - sp.gamma(1 + q[0] ** 2))
    with pytest.raises(solvers.TranslationError, match="cannot compile gamma"):
        solvers.compile(derive.euler_lagrange(m), backend="vm")


def test_compile_rejects_non_equations():
    with pytest.raises(TypeError, match="takes DiscreteEquations"):
        solvers.compile(derive.models.pendulum().model)


@pytest.mark.parametrize("steps", [50, 5000])    # the packed short run and the chunked loop
@pytest.mark.parametrize("backend", ["c", "vm"])
def test_failed_step_invariants_are_marked_not_computed(backend, steps):
    """L = x^2 xdot^2 / 2 - x^2 / 2 from x = 1 moving towards the singular Legendre map at x = 0:
    Newton fails at step 4. The failed step's invariants were 0 (or uninitialised memory) in C and
    the energy of an unconverged iterate in the VM; both are NaN now, the steps before it are
    unchanged and finite."""
    q, v = derive.coordinates("x")
    model = derive.Model(q, v, lagrangian=q[0]**2 * v[0]**2 / 2 - q[0]**2 / 2, name="sing_mid")
    sim = solvers.compile(derive.euler_lagrange(model, "midpoint"), backend=backend)
    with pytest.raises(solvers.SolverError) as info:
        sim.run(q0=[1.0], v0=[-1.0], h=0.1, steps=steps)
    tr = info.value.trajectory
    E = np.ravel(tr.invariants["energy"])
    assert info.value.step == 4 and np.isnan(E[-1]) and np.isfinite(E[:-1]).all()
    assert tr.residual[-1] > 1e-12 and np.isfinite(tr["q"]).all()


@pytest.mark.parametrize("backend", ["c", "vm"])
def test_overflowing_invariants_fail_the_step_in_both_backends(backend):
    """v0 = 1e200: the energy p v / 2 overflows. The C driver reported a failed step (code 5), the
    VM ran on with energy NaN; both raise now, at step 0."""
    ex = derive.models.pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend=backend)
    with pytest.raises(solvers.SolverError, match=r"step 0 .*not finite") as info:
        sim.run(q0=[1.0], v0=[1e200], h=0.01, steps=5, params=ex.params)
    assert info.value.step == 0
