"""The homoclinic (or heteroclinic) Melnikov function along the separatrix, and manifold splitting.

See docs/melnikov.md ("Homoclinic Melnikov function", "Manifold splitting"). The separatrix is the
level of the saddle that ends the family of periodic orbits; q0(0) is its point on a ray from the
centre. Each half is integrated in time by compiled RK8 (projected back onto the level after every
step) until it is within rho of a saddle; the rest of the integral is the linearised tail. The
splitting of the perturbed saddle cycle's stable and unstable manifolds is computed with the
compiled flow and compared with eps M(tau)/|grad H| (Guckenheimer & Holmes 4.5).
"""
from __future__ import annotations

import math

import numpy as np

from ._compile import H_STEPS
from ._family import OrbitFamily
from ._results import HomoclinicMelnikov, ManifoldSplitting, MelnikovError, trig_zeros

__all__ = ["homoclinic", "manifold_splitting"]


def homoclinic(family: OrbitFamily, direction=None, rho: float = 1e-6, tol: float = 1e-10) -> HomoclinicMelnikov:
    """The homoclinic (or heteroclinic) Melnikov function along the separatrix ending the family.

    Documented at :meth:`MelnikovAnalysis.homoclinic`, which calls it.
    """
    if family.end.kind != "separatrix":
        raise MelnikovError(f"the family of periodic orbits does not end at a saddle ({family.end.note}): there is "
                            "no homoclinic or heteroclinic orbit to compute. The homoclinic Melnikov function "
                            "needs H with a saddle whose level bounds the family (e.g. the Duffing well or the "
                            "pendulum); check centre= and radius=")
    d = family.e if direction is None else np.asarray(direction, dtype=float)
    if d.shape != (2,) or not np.linalg.norm(d) > 0:
        raise MelnikovError(f"direction must be a non-zero 2-vector, got {direction!r}")
    d = d / np.linalg.norm(d)
    hs = float(family.f.ham(family.end.saddle, family.p)[0])
    x0 = _level_on_ray(family, d, hs)
    gx = np.array(family.f.ham(x0, family.p)[1]).ravel()
    if np.linalg.norm(gx) < 1e-6:
        raise MelnikovError(f"the ray from the centre in direction {d.tolist()} meets the separatrix at the saddle "
                            f"{np.round(x0, 10).tolist()}; give direction= pointing between saddles (e.g. (0, 1) "
                            "for the pendulum)")
    orders = family.f.orders
    halves, tails, ends = [], 0.0, []
    for sign in (-1.0, 1.0):
        Z, p_end, tail = _separatrix_half(family, x0, hs, sign, rho)
        halves.append(Z)
        ends.append(p_end)
        tails = max(tails, float(np.max(np.abs(tail))))
        Z[3:, -1] += tail
    # c_j = int_{-inf}^{inf}: forward half Q(+inf) minus backward half Q(-inf) = -int_{-inf}^0
    Qf, Qb = halves[1][3:, -1], halves[0][3:, -1]
    coeffs = {j: complex(Qf[2 * k] - Qb[2 * k], Qf[2 * k + 1] - Qb[2 * k + 1]) for k, j in enumerate(orders)}
    coeffs[0] = complex(coeffs.get(0, 0).real, 0.0)
    # scale for "constant": int |grad H| sum_j |g_j| dt along the orbit (trapezoid on the path)
    tt = np.concatenate([halves[0][2, ::-1], halves[1][2, 1:]])
    xx = np.concatenate([halves[0][0:2, ::-1], halves[1][0:2, 1:]], axis=1)
    _, gH, _ = family.ham(xx)
    G = _gmodes(family, xx)
    amp = np.linalg.norm(gH, axis=0) * np.sum(np.linalg.norm(G, axis=0), axis=1)
    scale = float(np.sum((amp[1:] + amp[:-1]) * np.diff(tt)) / 2)
    nz = {j: c for j, c in coeffs.items() if j > 0 and abs(c) > tol * scale}
    zeros, slopes = trig_zeros(coeffs, nz) if nz else (np.array([]), np.array([]))
    ampl = sum(j * abs(c) for j, c in nz.items())
    simple = np.abs(slopes) > 1e-6 * ampl if len(slopes) else np.array([], dtype=bool)
    same = np.linalg.norm(ends[0] - ends[1]) < 1e-6 * (1 + np.linalg.norm(ends[0]))
    return HomoclinicMelnikov("homoclinic" if same else "heteroclinic", (ends[0], ends[1]), x0, hs, family.nu,
                              coeffs, scale, not nz, zeros, slopes, simple, tt, xx, tails, family.f.exact_modes)


def _gmodes(family: OrbitFamily, X: np.ndarray) -> np.ndarray:
    """Re/Im g_j at the columns of X: shape (2, n, 2K)."""
    n = X.shape[1]
    F = family.maps.setdefault(("gmodes", n), family.f.gmodes.map(n))
    G = np.array(F(X, family.p))                     # 2 x (2K n), blocks per point
    return G.reshape(2, n, -1)


def _level_on_ray(family: OrbitFamily, d: np.ndarray, hs: float) -> np.ndarray:
    """The first point of the ray centre + r d where s_h (H - h_c) reaches s_h (h_s - h_c)."""
    target = family.s_h * (hs - family.h_centre)
    rs = np.linspace(0, 2 * family.r_end + 1.0, 4001)[1:]
    X = family.centre[:, None] + d[:, None] * rs[None, :]
    Hs = family.s_h * (family.ham(X)[0] - family.h_centre) - target
    idx = np.nonzero(Hs >= 0)[0]
    if not idx.size:
        raise MelnikovError(f"the ray from the centre in direction {d.tolist()} does not cross the separatrix "
                            f"level H = {hs:.12g} (its maximum there is {Hs.max() + target:.3g} above the centre"
                            f"{', it touches the level at the saddle' if Hs.max() > -1e-4 * max(1, abs(target)) else ''}); "
                            "give direction= pointing at a regular point of the separatrix (e.g. (0, 1) for the pendulum)")
    a, b = (rs[idx[0] - 1] if idx[0] > 0 else 0.0), rs[idx[0]]
    for _ in range(200):   # bisection: robust at a saddle, where the derivative vanishes
        m = (a + b) / 2
        Fm = family.s_h * (float(family.f.ham(family.centre + m * d, family.p)[0]) - family.h_centre) - target
        a, b = (m, b) if Fm < 0 else (a, m)
        if b - a <= 4e-16 * b:
            break
    return family.centre + (a + b) / 2 * d


def _separatrix_half(family: OrbitFamily, x0: np.ndarray, hs: float, sign: float, rho: float):
    """Integrate q0 from x0 forwards (sign = +1) or backwards in time until |q0 - saddle| < rho.

    Returns the path Z (cut there), the saddle approached and the linearised tail of the Q_j."""
    # time scale: the saddle's eigenvalue; integrate long enough to get within rho
    sad = family.end.saddle
    _, _, Hh = family.f.ham(sad, family.p)
    Jf = np.array([[0, 1], [-1, 0]]) @ np.array(Hh)
    lam = float(np.max(np.abs(np.linalg.eigvals(Jf).real)))
    L = sign * (np.log(max(np.linalg.norm(x0 - sad), 1.0) / rho) + 12.0) / lam
    Z = np.array(family.f.hpath(x0, L, hs, family.p, family.nu))
    # the saddle approached: Newton on grad H = 0 from the closest point
    p_end = Z[0:2, -1].copy()
    for _ in range(30):
        _, g, h = family.f.ham(p_end, family.p)
        dx = np.linalg.solve(np.array(h), np.array(g).ravel())
        p_end = p_end - dx
        if np.linalg.norm(dx) < 1e-15:
            break
    dist = np.linalg.norm(Z[0:2] - p_end[:, None], axis=0)
    inside = np.nonzero(dist < rho)[0]
    if not inside.size:
        raise MelnikovError(f"the separatrix half (sign {sign:+.0f}) did not come within {rho:g} of a saddle in "
                            f"time {abs(L):.3g} (closest {dist.min():.3g}); H_STEPS = {H_STEPS}")
    k = int(inside[0])
    Z = Z[:, :k + 1]
    # linearised tail: q0 - p ~ (x1 - p) e^{mu (t - t1)}, mu = the eigenvalue of Df(p) it decays along
    _, _, Hp = family.f.ham(p_end, family.p)
    Hp = np.array(Hp)
    Jp = np.array([[0, 1], [-1, 0]]) @ Hp
    w, V = np.linalg.eig(Jp)
    mu = float(np.real(w[np.argmin(w.real)] if sign > 0 else w[np.argmax(w.real)]))
    x1, t1 = Z[0:2, -1], float(Z[2, -1])
    G = _gmodes(family, p_end[:, None])[:, 0, :]      # (2, 2K)
    hv = Hp @ (x1 - p_end)
    tail = np.zeros(Z.shape[0] - 3)
    for kk, j in enumerate(family.f.orders):
        gj = G[:, 2 * kk] + 1j * G[:, 2 * kk + 1]
        val = (hv @ gj) * np.exp(1j * j * family.nu * t1) / (-(mu + 1j * j * family.nu))
        # forward: int_{t1}^{inf}; backward: Q accumulates int_0^{t} = -int_{t}^{0}, so subtract int_{-inf}^{t1}
        tail[2 * kk], tail[2 * kk + 1] = val.real, val.imag
    return Z, p_end, tail  # backward: Q(t1) = -int_{t1}^0, and -int_{-inf}^{t1} = +tail as computed


def manifold_splitting(family: OrbitFamily, hm: HomoclinicMelnikov, tau, eps: float, delta: float = 1e-7,
                       max_iter: int = 40) -> ManifoldSplitting:
    """Stable and unstable manifolds of the perturbed saddle cycle by the compiled flow, their signed distance.

    The saddle's fixed point x* of the time-2 pi/nu map P (Newton on P(x) = x from the saddle),
    the eigenvectors of DP(x*); the unstable manifold is P^k(x* + a w_u), the stable one
    P^{-k}(x* + a w_s), each with a in one fundamental domain [delta, delta mu) chosen so that
    the point lies on the normal line through q0(s), s = -tau/nu (a found by bisection on the
    tangential coordinate). The distance is (x_u - x_s) . grad H/|grad H|; to first order it is
    eps M(tau)/|grad H(q0(s))| (Guckenheimer & Holmes 4.5).
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    P = 2 * math.pi / family.nu
    if hm.kind != "homoclinic":
        raise MelnikovError("manifold_splitting handles homoclinic loops (one saddle); for a heteroclinic orbit "
                            "the two saddles' cycles would be needed")
    x = hm.saddles[0].copy()
    for it in range(max_iter):
        xL, J = family.f.flow(x, P, eps, family.p, family.nu)
        G = np.array(xL).ravel() - x
        if np.linalg.norm(G) < 1e-14:
            break
        x = x - np.linalg.solve(np.array(J) - np.eye(2), G)
    _, J = family.f.flow(x, P, eps, family.p, family.nu)
    w, V = np.linalg.eig(np.array(J))
    w, V = w.real, V.real
    iu, is_ = int(np.argmax(np.abs(w))), int(np.argmin(np.abs(w)))
    out = []
    for tk in tau:
        s = -tk / family.nu
        q = np.array(family.f.flow(hm.x0, s, 0.0, family.p, family.nu)[0]).ravel() if s != 0 else hm.x0.copy()
        g = np.array(family.f.ham(q, family.p)[1]).ravel()
        n = g / np.linalg.norm(g)
        tvec = np.array([n[1], -n[0]])
        pts = []
        for idx, back in ((iu, False), (is_, True)):
            v = V[:, idx] * np.sign(V[:, idx] @ (q - x))      # the branch towards q
            mult = abs(w[idx]) if not back else 1 / abs(w[idx])
            pts.append(_manifold_point(family, x, v, mult, delta, P * (-1 if back else 1), eps, q, tvec))
        out.append(((pts[0] - pts[1]) @ n, float(eps * hm(np.array([tk]))[0] / np.linalg.norm(g))))
    dist = np.array([o[0] for o in out])
    pred = np.array([o[1] for o in out])
    return ManifoldSplitting(eps, tau, dist, pred, x)


def _manifold_point(family: OrbitFamily, xs, v, mult, delta, step, eps, q, tvec):
    """The point of the manifold branch x* + a v (a in [delta, delta mult], one fundamental domain),
    carried k periods by the compiled flow (one call of length k * step), on the normal line through q."""
    def image(a, k):
        return np.array(family.f.flow(xs + a * v, k * step, eps, family.p, family.nu)[0]).ravel()

    def tang(la, k):
        return float((image(np.exp(la), k) - q) @ tvec)

    from scipy.optimize import brentq   # lazily: scipy.optimize is slow to import

    k0 = max(1, int(np.ceil(np.log(np.linalg.norm(q - xs) / delta) / np.log(mult))))
    lo, hi = np.log(delta), np.log(delta * mult)
    grid = np.linspace(lo, hi, 7)
    for k in sorted({max(1, k0 + dk) for dk in (0, -1, 1, -2, 2, 3)}, key=lambda kk: abs(kk - k0)):
        vals = np.array([tang(la, k) for la in grid])
        ch = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
        for c in ch:
            y = image(np.exp(brentq(tang, grid[c], grid[c + 1], args=(k,), xtol=1e-14, rtol=1e-14)), k)
            if np.linalg.norm(y - q) < 0.1 * np.linalg.norm(q - xs):   # the crossing near q, not a far one
                return y
    raise MelnikovError("could not locate the manifold's crossing of the normal line at q0(-tau/nu); try a "
                        "smaller eps or delta")

