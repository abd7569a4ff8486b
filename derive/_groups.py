"""Matrix Lie groups, their Lie algebras and linear representations (sympy only).

A :class:`MatrixGroup` is a group of n x n matrices given by a basis E_1..E_d of its Lie algebra
(``hat(xi) = sum_i xi_i E_i``). Built in: :func:`SO2`, :func:`SO3`, :func:`SE2`, :func:`SE3`,
:func:`Rn` (translations, as (n+1) x (n+1) matrices) and direct :func:`product` s; a user group
is ``MatrixGroup("name", basis)`` (the basis is checked to span a Lie algebra).

A :class:`Representation` is a linear action g -> rho(g) on a vector space; its algebra matrices
A_i = d rho(e)[E_i] are derived (``zeta . x = sum_i zeta_i A_i x``). From them follow, with the
conventions of docs/design.md §1.2,

    diamond:          <kappa <> x, zeta> = -<kappa, zeta . x>,   (kappa <> x)_i = -kappa^T A_i x
    cotangent lift:   <L*_g p, w> = <p, g . w>,                  L*_g p = rho(g)^T p

(for SO(3) on R^3: zeta . x = zeta x x and kappa <> x = kappa x x).
"""
from __future__ import annotations

import random
from dataclasses import dataclass
from functools import partial
from typing import Callable, Sequence

import sympy as sp

from ._errors import ModelError, no_strings

__all__ = ["MatrixGroup", "Representation", "representation", "direct_sum",
           "SO2", "SO3", "SE2", "SE3", "Rn", "product", "hat3"]


def hat3(w) -> sp.Matrix:
    """The 3 x 3 skew matrix with ``hat3(w) x = w x x``."""
    w1, w2, w3 = w
    return sp.Matrix([[0, -w3, w2], [w3, 0, -w1], [-w2, w1, 0]])


def _unit(n: int, i: int, j: int) -> sp.Matrix:
    m = sp.zeros(n, n)
    m[i, j] = 1
    return m


def _vec(m: sp.Matrix) -> sp.Matrix:
    return sp.Matrix(list(m))


def as_matrix(x, what: str) -> sp.Matrix:
    """sp.Matrix(x) of a user's argument (a new mutable matrix, as before), strings refused first:
    sympify would run them as code."""
    return sp.Matrix(no_strings(x, what))


#: size k of the rotation block R of the built-in families (g = R, or [[R, p], [0, 1]])
_ROTATION_SIZE = {"SO2": 2, "SO3": 3, "SE2": 2, "SE3": 3}


#: name prefix of the initial-data check det R = +1 in ``DiscreteEquations.consistency``; the
#: trajectory optimisation's final condition leaves it out of the group's normal space
ORIENTATION_CHECK = "orientation of g0"


@dataclass(frozen=True, eq=False)
class MatrixGroup:
    """A matrix Lie group given by a basis of its Lie algebra.

    Parameters
    ----------
    name : str
    basis : sequence of sympy Matrix
        n x n matrices E_1..E_d, linearly independent and closed under the commutator.
    fixed : tuple of (i, j, value)
        Matrix entries that are constant on the group (e.g. the last row of SE(3)); the others
        are the *free entries* a simulation carries.
    family : str
        'SO2', 'SO3', 'SE2', 'SE3', 'R', 'product' or 'custom'; selects closed forms (inverse,
        exponential) for the built-in groups.
    factors : tuple of MatrixGroup
        The factors of a direct product.

    Raises
    ------
    ModelError
        If the basis is empty, not square and equal-sized, dependent, or not closed under the
        bracket (not a Lie algebra).

    Examples
    --------
    >>> G = SO3()
    >>> G.dim, G.size
    (3, 3)
    >>> G.vee(G.hat([1, 2, 3])).T
    Matrix([[1, 2, 3]])
    """

    name: str
    basis: tuple[sp.Matrix, ...]
    fixed: tuple[tuple[int, int, sp.Expr], ...] = ()
    family: str = "custom"
    factors: tuple["MatrixGroup", ...] = ()

    def __post_init__(self):
        no_strings((self.basis, self.fixed), f"MatrixGroup {self.name!r}")
        basis = tuple(sp.Matrix(b) for b in self.basis)
        object.__setattr__(self, "basis", basis)
        problems = []
        if not basis:
            raise ModelError(f"MatrixGroup {self.name!r}", ["the algebra basis is empty; give at least one matrix"])
        n = basis[0].rows
        bad = [i for i, b in enumerate(basis) if b.shape != (n, n)]
        if bad:
            problems.append(f"basis matrices {bad} are not {n} x {n} (all must be square and of one size)")
            raise ModelError(f"MatrixGroup {self.name!r}", problems)
        B = sp.Matrix.hstack(*[_vec(b) for b in basis])
        if B.rank() < len(basis):
            problems.append(f"the {len(basis)} basis matrices are linearly dependent (rank {B.rank()}); "
                            "give a basis of the Lie algebra")
            raise ModelError(f"MatrixGroup {self.name!r}", problems)
        object.__setattr__(self, "_B", B)
        object.__setattr__(self, "_Bpinv", (B.T * B).inv() * B.T)
        # Closure [E_i, E_j] in span(E): exact rational check of the projection residual.
        consts = {}
        for i in range(len(basis)):
            for j in range(i + 1, len(basis)):
                c = basis[i] * basis[j] - basis[j] * basis[i]
                coef = self._Bpinv * _vec(c)
                if sp.simplify(B * coef - _vec(c)) != sp.zeros(n * n, 1):
                    problems.append(f"[E_{i + 1}, E_{j + 1}] = {c.tolist()} is not in the span of the basis: "
                                    "the matrices do not form a Lie algebra")
                consts[(i, j)] = coef
        if problems:
            raise ModelError(f"MatrixGroup {self.name!r}", problems)
        object.__setattr__(self, "_consts", consts)

    # -- sizes and elements --------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Dimension d of the Lie algebra."""
        return len(self.basis)

    @property
    def size(self) -> int:
        """Matrix size n."""
        return self.basis[0].rows

    @property
    def identity(self) -> sp.Matrix:
        return sp.eye(self.size)

    @property
    def free_entries(self) -> tuple[tuple[int, int], ...]:
        """Matrix positions (row-major) that are not constant on the group."""
        fixed = {(i, j) for i, j, _ in self.fixed}
        return tuple((i, j) for i in range(self.size) for j in range(self.size) if (i, j) not in fixed)

    def element(self, free: Sequence[sp.Expr]) -> sp.Matrix:
        """The group matrix with the given free entries (row-major) and the fixed ones filled in."""
        free = list(no_strings(free, f"{self.name}.element"))
        if len(free) != len(self.free_entries):
            raise ValueError(f"{self.name} has {len(self.free_entries)} free entries, got {len(free)}")
        g = sp.zeros(self.size, self.size)
        for i, j, val in self.fixed:
            g[i, j] = val
        for (i, j), val in zip(self.free_entries, free):
            g[i, j] = val
        return g

    def free_of(self, g: sp.Matrix) -> list[sp.Expr]:
        """The free entries of a group matrix (row-major)."""
        return [g[i, j] for i, j in self.free_entries]

    def fixed_violation(self, g: sp.Matrix) -> list[sp.Expr]:
        """g[i, j] - value for every fixed entry (zero for a group element)."""
        return [g[i, j] - val for i, j, val in self.fixed]

    # -- algebra -------------------------------------------------------------------------------
    def hat(self, xi) -> sp.Matrix:
        """sum_i xi_i E_i."""
        xi = list(xi)
        if len(xi) != self.dim:
            raise ValueError(f"{self.name}.hat needs {self.dim} coordinates, got {len(xi)}")
        out = sp.zeros(self.size, self.size)
        for x, E in zip(xi, self.basis):
            out += x * E
        return out

    def vee(self, X: sp.Matrix) -> sp.Matrix:
        """Coordinates of an algebra element X in the basis (X must lie in the algebra)."""
        return (self._Bpinv * _vec(as_matrix(X, f"{self.name}.vee"))).applyfunc(sp.expand)

    def in_algebra_residual(self, X: sp.Matrix) -> sp.Matrix:
        """X - hat(vee(X)): zero iff X lies in the algebra."""
        return as_matrix(X, f"{self.name}.in_algebra_residual") - self.hat(self.vee(X))

    def bracket(self, x, y) -> sp.Matrix:
        """[x, y] in coordinates."""
        X, Y = self.hat(x), self.hat(y)
        return self.vee(X * Y - Y * X)

    def ad(self, xi) -> sp.Matrix:
        """Matrix of ad_xi: eta -> [xi, eta]."""
        X = self.hat(xi)
        return sp.Matrix.hstack(*[self.vee(X * E - E * X) for E in self.basis])

    def Ad(self, g: sp.Matrix) -> sp.Matrix:
        """Matrix of Ad_g: eta -> vee(g hat(eta) g^{-1}).

        Closed forms for SO(3) (Ad_R = R) and SE(3) ([[R, 0], [hat(p) R, R]]) in their built-in
        bases: the generic products and expansion of symbolic 4 x 4 matrices cost a large share
        of an SE(3) derivation."""
        g = as_matrix(g, "a group element")
        if self.family == "SO3" and self.basis == so3_basis():
            return g
        if self.family == "SE3" and self.basis == se_basis(3):
            R, p = g[:3, :3], g[:3, 3]
            return sp.Matrix.vstack(sp.Matrix.hstack(R, sp.zeros(3, 3)), sp.Matrix.hstack(hat3(p) * R, R))
        gi = self.inverse(g)
        return sp.Matrix.hstack(*[self.vee(g * E * gi) for E in self.basis])

    @property
    def structure_constants(self) -> dict[tuple[int, int], sp.Matrix]:
        """c[(i, j)] = coordinates of [E_i, E_j] (i < j)."""
        return dict(self._consts)

    # -- closed forms ---------------------------------------------------------------------------
    def inverse(self, g: sp.Matrix) -> sp.Matrix:
        """g^{-1}, in closed form for the built-in families (valid on the group)."""
        g = as_matrix(g, "a group element")
        f = self.family
        if f in ("SO2", "SO3"):
            return g.T
        if f in ("SE2", "SE3"):
            k = self.size - 1
            R, p = g[:k, :k], g[:k, k]
            return sp.Matrix.vstack(sp.Matrix.hstack(R.T, -R.T * p), sp.Matrix([[0] * k + [1]]))
        if f == "R":
            k = self.size - 1
            out = sp.eye(self.size)
            out[:k, k] = -g[:k, k]
            return out
        if f == "product":
            return sp.diag(*[G.inverse(b) for G, b in zip(self.factors, self.blocks(g))])
        return g.inv()

    def defect(self, g: sp.Matrix) -> sp.Matrix:
        """Expressions that vanish on the group (orthogonality R^T R = I, upper triangle)."""
        g = as_matrix(g, "a group element")
        f = self.family
        if f in _ROTATION_SIZE:
            k = _ROTATION_SIZE[f]
            R = g[:k, :k]
            D = R.T * R - sp.eye(k)
            return sp.Matrix([D[i, j] for i in range(k) for j in range(i, k)])
        if f == "product":
            parts = [G.defect(b) for G, b in zip(self.factors, self.blocks(g))]
            return sp.Matrix.vstack(*parts) if parts else sp.zeros(0, 1)
        return sp.zeros(0, 1)

    def orientation_defect(self, g: sp.Matrix) -> sp.Matrix:
        """det R - 1 for every rotation block (SO(k), SE(k) and their products): zero on the group,
        -2 on the other component of the orthogonal matrices (a reflection, which R^T R = I alone
        lets through). Not a constraint of the manifold (its gradient lies in the span of the
        orthogonality rows): a check of the initial data only."""
        g = as_matrix(g, "a group element")
        f = self.family
        if f in _ROTATION_SIZE:
            k = _ROTATION_SIZE[f]
            return sp.Matrix([g[:k, :k].det() - 1])
        if f == "product":
            parts = [G.orientation_defect(b) for G, b in zip(self.factors, self.blocks(g))]
            return sp.Matrix.vstack(*parts) if parts else sp.zeros(0, 1)
        return sp.zeros(0, 1)

    def blocks(self, g: sp.Matrix) -> list[sp.Matrix]:
        """Diagonal blocks of a product element, one per factor."""
        out, o = [], 0
        for G in self.factors:
            out.append(g[o:o + G.size, o:o + G.size])
            o += G.size
        return out

    def split(self, xi) -> list[list]:
        """Algebra coordinates of a product, split by factor."""
        xi, out, o = list(xi), [], 0
        for G in self.factors:
            out.append(xi[o:o + G.dim])
            o += G.dim
        return out

    def rotation_angle_sq(self, xi) -> sp.Expr:
        """theta^2 of xi: |omega|^2 of its rotational part (SO/SE families)."""
        xi = list(xi)
        if self.family in ("SO3", "SE3"):
            return xi[0] ** 2 + xi[1] ** 2 + xi[2] ** 2
        if self.family in ("SO2", "SE2"):
            return xi[0] ** 2
        raise ValueError(f"{self.name} has no rotation angle")

    # -- built-in representations ---------------------------------------------------------------
    def standard(self) -> "Representation":
        """The defining representation rho(g) = g on R^n (n = matrix size)."""
        return representation(self, _defining_action, name=f"{self.name} on R^{self.size}")

    def rotation(self) -> "Representation":
        """SE(k): the rotation block acting on R^k (the homomorphism SE(k) -> SO(k))."""
        if self.family not in ("SE2", "SE3"):
            raise ValueError(f"rotation() is defined for SE(2) and SE(3), not {self.name}")
        k = self.size - 1
        return representation(self, partial(_rotation_action, k), name=f"{self.name} rotation on R^{k}")

    def adjoint(self) -> "Representation":
        """Ad on the Lie algebra (R^d)."""
        return representation(self, self.Ad, name=f"Ad of {self.name}")

    def coadjoint(self) -> "Representation":
        """Ad*_{g^{-1}} = Ad_{g^{-1}}^T on the dual of the algebra."""
        return representation(self, partial(_coadjoint_action, self), name=f"Ad* of {self.name}")

    def trivial(self, n: int) -> "Representation":
        """rho(g) = I_n."""
        return representation(self, partial(_trivial_action, n), name=f"trivial R^{n}")

    def factor(self, i: int, rep: "Representation") -> "Representation":
        """Pull a representation of factor ``i`` back to this product (acting through block i)."""
        if self.family != "product":
            raise ValueError(f"{self.name} is not a direct product")
        if rep.group is not self.factors[i]:
            raise ValueError(f"the representation is of {rep.group.name}, not of factor {i} ({self.factors[i].name})")
        return representation(self, partial(_factor_action, self, i, rep.action), name=f"{rep.name} (factor {i})")

    def random_element(self, rng: random.Random) -> sp.Matrix:
        """An exact rational group element: the Cayley image of a random rational algebra element."""
        X = self.hat([sp.Rational(rng.randint(-9, 9), rng.randint(1, 9)) for _ in range(self.dim)])
        I = self.identity
        return (I - X / 2).inv() * (I + X / 2)

    def __repr__(self) -> str:
        return f"MatrixGroup({self.name}, dim {self.dim}, {self.size}x{self.size} matrices)"


# -- actions of the built-in representations ----------------------------------------------------
# Module-level functions (bound with functools.partial), not lambdas: a Representation stores its
# action, and models holding one must pickle (for process pools and caches).

def _defining_action(g: sp.Matrix) -> sp.Matrix:
    return g


def _rotation_action(k: int, g: sp.Matrix) -> sp.Matrix:
    return g[:k, :k]


def _coadjoint_action(group: MatrixGroup, g: sp.Matrix) -> sp.Matrix:
    return group.Ad(group.inverse(g)).T


def _trivial_action(n: int, g: sp.Matrix) -> sp.Matrix:
    return sp.eye(n)


def _factor_action(group: MatrixGroup, i: int, action, g: sp.Matrix) -> sp.Matrix:
    return action(group.blocks(g)[i])


def _direct_sum_action(reps: tuple, g: sp.Matrix) -> sp.Matrix:
    return sp.diag(*[r(g) for r in reps])


# -- built-in groups --------------------------------------------------------------------------

def so3_basis() -> tuple[sp.Matrix, ...]:
    return tuple(hat3([1 if k == i else 0 for k in range(3)]) for i in range(3))


def se_basis(k: int) -> tuple[sp.Matrix, ...]:
    rot = so3_basis() if k == 3 else SO2().basis
    return tuple([sp.diag(E, sp.zeros(1, 1)) for E in rot] + [_unit(k + 1, i, k) for i in range(k)])


def SO3() -> MatrixGroup:
    """Rotations of R^3; basis hat(e_i), so hat(w) x = w x x."""
    return MatrixGroup("SO3", so3_basis(), family="SO3")


def SO2() -> MatrixGroup:
    """Rotations of the plane; basis [[0, -1], [1, 0]]."""
    return MatrixGroup("SO2", (sp.Matrix([[0, -1], [1, 0]]),), family="SO2")


def _se(k: int) -> MatrixGroup:
    n = k + 1
    basis = se_basis(k)
    fixed = tuple((k, j, sp.S.One if j == k else sp.S.Zero) for j in range(n))
    return MatrixGroup(f"SE{k}", tuple(basis), fixed=fixed, family=f"SE{k}")


def SE3() -> MatrixGroup:
    """Rigid motions [[R, p], [0, 1]]; algebra coordinates xi = (omega, v) (rotation first)."""
    return _se(3)


def SE2() -> MatrixGroup:
    """Planar rigid motions [[R(theta), p], [0, 1]]; algebra coordinates xi = (omega, vx, vy)."""
    return _se(2)


def Rn(n: int) -> MatrixGroup:
    """Translations of R^n as (n+1) x (n+1) matrices [[I, x], [0, 1]] (abelian)."""
    if n < 1:
        raise ValueError("Rn(n) needs n >= 1")
    m = n + 1
    basis = [_unit(m, i, n) for i in range(n)]
    fixed = tuple((i, j, sp.S.One if i == j else sp.S.Zero) for i in range(m) for j in range(m)
                  if not (j == n and i < n))
    return MatrixGroup(f"R{n}", tuple(basis), fixed=fixed, family="R")


def product(*groups: MatrixGroup) -> MatrixGroup:
    """Direct product G_1 x ... x G_m as block-diagonal matrices; coordinates concatenated."""
    if len(groups) < 2:
        raise ValueError("product() needs at least two groups")
    sizes = [G.size for G in groups]
    n = sum(sizes)
    basis, fixed, o = [], [], 0
    offsets = []
    for G in groups:
        offsets.append(o)
        for E in G.basis:
            M = sp.zeros(n, n)
            M[o:o + G.size, o:o + G.size] = E
            basis.append(M)
        fixed += [(o + i, o + j, v) for i, j, v in G.fixed]
        o += G.size
    blocks = {(i, j) for G, o in zip(groups, offsets) for i in range(o, o + G.size) for j in range(o, o + G.size)}
    fixed += [(i, j, sp.S.Zero) for i in range(n) for j in range(n) if (i, j) not in blocks]
    return MatrixGroup("x".join(G.name for G in groups), tuple(basis), fixed=tuple(fixed),
                       family="product", factors=tuple(groups))


# -- representations ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Representation:
    """A linear representation rho of a matrix group on R^dim. Build with :func:`representation`.

    Attributes
    ----------
    group : MatrixGroup
    dim : int
    action : callable
        ``action(g)`` is the dim x dim matrix rho(g) for a group matrix g.
    algebra : tuple of Matrix
        A_i = d rho(e)[E_i]; the algebra acts by ``zeta . x = sum_i zeta_i A_i x``.
    name : str
    """

    group: MatrixGroup
    dim: int
    action: Callable[[sp.Matrix], sp.Matrix]
    algebra: tuple[sp.Matrix, ...]
    name: str = "representation"
    generic: tuple | None = None    # (free-entry symbols, rho of the generic element)

    def __call__(self, g: sp.Matrix) -> sp.Matrix:
        """rho(g) for a group matrix g: the action evaluated once on a generic element, then the
        entries of g substituted (so a user's ``g.inv()`` never meets g's actual, possibly
        Piecewise, entries)."""
        g = as_matrix(g, "a group element")
        if self.generic is None:
            return as_matrix(self.action(g), "the representation's action")
        syms, rho = self.generic
        return rho.xreplace(dict(zip(syms, self.group.free_of(g))))

    def act(self, zeta, x) -> sp.Matrix:
        """zeta . x = sum_i zeta_i A_i x."""
        x = sp.Matrix(list(no_strings(x, "act(zeta, x)")))
        out = sp.zeros(self.dim, 1)
        for z, A in zip(zeta, self.algebra):
            out += z * (A * x)
        return out

    def diamond(self, kappa, x) -> sp.Matrix:
        """kappa <> x in the dual of the algebra: (kappa <> x)_i = -kappa^T A_i x."""
        k, x = (sp.Matrix(list(no_strings(a, "diamond(kappa, x)"))) for a in (kappa, x))
        return sp.Matrix([-(k.T * A * x)[0, 0] for A in self.algebra])

    def cotangent_lift(self, g: sp.Matrix, p) -> sp.Matrix:
        """L*_g p = rho(g)^T p, so that <L*_g p, w> = <p, g . w>."""
        return self(g).T * sp.Matrix(list(no_strings(p, "cotangent_lift(g, p)")))

    def __repr__(self) -> str:
        return f"Representation({self.name}, dim {self.dim})"


def representation(group: MatrixGroup, action: Callable[[sp.Matrix], sp.Matrix], *,
                   algebra: Sequence[sp.Matrix] | None = None, name: str = "user representation",
                   checks: int = 2) -> Representation:
    """A linear representation of ``group`` given by its matrices rho(g).

    Parameters
    ----------
    group : MatrixGroup
    action : callable
        ``action(g)`` returns rho(g), a square sympy Matrix whose entries are polynomial or
        analytic in the entries of the group matrix g.
    algebra : sequence of Matrix, optional
        The algebra matrices A_i; derived as d/dt rho(e + t E_i) at t = 0 and, if given, checked.
    checks : int
        Number of random exact group elements at which rho(g1 g2) = rho(g1) rho(g2) is checked.

    Raises
    ------
    ModelError
        If rho(e) != I, the matrices are not square, the given algebra matrices disagree with the
        derived ones, or rho is not a homomorphism.

    Examples
    --------
    >>> G = SO3()
    >>> rep = representation(G, lambda g: g)
    >>> w, x = sp.symbols("w1:4"), sp.symbols("x1:4")
    >>> rep.diamond(w, x) == hat3(w) * sp.Matrix(x)      # kappa <> x = kappa x x
    True
    """
    what = f"representation {name!r} of {group.name}"
    problems = []
    e = group.identity
    rho = "rho(g) returned by the action"
    rho_e = as_matrix(action(e), rho)
    if rho_e.rows != rho_e.cols:
        raise ModelError(what, [f"rho(g) must be square, got shape {rho_e.shape}"])
    dim = rho_e.rows
    if sp.simplify(rho_e - sp.eye(dim)) != sp.zeros(dim, dim):
        problems.append(f"rho(e) = {rho_e.tolist()} is not the identity")
    t = sp.Symbol("t_rep")
    derived = [as_matrix(action(e + t * E), rho).diff(t).subs(t, 0).applyfunc(sp.simplify) for E in group.basis]
    if algebra is not None:
        algebra = [as_matrix(A, "representation(algebra=)") for A in algebra]
        if len(algebra) != group.dim:
            problems.append(f"{len(algebra)} algebra matrices given, the algebra has dimension {group.dim}")
        else:
            for i, (A, D) in enumerate(zip(algebra, derived)):
                if A.shape != (dim, dim):
                    problems.append(f"algebra matrix {i} has shape {A.shape}, expected ({dim}, {dim})")
                elif sp.simplify(A - D) != sp.zeros(dim, dim):
                    problems.append(f"algebra matrix {i} = {A.tolist()} differs from d rho(e)[E_{i + 1}] = {D.tolist()}")
    rng = random.Random(20250117)
    for _ in range(checks if not problems else 0):
        g1, g2 = group.random_element(rng), group.random_element(rng)
        diff = as_matrix(action(g1 * g2), rho) - as_matrix(action(g1), rho) * as_matrix(action(g2), rho)
        if sp.simplify(diff) != sp.zeros(dim, dim):
            problems.append("rho(g1 g2) != rho(g1) rho(g2) at random group elements: not a representation")
            break
    if problems:
        raise ModelError(what, problems)
    return Representation(group, dim, action, tuple(derived), name, _generic_action(group, action))


def _generic_action(group: MatrixGroup, action) -> tuple:
    """rho on a generic element of ``group`` (one symbol per free entry). The element's ``inv()``
    is the group's own inverse formula (R^T, -R^T p for SE(k)), not a generic symbolic inverse."""
    syms = tuple(sp.Dummy(f"g{i}{j}", real=True) for i, j in group.free_entries)
    base = group.element(syms)

    class _Element(sp.MutableDenseMatrix):
        def inv(self, *args, **kwargs):
            if self.shape == base.shape and self == base:
                return group.inverse(base)
            return super().inv(*args, **kwargs)

    return syms, as_matrix(action(_Element(base)), "rho(g) returned by the action")


def direct_sum(*reps: Representation) -> Representation:
    """rho_1 (+) ... (+) rho_m acting block-diagonally on the concatenated spaces."""
    if not reps or len({id(r.group) for r in reps}) != 1:
        raise ValueError("direct_sum needs representations of one and the same group")
    return representation(reps[0].group, partial(_direct_sum_action, reps),
                          name=" + ".join(r.name for r in reps))
