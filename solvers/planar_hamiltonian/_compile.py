"""CasADi/C functions behind the Melnikov analysis of a :class:`derive.PlanarHamiltonian`.

The unperturbed orbit through x0 = xc + r e is integrated with the *flow angle* psi about the
centre xc as independent variable: psi = sigma * angle(x - xc), d psi/dt = w(x) > 0 on orbits
that are star-shaped about xc (checked: the state carries min_psi of the sine of the angle between
x - xc and the flow). One period is then exactly psi in [0, 2 pi]: the Poincare section is the ray
xc + r e and no event location is needed. The state is

    [x1, x2, t, dx1, dx2, dt, sinmin, S, A, Re Q_j, Im Q_j (j in modes)]

with (dx, dt) the variational equations (so T'(r) = dt(2 pi) for dx(0) = e), Q_j = int_0^T
grad H . g_j(x) e^{i j nu t} dt the Fourier components of the Melnikov integrand, A = the area
integral of div g_0 over the enclosed region (Gauss–Legendre in the radial direction; for
Green's theorem), S = int |grad H| sum_j |g_j| dt (a scale for "is M constant / zero").
Integration: fixed-step explicit Runge–Kutta of order 8 (the 12-stage DOP853 tableau of
Hairer–Nørsett–Wanner, see ``._rk8``, used here without its error estimator), N steps in a ``mapaccum``, generated as C.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dmech.solvers.native._codegen import Library, build_library
from ._rk8 import rk8_tableau
from dmech.solvers._translate import Translator

__all__ = ["MelnikovFunctions", "build_melnikov_functions", "RK8"]

#: The order-8 explicit Runge–Kutta tableau (A, b, c), 12 stages (Dormand–Prince 8(5,3)).
RK8 = rk8_tableau()
N_GAUSS = 24  # radial Gauss–Legendre nodes of the area integral (exact for degree 47 in s)
N_THETA = 32  # theta samples for a numerical Fourier expansion (modes 0..15)
H_STEPS = 4000  # RK8 steps in time along each half of a separatrix


def rk_step(f: ca.Function, y: ca.MX | ca.SX, h, *args):
    """One step of the explicit RK8 for y' = f(y, *args)."""
    A, b, _ = RK8
    ks = []
    for i in range(len(b)):
        yi = y
        for j in range(i):
            if A[i, j] != 0.0:
                yi = yi + h * float(A[i, j]) * ks[j]
        ks.append(f(yi, *args))
    return y + h * sum(float(bi) * k for bi, k in zip(b, ks) if bi != 0.0)


@dataclass
class MelnikovFunctions:
    """The compiled functions and the state layout (see the module docstring)."""

    orbit_end: ca.Function      # (r, xc, e, sigma, p, nu) -> y(2 pi), N steps
    orbit_check: ca.Function    # same with 2N steps (accuracy estimate)
    orbit_path: ca.Function     # (r, xc, e, sigma, p, nu) -> Y (ny x N+1)
    flow: ca.Function           # (x0, L, eps, p, nu) -> (xL, dxL/dx0) of the perturbed system
    ham: ca.Function            # (x, p) -> (H, grad H, Hessian H)
    divg: ca.Function           # (x, p) -> div g_0
    hpath: ca.Function          # (x0, L, h_s, p, nu) -> Z (3 + 2K) x (H_STEPS + 1): separatrix in time + Q_j
    gmodes: ca.Function         # (x, p) -> (2 x 2K): Re g_j, Im g_j side by side
    orders: tuple[int, ...]
    exact_modes: bool
    steps: int
    shoot_steps: int
    library: Library | None

    @property
    def ny(self) -> int:
        return 9 + 2 * len(self.orders)

    def slot(self, name: str) -> int:
        return {"x1": 0, "x2": 1, "t": 2, "dx1": 3, "dx2": 4, "dt": 5, "sinmin": 6, "S": 7, "A": 8}[name]


def _mode_exprs(model, tr: Translator, env: dict) -> tuple[tuple[int, ...], list[tuple[ca.SX, ca.SX]], bool]:
    """Re, Im of g_j(x) as SX pairs of 2-vectors, and whether they are exact."""
    fm = model.fourier_modes()
    if fm.exact:
        orders = fm.orders
        return orders, [(tr(fm.real[j]), tr(fm.imag[j])) for j in orders], True
    theta = model.theta
    samples = []
    for k in range(N_THETA):
        trk = Translator({**env, theta: ca.SX(2 * math.pi * k / N_THETA)})
        samples.append(trk(model.perturbation))
    orders = tuple(range(N_THETA // 2))
    out = []
    for j in orders:
        re = sum((samples[k] * math.cos(2 * math.pi * j * k / N_THETA) for k in range(N_THETA)), ca.SX.zeros(2))
        im = sum((samples[k] * -math.sin(2 * math.pi * j * k / N_THETA) for k in range(N_THETA)), ca.SX.zeros(2))
        out.append((re / N_THETA, im / N_THETA))
    return orders, out, False


def build_melnikov_functions(model, *, steps: int = 400, shoot_steps: int = 1600,
                             backend: str = "c") -> MelnikovFunctions:
    """Build (and, for ``backend='c'``, generate C for, compile and load) the functions.

    Parameters
    ----------
    model : derive.PlanarHamiltonian
    steps : int
        RK8 steps in the flow angle per orbit (the accuracy check uses 2 * steps).
    shoot_steps : int
        RK8 steps in time over the shooting interval 2 pi l / nu.
    backend : {'c', 'vm'}
    """
    npar = len(model.params)
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", npar)
    env = {model.x[0]: x[0], model.x[1]: x[1], **{s: p[i] for i, s in enumerate(model.params)}}
    tr = Translator(env)
    H = tr([model.hamiltonian])
    grad = ca.gradient(H, x)
    hess = ca.jacobian(grad, x)
    ham = ca.Function(f"{model.name}_ham", [x, p], [H, grad, hess], ["x", "p"], ["H", "gradH", "hessH"])
    g0 = model.fourier_modes()
    orders, modes, exact = _mode_exprs(model, tr, env)
    if model.is_autonomous or 0 in orders:
        g0vec = modes[orders.index(0)][0]
    else:
        g0vec = ca.SX.zeros(2)
    div0 = ca.jacobian(g0vec, x)
    divg = ca.Function(f"{model.name}_divg", [x, p], [div0[0, 0] + div0[1, 1]], ["x", "p"], ["divg"])
    del g0

    # -- the orbit right-hand side in the flow angle ------------------------------------------
    ny = 9 + 2 * len(orders)
    y = ca.SX.sym("y", ny)
    xc, sig, nu = ca.SX.sym("xc", 2), ca.SX.sym("sigma"), ca.SX.sym("nu")
    xs, t, dxs = y[0:2], y[2], y[3:5]
    sub = lambda expr: ca.substitute(expr, x, xs)  # noqa: E731
    gH = sub(grad)
    f = ca.vertcat(gH[1], -gH[0])
    u = xs - xc
    uu = ca.dot(u, u)
    w = sig * (u[0] * f[1] - u[1] * f[0]) / uu
    Fx, Ft = f / w, 1 / w
    dFx = ca.jtimes(Fx, xs, dxs)
    dFt = ca.jtimes(Ft, xs, dxs)
    gl_s, gl_w = np.polynomial.legendre.leggauss(N_GAUSS)
    gl_s, gl_w = (gl_s + 1) / 2, gl_w / 2
    area = sum(float(wk * sk) * divg(xc + float(sk) * u, p) for sk, wk in zip(gl_s, gl_w)) * uu
    quad, scale = [], 0
    ngH = ca.sqrt(ca.dot(gH, gH))
    for j, (re, im) in zip(orders, modes):
        re, im = sub(re), sub(im)
        a, b = ca.dot(gH, re), ca.dot(gH, im)
        c, s = ca.cos(j * nu * t), ca.sin(j * nu * t)
        quad += [(a * c - b * s) * Ft, (a * s + b * c) * Ft]
        scale = scale + ngH * ca.sqrt(ca.dot(re, re) + ca.dot(im, im))
    rhs = ca.vertcat(Fx, Ft, dFx, dFt, 0, scale * Ft, area, *quad)
    frhs = ca.Function("rhs", [y, xc, sig, p, nu], [rhs])
    sinang = ca.Function("sinang", [y, xc, sig],
                         [sig * (u[0] * f[1] - u[1] * f[0]) / ca.sqrt(uu * ca.dot(f, f))])

    def orbit_fn(fname: str, n: int, path: bool) -> ca.Function:
        ys, xcs, ss, ps, nus = ca.MX.sym("y", ny), ca.MX.sym("xc", 2), ca.MX.sym("sigma"), ca.MX.sym("p", npar), ca.MX.sym("nu")
        h = 2 * math.pi / n
        y1 = rk_step(frhs, ys, h, xcs, ss, ps, nus)
        y1 = ca.vertcat(y1[:6], ca.fmin(ys[6], sinang(y1, xcs, ss)), y1[7:])
        step = ca.Function(f"{fname}_step", [ys, xcs, ss, ps, nus], [y1])
        acc = step.mapaccum(f"{fname}_acc", n, [0], [0])
        r, xc0, e0, s0, p0, nu0 = (ca.MX.sym("r"), ca.MX.sym("xc", 2), ca.MX.sym("e", 2), ca.MX.sym("sigma"),
                                   ca.MX.sym("p", npar), ca.MX.sym("nu"))
        x0 = xc0 + r * e0
        y0 = ca.vertcat(x0, 0, e0, 0, ca.MX.zeros(ny - 6))
        y0 = ca.vertcat(y0[:6], sinang(y0, xc0, s0), y0[7:])
        Y = acc(y0, ca.repmat(xc0, 1, n), ca.repmat(s0, 1, n), ca.repmat(p0, 1, n), ca.repmat(nu0, 1, n))
        out = ca.horzcat(y0, Y) if path else Y[:, -1]
        return ca.Function(fname, [r, xc0, e0, s0, p0, nu0], [out], ["r", "xc", "e", "sigma", "p", "nu"],
                           ["Y" if path else "y"])

    orbit_end = orbit_fn(f"{model.name}_orbit", steps, False)
    orbit_check = orbit_fn(f"{model.name}_orbit2", 2 * steps, False)
    orbit_path = orbit_fn(f"{model.name}_path", steps, True)

    # -- the perturbed flow in time, for shooting ---------------------------------------------
    th = model.theta
    tsym, eps = ca.SX.sym("t"), ca.SX.sym("eps")
    trp = Translator({**env, **({th: nu * tsym} if th is not None else {})})
    gfull = trp(model.perturbation)
    fp = ca.vertcat(grad[1], -grad[0]) + eps * gfull
    z = ca.vertcat(x, tsym)
    fz = ca.Function("fz", [z, eps, p, nu], [ca.vertcat(fp, 1)])
    zs, Ls, es, ps, nus = ca.MX.sym("z", 3), ca.MX.sym("L"), ca.MX.sym("eps"), ca.MX.sym("p", npar), ca.MX.sym("nu")
    hs = ca.MX.sym("h")
    fstep = ca.Function(f"{model.name}_fstep", [zs, hs, es, ps, nus], [rk_step(fz, zs, hs, es, ps, nus)])
    facc = fstep.mapaccum(f"{model.name}_facc", shoot_steps, [0], [0])
    x0 = ca.MX.sym("x0", 2)
    n = shoot_steps
    Z = facc(ca.vertcat(x0, 0), ca.repmat(Ls / n, 1, n), ca.repmat(es, 1, n), ca.repmat(ps, 1, n), ca.repmat(nus, 1, n))
    xL = Z[0:2, -1]
    flow = ca.Function(f"{model.name}_flow", [x0, Ls, es, ps, nus], [xL, ca.jacobian(xL, x0)],
                       ["x0", "L", "eps", "p", "nu"], ["xL", "J"])

    # -- the separatrix in time, with the Fourier components of the homoclinic Melnikov integral --
    # z = [x1, x2, t, Re Q_j, Im Q_j], Q_j(t) = int_0^t grad H . g_j(x) e^{i j nu t} dt. After each RK8
    # step x is projected back onto H = h_s (one Newton step along grad H): that removes the drift
    # along the unstable direction which integrating towards a saddle otherwise amplifies like e^{lambda t}.
    zq = ca.SX.sym("z", 3 + 2 * len(orders))
    xq, tq = zq[0:2], zq[2]
    gq = ca.substitute(grad, x, xq)
    qrhs = []
    for j, (re, im) in zip(orders, modes):
        re, im = ca.substitute(re, x, xq), ca.substitute(im, x, xq)
        a, b = ca.dot(gq, re), ca.dot(gq, im)
        c, sn = ca.cos(j * nu * tq), ca.sin(j * nu * tq)
        qrhs += [a * c - b * sn, a * sn + b * c]
    fq = ca.Function("fq", [zq, p, nu], [ca.vertcat(gq[1], -gq[0], 1, *qrhs)])
    hsym = ca.SX.sym("hs")
    zs_, hs_, ps_, nus_, hss = ca.MX.sym("z", zq.numel()), ca.MX.sym("h"), ca.MX.sym("p", npar), ca.MX.sym("nu"), ca.MX.sym("hs")
    z1 = rk_step(fq, zs_, hs_, ps_, nus_)
    proj = ca.Function("proj", [x, p, hsym], [x - (H - hsym) * grad / ca.dot(grad, grad)])
    z1 = ca.vertcat(proj(z1[0:2], ps_, hss), z1[2:])
    hstep = ca.Function(f"{model.name}_hstep", [zs_, hs_, ps_, nus_, hss], [z1])
    hacc = hstep.mapaccum(f"{model.name}_hacc", H_STEPS, [0], [0])
    x0h, Lh = ca.MX.sym("x0", 2), ca.MX.sym("L")
    z0h = ca.vertcat(x0h, ca.MX.zeros(zq.numel() - 2))
    Zh = hacc(z0h, ca.repmat(Lh / H_STEPS, 1, H_STEPS), ca.repmat(ps_, 1, H_STEPS), ca.repmat(nus_, 1, H_STEPS),
              ca.repmat(hss, 1, H_STEPS))
    hpath = ca.Function(f"{model.name}_hpath", [x0h, Lh, hss, ps_, nus_], [ca.horzcat(z0h, Zh)],
                        ["x0", "L", "h_s", "p", "nu"], ["Z"])
    gm = ca.horzcat(*[ca.horzcat(re, im) for re, im in modes])
    gmodes = ca.Function(f"{model.name}_gmodes", [x, p], [ca.densify(gm)], ["x", "p"], ["G"])

    funcs = [orbit_end, orbit_check, orbit_path, flow, ham, divg, hpath, gmodes]
    lib = None
    if backend == "c":
        lib = build_library(funcs, f"{model.name}_melnikov",
                            manifest={"scheme": "melnikov orbit family (RK8 in the flow angle)",
                                      "steps": steps, "shoot_steps": shoot_steps, "modes": list(orders),
                                      "reference": "docs/melnikov.md"})
        funcs = [lib.external(fn.name()) for fn in funcs]
    elif backend != "vm":
        raise ValueError(f"backend must be 'c' or 'vm', got {backend!r}")
    return MelnikovFunctions(*funcs, orders=tuple(orders), exact_modes=exact, steps=steps,
                             shoot_steps=shoot_steps, library=lib)
