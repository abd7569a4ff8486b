"""sympy-numpy, CasADi VM and compiled C agree; the committed C examples are current; the
generated C runs standalone (no Python) and matches."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers

ROOT = Path(__file__).resolve().parents[1]


def _numpy_functions(eqs):
    """Residual and Jacobian lambdified from the fully explicit sympy equations."""
    ex = eqs.explicit()
    args = [*ex.unknowns.flat(), *ex.state.flat(), *ex.inputs.flat(), *ex.params, ex.h]
    z = sp.Matrix(ex.unknowns.flat())
    r = sp.lambdify(args, ex.residual, "numpy")
    J = sp.lambdify(args, ex.residual.jacobian(z), "numpy")
    upd = sp.lambdify(args, sp.Matrix(ex.update.flat()), "numpy")
    return r, J, upd


@pytest.mark.parametrize("make", [
    lambda: derive.euler_lagrange(derive.models.double_pendulum().model, "midpoint"),
    lambda: derive.euler_lagrange(derive.models.spherical_pendulum().model, "trapezoid"),
    lambda: derive.lagrange_dalembert(derive.models.knife_edge().model, "midpoint", "midpoint"),
    lambda: derive.euler_lagrange(derive.models.cart_pole().model, "gauss2"),
], ids=["double_pendulum", "spherical", "knife_edge", "cart_pole_gauss2"])
def test_residuals_agree_sympy_vm_c(make):
    eqs = make()
    r_np, J_np, _ = _numpy_functions(eqs)
    vm = solvers.compile(eqs, backend="vm")
    c = solvers.compile(eqs, backend="c")
    rng = np.random.default_rng(1)
    nz, nx, nu, npar = eqs.unknowns.size, eqs.state.size, eqs.inputs.size, len(eqs.params)
    for _ in range(5):
        z, x, u = rng.uniform(-1, 1, nz), rng.uniform(-1, 1, nx), rng.uniform(-1, 1, nu)
        p, h = rng.uniform(0.5, 2, npar), 0.05
        want = np.array(r_np(*z, *x, *u, *p, h), float).ravel()
        scale = max(1.0, np.abs(want).max())
        for sim in (vm, c):
            got = np.asarray(sim.residual(z, x, u, p, h)).ravel()
            assert np.abs(got - want).max() <= 1e-13 * scale
            Jw = np.array(J_np(*z, *x, *u, *p, h), float)
            Jg = np.asarray(sim.jacobian(z, x, u, p, h))
            assert np.abs(Jg - Jw).max() <= 1e-13 * max(1.0, np.abs(Jw).max())


def test_trajectories_agree_numpy_newton_vm_c():
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    r_np, J_np, upd = _numpy_functions(eqs)
    p = np.array([ex.params[s] for s in eqs.params])
    h, steps = 0.01, 300
    q0, v0 = np.array([1.0, -0.4]), np.array([0.2, 0.0])
    # Newton converged to 5e-14 (near the round-off floor of this residual) so that both backends' iterates agree to ~1e-13 after 300 steps
    # (at the default 1e-12 each is within tolerance but they differ by ~1e-12)
    c = solvers.compile(eqs, tol=5e-14, rtol=0)
    vm = solvers.compile(eqs, backend="vm", tol=5e-14, rtol=0)
    tc = c.run(q0=q0, v0=v0, h=h, steps=steps, params=ex.params)
    tv = vm.run(q0=q0, v0=v0, h=h, steps=steps, params=ex.params)
    # plain numpy Newton on the lambdified sympy equations, iterated to machine precision
    x = tc["q"][0].tolist() + tc["p"][0].tolist()
    X = [x]
    z = np.array(x[:2])
    for _ in range(steps):
        for _ in range(30):
            dz = np.linalg.solve(np.array(J_np(*z, *x, *p, h), float), np.array(r_np(*z, *x, *p, h), float).ravel())
            z = z - dz
            if np.abs(dz).max() < 1e-15:
                break
        x = np.array(upd(*z, *x, *p, h), float).ravel().tolist()
        X.append(x)
    X = np.array(X)
    # whole trajectories: round-off differences grow along this chaotic motion, ~3e-13 at 300 steps
    assert np.abs(tv["q"] - tc["q"]).max() <= 1e-12
    assert np.abs(X[:, :2] - tc["q"]).max() <= 1e-12
    assert np.abs(X[:, 2:] - tc["p"]).max() <= 1e-12 * np.abs(tc["p"]).max()
    # single steps from the same state agree to round-off
    xc = np.hstack([tc["q"], tc["p"]])
    for k in range(0, steps, 37):
        x_next, _ = vm.step_map(xc[k], None, ex.params, h)
        assert np.abs(x_next - xc[k + 1]).max() <= 1e-13


def test_committed_c_examples_are_current(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    import regenerate_examples

    for name, make in regenerate_examples.EXAMPLES.items():
        fresh = solvers.export_c(make(), tmp_path / name)
        committed = ROOT / "generated" / "examples" / name
        for f in sorted(fresh.iterdir()):
            assert (committed / f.name).read_text() == f.read_text(), \
                f"generated/examples/{name}/{f.name} is stale: run python scripts/regenerate_examples.py"


MAIN_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include "double_pendulum.h"
long long double_pendulum_run(long long n, const double* x0, const double* zg0, const double* U,
                              const double* P, double h, double tol, long long max_iter,
                              double* X, double* Z, double* R, double* INV, long long* NIT, double* TOL);
int main(void) {
  const long long n = 1000;
  double d[4] = {1.0, 0.5, 0.0, 0.0};            /* q0, v0 */
  double P[5] = {1.0, 1.0, 1.0, 1.0, 9.81};      /* m1 m2 l1 l2 g */
  double h = 0.01, x0[4], zg0[2], cons[1];
  const casadi_real* arg[3] = {d, P, &h};
  casadi_real* res[3] = {x0, zg0, cons};
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  double_pendulum_init_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw + 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w + 1));
  const casadi_real** a = malloc(sizeof(casadi_real*) * sz_arg);
  casadi_real** r = malloc(sizeof(casadi_real*) * sz_res);
  for (int i = 0; i < 3; ++i) { a[i] = arg[i]; r[i] = res[i]; }
  if (double_pendulum_init(a, r, iw, w, 0)) return 2;
  double* X = malloc(sizeof(double) * (n + 1) * 4);
  double* Z = malloc(sizeof(double) * n * 2);
  double* R = malloc(sizeof(double) * n);
  double* INV = malloc(sizeof(double) * n * 1);
  long long* NIT = malloc(sizeof(long long) * n);
  double* TOL = malloc(sizeof(double) * n);
  long long fail = double_pendulum_run(n, x0, zg0, NULL, P, h, 1e-12, 50, X, Z, R, INV, NIT, TOL);
  if (fail != -1) { fprintf(stderr, "failed at step %lld\n", fail); return 1; }
  for (long long k = 0; k <= n; ++k) printf("%.17g %.17g %.17g %.17g\n", X[4*k], X[4*k+1], X[4*k+2], X[4*k+3]);
  return 0;
}
"""


def test_standalone_c_program_matches_python(tmp_path):
    folder = ROOT / "generated" / "examples" / "double_pendulum"
    (tmp_path / "main.c").write_text(MAIN_C)
    cc = solvers.find_compiler()
    assert cc, "a C compiler is required for this test"
    exe = tmp_path / "dp"
    subprocess.run([cc, "-O2", "-I", str(folder), "-o", str(exe), str(tmp_path / "main.c"),
                    str(folder / "double_pendulum.c"), str(folder / "double_pendulum_run.c"), "-lm"],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    Xc = np.loadtxt(out.splitlines())
    ex = derive.models.double_pendulum()
    tr = solvers.compile(derive.euler_lagrange(ex.model, "midpoint")).run(
        q0=[1.0, 0.5], v0=[0.0, 0.0], h=0.01, steps=1000, params=ex.params)
    assert Xc.shape == (1001, 4)
    assert np.abs(Xc[:, :2] - tr["q"]).max() <= 1e-12
    assert np.abs(Xc[:, 2:] - tr["p"]).max() <= 1e-12


def test_run_function_and_batch_match_compiled_runs():
    """The whole N-step run as one CasADi Function (mapaccum) and batch runs give the C result."""
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    # near the residual's round-off floor, so that VM (fast_newton) and C (chord Newton) iterates agree
    c = solvers.compile(eqs, tol=5e-14, rtol=0)
    q0s = np.array([[1.0, 0.5], [0.2, -0.3], [-0.7, 0.1]])
    v0s = np.zeros_like(q0s)
    batch = c.run_batch(q0=q0s, v0=v0s, h=0.01, steps=200, params=ex.params)
    assert len(batch) == 3
    run200 = c.functions.run_function(200)
    p = c.param_vector(ex.params)
    for q0, tr in zip(q0s, batch):
        single = c.run(q0=q0, v0=[0, 0], h=0.01, steps=200, params=ex.params)
        assert np.array_equal(single["q"], tr["q"])
        x0, zg0, _ = c.init(np.concatenate([q0, [0, 0]]), p, 0.01)
        X = np.asarray(run200(x0, zg0, np.zeros((0, 200)), p, 0.01)[0])
        assert np.abs(X.T[:, :2] - tr["q"][1:]).max() <= 1e-12
    assert np.abs(batch[0]["q"][-1] - batch[1]["q"][-1]).max() > 1e-2


def test_unreachable_tolerance_is_accepted_at_round_off_and_reported():
    """With the absolute test (rtol=0) and tol below round-off, the C driver accepts a stagnated
    Newton iterate below the residual's round-off level and reports the level it accepted; the VM
    backend (fast_newton) refuses."""
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.0], h=0.01, steps=500, params=ex.params)
    with pytest.warns(RuntimeWarning, match="below the round-off level of the residual"):
        tr = solvers.compile(eqs, tol=1e-17, rtol=0).run(**kw)
    tol_used = tr.extra["tolerance"]
    assert (tol_used > 1e-17).any() and tol_used.max() < 1e-12
    assert np.all(tr.residual <= tol_used)
    ref = solvers.compile(eqs, tol=5e-14, rtol=0).run(**kw)   # ~5e-14 per step accumulates over 500 steps
    assert np.abs(tr["q"] - ref["q"]).max() < 2e-12
    with pytest.raises(solvers.SolverError, match="above tol = 1.0e-17"):
        solvers.compile(eqs, tol=1e-17, rtol=0, backend="vm").run(**kw)


def test_restart_from_a_state_continues_the_trajectory():
    ex = derive.models.double_pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"))
    full = sim.run(q0=[1.0, 0.5], v0=[0.0, 0.0], h=0.01, steps=400, params=ex.params)
    k = 150
    rest = sim.run(state0={"q": full["q"][k], "p": full["p"][k]}, h=0.01, steps=400 - k, params=ex.params)
    assert np.abs(rest["q"] - full["q"][k:]).max() < 1e-11
    with pytest.raises(ValueError, match=r"state0 must give exactly the state blocks \['q', 'p'\]"):
        sim.run(state0={"q": [0, 0]}, h=0.01, steps=10, params=ex.params)


def test_identically_zero_legendre_entries_keep_their_rows_in_c():
    """A degenerate L whose dL/dv_i is identically zero for some i in the middle of q (three LC
    loops: the capacitor branches' currents do not enter L): the compiled backend starts from the
    same p_0 and steps the same states as the VM. Generated C writes only the nonzeros of an
    output; with structural zeros in p_0 they were packed to the front (p_0[2] held l3 v0[4])."""
    from tests.test_derive_dirac_energy import lc_ladder_three_loops
    ex = lc_ladder_three_loops()
    q0 = np.array([0.0, 1.0, 0.0, -0.5, 0.0, 0.3, 0.0, 0.0])
    v0 = np.array([0.2, 0.2, 0.0, 0.0, -0.1, -0.1, 0.2, 0.1])
    eqs = derive.lagrange_dirac(ex.model, "midpoint", "+")
    run = dict(q0=q0, v0=v0, h=0.01, steps=20, params=ex.params)
    c, vm = (solvers.compile(eqs, backend=b).run(**run) for b in ("c", "vm"))
    l1, l2, l3 = (ex.params[s] for s in ex.model.params[:3])
    np.testing.assert_array_equal(c["p"][0], [l1 * v0[0], 0, l2 * v0[2], 0, l3 * v0[4], 0, 0, 0])
    np.testing.assert_allclose(c["q"], vm["q"], rtol=0, atol=1e-13)
    np.testing.assert_allclose(c["p"], vm["p"], rtol=0, atol=1e-13)
