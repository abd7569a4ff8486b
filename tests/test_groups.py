"""Matrix Lie groups, representations and group difference maps (derive._groups, derive._group_maps)."""
import random

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from dmech import derive
from dmech import solvers
from dmech.derive import ModelError
from dmech.derive import models as M
from dmech.derive._groups import hat3

GROUPS = {"SO2": derive.SO2, "SO3": derive.SO3, "SE2": derive.SE2, "SE3": derive.SE3,
          "R2": lambda: derive.Rn(2), "SO3xR3": lambda: derive.product(derive.SO3(), derive.Rn(3))}


def _rand_rational(rng, n):
    return [sp.Rational(rng.randint(-9, 9), rng.randint(1, 7)) for _ in range(n)]


@pytest.mark.parametrize("name", GROUPS)
def test_algebra_structure(name):
    """hat/vee invert each other, ad is the bracket, Jacobi holds, Ad_g is an algebra automorphism."""
    G = GROUPS[name]()
    rng = random.Random(1)
    x, y, z = (_rand_rational(rng, G.dim) for _ in range(3))
    assert list(G.vee(G.hat(x))) == x
    X, Y = G.hat(x), G.hat(y)
    assert G.ad(x) * sp.Matrix(y) == G.vee(X * Y - Y * X)
    jac = G.bracket(x, G.bracket(y, z)) + G.bracket(y, G.bracket(z, x)) + G.bracket(z, G.bracket(x, y))
    assert jac == sp.zeros(G.dim, 1)
    g = G.random_element(rng)
    assert all(e == 0 for e in [*G.defect(g), *G.fixed_violation(g)])
    assert G.inverse(g) * g == G.identity
    Ad = G.Ad(g)
    assert Ad * G.bracket(x, y) == G.bracket(Ad * sp.Matrix(x), Ad * sp.Matrix(y))


def test_bad_bases_are_rejected():
    with pytest.raises(ModelError, match="not form a Lie algebra"):
        derive.MatrixGroup("bad", (sp.Matrix([[0, 1], [0, 0]]), sp.Matrix([[0, 0], [1, 0]])))
    with pytest.raises(ModelError, match="linearly dependent"):
        derive.MatrixGroup("dep", (sp.Matrix([[0, 1], [0, 0]]), sp.Matrix([[0, 2], [0, 0]])))
    with pytest.raises(ModelError, match="square"):
        derive.MatrixGroup("shape", (sp.Matrix([[0, 1], [0, 0]]), sp.Matrix([[0, 1, 0]])))


def test_diamond_and_cotangent_lift_follow_the_definitions():
    """SO(3) on R^3: kappa <> a = kappa x a; SE(3) standard: <kappa <> a, zeta> = -<kappa, zeta . a>;
    <L*_g p, w> = <p, g . w>."""
    G = derive.SO3()
    k, a = sp.symbols("k1:4"), sp.symbols("a1:4")
    assert G.standard().diamond(k, a) == hat3(k) * sp.Matrix(a)
    H = derive.SE3()
    rep = H.standard()
    kap, x, zeta = sp.symbols("k1:5"), sp.symbols("x1:5"), sp.symbols("z1:7")
    lhs = (rep.diamond(kap, x).T * sp.Matrix(zeta))[0]
    rhs = -(sp.Matrix(kap).T * H.hat(zeta) * sp.Matrix(x))[0]
    assert sp.expand(lhs - rhs) == 0
    g = H.random_element(random.Random(3))
    p, w = sp.symbols("p1:5"), sp.symbols("w1:5")
    assert sp.expand((rep.cotangent_lift(g, p).T * sp.Matrix(w))[0] - (sp.Matrix(p).T * g * sp.Matrix(w))[0]) == 0


def test_user_representation_by_matrices():
    """A user representation: SO(3) acting on 3x3 matrices S by R S R^T (as R^9); the algebra matrices
    are derived and checked; bad ones are rejected with the reason."""
    G = derive.SO3()

    def conj(g):
        rows = []
        for i in range(3):
            for j in range(3):
                rows.append([g[i, k] * g[j, l] for k in range(3) for l in range(3)])
        return sp.Matrix(rows)

    rep = derive.representation(G, conj, name="conjugation")
    S = sp.Matrix(3, 3, sp.symbols("s1:10"))
    zeta = sp.symbols("z1:4")
    expected = hat3(zeta) * S - S * hat3(zeta)              # d/dt R S R^T = [zeta^, S]
    assert (rep.act(zeta, list(S)) - sp.Matrix(list(expected))).applyfunc(sp.expand) == sp.zeros(9, 1)
    with pytest.raises(ModelError, match="not a representation"):
        derive.representation(G, lambda g: g.T)                  # an anti-homomorphism
    with pytest.raises(ModelError, match="is not the identity"):
        derive.representation(G, lambda g: 2 * g)
    with pytest.raises(ModelError, match="differs from"):
        derive.representation(G, lambda g: g, algebra=[-E for E in G.basis])


def test_cayley_so3_dtau_inv_closed_form_and_generic_derivation():
    """Derived dtau^{-1} of the SO(3) Cayley map = I - xi^/2 + xi xi^T/4; the generic derivation
    (differentiate tau, invert) of the same map given as a user tau agrees exactly at rational points."""
    G = derive.SO3()
    tau = derive.cayley(G)
    x = sp.Matrix(tau.xi)
    closed = sp.eye(3) - hat3(x) / 2 + x * x.T / 4
    assert (tau.dtau_inv(x) - closed).applyfunc(sp.simplify) == sp.zeros(3, 3)
    user = derive.group_map(G, lambda v: (sp.eye(3) - hat3(v) / 2).inv() * (sp.eye(3) + hat3(v) / 2), name="mycay")
    rng = random.Random(5)
    for _ in range(3):   # user maps are differentiated, not simplified: exact at rational points
        pt = _rand_rational(rng, 3)
        at = closed.xreplace(dict(zip(x, pt)))
        assert user.dtau_inv(pt) - at == sp.zeros(3, 3)
        assert user.dtau(pt) * at == sp.eye(3)


def test_cayley_se3_matches_kobilarov_marsden():
    """SE(3) Cayley, xi = (omega, v): dcay^{-1} = [[I - w^/2 + w w^T/4, 0], [-(I - w^/2) v^/2, I - w^/2]]
    (Kobilarov & Marsden, IEEE T-RO 2011, §IV); also equal to the generic derivation at rational points."""
    G = derive.SE3()
    tau = derive.cayley(G)
    x = sp.Matrix(tau.xi)
    w, v = x[:3, :], x[3:, :]
    A = sp.eye(3) - hat3(w) / 2
    km = sp.Matrix(sp.BlockMatrix([[A + w * w.T / 4, sp.zeros(3, 3)], [-A * hat3(v) / 2, A]]).as_explicit())
    assert (tau.dtau_inv(x) - km).applyfunc(sp.expand) == sp.zeros(6, 6)
    rng = random.Random(5)
    from dmech.derive._group_maps import derive_dtau
    for _ in range(2):
        pt = dict(zip(tau.xi, _rand_rational(rng, 6)))
        dtau = derive_dtau(G, tau.tau_matrix, tau.xi, at=pt).applyfunc(sp.nsimplify)
        assert dtau.inv() - km.xreplace(pt) == sp.zeros(6, 6)


def _numeric(expr_matrix, syms):
    f = sp.lambdify([syms], expr_matrix, "numpy")
    return lambda x: np.array(f(x), dtype=float)


def _numeric_group(G):
    """Numeric hat, vee (least squares on the basis) and Ad_g for group G."""
    B = np.array([np.array(E, dtype=float).ravel() for E in G.basis]).T
    hat = lambda x: (B @ x).reshape(G.size, G.size)  # noqa: E731
    vee = lambda X: np.linalg.lstsq(B, X.ravel(), rcond=None)[0]  # noqa: E731
    Ad = lambda g: np.array([vee(g @ hat(e) @ np.linalg.inv(g)) for e in np.eye(G.dim)]).T  # noqa: E731
    return hat, vee, Ad


@pytest.mark.parametrize("name", GROUPS)
@pytest.mark.parametrize("kind", ["cayley", "exp"])
def test_maps_against_finite_differences(name, kind):
    """tau(0) = e, tau(-x) tau(x) = e, tau(x) in G, dtau^{-1} = inverse of the finite-difference
    right-trivialised tangent, and dtau^{-1}_x Ad_{tau(x)} = dtau^{-1}_{-x}, at random points on both
    sides of the Taylor branch (theta^2 < 1) of the exponential."""
    G = GROUPS[name]()
    tau = derive.cayley(G) if kind == "cayley" else derive.expmap(G)
    T, Di = _numeric(tau.tau_matrix, tau.xi), _numeric(tau.dtau_inv_matrix, tau.xi)
    hat, vee, Ad = _numeric_group(G)
    assert np.array_equal(T(np.zeros(G.dim)), np.eye(G.size))
    assert np.all(np.isfinite(Di(np.zeros(G.dim))))
    rng = np.random.default_rng(11)
    m = sp.symbols(f"m0:{G.size**2}")
    defect = _numeric(G.defect(sp.Matrix(G.size, G.size, m)), m)
    for scale in (0.3, 1.5):
        x = rng.normal(size=G.dim) * scale
        Tx = T(x)
        assert np.abs(T(-x) @ Tx - np.eye(G.size)).max() < 1e-14
        dfx = defect(Tx.ravel())
        assert dfx.size == 0 or np.abs(dfx).max() < 1e-14
        d = 1e-6
        cols = [vee((T(x + d * e) - T(x - d * e)) / (2 * d) @ T(-x)) for e in np.eye(G.dim)]
        D = np.array(cols).T
        assert np.abs(np.linalg.inv(D) - Di(x)).max() < 1e-8
        assert np.abs(Di(x) @ Ad(Tx) - Di(-x)).max() < 1e-13


@pytest.mark.parametrize("name", ["SO3", "SE2", "SE3"])
def test_exp_is_finite_at_zero_in_generated_code(name):
    """The compiled exponential and dexp^{-1} (Piecewise Taylor branch) are finite at xi = 0 with
    finite Jacobians, and continuous across the branch switch theta^2 = 1."""
    G = GROUPS[name]()
    tau = derive.expmap(G)
    x = ca.SX.sym("x", G.dim)
    from dmech.solvers import Translator
    T = Translator({s: x[i] for i, s in enumerate(tau.xi)})
    out = ca.vertcat(T(list(tau.tau_matrix)), T(list(tau.dtau_inv_matrix)))
    f = ca.Function("f", [x], [out, ca.jacobian(out, x)])
    val, jac = (np.asarray(o) for o in f(np.zeros(G.dim)))
    assert np.all(np.isfinite(val)) and np.all(np.isfinite(jac))
    direction = np.zeros(G.dim)
    direction[0] = 1.0
    if G.dim > 3:
        direction[4] = 0.7
    below = np.asarray(f((1 - 1e-9) * direction)[0])
    above = np.asarray(f((1 + 1e-9) * direction)[0])
    assert np.abs(below - above).max() < 1e-8


def test_user_map_accepted_and_derived():
    """A user tau for SO(2) (the rotation matrix) is accepted; its derived dtau^{-1} is 1 (at
    numbers: a user map's dtau^{-1} at symbols is refused, tests/test_derive_group_maps.py)."""
    G = derive.SO2()
    w = sp.Symbol("w", real=True)
    tau = derive.group_map(G, sp.Matrix([[sp.cos(w), -sp.sin(w)], [sp.sin(w), sp.cos(w)]]), [w], name="rot")
    for x in (0.3, -1.2, sp.Rational(1, 3)):
        assert abs(float(tau.dtau_inv([x])[0, 0]) - 1) <= 1e-15


def test_bad_user_maps_are_rejected():
    G = derive.SO3()
    with pytest.raises(ModelError, match=r"tau\(0\) = .* is not the identity"):
        derive.group_map(G, lambda v: 2 * sp.eye(3) + hat3(v), name="shifted")
    with pytest.raises(ModelError, match=r"tau\(-xi\) tau\(xi\) != e"):
        derive.group_map(G, lambda v: sp.eye(3) + hat3(v) + hat3(v) ** 2, name="notinverse")
    with pytest.raises(ModelError, match="shape"):
        derive.group_map(G, lambda v: sp.eye(2), name="small")
    with pytest.raises(ModelError, match="algebra symbols"):
        derive.group_map(G, sp.eye(3), sp.symbols("a b"))
    # tau(-x) tau(x) = e and tau(0) = e, but tau(x) is a scaling, not a rotation.
    with pytest.raises(ModelError, match="not in SO3"):
        derive.group_map(G, lambda v: sp.diag(sp.exp(v[0]), sp.exp(-v[0]), 1), name="scaling")


# -- group maps that never hang --------------------------------------------------------
def _norm(v):
    return sp.sqrt(v[0]**2 + v[1]**2 + v[2]**2)


def rodrigues(v):
    X, t = hat3(v), _norm(v)
    return sp.eye(3) + sp.sin(t) / t * X + (1 - sp.cos(t)) / t**2 * X * X


def rodrigues_sinc(v):
    X, t = hat3(v), _norm(v)
    return sp.eye(3) + sp.sinc(t) * X + (1 - sp.cos(t)) / t**2 * X * X


def cayley_by_hand(v):
    X, I = hat3(v), sp.eye(3)
    return (I - X / 2).inv() * (I + X / 2)


def pade22(v):
    X, I = hat3(v), sp.eye(3)
    return (I - X / 2 + X * X / 12).inv() * (I + X / 2 + X * X / 12)


@pytest.mark.parametrize("name,tau", [("rod", rodrigues), ("rod_sinc", rodrigues_sinc), ("cay", cayley_by_hand),
                                      ("pade", pade22)])
def test_user_maps_on_so3_are_ready_quickly(name, tau):
    """The textbook Rodrigues exp was refused (tau(0) = nan), its sinc form hung > 4 min, the (2,2)
    Pade map took 42 s and a hand-written Cayley 7.6 s. Now each is accepted within seconds (map +
    euler_poincare derive 0.4-0.5 s CPU at load 4-6: benchmarks/bench_euler_poincare.py --maps) and
    its dtau (by differentiation) matches the closed forms."""
    import time
    t0 = time.perf_counter()
    gm = derive.group_map(derive.SO3(), tau, name=name)
    assert time.perf_counter() - t0 < 10.0
    f = sp.lambdify(gm.xi, gm.tau_matrix, "numpy")
    assert np.array_equal(np.array(f(0.0, 0.0, 0.0), float), np.eye(3))       # finite at the singularity
    x = np.array([0.3, -0.2, 0.5])
    ref = {"rod": rodrigues, "rod_sinc": rodrigues, "cay": cayley_by_hand, "pade": pade22}[name](sp.Matrix(x))
    assert np.max(np.abs(np.array(f(*x), float) - np.array(ref.evalf(), float))) <= 1e-14
    assert np.max(np.abs(np.array(f(*(1e-9 * x)), float) - np.eye(3) - 1e-9 * np.array(hat3(x), float))) <= 1e-17


def test_user_maps_give_the_closed_form_trajectories():
    """Heavy top from rest (omega_0 = 0: the removable singularity of Rodrigues is hit at the first
    step) and from a spin: the user's sinc-Rodrigues reproduces expmap, the hand Cayley reproduces
    cayley, to solver tolerance (the inverse-free form Xi = dtau^T y with dtau by CasADi AD)."""
    ex = M.heavy_top()
    G = ex.model.group
    runs = {}
    for key, tau in (("exp", derive.expmap(G)), ("rod", derive.group_map(G, rodrigues_sinc, name="rod")),
                     ("cay", derive.cayley(G)), ("ucay", derive.group_map(G, cayley_by_hand, name="ucay"))):
        sim = solvers.compile(derive.euler_poincare(ex.model, tau, "trapezoid"), backend="vm")
        runs[key] = [sim.run(g=np.eye(3).ravel(), omega=w, h=0.01, steps=100, params=ex.params)["omega"]
                     for w in ([0.0, 0.0, 0.0], [1.0, 0.5, 0.3])]
        assert np.all(np.isfinite(runs[key]))
    for a, b in (("exp", "rod"), ("cay", "ucay")):
        assert max(np.max(np.abs(x - y)) for x, y in zip(runs[a], runs[b])) <= 1e-10, (a, b)
    assert np.max(np.abs(runs["exp"][1] - runs["cay"][1])) > 1e-6      # different maps, different schemes


def test_user_representation_with_inverse_on_se3_exp_does_not_hang():
    """rho(g) = g^{-T} with expmap(SE3()) hung > 10 min in Matrix.inv on Piecewise entries; the
    representation is now evaluated once on a generic element whose inv() is the group's formula."""
    import time
    G = derive.SE3()
    t0 = time.perf_counter()
    rep = derive.representation(G, lambda g: g.inv().T, name="inv_T")
    x, w = sp.symbols("x1:5", real=True), sp.symbols("w1:7", real=True)
    ell = sum(wi**2 for wi in w) / 2 - x[2] / 10
    model = derive.ReducedModel(G, w, ell, advected=[derive.Advected("a", x, rep, (0, 0, 1, 0))], name="inv_t_body")
    eqs = derive.euler_poincare(model, derive.expmap(G), "trapezoid")
    assert time.perf_counter() - t0 < 30.0
    R = G.random_element(random.Random(3))
    assert rep(R) == G.inverse(R).T
    assert "a" in eqs.state.names


def test_maps_sympy_cannot_handle_get_a_clear_error_quickly():
    import time
    G = derive.SO3()
    f = sp.Function("f")
    t0 = time.perf_counter()
    with pytest.raises(ModelError, match="cannot be evaluated"):
        derive.group_map(G, lambda v: sp.eye(3) + f(v[0]) * hat3(v), name="opaque")
    with pytest.raises(ModelError, match="singular at xi = 0"):
        derive.group_map(G, lambda v: sp.eye(3) + hat3(v) * sp.sin(v[0]) / v[0], name="onecoord")
    assert time.perf_counter() - t0 < 10.0


@pytest.mark.parametrize("name", ["SO3", "SE3"])
def test_closed_form_adjoint_equals_its_definition(name):
    """Ad_g in closed form (SO(3): R; SE(3): [[R, 0], [hat(p) R, R]]) equals vee(g E_i g^-1) column by column."""
    G = getattr(derive, name)()
    g = G.random_element(random.Random(4))
    generic = sp.Matrix.hstack(*[G.vee(g * E * G.inverse(g)) for E in G.basis])
    assert G.Ad(g) == generic
