"""Characteristic roots and stability of linear RFDEs.

Roots of det Delta(lambda) = 0, Delta(lambda) = lambda I - A0 - sum_j A_j e^{-lambda r_j}
- int_{-w}^0 B(theta) e^{lambda theta} dtheta:

* scalar, one point delay (x' = a x + b x(t - r)): lambda = a + W_k(b r e^{-a r}) / r for the
  branches W_k of Lambert's W; the principal branch gives the rightmost root (for real a, b);
* in general: eigenvalues of a pseudospectral (Chebyshev collocation) discretisation of the
  generator of the solution semigroup (Breda, Maset & Vermiglio, SIAM J. Sci. Comput. 27, 2005),
  each refined by Newton's method on det Delta (lambda <- lambda - 1 / tr(Delta^{-1} Delta')).

Only finitely many roots lie right of any vertical line, so the rightmost ones decide stability:
the zero solution is asymptotically stable iff every root has Re lambda < 0.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from dmech.derive._model import ModelError
from dmech.derive._rfde import LinearRFDE, NonlinearRFDE, split_pieces

from dmech.solvers._cache import BoundedCache
from dmech.solvers._checks import positive_int
from dmech.solvers._params import real_array
from dmech.solvers._progress import AccuracyWarning, progress
from ._solver import bind_values

__all__ = ["lambert_roots", "characteristic_roots", "Spectrum", "stability", "stability_chart",
           "StabilityChart", "stability_boundary", "CharacteristicFunction", "linearised_stability",
           "EquilibriumStability"]


def lambert_roots(a: float, b: float, r: float = 1.0, branches: Sequence[int] = range(-3, 4)) -> np.ndarray:
    """Roots of lambda = a + b e^{-lambda r} (x' = a x(t) + b x(t - r)) on the given W branches.

    lambda_k = a + W_k(z) / r with z = b r e^{-a r}. For real a, b the principal branch k = 0
    gives the rightmost root; at z = -1/e the branches 0 and -1 meet in a double real root.

    Parameters
    ----------
    a, b : float
        Real, finite coefficients.
    r : float
        The delay, positive and finite.
    branches : sequence of int
        Branch indices k (integers; integral floats such as 1.0 are accepted).

    Returns
    -------
    ndarray (complex)
        One root per branch, in the order of ``branches``. For b = 0 the equation is lambda = a:
        its only root is a, the limit of branch 0 (W_0(0) = 0; the roots of the other branches
        leave to Re lambda = -inf as b -> 0, they do not exist at b = 0). The result is then
        ``[a]`` if 0 is among ``branches``, else empty.

    Raises
    ------
    ValueError
        Non-finite a, b or r; r <= 0; a branch index that is not an integer.
    TypeError
        Strings, booleans or complex values.

    Notes
    -----
    When |a r| is so large that z would overflow or underflow (|log |z|| > 700), W_k is computed
    from log z instead: the asymptotic series W = L1 - L2 + L2/L1 + ... (L1 = log z + 2 pi i k,
    L2 = log L1; Corless et al. 1996, eq. 4.20) polished by Newton on w e^w / z = 1 written as
    exp(w + log w - log z) = 1. For x' = -800 x + x(t - 1) the rightmost root is -6.676231,
    as :func:`characteristic_roots` finds.
    """
    a, b, r = (_real_number(v, nm) for v, nm in ((a, "a"), (b, "b"), (r, "the delay r")))
    if not r > 0:
        raise ValueError(f"the delay r must be positive, got {r!r}")
    ks = _branch_indices(branches)
    if b == 0:   # lambda = a: one root, on branch 0
        return np.array([complex(a)] if 0 in ks else [], dtype=complex)
    logz = complex(math.log(abs(b)) + math.log(r) - a * r, math.pi if b < 0 else 0.0)
    with np.errstate(over="ignore", under="ignore"):
        z = float(b * r * np.exp(-a * r))
    if abs(logz.real) <= _LOG_Z_MAX and math.isfinite(z) and abs(b * r) >= np.finfo(float).tiny:
        return np.array([a + _lambertw(z, k) / r for k in ks], dtype=complex)
    return np.array([a + _lambertw_log(logz, k) / r for k in ks], dtype=complex)   # z not representable


_LOG_Z_MAX = 700.0   # |log z| beyond this, z = b r e^{-a r} over- or underflows (or is subnormal)


def _real_number(value, what: str) -> float:
    """``value`` as a finite float, or ValueError naming ``what``."""
    v = real_array(value, what)
    if v.ndim != 0 or not np.isfinite(v):
        raise ValueError(f"{what} must be one finite real number, got {value!r}")
    return float(v)


def _branch_indices(branches) -> list[int]:
    """Branch indices as ints; non-integers are refused (int() would truncate 0.9 to branch 0)."""
    ks = list(branches) if np.iterable(branches) else None
    k = None if ks is None else real_array(ks, "branches")
    if k is None or k.ndim != 1:
        raise ValueError(f"branches must be a sequence of integers (the indices k of W_k), got {branches!r}")
    bad = k[~(np.isfinite(k) & (k == np.round(k)))]
    if bad.size:
        raise ValueError(f"branches must be integers (the index k of W_k), got {bad.tolist()} in {ks!r}")
    return [int(x) for x in k]


def _lambertw_log(logz: complex, k: int) -> complex:
    """W_k(z) from log z, for |Re log z| > 700 (z itself over- or underflows)."""
    if k == 0 and logz.real < 0:   # W_0(z) = z (1 - z + ...) = z to working precision, |z| < e^-700
        return complex(-math.exp(logz.real) if logz.imag else math.exp(logz.real))
    L1 = logz + 2j * math.pi * k
    L2 = np.log(L1)
    w = L1 - L2 + L2 / L1 + L2 * (L2 - 2) / (2 * L1**2)
    for _ in range(8):   # Newton on exp(w + log w - log z) = 1 (no 2 pi i ambiguity; quadratic)
        e = np.exp(w + np.log(w) - logz)
        step = (e - 1) / (e * (1 + 1 / w))
        w -= step
        if abs(step) <= 1e-15 * abs(w):
            break
    if k == -1 and logz.imag != 0 and logz.real < -1:   # b < 0, z in (-1/e, 0): W_-1 is real
        w = complex(w.real, 0.0)
    return complex(w)


def _lambertw(z: complex, k: int) -> complex:
    """W_k(z); near the branch point -1/e (where scipy returns NaN for the float just below it)
    branches 0 and -1 use the branch-point series W = -1 + p - p^2/3 + 11 p^3/72 - ..., with
    p = +-sqrt(2 (e z + 1)) (Corless et al. 1996, eq. 4.22); |e z + 1| < 1e-6 makes it exact to
    O(p^6) ~ 1e-17."""
    u = np.e * complex(z) + 1
    if k in (0, -1) and abs(u) < 1e-6 and abs(complex(z).imag) < 1e-300 + 1e-12:
        p = np.sqrt(2 * u + 0j) * (1 if k == 0 else -1)
        return -1 + p - p**2 / 3 + 11 * p**3 / 72 - 43 * p**4 / 540 + 769 * p**5 / 17280
    from scipy.special import lambertw   # lazily: scipy.special is slow to import

    return complex(lambertw(z, k))


class CharacteristicFunction:
    """Delta(lambda) and Delta'(lambda) of a model at fixed parameter values (complex numpy).

    Distributed terms use Gauss--Legendre quadrature (``quad`` nodes per smooth kernel piece).
    """

    def __init__(self, model: LinearRFDE, params: Mapping | None = None, quad: int = 64):
        op = _operator(model, quad)
        self.model, self.n = model, model.n
        self.A0, self.delays, self.theta, self.weights, self.Bq = op(params)
        self.r = max([r for r, _ in self.delays] + [-float(self.theta.min()) if self.theta.size else 0.0])

    def __call__(self, lam: complex) -> tuple[np.ndarray, np.ndarray]:
        """(Delta(lambda), dDelta/dlambda)."""
        D, dD, _ = self.derivatives(np.array([lam], dtype=complex))
        return D[0], dD[0]

    def derivatives(self, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Delta, Delta' and Delta'' at every lambda in ``lams``, each of shape (len(lams), n, n)."""
        lams = np.asarray(lams, dtype=complex).reshape(-1)
        n, one = self.n, np.ones_like(lams)[:, None, None]
        D = lams[:, None, None] * np.eye(n) - self.A0.astype(complex) * one
        dD = np.eye(n, dtype=complex) * one
        d2D = np.zeros_like(D)
        for r, A in self.delays:
            e = np.exp(-lams * r)[:, None, None] * A
            D -= e
            dD += r * e
            d2D -= r * r * e
        if self.theta.size:
            e = self.weights[None, :] * np.exp(lams[:, None] * self.theta[None, :])  # (m, q)
            D -= np.einsum("mq,qij->mij", e, self.Bq)
            dD -= np.einsum("mq,qij->mij", e * self.theta, self.Bq)
            d2D -= np.einsum("mq,qij->mij", e * self.theta**2, self.Bq)
        return D, dD, d2D

    def log_derivative(self, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d = (det Delta)'/det Delta = tr(Delta^{-1} Delta') and its derivative d' at each lambda.

        d' = tr(Delta^{-1} Delta'') - tr((Delta^{-1} Delta')^2). Singular Delta gives inf.
        """
        D, dD, d2D = self.derivatives(lams)
        d = np.full(D.shape[0], np.inf + 0j)
        dd = np.full(D.shape[0], np.inf + 0j)
        ok = np.isfinite(D).all(axis=(1, 2)) & (np.abs(np.linalg.det(D)) > 0)
        if ok.any():
            X = np.linalg.solve(D[ok], np.concatenate([dD[ok], d2D[ok]], axis=2))
            P, Q = X[:, :, :self.n], X[:, :, self.n:]
            d[ok] = np.trace(P, axis1=1, axis2=2)
            dd[ok] = np.trace(Q, axis1=1, axis2=2) - np.einsum("mij,mji->m", P, P)
        return d, dd

    def newton(self, lam0: complex, tol: float = 1e-13, maxiter: int = 60) -> tuple[complex, bool]:
        """Refine a root of det Delta: lambda <- lambda - 1 / tr(Delta^{-1} Delta'). (root, converged).

        Converges quadratically to simple roots only; :meth:`refine` also handles multiple roots.
        """
        lam = complex(lam0)
        for _ in range(maxiter):
            D, dD = self(lam)
            try:
                tr = np.trace(np.linalg.solve(D, dD))
            except np.linalg.LinAlgError:
                return lam, True  # Delta exactly singular: lam is a root
            if tr == 0 or not np.isfinite(tr):
                return lam, False
            step = 1 / tr
            lam -= step
            if abs(step) <= tol * max(1.0, abs(lam)):
                return lam, True
        return lam, False

    def refine(self, lam0: complex, tol: float = 1e-13, maxiter: int = 60) -> tuple[complex, bool]:
        """Newton on det Delta / (det Delta)', quadratic at roots of any multiplicity: lambda <- lambda + d/d'.

        With d = f'/f (f = det Delta): Newton on g = f/f' = 1/d, g' = -d'/d^2, step -g/g' = d/d'.
        Near a multiple root f is rounding noise within ~eps^(1/m) of it, so the iteration is
        accepted once its step falls below 1e-6 and stops shrinking; :meth:`count` then certifies
        how many roots the cluster holds. Returns (lambda, converged).
        """
        lam, last = complex(lam0), np.inf
        for _ in range(maxiter):
            d, dd = self.log_derivative(np.array([lam]))
            d, dd = d[0], dd[0]
            if not np.isfinite(d):
                return lam, True  # Delta singular to working precision: lam is a root
            if dd == 0 or not np.isfinite(dd):
                return lam, False
            step = d / dd
            scale = max(1.0, abs(lam))
            if abs(step) > 0.5 * scale + 1.0:  # far jump: damp it (g = f/f' has poles at zeros of f')
                step *= (0.5 * scale + 1.0) / abs(step)
            lam += step
            if abs(step) <= tol * scale or (abs(step) < 1e-6 * scale and abs(step) >= 0.5 * last):
                return lam, True
            last = abs(step)
        return lam, abs(last) < 1e-6 * max(1.0, abs(lam))

    def roundoff(self, lams: np.ndarray) -> np.ndarray:
        """How far Delta is from its own rounding error at each lambda: n eps |terms| / sigma_min(Delta).

        Here |terms| = |lambda| + max|A0| + sum_j max|A_j| |e^{-lambda r_j}| + sum_q w_q max|B(theta_q)| |e^{lambda theta_q}|,
        which bounds the entries of Delta, which are computed to about eps times it; where the ratio is
        small, Delta^{-1} (and the log-derivative the argument principle integrates) is accurate.
        Near an m-fold root sigma_min ~ |lambda - root|^m, so the ratio is ~1 on the noise disc.
        """
        lams = np.asarray(lams, dtype=complex).reshape(-1)
        D, _, _ = self.derivatives(lams)
        return self._roundoff(lams, D)

    def _roundoff(self, lams: np.ndarray, D: np.ndarray) -> np.ndarray:
        mag = np.abs(lams) + np.abs(self.A0).max()
        for r, A in self.delays:
            mag = mag + np.abs(A).max() * np.exp(-lams.real * r)
        if self.theta.size:
            mag = mag + np.exp(lams.real[:, None] * self.theta[None, :]) @ (self.weights * np.abs(self.Bq).max(axis=(1, 2)))
        with np.errstate(divide="ignore", invalid="ignore"):
            smin = np.linalg.svd(D, compute_uv=False)[:, -1]
            out = self.n * np.finfo(float).eps * mag / smin
        return np.where(np.isfinite(out), out, np.inf)

    def circle(self, centre: complex, radius: float, nodes: int = 128) -> "Circle":
        """The argument principle on |lambda - centre| = radius (trapezoid rule on ``nodes`` points).

        Returns a :class:`Circle`: the number of roots inside counted with multiplicity (a float,
        near an integer when the circle keeps away from roots), the power sums
        s_k = (1/2 pi i) oint (lambda - centre)^k (det Delta)'/det Delta dlambda = sum over the roots
        inside of (root - centre)^k, and the largest :meth:`roundoff` ratio on the circle (the
        count is trustworthy when it is small, say below 1e-6).
        """
        centre, radius = complex(centre), float(radius)
        u = radius * np.exp(2j * np.pi * np.arange(nodes) / nodes)
        lams = centre + u
        with np.errstate(all="ignore"):   # far left, e^{-lambda r} overflows: reported as an untrusted circle
            D, dD, _ = self.derivatives(lams)
            if not (np.isfinite(D).all() and np.isfinite(dD).all()):
                return Circle(centre, radius, np.nan, np.array([]), np.inf)
            rough = self._roundoff(lams, D)
        if not np.isfinite(rough).all():
            return Circle(centre, radius, np.nan, np.array([]), np.inf)
        d = np.trace(np.linalg.solve(D, dD), axis1=1, axis2=2)
        k = min(int(round(np.mean(u * d).real)) + 1, _MAX_SUMS) if np.isfinite(d).all() else 0
        sums = np.array([np.mean(u ** (j + 1) * d) for j in range(max(k, 2))])
        return Circle(centre, radius, float(sums[0].real), sums, float(rough.max()))

    def count(self, centre: complex, radius: float, nodes: int = 128) -> tuple[float, np.ndarray]:
        """Argument principle on the circle |lambda - centre| = radius (trapezoid rule, ``nodes`` points).

        Returns (N, offsets): N = (1/2 pi i) oint f'/f, the number of roots inside counted with
        multiplicity (a float near an integer when the circle keeps away from roots), and the
        roots' offsets from ``centre``, from the power sums (Newton's identities; see :meth:`circle`),
        for 1 <= N <= 12 (empty otherwise). The offsets of an m-fold root are split by about
        radius x roundoff^(1/m); their mean is accurate to about radius x roundoff.
        """
        c = self.circle(centre, radius, nodes)
        m = int(round(c.count)) if np.isfinite(c.count) else 0
        if m < 1 or m > _MAX_SUMS - 1 or abs(c.count - m) > 0.05:
            return c.count, np.array([])
        return c.count, _offsets(c.sums, m)

    def generator_matrix(self, N: int) -> np.ndarray:
        """Pseudospectral discretisation A_N (n(N+1) square) of the generator on [-r, 0]."""
        n, r = self.n, self.r
        j = np.arange(N + 1)
        x = np.cos(np.pi * j / N)  # Chebyshev points on [-1, 1], x_0 = 1 (theta = 0)
        theta = r * (x - 1) / 2
        c = np.where((j == 0) | (j == N), 2.0, 1.0) * (-1.0) ** j
        X = np.tile(x, (N + 1, 1)).T
        dX = X - X.T
        Dm = np.outer(c, 1 / c) / (dX + np.eye(N + 1))
        Dm -= np.diag(Dm.sum(axis=1))
        Dm *= 2 / r
        A = np.zeros((n * (N + 1), n * (N + 1)))
        A[n:, :] = np.kron(Dm[1:, :], np.eye(n))
        row = np.kron(np.eye(N + 1)[0], self.A0)
        bw = (-1.0) ** j * np.where((j == 0) | (j == N), 0.5, 1.0)

        def lagrange(t):  # rows: points t, cols: basis l_i(t)
            t = np.atleast_1d(t)
            d = t[:, None] - theta[None, :]
            exact = np.isclose(d, 0, atol=1e-14)
            with np.errstate(divide="ignore", invalid="ignore"):
                q = bw / d
                L = q / q.sum(axis=1, keepdims=True)
            hit = exact.any(axis=1)
            L[hit] = exact[hit].astype(float)
            return L

        for rr, Aj in self.delays:
            row = row + np.kron(lagrange(-rr)[0], Aj)
        if self.theta.size:
            L = lagrange(self.theta)  # (q, N+1)
            row = row + np.einsum("q,qi,qab->aib", self.weights, L, self.Bq).reshape(n, -1)
        A[:n, :] = row
        return A


_OPS: BoundedCache = BoundedCache(64)   # lambdified operators, by (model content, quadrature nodes)


def _operator(model: LinearRFDE, quad: int):
    """params -> (A0, [(r_j, A_j)], theta_q, w_q, B(theta_q)), lambdified once per model.

    Kernel pieces with parameter-dependent widths or jumps are re-split for each value (slower).
    """
    return _OPS.get((model.content_key, quad), lambda: _make_operator(model, quad))


def _make_operator(model: LinearRFDE, quad: int):
    P = list(model.params)
    names = [str(p) for p in P]
    fA0 = sp.lambdify(P, model.A0, "numpy")
    fdel = [(sp.lambdify(P, r, "numpy"), sp.lambdify(P, A, "numpy")) for r, A in model.delays]
    z, w = np.polynomial.legendre.leggauss(quad)
    fixed = all(wd.is_number for *_, wd in model.distributed)
    pieces = []
    if fixed:
        for B, var, wd in model.distributed:
            for a, b, Bp in split_pieces(B, var, -wd, sp.S.Zero):
                pieces.append((float(a), float(b), sp.lambdify([var, *P], list(Bp), "numpy")))
    n = model.n

    def kernel(args, values):
        th, wt, Bq = [], [], []
        todo = pieces if fixed else [
            (float(a), float(b), sp.lambdify([var, *P], list(Bp), "numpy"))
            for B, var, wd in model.distributed for a, b, Bp in split_pieces(B.subs(values), var, -wd.subs(values), sp.S.Zero)]
        for a, b, f in todo:
            nodes = a + (b - a) * (z + 1) / 2
            vals = np.stack([np.broadcast_to(np.asarray(v, dtype=float), nodes.shape) for v in f(nodes, *args)], -1)
            th.append(nodes); wt.append(w * (b - a) / 2); Bq.append(vals.reshape(-1, n, n))
        if not th:
            return np.zeros(0), np.zeros(0), np.zeros((0, n, n))
        return np.concatenate(th), np.concatenate(wt), np.concatenate(Bq)

    def op(params):
        by = {str(k): v for k, v in dict(params or {}).items()}
        missing = [m for m in names if m not in by]
        unknown = [m for m in by if m not in names]
        typed = any(isinstance(v, (str, bytes, bool, np.bool_)) for v in by.values())   # "1", True: not numbers
        if missing or unknown or typed:
            bind_values(model, params)  # raises the full ModelError
        args = [float(by[m]) for m in names]
        if not np.all(np.isfinite(args)):
            raise ModelError(f"params for {model.name!r}", [f"non-finite parameter values {dict(zip(names, args))}"])
        delays = [(float(fr(*args)), np.array(fA(*args), dtype=float)) for fr, fA in fdel]
        bad = [r for r, _ in delays if not r > 0]
        if bad:
            raise ModelError(f"params for {model.name!r}", [f"delays must be positive, got {bad}"])
        values = {} if fixed else dict(zip(P, args))
        th, wt, Bq = kernel(args, values)
        return np.array(fA0(*args), dtype=float), delays, th, wt, Bq

    return op


@dataclass(frozen=True)
class Spectrum:
    """Rightmost characteristic roots (refined), sorted by decreasing real part.

    Attributes
    ----------
    roots : ndarray (complex)
        Distinct roots; a multiple root appears once.
    abscissa : float
        max Re lambda over the roots found.
    verdict : str
        'asymptotically stable', 'unstable' or 'marginal' (|abscissa| <= tol).
    multiplicities : ndarray (int)
        Algebraic multiplicity of each root as a zero of det Delta, certified by the argument
        principle on a small circle around it (see :func:`characteristic_roots`).
    """

    roots: np.ndarray
    abscissa: float
    verdict: str
    tol: float
    multiplicities: np.ndarray | None = None

    def __post_init__(self):
        if self.multiplicities is None:
            object.__setattr__(self, "multiplicities", np.ones(len(self.roots), dtype=int))

    @property
    def stable(self) -> bool:
        return self.verdict == "asymptotically stable"


def _verdict(alpha: float, tol: float) -> str:
    if alpha < -tol:
        return "asymptotically stable"
    if alpha > tol:
        return "unstable"
    return "marginal"


_MAX_SUMS = 13        # power sums kept from a circle: clusters of up to 12 roots are resolved
_TRUST_COUNT = 1e-6   # roundoff ratio on a circle below which its count is trusted
_TRUST_PLACE = 1e-11  # ... below which its moments place a multiple root (to about radius x this)


@dataclass(frozen=True)
class Circle:
    """One argument-principle circle: ``count`` roots inside (with multiplicity), power sums
    ``sums[k]`` = sum of (root - centre)^k, and the largest roundoff ratio on it (see
    :meth:`CharacteristicFunction.circle`)."""

    centre: complex
    radius: float
    count: float
    sums: np.ndarray
    roundoff: float

    @property
    def whole(self) -> bool:
        """The count is an integer (no root on or near the circle) and trusted (Delta well above round-off)."""
        return (np.isfinite(self.count) and abs(self.count - round(self.count)) <= 0.05
                and self.roundoff <= _TRUST_COUNT)


def _offsets(sums: np.ndarray, m: int) -> np.ndarray:
    """The m roots whose power sums are sums[1..m] (Newton's identities, then the polynomial's roots)."""
    e = [1.0 + 0j]
    for k in range(1, m + 1):
        e.append(sum((-1) ** (i - 1) * e[k - i] * sums[i] for i in range(1, k + 1)) / k)
    return np.roots([(-1) ** k * e[k] for k in range(m + 1)])


def _groups(points: np.ndarray, tol: float) -> list[list[int]]:
    """Single-linkage clusters of ``points``: chains of neighbours closer than ``tol``."""
    groups: list[list[int]] = []
    for i in range(len(points)):
        near = [g for g in groups if any(abs(points[i] - points[j]) <= tol for j in g)]
        merged = [i] + [j for g in near for j in g]
        groups = [g for g in groups if g not in near] + [sorted(merged)]
    return groups


def _certify(F: CharacteristicFunction, z: complex, radius: float,
             radius_max: float) -> tuple[list[tuple[complex, int]], Circle] | None:
    """The roots of det Delta in a circle around the candidate z, with multiplicities, and that circle.

    The circle starts at ``radius`` and grows (to at most ``radius_max``) until Delta on it is well
    above its rounding error (:meth:`CharacteristicFunction.roundoff` <= 1e-6: the count is then
    exact), and for a cluster further, to 1e-11, so that the power sums place it; it stops growing
    when a further root would enter. Its centre is on the real axis whenever z is within half the
    radius of it, so that the roots inside come in conjugate pairs. Roots within the resolution of
    the circle (radius x roundoff^(1/m) for m of them) are one m-fold root at their centroid (the
    centroid of a cluster is well conditioned, its members are not); a cluster centred on the real
    axis within that resolution is real. Single roots are polished by Newton. None if no circle up
    to ``radius_max`` is trusted.
    """
    best = None
    while True:
        c = complex(z.real, 0.0) if abs(z.imag) < 0.5 * radius else complex(z)
        circ = F.circle(c, radius)
        if circ.whole:
            if best is not None and round(circ.count) != round(best.count):
                break   # another root entered: the smaller circle is the cluster's
            best = circ
            if round(circ.count) <= 1 or circ.roundoff <= _TRUST_PLACE or round(circ.count) >= _MAX_SUMS:
                break
        if radius >= radius_max:
            break
        near_root = circ.roundoff <= _TRUST_COUNT and not circ.whole   # a root close to the circle: step past it
        radius = min(radius * (1.5 if near_root else 2.0), radius_max)
    if best is None:
        return None
    return _resolve(F, z, best), best


def _resolve(F: CharacteristicFunction, z: complex, circ: Circle) -> list[tuple[complex, int]]:
    """The roots inside a trusted circle, from its power sums (see :func:`_certify`)."""
    m, c, rho = int(round(circ.count)), circ.centre, circ.radius
    if m == 0:
        return []
    if m == 1:
        w = F.newton(z)[0]
        return [(w if abs(w - c) < rho else c + circ.sums[1], 1)]   # Newton left the circle: the moment is the root
    if m >= _MAX_SUMS:   # too many to resolve by power sums: each member is found from its own candidate
        return []
    off = _offsets(circ.sums, m)
    tol = 2 * rho * max(circ.roundoff, np.finfo(float).eps) ** (1 / m)
    groups = _groups(off, tol)
    out = []
    for g in groups:
        if len(g) == 1:
            start = c + off[g[0]]
            w, ok = F.newton(start)
            gap = min([abs(off[g[0]] - off[j]) for j in range(m) if j != g[0]], default=rho)
            out.append((w if ok and abs(w - start) < 0.5 * gap and abs(w - c) < rho else start, 1))
            continue
        w = c + (circ.sums[1] / m if len(groups) == 1 else off[g].mean())
        if c.imag == 0 and abs(w.imag) <= tol:   # its own conjugate (the circle is symmetric): real
            w = complex(w.real, 0.0)
        out.append((w, len(g)))
    return out


def characteristic_roots(model: LinearRFDE, params: Mapping | None = None, *, N: int = 40, count: int = 10,
                         tol: float = 1e-10, quad: int = 64) -> Spectrum:
    """The ``count`` rightmost characteristic roots with their multiplicities.

    Pseudospectral eigenvalues (Breda--Maset--Vermiglio) are the starting guesses. Each is refined
    by Newton on f/f' (f = det Delta; quadratic at roots of any multiplicity, where Newton on f
    is only linear and stalls in rounding noise); an eigenvalue from which that fails is kept as
    it is. Every candidate not already inside a certified circle is then certified by the argument
    principle on a circle around it that grows until det Delta on it is well above round-off
    (see docs/delay_equations.md): the count is the multiplicity, and a cluster of m roots within
    the circle's resolution is reported once, at its centroid (from the circle's power sums, so a
    real multiple root is real), with multiplicity m. A candidate right of the reported abscissa
    that no root explains is reported in an :class:`AccuracyWarning`, never dropped silently.

    Parameters
    ----------
    model : derive.LinearRFDE
    params : dict
    N : int
        Chebyshev degree of the discretisation (matrix size n (N + 1)).
    count : int
        How many rightmost distinct roots to return.
    tol : float
        Half-width of the 'marginal' band around Re lambda = 0 for the verdict.
    quad : int
        Gauss nodes per smooth piece of a distributed kernel.

    Raises
    ------
    ModelError
        If no candidate gave a root (increase N).

    Warns
    -----
    AccuracyWarning
        A pseudospectral eigenvalue right of the reported abscissa near which no root was found
        (the discretisation is not resolved there: increase N), or a root that could not be
        certified (kept as a simple root).
    """
    N, count, quad = positive_int(N, "N"), positive_int(count, "count"), positive_int(quad, "quad")
    F = CharacteristicFunction(model, params, quad)
    ev = np.linalg.eigvals(F.generator_matrix(N))
    # a margin: spurious far-left ones, and a vertical chain of roots (A0 = -800, delay 1: Re -6.6762
    # ... -6.68 up to Im 69), whose discretised high-frequency members can rank before the rightmost
    ev = ev[np.argsort(-ev.real)][: max(2 * count, count + 2, 20)]
    cand: list[tuple[complex, bool]] = []   # (location, Newton converged there)
    for lam0 in ev:
        lam, ok = F.refine(lam0)
        near = ok and abs(lam - lam0) < 0.5 + 0.1 * abs(lam0)
        # a refinement that jumped far found some other root: keep both it and the eigenvalue
        for z, refined in ([(lam, True)] if near else [(lam, True), (lam0, False)] if ok else [(lam0, False)]):
            if np.isfinite(z) and not any(abs(z - w) < 1e-5 * max(1, abs(w)) for w, _ in cand):
                cand.append((complex(z), refined))
    cand.sort(key=lambda zr: -zr[0].real)
    found: list[tuple[complex, int]] = []
    circles: list[Circle] = []
    unexplained: list[tuple[complex, str]] = []
    for z, refined in cand:
        if len(found) >= count and z.real < min(u.real for u, _ in found) - 1e-3 * max(1.0, abs(z)):
            break  # the rightmost ``count`` are certified; the rest cannot enter the result
        if any(abs(z - c.centre) < c.radius for c in circles):
            continue   # inside a certified circle: every root there is known
        scale = max(1.0, abs(z))
        got = _certify(F, z, 1e-3 * scale, 0.5 * scale)
        if got is None:   # det Delta nowhere above round-off near z
            if refined:
                found.append((z, 1))
                unexplained.append((z, "could not be certified (kept as a simple root)"))
            else:
                unexplained.append((z, "is not near a root Newton could reach, and no circle around it is "
                                       "above round-off"))
            continue
        roots, circ = got
        if not roots:
            unexplained.append((z, f"has no root within {circ.radius:.2g} (argument principle)"))
        for w, m in roots:
            if any(abs(w - c.centre) < c.radius for c in circles):
                continue   # an earlier circle holds it: already reported
            if not any(abs(w - u) < 1e-9 * max(1, abs(u)) for u, _ in found):
                found.append((w, m))
        circles.append(circ)
    if not found:
        raise ModelError("characteristic_roots", [f"Newton converged from none of the {len(ev)} pseudospectral "
                                                  f"eigenvalues; increase N (now {N})"])
    found.sort(key=lambda zm: (-zm[0].real, -zm[0].imag))
    found = found[:count]
    roots_a = np.array([z for z, _ in found])
    alpha = float(roots_a[0].real)
    right = [f"{z:.6g} {why}" for z, why in unexplained if z.real > alpha or why.startswith("could not")]
    if right:
        warnings.warn(AccuracyWarning(
            f"characteristic_roots of {model.name!r}: candidate(s) right of the reported abscissa {alpha:.6g} or "
            f"uncertified: {'; '.join(right)}. The discretisation may not resolve the spectrum there; increase "
            f"N (now {N}) to check"), stacklevel=2)
    return Spectrum(roots_a, alpha, _verdict(alpha, tol), tol, np.array([m for _, m in found], dtype=int))


def stability(model: LinearRFDE, params: Mapping | None = None, **kw) -> Spectrum:
    """Stability verdict of the zero solution from the rightmost roots (see characteristic_roots)."""
    return characteristic_roots(model, params, **kw)


def _abscissa(model, params, N, use_lambert):
    if use_lambert:
        a, b, r = use_lambert(params)
        return float(lambert_roots(a, b, r, [0])[0].real)
    return characteristic_roots(model, params, N=N, count=1).abscissa


def _lambert_form(model: LinearRFDE):
    """For a scalar model with one point delay: params -> (a, b, r); else None."""
    if model.n != 1 or len(model.delays) != 1 or model.distributed:
        return None
    (r, A), = model.delays
    fa, fb, fr = (sp.lambdify(model.params, e, "numpy") for e in (model.A0[0, 0], A[0, 0], r))

    def form(params):
        by = {str(k): v for k, v in params.items()}
        args = [float(by[str(p)]) for p in model.params]
        return float(fa(*args)), float(fb(*args)), float(fr(*args))
    return form


def stability_boundary(model: LinearRFDE, param, bracket: Sequence[float], params: Mapping | None = None,
                       *, N: int = 40, method: str = "auto", xtol: float = 1e-14) -> float:
    """The value of ``param`` in ``bracket`` where the spectral abscissa crosses zero (Brent).

    ``method`` is 'lambert' (scalar one-delay models), 'pseudospectral', or 'auto'.
    """
    fixed = dict(params or {})
    lam = _lambert_form(model) if method in ("auto", "lambert") else None
    if method == "lambert" and lam is None:
        raise ModelError("stability_boundary", ["method='lambert' needs a scalar model with one point delay"])

    def alpha(v):
        return _abscissa(model, fixed | {param: v}, N, lam)
    fa, fb = alpha(bracket[0]), alpha(bracket[1])
    if np.sign(fa) == np.sign(fb):
        raise ModelError("stability_boundary", [f"the spectral abscissa has the same sign at both ends of "
                                                f"{bracket} ({fa:.3g}, {fb:.3g}); give a bracket around the crossing"])
    from scipy.optimize import brentq   # lazily: scipy.optimize is slow to import

    return brentq(alpha, *bracket, xtol=xtol, rtol=4 * np.finfo(float).eps)


_STABLE, _UNSTABLE = "#c6e5c3", "#f4c7c3"   # chart colours


@dataclass(frozen=True)
class StabilityChart:
    """Spectral abscissa on a grid of two parameters; negative = asymptotically stable."""

    x: np.ndarray
    y: np.ndarray
    abscissa: np.ndarray  # (len(y), len(x))
    xname: str
    yname: str

    @property
    def stable(self) -> np.ndarray:
        return self.abscissa < 0

    def legend_handles(self) -> list:
        """Legend entries of :meth:`plot` (stable, unstable, boundary), to combine with a caller's own."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        return [Patch(color=_STABLE, label="asymptotically stable"), Patch(color=_UNSTABLE, label="unstable"),
                Line2D([], [], color="k", lw=1.2, label="spectral abscissa = 0")]

    def plot(self, ax=None, title: str | None = None, legend: bool = True):
        """Filled chart (stable region shaded) with the boundary abscissa = 0 drawn, and a legend."""
        import matplotlib.pyplot as plt

        ax = ax or plt.gca()
        X, Y = np.meshgrid(self.x, self.y)
        ax.contourf(X, Y, self.stable.astype(float), levels=[-0.5, 0.5, 1.5], colors=[_UNSTABLE, _STABLE])
        ax.contour(X, Y, self.abscissa, levels=[0.0], colors="k", linewidths=1.2)
        ax.set_xlabel(self.xname)
        ax.set_ylabel(self.yname)
        ax.set_title(title or "stability chart")
        if legend:
            ax.legend(handles=self.legend_handles(), loc="best", fontsize=8, framealpha=0.9)
        return ax


def stability_chart(model: LinearRFDE, x: Sequence, y: Sequence, params: Mapping | None = None, *, N: int = 24,
                    method: str = "auto", verbose: bool = False) -> StabilityChart:
    """Spectral abscissa over a grid ``x = (param, values)``, ``y = (param, values)``.

    Uses Lambert W for scalar one-delay models (``method='auto'``), else the pseudospectral
    rightmost eigenvalue refined by Newton. ``verbose=True`` shows a progress bar over the rows
    of the grid (tqdm, if installed); silent by default.
    """
    (px, xs), (py, ys) = x, y
    xs, ys = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    fixed = dict(params or {})
    lam = _lambert_form(model) if method in ("auto", "lambert") else None
    out = np.empty((ys.size, xs.size))
    for i, yv in progress(enumerate(ys), verbose=verbose, total=ys.size, desc=f"stability chart ({py} rows)"):
        for j, xv in enumerate(xs):
            out[i, j] = _abscissa(model, fixed | {px: xv, py: yv}, N, lam)
    return StabilityChart(xs, ys, out, str(px), str(py))


# -- nonlinear RFDEs: linearised stability ---------------------------------------------------------
@dataclass(frozen=True)
class EquilibriumStability:
    """An equilibrium of a nonlinear RFDE, its linearisation (a LinearRFDE) and the spectrum of that."""

    equilibrium: sp.Matrix
    linear: LinearRFDE
    spectrum: Spectrum

    @property
    def verdict(self) -> str:
        """'asymptotically stable' / 'unstable' (linearised stability, Nishiguchi 2023) or 'marginal'
        (the linearisation does not decide: a root on the imaginary axis)."""
        return self.spectrum.verdict


def linearised_stability(model, params: Mapping | None = None, box=None, **kw) -> list[EquilibriumStability]:
    """Every equilibrium of a :class:`derive.NonlinearRFDE` (in ``box``) with its linearised-stability verdict.

    The linearisation y' = A0 y + sum_j A_j y(t - r_j) (A = derivatives of F at x*, derived by
    sympy, kept symbolic in the parameters) is a :class:`derive.LinearRFDE`; its rightmost
    characteristic roots decide: all Re lambda < 0 => x* asymptotically stable, one > 0 =>
    unstable (the linearised stability principle for RFDEs; docs/delay_equations.md).

    Raises
    ------
    ModelError
        No equilibrium (in ``box``).
    """
    if not isinstance(model, NonlinearRFDE):
        raise TypeError(f"linearised_stability expects a derive.NonlinearRFDE, got {type(model).__name__}")
    out = []
    for k, xs in enumerate(model.equilibria(params, box)):
        lin = model.linearisation(xs, name=f"{model.name}_lin{k}", params=params)
        out.append(EquilibriumStability(xs, lin, characteristic_roots(lin, {}, **kw)))
    return out
