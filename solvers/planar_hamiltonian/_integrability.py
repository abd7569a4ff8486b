"""The integrability verdicts of the Melnikov analysis (docs/melnikov.md, "The theorem" and "Verdict").

- :func:`hypotheses`: (M1)-(M3) on the analysed range, each with how it was decided.
- :func:`bogoyavlenskij_verdict`: the subharmonic (or, for autonomous g, the M(alpha)) theorem;
  for g with infinitely many theta-modes the accumulation condition is decided in :mod:`._tail`.
- :func:`first_integral_test`: the separate first-integral statement of Motonaga & Yagasaki
  (arXiv:2108.08026), and :func:`divergence_test` / :func:`mean_divergence_sign` behind it.
- :func:`homoclinic_verdict`: Yagasaki's theorem on the homoclinic (heteroclinic) orbit
  (arXiv:2205.04803).
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from dmech.solvers._progress import progress

from ._family import OrbitFamily
from ._homoclinic import homoclinic
from ._results import Check, FirstIntegralObstruction, HomoclinicMelnikov, Verdict
from ._subharmonic import autonomous, subharmonic
from ._tail import accumulation_verdict

__all__ = ["hypotheses", "divergence_test", "mean_divergence_sign", "first_integral_test", "bogoyavlenskij_verdict",
           "verdict", "homoclinic_verdict"]


def hypotheses(family: OrbitFamily, samples: int = 16) -> dict[str, Check]:
    """(M1)-(M3) on ``alpha_range``, each with how it was decided."""
    a1, a2 = family.alpha_range
    al = np.linspace(a1, a2, samples)
    r = family.r_of_alpha(al)
    Y = family.orbits(r)
    X0 = family.centre[:, None] + family.e[:, None] * r[None, :]
    close = float(np.max(np.linalg.norm(Y[0:2] - X0, axis=0) / r))
    H1 = family.ham(Y[0:2])[0]
    drift = float(np.max(np.abs(H1 - family.ham(X0)[0])) / max(abs(family.end.alpha - family.h_centre), 1e-300))
    err = float(np.max(family.period_error(al[[0, -1]])))
    m1 = Check(bool(close < 1e-8 and np.all(Y[6] > 0)),
               f"centre {np.round(family.centre, 12).tolist()} (definite Hessian); {samples} orbits over "
               f"{family.parameter} in [{a1:.6g}, {a2:.6g}] integrated (RK8, {family.f.steps} steps) close on the "
               f"section to {close:.1e} (relative), energy drift {drift:.1e}, period error estimate {err:.1e}; "
               f"family end: {family.end.note}")
    na = family.model.non_analytic()
    m2 = Check(not na, "H and g are built from analytic functions only (symbolic scan)" if not na
               else "non-analytic pieces: " + "; ".join(na))
    T, dT = Y[2], Y[5] / family.alpha_of_r(r)[1]
    rel = np.abs(dT) * abs(a2 - a1) / T
    i = int(np.argmax(rel))
    m3 = Check(bool(rel.max() > 1e-8),
               f"T'(alpha) from the variational equations at {samples} orbits: max |T'| (a2 - a1)/T = "
               f"{rel.max():.3g} at alpha = {al[i]:.6g}" + ("" if rel.max() > 1e-8 else
               " -- T is constant to round-off: an isochronous centre"))
    return {"M1": m1, "M2": m2, "M3": m3}


def divergence_test(family: OrbitFamily, samples: int = 64) -> tuple[int | None, str]:
    """Sign of div g (mode 0): symbolic if sympy decides it, else sampled over the family's region.

    Returns (sign or None, how). sign = -1/+1 means one-signed: then M(alpha) != 0 for every
    orbit (Green), so the verdict extends to every periodic orbit of the family. sign = 0: div g
    vanishes identically (symbolic) or at every sample, and Green gives M(alpha) = 0, no conclusion.
    """
    s = family.model.divergence_sign() if family.autonomous else None
    if s == 0:
        return 0, ("symbolic: div g = 0 identically, so by Green's theorem M(alpha) = -sigma iint div g = 0 on every "
                   "orbit: the divergence gives no conclusion")
    if s is not None:
        return s, f"symbolic: div g = {sp.simplify(family.model.divergence())} (sympy decides its sign: {s:+d})"
    t, X = family.orbit(family.alpha_range[1])
    fr = np.linspace(0, 1, samples + 1)[1:]
    pts = (family.centre[:, None, None] + (X - family.centre[:, None])[:, :, None] * fr[None, None, :]).reshape(2, -1)
    F = family.maps.setdefault(("divg", pts.shape[1]), family.f.divg.map(pts.shape[1]))
    d = np.array(F(pts, family.p)).ravel()
    lo, hi = float(d.min()), float(d.max())
    sign = -1 if hi < 0 else (1 if lo > 0 else (0 if lo == hi == 0 else None))
    return sign, (f"sampled (not proved) at {d.size} points of the region enclosed by the outermost orbit: "
                  f"div g in [{lo:.6g}, {hi:.6g}]")


def homoclinic_verdict(family: OrbitFamily, hm: HomoclinicMelnikov | None = None) -> Verdict:
    """Yagasaki (arXiv:2205.04803): not real-meromorphically integrable near the homo/heteroclinic orbit
    if M(tau) is not constant; needs g with a finite Fourier series in theta (and H, g analytic)."""
    hm = hm or homoclinic(family)
    na = family.model.non_analytic()
    hyp = {"H1": Check(True, f"{hm.kind} orbit to the hyperbolic saddle(s) "
                             f"{[np.round(p, 10).tolist() for p in hm.saddles]} at H = {hm.h_s:.12g}, computed "
                             f"from q0(0) = {np.round(hm.x0, 12).tolist()} (both halves to |q0 - saddle| < 1e-6, "
                             f"linearised tails {hm.tail:.1e})"),
           "H2": Check(not na, "H and g analytic (symbolic scan)" if not na else "; ".join(na)),
           "H3": Check(hm.exact_modes, "g is a trigonometric polynomial in theta (finite Fourier series, exact "
                                       f"modes {list(family.f.orders)})" if hm.exact_modes else
                       "g is not a trigonometric polynomial in theta (modes computed numerically): the theorem "
                       "assumes a finite Fourier series")}
    amp = max((abs(c) for j, c in hm.coefficients.items() if j > 0), default=0.0)
    ev = (f"M(tau) = c0 + 2 Re sum c_j e^(i j tau): c0 = {hm.coefficients[0].real:.10g}, max_j>=1 |c_j| = {amp:.6g} "
          f"(scale {hm.scale:.3g})",
          f"{int(hm.simple.sum())} simple zeros in [0, 2 pi): {np.round(hm.zeros, 10).tolist()}" +
          (("" if not hm.simple.any() else
            " -- transverse homoclinic points: Smale-Birkhoff horseshoes (chaos) for small eps != 0"
            if hm.kind == "homoclinic" else
            " -- transverse heteroclinic points: for small eps != 0 the unstable manifold of one saddle's perturbed "
            "cycle crosses the stable manifold of the other's (different saddles; a horseshoe needs such crossings "
            "to close a heteroclinic cycle, e.g. with the other branch of the separatrix)")))
    if not (hyp["H2"].ok and hyp["H3"].ok):
        failed = [k for k in ("H2", "H3") if not hyp[k].ok]
        return Verdict("inconclusive" if hyp["H2"].ok else "does not apply",
                       "Yagasaki's theorem (arXiv:2205.04803) does not apply as stated: " +
                       "; ".join(f"({k}) fails" for k in failed) + ".", hyp, ev)
    if hm.is_constant and amp == 0:
        return Verdict("does not apply", f"Yagasaki's theorem does not apply: M(tau) is constant "
                       f"(= {hm.coefficients[0].real:.6g}).", hyp, ev)
    if hm.is_constant:   # harmonics computed non-zero, but below the resolution tol x scale of homoclinic()
        j1 = max((j for j in hm.coefficients if j > 0), key=lambda j: abs(hm.coefficients[j]))
        return Verdict("inconclusive",
                       f"Inconclusive: the harmonics of M(tau) are below the resolution, not shown to be zero: the "
                       f"largest, |c_{j1}| = {amp:.3g} ({amp / hm.scale:.2g} x the scale {hm.scale:.3g}), is computed "
                       "non-zero but below the tolerance tol x scale of homoclinic() (default tol = 1e-10), so it is "
                       "treated as zero and M(tau) = c0 + (exponentially small harmonics) is not resolved as "
                       "non-constant. Harmonics this small are typically exponentially small, not zero: c_j decays "
                       "like e^(-j nu d) in the forcing frequency nu (d the half-width of the strip about the real "
                       "t-axis where q0(t) is analytic; c_1 ~ sech(pi nu/2) for the Duffing well). Lower tol= in "
                       "homoclinic() if they are above the integration error, or lower nu.", hyp, ev)
    return Verdict("not integrable", f"Not real-meromorphically integrable (Bogoyavlenskij sense, first integrals "
                   f"and commuting fields meromorphic in eps too) near the {hm.kind} orbit: M(tau) is not constant "
                   "(Yagasaki, arXiv:2205.04803).", hyp, ev)


def first_integral_test(family: OrbitFamily, samples: int = 16, tol: float = 1e-10) -> FirstIntegralObstruction:
    """Motonaga & Yagasaki (arXiv:2108.08026): no first integral analytic in eps tending to a function of H.

    Documented at :meth:`MelnikovAnalysis.first_integral_test`, which calls it.
    """
    hyp = hypotheses(family, samples)
    a1, a2 = family.alpha_range
    checks = {"F1": Check(all(c.ok for c in hyp.values()), "(M1)-(M3): " + "; ".join(
        f"({k}) {'holds' if c.ok else 'FAILS'}" for k, c in hyp.items()))}
    al = np.linspace(a1, a2, samples)
    r = family.r_of_alpha(al)
    Y = family.orbits(r)
    if family.autonomous:
        checks["F2"] = Check(True, "not needed: g is autonomous, M(alpha) is defined on every orbit")
    else:
        dT = Y[5] / family.alpha_of_r(r)[1]
        one = bool(np.all(dT > 0) or np.all(dT < 0))
        checks["F2"] = Check(one, f"T'(alpha) at {samples} orbits in [{a1:.6g}, {a2:.6g}] lies in "
                                  f"[{dT.min():.3g}, {dT.max():.3g}]" + (": T is strictly monotone, the resonances "
                                  "2 pi l/(m nu) are dense" if one else ": T' changes sign (or vanishes)"))
    k0 = 9 + 2 * family.f.orders.index(0) if 0 in family.f.orders else None
    Q0 = Y[k0] if k0 is not None else np.zeros(samples)
    scale = np.abs(Y[7])
    sign, how = mean_divergence_sign(family)
    nonzero = bool(np.all(np.abs(Q0) > tol * scale)) and (np.all(Q0 > 0) or np.all(Q0 < 0))
    if sign in (-1, 1):
        checks["F3"] = Check(True, f"proved: c_0/m = int grad H . g_0 dt = -sigma iint div g_0 != 0 with {how}; "
                                   f"at {samples} orbits c_0/m in [{Q0.min():.6g}, {Q0.max():.6g}]")
    elif sign == 0:
        checks["F3"] = Check(False, f"proved: c_0 = 0, {how}; at {samples} orbits c_0/m in "
                                    f"[{Q0.min():.6g}, {Q0.max():.6g}] (scale {scale.max():.3g})")
    else:
        checks["F3"] = Check(nonzero, f"sampled (not proved): c_0/m = int grad H . g_0 dt at {samples} orbits in "
                                      f"[{Q0.min():.6g}, {Q0.max():.6g}] (scale {scale.max():.3g}); {how}")
    if all(c.ok for c in checks.values()):
        proved = "" if sign in (-1, 1) else " (the sign of c_0 was sampled, not proved)"
        what = "M(alpha)" if family.autonomous else "the mean c_0 = m int grad H . g_0 dt of every M^(m/l)(tau)"
        return FirstIntegralObstruction(
            "no such first integral",
            f"No first integral of the perturbed system that depends analytically on eps and tends to a function "
            f"of H as eps -> 0 exists near the periodic orbits with {family.parameter} in ({a1:.6g}, {a2:.6g}): "
            f"{what} is non-zero there{'' if family.autonomous else ' on the dense set of resonances'}{proved}.",
            checks, (a1, a2))
    failed = ", ".join(f"({k})" for k, c in checks.items() if not c.ok)
    return FirstIntegralObstruction("does not apply", f"The first-integral result does not apply on "
                                    f"({a1:.6g}, {a2:.6g}): {failed} fails.", checks, None)


def mean_divergence_sign(family: OrbitFamily) -> tuple[int | None, str]:
    """Sign of div g_0 (g_0 the theta-mean of g) decided by sympy, or (None, why not).

    0 when div g_0 vanishes identically at the parameter values: then by Green's theorem the mean
    c_0 = -sigma m iint div g_0 of every M^{m/l} is zero, and the sign gives no conclusion.
    """
    fm = family.model.fourier_modes()
    if not fm.exact or 0 not in fm.real:
        return None, "g_0 was expanded numerically, its divergence sign is not decided symbolically"
    g0 = fm.real[0]
    x1, x2 = family.model.x
    d = sp.simplify(sp.diff(g0[0], x1) + sp.diff(g0[1], x2)).subs(family.params)  # at the values used
    s = 0 if d == 0 else (-1 if d.is_negative else (1 if d.is_positive else None))
    if s == 0:
        return 0, ("div g_0 = 0 identically at the parameter values, so by Green's theorem c_0 = -sigma m iint div g_0 "
                   "= 0 on every orbit: the divergence gives no conclusion")
    if s in (-1, 1):
        return s, f"div g_0 = {d} ({'negative' if s < 0 else 'positive'} under the symbols' assumptions)"
    return None, f"sympy cannot decide the sign of div g_0 = {d}"


def verdict(family: OrbitFamily, l_max: int = 20, m_max: int = 20, tol: float = 1e-10, accumulation_m: int = 12,
            verbose: bool = False) -> Verdict:
    """The Bogoyavlenskij verdict (see :func:`bogoyavlenskij_verdict`) with the separate
    first-integral statement of Motonaga & Yagasaki attached (:func:`first_integral_test`).
    ``verbose=True`` shows progress of the resonance scan (tqdm, if installed)."""
    v = bogoyavlenskij_verdict(family, l_max, m_max, tol, accumulation_m, verbose=verbose)
    return Verdict(v.status, v.statement, v.hypotheses, v.evidence, first_integral_test(family, tol=tol))


def bogoyavlenskij_verdict(family: OrbitFamily, l_max: int = 20, m_max: int = 20, tol: float = 1e-10,
                           accumulation_m: int = 12, verbose: bool = False) -> Verdict:
    """Apply the theorem (docs/melnikov.md, "The theorem") and say what was verified and how.

    Periodic g: the theorem needs an alpha* in the family that is an accumulation point of
    resonances on which M^{m/l} is not constant ("not constant in tau on the resonances near
    alpha*"). One resonance with non-constant M^{m/l} is not enough: every
    resonant alpha with T' != 0 is an accumulation point of the whole resonance set, but the
    resonances accumulating there have large m. When g is a trigonometric polynomial of degree
    K in theta, M^{m/l} is constant for every m that divides no mode j (all m > K), so the
    resonances with non-constant M^{m/l} have T = 2 pi l/(m nu) on finitely many arithmetic
    progressions and accumulate only where T -> infinity (the separatrix, outside the family):
    the verdict is "does not apply". When g has infinitely many theta-modes (decided
    symbolically) and separates as b(x, theta) + a(x) phi(theta) (b a trigonometric polynomial),
    the coefficient c_m = m phi_m P_l of M^{m/l} is computed as a product of two separately
    resolved Fourier coefficients at the resonances l/m nearest alpha* for m up to
    ``accumulation_m`` (see :mod:`._tail`): "not integrable" when they are certified
    non-zero for at least 3 consecutive m (the extrapolation to m -> infinity is said to be one),
    "does not apply" when grad H . a = 0, else "inconclusive" with the reason. Autonomous g: M(alpha*) != 0 at an
    alpha* with T'(alpha*) != 0 (M is analytic, so it is then non-zero near alpha*).
    """
    hyp = hypotheses(family)
    ev: list[str] = []
    failed = [k for k, c in hyp.items() if not c.ok]
    if failed:
        why = {"M1": "there is no verified family of periodic orbits", "M2": "H or g is not analytic",
               "M3": "T'(alpha) = 0 on the family (an isochronous centre)"}
        return Verdict("does not apply", "The theorem does not apply, because " +
                       "; ".join(f"({k}) fails: {why[k]}" for k in failed) + ".", hyp, tuple(ev))
    if family.autonomous:
        al = np.linspace(*family.alpha_range, 16)
        M = autonomous(family, al)
        scale = np.abs(family.orbits(family.r_of_alpha(al))[7])
        ev.append(f"M(alpha) at 16 orbits: range [{M.min():.6g}, {M.max():.6g}] (scale {scale.max():.3g})")
        if np.all(np.abs(M) <= tol * scale):
            return Verdict("does not apply", "The theorem does not apply, because M(alpha) = 0 on the "
                           f"whole family (|M| <= {tol:g} x scale at 16 orbits; e.g. g = J grad G).", hyp, tuple(ev))
        a_star = float(al[np.argmax(np.abs(M) * (np.abs(family.period_derivative(al)) > 0))])
        s, how = divergence_test(family)
        ev.append(f"divergence test: {how}")
        where = f"near x^alpha* (alpha* = {a_star:.6g})"
        if s in (-1, 1):
            where = "near every periodic orbit of the family where T' != 0 (div g has one sign, so by Green " \
                    f"M(alpha) != 0 for all alpha; the sign was {'proved' if how.startswith('symbolic') else 'sampled'})"
        return Verdict("not integrable", f"Not Bogoyavlenskij-integrable {where}, because (M1)-(M3) hold and "
                       f"M(alpha*) = {float(autonomous(family, a_star)[0]):.6g} != 0.", hyp, tuple(ev))
    res = family.resonances(l_max, m_max, verbose=verbose)
    ev.append(f"{len(res)} resonances with l <= {l_max}, m <= {m_max} in alpha_range")
    worst = max((z.residual for z in res), default=0.0)
    ev.append(f"resonances solved to |T - 2 pi l/(m nu)|/T <= {worst:.1e}")
    nonconst, zero = [], 0
    for z in progress(res, verbose=verbose, desc="subharmonic Melnikov functions"):
        sm = subharmonic(family, z, tol)
        if not sm.is_constant and abs(z.dperiod) > 0:
            nonconst.append(sm)
        zero += sm.is_zero
    inf, how_inf = (None, "") if family.f.exact_modes else family.model.infinite_modes()
    if inf:
        # Infinitely many theta-modes: the scan up to (l_max, m_max) decides nothing about large m. Near
        # alpha* (T' != 0) the resonances l/m have m -> infinity and M^{m/l} is non-constant iff some
        # c_{km} != 0; decided in _tail.
        ev.append(f"M^(m/l)(tau) is not constant in tau at {len(nonconst)} of them (modes 0..15 expanded numerically)")
        ev.append(f"theta-modes of g: {how_inf}")
        return accumulation_verdict(family, hyp, ev, how_inf, m_max=accumulation_m, verbose=verbose)
    if not res:
        return Verdict("inconclusive", f"Inconclusive: no resonance T = 2 pi l/(m nu) with l <= {l_max}, "
                       f"m <= {m_max} lies in alpha_range {family.alpha_range}; raise the bounds or widen the "
                       "range.", hyp, tuple(ev))
    if not nonconst:
        what = "identically zero" if zero == len(res) else "constant in tau"
        return Verdict("does not apply",
                       f"The theorem does not apply, because M^(m/l)(tau) is {what} on every resonance found "
                       f"(l <= {l_max}, m <= {m_max}).", hyp, tuple(ev))
    names = ", ".join(f"{s.resonance.l}/{s.resonance.m} (alpha = {s.resonance.alpha:.10g})" for s in nonconst[:6])
    more = f" and {len(nonconst) - 6} more" if len(nonconst) > 6 else ""
    best = nonconst[0]
    amp = max(abs(c) for j, c in best.coefficients.items() if j > 0)
    ev.append(f"M^(m/l)(tau) is not constant in tau at l/m = {names}{more} (e.g. max_j>=1 |c_j| = {amp:.6g} at "
              f"{best.resonance.l}/{best.resonance.m}); its simple zeros give subharmonic orbits for small eps")
    if family.f.exact_modes:
        js = [j for j in family.f.orders if j > 0]
        K = max(js)
        ms = sorted({m for m in range(1, K + 1) if any(j % m == 0 for j in js)})
        return Verdict("does not apply",
                       "The theorem does not apply, because no alpha* in the family is an accumulation point of "
                       f"resonances with non-constant M^(m/l): g is a trigonometric polynomial of degree {K} in "
                       f"theta (modes {list(family.f.orders)}), so M^(m/l) is constant for every m dividing no "
                       f"mode (all m > {K}); non-constant M^(m/l) needs m in {ms}, and those resonances "
                       "(T = 2 pi l/(m nu)) can accumulate only where T -> infinity (at most at the end of the "
                       f"family, e.g. a separatrix), not inside it. M^(m/l) is non-constant at l/m = {names}{more}: its simple zeros give "
                       "subharmonic orbits, but that does not show non-integrability.", hyp, tuple(ev))
    if inf is None:
        ev.append(f"theta-modes of g: {how_inf}")
    return Verdict("inconclusive",
                   f"Inconclusive: M^(m/l) is not constant at l/m = {names}{more}, but the theorem needs an alpha* "
                   "that is an accumulation point of resonances with non-constant M^(m/l), i.e. non-constant "
                   "M^(m/l) for arbitrarily large m near alpha*; g was expanded numerically in theta "
                   f"(modes {family.f.orders[0]}..{family.f.orders[-1]} only), which cannot show that.", hyp, tuple(ev))
