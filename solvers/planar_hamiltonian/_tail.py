"""The accumulation condition of the subharmonic theorem for g that is not a trigonometric polynomial.

The theorem (docs/melnikov.md, "The theorem"): the system is not Bogoyavlenskij-integrable near
x^{alpha*} if alpha* (T'(alpha*) != 0) is an accumulation point of resonances on which M^{m/l} is
not constant. Near alpha* the resonances l/m have m -> infinity, and M^{m/l} is non-constant iff
some c_{km} != 0. When
g = b(x, theta) + a(x) phi(theta) with b a trigonometric polynomial of degree K
(:meth:`derive.PlanarHamiltonian.theta_tail`), every mode j > K is g_j(x) = a(x) phi_j, so at the
resonance T = 2 pi l/(m nu), m > K,

    c_m = m phi_m P_l,   P_n = int_0^T grad H . a(x^alpha(t)) e^{2 pi i n t / T} dt,

the product of a Fourier coefficient of phi and one of the orbit. Both factors are computed
separately with error estimates, so |c_m| is resolved far below the round-off of the direct
expansion (whose absolute error is ~1e-16 of the largest term):

- phi_m: periodic trapezoid rule in theta with 256 and 128 nodes in 40-digit arithmetic (mpmath);
  the difference is the error estimate (spectral convergence).
- P_n: periodic trapezoid rule in the flow angle on the compiled RK8 orbit (``steps`` nodes, and
  every other node for the error estimate), plus a floor for round-off and the orbit's phase
  error (n times the period error estimate).
"""
from __future__ import annotations

import math

import casadi as ca
import mpmath
import numpy as np
import sympy as sp

from dmech.solvers._progress import progress
from dmech.solvers._translate import Translator

from ._family import OrbitFamily
from ._results import Check, MelnikovError, Resonance, Verdict

__all__ = ["phi_modes", "tail_fourier", "tail_coefficient", "accumulation_verdict"]


def phi_modes(f, js, nodes: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """phi_j = (1/2 pi) int_0^{2 pi} phi(theta) e^{-i j theta} d theta for j in ``js``, with error estimates.

    ``f``: theta -> phi(theta) evaluable in mpmath (see :func:`_phi_fn`)."""
    js = [int(j) for j in js]
    with mpmath.workdps(40):
        def dft(n):
            th = [2 * mpmath.pi * k / n for k in range(n)]
            fk = [mpmath.mpmathify(f(t)) for t in th]
            return [mpmath.fsum(fk[k] * mpmath.expj(-j * th[k]) for k in range(n)) / n for j in js]
        full, half = dft(nodes), dft(nodes // 2)
        val = np.array([complex(v) for v in full])
        err = np.array([float(abs(a - b)) for a, b in zip(full, half)]) + 1e-35 * max(1.0, float(np.max(np.abs(val))))
    return val, err


def _theta_tail(family: OrbitFamily):
    """model.theta_tail() once per analysis (sympy: not repeated in every query)."""
    if "theta_tail" not in family.maps:
        family.maps["theta_tail"] = family.model.theta_tail()
    return family.maps["theta_tail"]


def _phi_fn(family: OrbitFamily):
    """phi(theta) at the parameter values, as an mpmath function (lambdified once per analysis)."""
    if "phi" not in family.maps:
        tail, _ = _theta_tail(family)
        family.maps["phi"] = sp.lambdify(family.model.theta, sp.sympify(tail.phi).subs(family.params), modules="mpmath")
    return family.maps["phi"]


def _tail_fn(family: OrbitFamily):
    """grad H . a(x) as a CasADi function (x, p) -> scalar (VM: a few evaluations per orbit)."""
    if "tail" not in family.maps:
        tail, _ = _theta_tail(family)
        x, p = ca.SX.sym("x", 2), ca.SX.sym("p", len(family.model.params))
        env = {family.model.x[0]: x[0], family.model.x[1]: x[1], **{s: p[i] for i, s in enumerate(family.model.params)}}
        tr = Translator(env)
        gh = ca.gradient(tr([family.model.hamiltonian]), x)
        family.maps["tail"] = ca.Function("tail", [x, p], [ca.dot(gh, tr(tail.a))])
    return family.maps["tail"]


def tail_fourier(family: OrbitFamily, alpha: float, ns,
                 perr: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """P_n(alpha) for n in ``ns`` along the orbit alpha, their error estimates, and T(alpha).

    ``perr``: the orbit's period error estimate (computed if not given)."""
    ns = np.asarray(ns, dtype=float)
    r = float(family.r_of_alpha(alpha)[0])
    Y = np.array(family.f.orbit_path(r, family.centre, family.e, family.sigma, family.p, family.nu))
    T = float(Y[2, -1])
    x, t = Y[0:2, :-1], Y[2, :-1]                 # psi = 0 .. 2 pi (1 - 1/N): one period, periodic nodes
    n = t.size
    _, g, _ = family.ham(x)
    f = np.stack([g[1], -g[0]])
    u = x - family.centre[:, None]
    w = family.sigma * (u[0] * f[1] - u[1] * f[0]) / np.sum(u * u, axis=0)   # d psi / dt
    F = family.maps.setdefault(("tailmap", n), _tail_fn(family).map(n))
    ua = np.array(F(x, family.p)).ravel() / w                                # grad H . a  dt/dpsi
    E = np.exp(2j * math.pi * np.outer(ns, t) / T)
    dpsi = 2 * math.pi / n
    P = (E @ ua) * dpsi
    Ph = (E[:, ::2] @ ua[::2]) * 2 * dpsi
    perr = float(family.period_error(alpha)[0]) if perr is None else perr
    floor = (1e-14 + 2 * math.pi * ns * perr) * float(np.sum(np.abs(ua)) * dpsi)
    return P, np.abs(P - Ph) + floor, T


def tail_coefficient(family: OrbitFamily, resonance: Resonance, k: int = 1) -> tuple[complex, float]:
    """c_{km} of M^{m/l} at ``resonance`` for g = b + a(x) phi(theta), k m above the degree of b.

    c_{km} = k m phi_{km} P_{kl}: a Fourier coefficient of phi times one of grad H . a along the orbit;
    returns (value, error estimate).
    """
    tail, how = _theta_tail(family)
    z = resonance
    j = k * z.m
    if tail is None:
        raise MelnikovError(f"tail_coefficient needs g = b(x, theta) + a(x) phi(theta): {how}")
    if j <= tail.degree:
        raise MelnikovError(f"mode j = {j} is not above the degree {tail.degree} of the trigonometric-polynomial part "
                            "of g; use subharmonic() for it")
    ph, eph = phi_modes(_phi_fn(family), [j])
    P, eP, _ = tail_fourier(family, z.alpha, [k * z.l])
    c = j * ph[0] * P[0]
    return complex(c), float(j * (abs(ph[0]) * eP[0] + abs(P[0]) * eph[0] + eph[0] * eP[0]))


def accumulation_verdict(family: OrbitFamily, hyp: dict, ev: list, how_inf: str, m_max: int = 12,
                         per_m: int = 3, verbose: bool = False) -> Verdict:
    """The verdict for g with infinitely many theta-modes (see the module docstring); returns a Verdict."""
    model = family.model
    tail, how = _theta_tail(family)
    if tail is None:
        return Verdict("inconclusive",
                       "Inconclusive: g has infinitely many non-zero theta-modes (proved symbolically: "
                       f"{how_inf}), but {how}; the accumulation condition needs c_km != 0 at resonances with "
                       "m -> infinity, and without that factorisation it reduces to no single orbit coefficient "
                       "(the numerical expansion, modes 0..15, cannot show it).", hyp, tuple(ev))
    acc = {"A1": Check(True, f"symbolic: {how}")}
    u = sp.simplify(sum(gi * ai for gi, ai in zip(model.gradient(), tail.a)))
    if u == 0:
        acc["A2"] = Check(False, f"symbolic: grad H . a = 0 for a = {tail.a}: the modes above degree {tail.degree} are "
                                 "tangent to the orbits")
        return Verdict("does not apply",
                       "The theorem does not apply, because no alpha* in the family is an accumulation point of "
                       f"resonances with non-constant M^(m/l): g = b + a(x) phi(theta) with grad H . a = 0 "
                       f"(symbolic), so every mode j > {tail.degree} contributes nothing and M^(m/l) is constant "
                       f"for m > {tail.degree}, as for a trigonometric polynomial of degree {tail.degree}.",
                       {**hyp, **acc}, tuple(ev))
    acc["A2"] = Check(True, f"symbolic: grad H . a = {u} is not identically zero")
    # alpha*: the orbit nearest the end of the range (largest T, slowest decay of P_l) whose period error
    # estimate is at round-off, so that the phase error n * dT/T does not swamp the small coefficients
    al = np.linspace(*family.alpha_range, 9)
    Ts, pe = family.period(al), family.period_error(al)
    good = np.nonzero(pe <= max(1e-14, float(pe.min())))[0]
    a_star = float(al[good[np.argmax(Ts[good])]])
    dT = float(family.period_derivative(a_star)[0])
    T_star = float(family.period(a_star)[0])
    rho = family.nu * T_star / (2 * math.pi)
    acc["A3"] = Check(dT != 0, f"T'(alpha*) = {dT:.6g} at alpha* = {a_star:.10g} (variational equations), so T "
                               f"covers a neighbourhood of T(alpha*) = {T_star:.10g} and for every infinite set of m the "
                               f"resonances l/m (l coprime to m with l/m -> nu T/(2 pi) = {rho:.10g}, which exists for "
                               "all large m) accumulate at alpha* from inside the family")
    ms = [m for m in range(tail.degree + 1, m_max + 1)]
    ph, eph = phi_modes(_phi_fn(family), ms)
    # for each m the l nearest rho* m (T is monotone near alpha*): per_m candidates, solved at once
    want = []
    for m in ms:
        ls = sorted((l for l in range(max(1, int(rho * m) - 3 * per_m), int(rho * m) + 3 * per_m + 2)
                     if math.gcd(l, m) == 1), key=lambda l: abs(l / m - rho))[:per_m]
        want += [(l, m) for l in ls]
    res = family.resonances(pairs=want, verbose=verbose)
    perr = dict(zip([z.alpha for z in res], family.period_error(np.array([z.alpha for z in res])))) if res else {}
    cert, below = [], []
    for m, pm, em in progress(list(zip(ms, ph, eph)), verbose=verbose, desc="accumulation: c_m = m phi_m P_l"):
        if not abs(pm) > 10 * em:
            below.append(m)
            continue
        near = sorted((z for z in res if z.m == m), key=lambda z: abs(z.alpha - a_star))
        for z in near:
            P, eP, _ = tail_fourier(family, z.alpha, [z.l], perr[z.alpha])
            c, err = m * pm * P[0], m * (abs(pm) * eP[0] + abs(P[0]) * em)
            if abs(c) > 10 * err:
                cert.append((m, z, complex(c), float(err)))
                break
        else:
            below.append(m)
    ev.append("c_m = m phi_m P_l at the resonance l/m nearest alpha* (of the " + str(per_m) + " nearest) certified "
              "non-zero (|c_m| > 10 x error estimate): " + ", ".join(
                  f"{z.l}/{m} (alpha = {z.alpha:.8g}): |c| = {abs(c):.3e} +- {err:.1e}" for m, z, c, err in cert))
    if below:
        ev.append(f"not resolved (|c_m| or |phi_m| below 10 x its error estimate) for m in {below}")
    cm = [m for m, *_ in cert]
    dist = [abs(z.alpha - a_star) for _, z, _, _ in cert]
    rate = ""
    if len(cert) >= 2:
        logs = np.log([abs(c) / (m * abs(pm)) for (m, _, c, _), pm in
                       zip(cert, [ph[ms.index(m)] for m in cm])])
        beta = -float(np.polyfit(cm, logs, 1)[0])
        rate = f"; the orbit factor |P_l| decays like e^(-beta m), beta = {beta:.3g}"
    ok = len(cert) >= 3 and cm == list(range(cm[0], cm[0] + len(cm)))
    beyond = ""
    if cert:
        beyond = (f"; for m > {cm[-1]} |c_m| is below double-precision round-off" if cm[-1] < ms[-1] else
                  f"; m > {ms[-1]} not computed (accumulation_m = {ms[-1]})") + \
            ": the non-vanishing for larger m is extrapolated from that decay, not proved"
    acc["A4"] = Check(ok, (f"numerical: c_m != 0 certified at resonances l/m near alpha* for every m in "
                           f"{cm[0]}..{cm[-1]} (distances to alpha* between {min(dist):.2g} and {max(dist):.2g})"
                           if cert else "numerical: no c_m certified non-zero") + rate + beyond)
    hyps = {**hyp, **acc}
    if not ok:
        return Verdict("inconclusive",
                       "Inconclusive: g has infinitely many non-zero theta-modes (proved symbolically) and separates "
                       "as b + a(x) phi(theta), but the coefficients c_m = m phi_m P_l were certified non-zero only "
                       f"for m in {cm} (needed: at least 3 consecutive m); see (A4).", hyps, tuple(ev))
    return Verdict("not integrable",
                   f"Not Bogoyavlenskij-integrable near x^alpha* (alpha* = {a_star:.10g}), because (M1)-(M3) hold and "
                   "alpha* is an accumulation point of resonances with non-constant M^(m/l): g = b(x, theta) + "
                   f"a(x) phi(theta) with phi having infinitely many non-zero modes (symbolic), so for m > "
                   f"{tail.degree} M^(m/l) has the coefficient c_m = m phi_m P_l (P_l the l-th Fourier coefficient "
                   "of grad H . a along the orbit), and such resonances accumulate at alpha* (T'(alpha*) != 0); "
                   f"c_m != 0 is certified numerically for m = {cm[0]}..{cm[-1]} and extrapolated beyond (not "
                   "proved), see (A1)-(A4).", hyps, tuple(ev))
