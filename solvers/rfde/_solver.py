"""Mild solutions of linear RFDEs: Gauss collocation on a mesh aligned with the delays, in C.

Method of steps with a uniform step h that divides every point delay r_j = m_j h, every kernel
width and every jump of the history and the forcing. Then every breaking point (a jump shifted
by sums of delays) is a mesh point and the solution is smooth inside every step. Each step is
s-stage Gauss--Legendre collocation (order 2s at mesh points, s + 1 for the continuous
collocation polynomial, which is the dense output used for delayed values):

    K_i = A0 Y_i + sum_j A_j Y_{k - m_j, i} + sum_d W_{d,i} coef_{k-d} + H_{k,i} + f(t_k + c_i h),
    Y_i = x_k + h sum_l a_il K_l,    x_{k+1} = x_k + h sum_l b_l K_l,

where on a mesh aligned with r_j the delayed stage values are exactly the stage values
Y_{k - m_j} of an earlier step, coef_j = (x_j, K_j) describes the collocation polynomial of step
j, W_d are the kernel's quadrature weights against it (exact at the kernel's own jumps), and
H_k is the history's contribution (only for t < r), integrated piece by piece.

The step, its preparation and the kernel weights are CasADi Functions translated from the
model's sympy (``Translator``), generated to C with a driver that loops over the steps
(``build_library``); one library per model and stage count, whatever h and the parameters.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Mapping

import casadi as ca
import numpy as np
import sympy as sp

from dmech.derive._model import ModelError
from dmech.derive._rfde import History, LinearRFDE, integrability_problem, split_pieces, breakpoints

from dmech.derive._errors import DmechError, no_strings
from dmech.solvers._cache import BoundedCache
from dmech.solvers._checks import positive_int, positive_real, step_size
from dmech.solvers._params import bind_params, real_array
from dmech.solvers._translate import Translator
from dmech.solvers.native._codegen import build_library
from dmech.solvers.native._templates import render

__all__ = ["RFDESolver", "RFDESolution", "FundamentalMatrix", "compile_rfde", "solve_rfde",
           "fundamental_matrix", "collocation", "RFDEError"]

_D = ctypes.POINTER(ctypes.c_double)
_L = ctypes.POINTER(ctypes.c_longlong)


class RFDEError(DmechError, RuntimeError):
    """Non-finite values: in the compiled loop, or in the history where the solver evaluates it."""


# -- collocation data ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Collocation:
    """s-stage Gauss--Legendre collocation: nodes c, matrix A, weights b, dense-output polynomials.

    ``beta[l]`` is int_0^sigma l_l (Lagrange basis on c), so the collocation polynomial on a step
    is u(t_k + sigma h) = x_k + h sum_l beta_l(sigma) K_l.
    """

    s: int
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    beta: tuple

    def dense(self, sigma: np.ndarray) -> np.ndarray:
        """beta_l(sigma) for every sigma, shape (len(sigma), s)."""
        return np.stack([p(sigma) for p in self.beta], axis=-1)


def collocation(s: int) -> Collocation:
    """Gauss--Legendre collocation with s stages (order 2s at the nodes, s+1 in between)."""
    if s not in (2, 3, 4):
        raise ValueError(f"stages must be 2, 3 or 4 (orders 4, 6, 8 at mesh points), got {s!r}")
    z, _ = np.polynomial.legendre.leggauss(s)
    c = (z + 1) / 2
    beta = []
    for m in range(s):
        others = np.delete(c, m)
        P = np.polynomial.Polynomial.fromroots(others) / np.prod(c[m] - others)
        beta.append(P.integ(lbnd=0))
    A = np.array([[beta[m](ci) for m in range(s)] for ci in c])
    b = np.array([beta[m](1.0) for m in range(s)])
    return Collocation(s, c, A, b, tuple(beta))


# -- binding parameter values -----------------------------------------------------------------------
def bind_values(model: LinearRFDE, params: Mapping | None) -> tuple[dict, np.ndarray]:
    no_strings(list(dict(params or {}).values()), "parameter values")  # keys may be names
    by_name, vec = bind_params(model.params, params, repr(model.name))
    problems = []
    # floats become the rationals of their shortest repr (0.1 -> 1/10): exact alignment checks, and
    # much faster than nsimplify
    values = {p: sp.Rational(repr(float(by_name[str(p)]))) if isinstance(by_name[str(p)], (float, np.floating))
              else sp.sympify(by_name[str(p)]) for p in model.params}
    for what, r in [*[(f"delay r_{j + 1}", r) for j, (r, _) in enumerate(model.delays)],
                    *[(f"kernel width w_{k + 1}", w) for k, (_, _, w) in enumerate(model.distributed)]]:
        v = r.subs(values)
        if not (v.is_number and v > 0):
            problems.append(f"{what} = {r} evaluates to {v}; it must be positive")
    for k, (B, th, w) in enumerate(model.distributed):  # kernels with parameters: integrable at these values?
        if B.free_symbols - {th} and not problems:
            for b in B.subs(values):
                msg = integrability_problem(b, th, w.subs(values))
                if msg:
                    problems.append(f"distributed[{k}] kernel entry {b} {msg}")
    if problems:
        raise ModelError(f"params for {model.name!r}", problems)
    return values, vec


def _num(M: sp.Matrix, values: Mapping) -> np.ndarray:
    return np.array(M.subs(values).evalf(), dtype=float)


# -- mesh aligned with the delays -------------------------------------------------------------------
def _commensurate(quantities: dict[str, sp.Expr], h: float) -> list[str]:
    """Problems: quantities (name -> positive number) that are not integer multiples of h."""
    bad = []
    for name, q in quantities.items():
        m = float(q) / h
        if abs(m - round(m)) > 1e-9 * max(1.0, m) or round(m) < 1:
            bad.append(f"{name} = {q}")
    return bad


def _suggest_h(quantities: dict[str, sp.Expr]) -> str:
    fr = []
    for q in quantities.values():
        q = sp.nsimplify(q, rational=True) if q.is_Float else q
        if not q.is_Rational:
            return (f"{q} is irrational relative to the others; this solver needs commensurate delays (an aligned "
                    "mesh): use solvers.solve_rfde_general for arbitrary point delays, or approximate them by rationals")
        fr.append(Fraction(int(q.p), int(q.q)))
    g = fr[0]
    for f in fr[1:]:
        g = Fraction(math.gcd(g.numerator * f.denominator, f.numerator * g.denominator), g.denominator * f.denominator)
    return f"use h = {g}/N for a positive integer N"


def check_h_T(h, T, where: str) -> tuple[float, int]:
    """(h, steps to reach T) from a step and a final time, both positive and finite (an exact sympy
    number is read as its float); a ModelError for ``where`` listing every problem otherwise."""
    problems = []
    try:
        h = step_size(h, "h")
    except ValueError as exc:
        problems.append(str(exc))
    if isinstance(T, sp.Basic) and T.is_number and T.is_real:
        T = float(T)
    try:
        T = positive_real(T, "T")
    except ValueError as exc:
        problems.append(str(exc) + ("; solve on a finite interval [0, T]" if T == math.inf else ""))
    if problems:
        raise ModelError(where, problems)
    return h, int(math.ceil(T / h - 1e-9))


# -- the compiled solver ----------------------------------------------------------------------------
class RFDESolver:
    """A linear RFDE compiled to C: collocation step, kernel weights and the step loop.

    Build with :func:`compile_rfde`. ``solve`` gives the mild solution for a history in M^p,
    ``fundamental_matrix`` the solution X with X(0) = I, X = 0 on [-r, 0).
    """

    def __init__(self, model: LinearRFDE, stages: int = 3, quad: int | None = None):
        if not isinstance(model, LinearRFDE):
            raise TypeError(f"compile_rfde expects a derive.LinearRFDE, got {type(model).__name__}")
        self.model, self.stages = model, stages
        self.tab = collocation(stages)
        self.quad = quad or stages + 4
        n, s, J = model.n, stages, len(model.delays)
        self._sizes = (n, s, J)
        funcs = self._functions()
        name = f"{model.name}_rfde{s}"
        self.library = build_library(funcs, name, extra_sources={f"{name}_run.c": driver_source(name, n, s, J)},
                                     manifest={"scheme": f"Gauss collocation, {s} stages, for linear RFDEs",
                                               "reference": "docs/delay_equations.md"})
        self._name = name
        f = getattr(self.library.cdll, f"{name}_run")
        f.restype = ctypes.c_longlong
        # arrays are passed as raw addresses (ndarray.ctypes.data): data_as() costs ~5 us per array
        vp = ctypes.c_void_p
        f.argtypes = [ctypes.c_longlong, ctypes.c_longlong, vp, ctypes.c_longlong, vp, vp, vp,
                      ctypes.c_double, ctypes.c_double, vp, vp, vp]
        self._run = f
        self._memo: BoundedCache[dict] = BoundedCache(64)   # prepared solves, by content

    def __repr__(self) -> str:
        return f"RFDESolver({self.model.name!r}, stages={self.stages}, library={self.library.path})"

    def __reduce__(self):  # another process re-opens the library by content hash (rebuilt if absent)
        return (compile_rfde, (self.model, self.stages))

    # CasADi Functions: prep(p, h) -> (G, Minv); wts(p, h, d) -> W_d; step(...) -> (x_next, K, Y)
    def _functions(self) -> list[ca.Function]:
        m, tab = self.model, self.tab
        n, s, J = self._sizes
        sn, cn = s * n, (s + 1) * n
        p = ca.SX.sym("p", len(m.params))
        h, d, t = ca.SX.sym("h"), ca.SX.sym("d"), ca.SX.sym("t")
        env = {sym: p[i] for i, sym in enumerate(m.params)}
        T = Translator(env)

        def mat(M: sp.Matrix) -> ca.SX:
            return ca.reshape(T(list(M.T)), M.rows, M.cols)  # sympy is row-major, SX reshape column-major

        A0 = mat(m.A0)
        Aj = [mat(A) for _, A in m.delays]
        # kernel weights W_d (sn x cn): sum over the kernel's smooth pieces, Gauss quadrature in sigma
        zq, wq = np.polynomial.legendre.leggauss(self.quad)
        zq, wq = (zq + 1) / 2, wq / 2
        W = ca.SX.zeros(sn, cn)
        for B, th, w in m.distributed:
            pieces = split_pieces(B, th, -w, sp.S.Zero) if w.is_number else [(-w, sp.S.Zero, B)]
            for a, b_, Bp in pieces:
                thv = ca.SX.sym("theta")
                Bf = ca.Function("B", [thv, p], [ca.reshape(Translator(env | {th: thv})(list(Bp.T)), n, n)])
                ta, tb = T([a])[0], T([b_])[0]
                for i in range(s):
                    lo = ca.fmax(0, tab.c[i] + d + ta / h)
                    hi = ca.fmin(1, tab.c[i] + d + tb / h)
                    L = ca.fmax(0, hi - lo)
                    for q in range(self.quad):
                        sig = lo + L * zq[q]
                        # if_else: a kernel evaluated outside its piece (empty range) must not leak NaN
                        Bq = ca.if_else(L > 0, Bf((sig - tab.c[i] - d) * h, p) * (wq[q] * L * h), 0)
                        W[i * n:(i + 1) * n, 0:n] += Bq
                        for l in range(s):
                            bl = tab.beta[l]
                            beta_val = sum(float(cf) * sig**e for e, cf in enumerate(bl.coef))
                            W[i * n:(i + 1) * n, (l + 1) * n:(l + 2) * n] += Bq * (h * beta_val)
        wts = ca.Function(f"{self._nm()}_wts", [p, h, d], [ca.densify(W)], ["p", "h", "d"], ["W"])
        W0 = wts(p, h, 0)
        Mmat = ca.SX.eye(sn) - h * ca.kron(ca.SX(tab.A), A0) - W0[:, n:]
        Minv = ca.solve(Mmat, ca.SX.eye(sn))
        G = Minv @ (ca.kron(ca.SX.ones(s, 1), A0) + W0[:, :n])
        prep = ca.Function(f"{self._nm()}_prep", [p, h], [ca.densify(G), ca.densify(Minv)], ["p", "h"], ["G", "Minv"])
        # the step
        x = ca.SX.sym("x", n)
        Yd = [ca.SX.sym(f"Y{j + 1}", sn) for j in range(J)]
        S, H, fs = ca.SX.sym("S", sn), ca.SX.sym("H", sn), ca.SX.sym("fs")
        Gs, Ms = ca.SX.sym("G", sn, n), ca.SX.sym("Minv", sn, sn)
        Tt = Translator(env | {m.t: t})
        fvec = []
        for i in range(s):
            Tt.memo.clear()
            Tt.env[m.t] = t + tab.c[i] * h
            fvec.append(Tt(list(m.forcing)))
        rest = S + H + fs * ca.vertcat(*fvec)
        for j in range(J):
            rest += ca.kron(ca.SX.eye(s), Aj[j]) @ Yd[j]
        K = Gs @ x + Ms @ rest
        xn = x + h * ca.kron(ca.SX(tab.b.reshape(1, -1)), ca.SX.eye(n)) @ K
        Y = ca.repmat(x, s, 1) + h * ca.kron(ca.SX(tab.A), ca.SX.eye(n)) @ K
        ins = [x, t, *Yd, S, H, Ms, Gs, p, h, fs]  # outputs densified: the C driver reads dense blocks
        names = ["x", "t", *[f"Y{j + 1}" for j in range(J)], "S", "H", "Minv", "G", "p", "h", "fs"]
        step = ca.Function(f"{self._nm()}_step", ins, [ca.densify(v) for v in (xn, K, Y)], names, ["x_next", "K", "Y"])
        self.step_function, self.weights_function, self.prepare_function = step, wts, prep
        return [prep, wts, step]

    def _nm(self) -> str:
        return f"{self.model.name}_rfde{self.stages}"

    # -- mesh and history ----------------------------------------------------------------------
    def mesh(self, history: History, h: float, values: Mapping) -> dict:
        """Delay step counts m_j, kernel widths in steps, and M = r / h; checks the alignment."""
        no_strings(list(dict(values).values()), "mesh values")   # .subs would run a string as code
        m = self.model
        q: dict[str, sp.Expr] = {}
        for j, (r, _) in enumerate(m.delays):
            q[f"delay r_{j + 1}"] = r.subs(values)
        for k, (B, th, w) in enumerate(m.distributed):
            wv = w.subs(values)
            q[f"kernel width w_{k + 1}"] = wv
            for c in {pt for e in B.subs(values) for pt in breakpoints(e, th) if pt.is_number and -wv < pt < 0}:
                q[f"kernel jump at theta = {c}"] = -c
        r = max(q[k] for k in q if k.startswith(("delay", "kernel width")))
        for c in history.breakpoints():
            if c.is_number and -r < c < 0:
                q[f"history jump at theta = {c}"] = -c
        for c in {pt for e in m.forcing.subs(values) for pt in breakpoints(e, m.t) if pt.is_number and pt > 0}:
            q[f"forcing jump at t = {c}"] = c
        bad = _commensurate(q, h)
        if bad:
            raise ModelError(f"mesh for {m.name!r} with h = {h}", [
                f"h must divide every delay, kernel width and jump so that all breaking points are mesh "
                f"points; not a multiple of h: {', '.join(bad)}. {_suggest_h(q)}"])
        mdel = [int(round(float(q[f"delay r_{j + 1}"]) / h)) for j in range(len(m.delays))]
        mB = max([int(round(float(q[f"kernel width w_{k + 1}"]) / h)) for k in range(len(m.distributed))], default=0)
        return {"mdel": mdel, "mB": mB, "M": max(mdel + [mB]), "r": float(r)}

    def history_term(self, history: History, h: float, M: int, values: Mapping, segs=None) -> np.ndarray:
        """H_{k,i} (M, s, n): what the history contributes at the stage times (k + c_i) h < r."""
        no_strings(list(dict(values).values()), "history_term values")
        m, tab, n = self.model, self.tab, self.model.n
        tau = ((np.arange(M)[:, None] + tab.c[None, :]) * h).reshape(-1)  # (M s,)
        H = np.zeros((tau.size, n))
        segs = segs or numeric_history(history, values, m.r(values), n)

        def phi(arg):  # arg: any shape, all in [-r, 0)
            out = np.zeros(arg.shape + (n,))
            for a, b, f in segs:
                sel = (arg >= a) & (arg < b)
                if sel.any():
                    out[sel] = f(arg[sel])
            return out

        for r_j, A in m.delays:
            rj = float(r_j.subs(values))
            sel = tau < rj
            H[sel] += phi(tau[sel] - rj) @ _num(A, values).T
        zq, wq = np.polynomial.legendre.leggauss(2 * self.quad)
        for B, th, w in m.distributed:
            wv = float(w.subs(values))
            for ka, kb, Bp in split_pieces(B.subs(values), th, -sp.sympify(w).subs(values), sp.S.Zero):
                Bf = _mat_fn(Bp, th, n)
                for a, b, _ in segs:  # s = tau + theta in [a, b): theta in [a - tau, b - tau)
                    lo = np.maximum(max(float(ka), -wv), a - tau)
                    hi = np.minimum(min(float(kb), 0.0), np.minimum(b - tau, -tau))
                    L = hi - lo
                    sel = L > 0
                    if not sel.any():
                        continue
                    thq = lo[sel, None] + L[sel, None] * (zq[None, :] + 1) / 2  # (rows, q), inside both pieces
                    vals = np.einsum("tqij,tqj->tqi", Bf(thq), phi(tau[sel, None] + thq))
                    H[sel] += np.einsum("tqi,q->ti", vals, wq) * (L[sel] / 2)[:, None]
        return H.reshape(M, tab.s, n)

    # -- running -------------------------------------------------------------------------------
    def _check_h(self, h, T):
        """(h, number of steps) for a run on [0, T]; ModelError naming every bad argument."""
        if type(h) is float and type(T) in (int, float) and 0 < h < math.inf and 0 < T < math.inf:  # fast path
            return h, int(math.ceil(T / h - 1e-9))
        return check_h_T(h, T, "solve_rfde")

    def _loop(self, x0, H, mesh, p, h, N, fs, prep: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        n, s, _ = self._sizes
        M = mesh["M"]
        X = np.empty((N + 1, n))
        Y = np.zeros((M + N, s * n))
        C = np.zeros((M + N, (s + 1) * n))
        if prep is None:
            Hc = np.ascontiguousarray(H.reshape(-1) if H.size else np.zeros(1))
            md = np.array(mesh["mdel"] + [0], dtype=np.longlong)
            pc = np.ascontiguousarray(p if p.size else np.zeros(1))
            x0c = np.ascontiguousarray(x0, dtype=float)
        else:
            Hc, md, pc, x0c = prep["Hc"], prep["md"], prep["p"], prep["x0"]
        addr = prep["addr"] if prep is not None else [a.ctypes.data for a in (md, x0c, Hc, pc)]
        fail = self._run(N, M, addr[0], mesh["mB"], addr[1], addr[2], addr[3], h, fs,
                         X.ctypes.data, Y.ctypes.data, C.ctypes.data)
        if fail == -2:
            raise MemoryError("the compiled RFDE loop could not allocate its work arrays")
        if fail >= 0:
            raise RFDEError(f"{self.model.name}: non-finite values at step {fail} (t = {fail * h:.6g}); "
                            "check the parameters, history and forcing")
        return X, C[M:].reshape(N, s + 1, n)

    def solve(self, history: History, T: float, h: float, params: Mapping | None = None, *,
              forced: bool = True) -> "RFDESolution":
        """The mild solution on [0, T] (T rounded up to a mesh point) for a history in M^p.

        Parameters
        ----------
        history : derive.History
            Value at 0 and L^p segment on [-r, 0). Each smooth piece of the segment must be
            finite on its closed interval (a bounded history).
        T : float
        h : float
            Step; must divide every delay, kernel width and history/forcing jump.
        params : dict
            Values of every model parameter (keys Symbols or names).
        forced : bool
            False drops the forcing: x(t; phi, 0), the T(t) phi part of variation of constants.

        Raises
        ------
        RFDEError
            A history piece that is not finite at an end of its interval (e.g. 1/theta at 0),
            a non-finite value0, or non-finite values in the loop.

        Notes
        -----
        Everything symbolic (checks, parameter binding, mesh, the history's contribution, x(0))
        is done once per (history, h, parameter values) and memoised; a repeated call does only
        the C loop and the wrapping of its outputs (no sympy).
        """
        h, N = self._check_h(h, T)
        prep = self._prepared(history, h, params)
        X, C = self._loop(prep["x0"], prep["H"], prep["mesh"], prep["p"], h, N, 1.0 if forced else 0.0, prep)
        return RFDESolution(self, h, X, C, history, prep["values"], prep["mesh"], prep["segs"], prep["x0"])

    def _prepared(self, history: History, h: float, params: Mapping | None) -> dict:
        """The symbolic preparation of a solve, memoised by (history content, h, parameter values)."""
        try:
            # by name, as bind_params binds them (Symbol.name is a plain attribute; str() costs ~20 us);
            # the type too: True == 1 as a key, but a bool is refused as a parameter value
            key = (history.content_key, h,
                   frozenset((getattr(k, "name", k), type(v), v) for k, v in (params or {}).items()))
            hash(key)
        except (TypeError, AttributeError):  # unhashable values (arrays), or not a History: no memo
            return self._prepare(history, h, params)
        return self._memo.get(key, lambda: self._prepare(history, h, params))

    def _prepare(self, history: History, h: float, params: Mapping | None) -> dict:
        self.model.check_history(history)
        values, p = bind_values(self.model, params)
        mesh = self.mesh(history, h, values)
        segs = numeric_history(history, values, self.model.r(values), self.model.n)
        prep = {"values": values, "p": np.ascontiguousarray(p if p.size else np.zeros(1)),
                "mesh": mesh, "segs": segs, "H": self.history_term(history, h, mesh["M"], values, segs),
                "x0": np.ascontiguousarray(np.array(history.value0.subs(values).evalf(), dtype=float).reshape(-1)),
                "md": np.array(mesh["mdel"] + [0], dtype=np.longlong)}
        if not np.all(np.isfinite(prep["x0"])):
            raise RFDEError(f"{self.model.name}: the history's value at 0, value0 = {list(history.value0)}, is "
                            f"{prep['x0'].tolist()} at these parameters; it must be finite")
        if not np.all(np.isfinite(prep["H"])):   # e.g. a distributed kernel times the history overflowing
            raise RFDEError(f"{self.model.name}: the history's contribution to the first steps (t < r) is not finite "
                            f"at the quadrature nodes used (h = {h}); check the history segment and the kernels")
        prep["Hc"] = np.ascontiguousarray(prep["H"].reshape(-1) if prep["H"].size else np.zeros(1))
        prep["addr"] = [prep[k].ctypes.data for k in ("md", "x0", "Hc", "p")]  # the arrays live in prep
        return prep

    def fundamental_matrix(self, T: float, h: float, params: Mapping | None = None) -> "FundamentalMatrix":
        """X(t) on [0, T]: columns solve x' = L x_t with history (e_i at 0, zero on [-r, 0))."""
        n = self.model.n
        h, N = self._check_h(h, T)
        values, p = bind_values(self.model, params)
        th = sp.Symbol("theta")
        zero = History(value0=sp.zeros(n, 1), segment=sp.zeros(n, 1), theta=th)
        mesh = self.mesh(zero, h, values)
        H = np.zeros((mesh["M"], self.stages, n))
        cols = []
        for i in range(n):
            X, C = self._loop(np.eye(n)[i], H, mesh, p, h, N, 0.0)
            cols.append(RFDESolution(self, h, X, C, History(value0=sp.eye(n)[:, i], segment=sp.zeros(n, 1), theta=th),
                                     values, mesh))
        return FundamentalMatrix(cols)


def numeric_history(history: History, values: Mapping, r: sp.Expr, n: int) -> list:
    """[(a, b, numpy function)] for the smooth pieces of the history's L^p part on [-r, 0).

    Each piece must be finite on its closed interval [a, b], checked numerically at both ends
    (RFDEError otherwise): the solver samples the history at interior nodes only, so an
    unbounded piece such as 1/theta (not integrable) would give finite numbers that depend on h.
    """
    out = []
    for a, b, e in history.pieces(r):
        e = e.subs(values)
        f = _vec_fn(e, history.theta, n)
        ends = np.array([float(a), float(b)])
        with np.errstate(all="ignore"):
            v = f(ends)   # (2, n)
        bad = np.argwhere(~np.isfinite(v))
        if bad.size:
            j, i = bad[0]
            raise RFDEError(f"the history segment[{i}] = {e[i]} is {v[j, i]} at theta = {ends[j]:g}, an end of its "
                            f"smooth piece [{ends[0]:g}, {ends[1]:g}) of [-r, 0). The segment must be real and finite "
                            "on the closed interval of each piece: the solver samples it inside the pieces, where an "
                            "unbounded segment such as 1/theta gives finite numbers that depend on h. Give a bounded "
                            "real segment")
        out.append((float(a), float(b), f))
    return out


def fill_history(functions: list, flat: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fill ``out`` at the times flat < 0 from the history's pieces [(a, b, f)]; return that mask."""
    neg = flat < 0
    for a, b, f in functions:
        sel = neg & (flat >= a) & (flat < b)
        if sel.any():
            out[sel] = f(flat[sel])
    return neg


def _vec_fn(e: sp.Matrix, var, n):
    f = sp.lambdify(var, list(e), "numpy")
    return lambda x: np.stack([np.broadcast_to(np.asarray(v, dtype=float), x.shape) for v in f(x)], axis=-1)


def _mat_fn(e: sp.Matrix, var, n):
    f = sp.lambdify(var, list(e), "numpy")
    return lambda x: np.stack([np.broadcast_to(np.asarray(v, dtype=float), x.shape) for v in f(x)],
                              axis=-1).reshape(x.shape + (n, n))


@dataclass
class RFDESolution:
    """A mild solution on the mesh t_k = k h, with the collocation polynomial as dense output.

    Attributes
    ----------
    t : ndarray (N+1,)
        Mesh.
    x : ndarray (N+1, n)
        Values at the mesh points (order 2s).
    coef : ndarray (N, s+1, n)
        (x_k, K_k) for each step: u(t_k + sigma h) = x_k + h sum_l beta_l(sigma) K_kl.
    """

    solver: RFDESolver
    h: float
    x: np.ndarray
    coef: np.ndarray
    history: History
    values: dict
    mesh: dict
    history_functions: list | None = field(default=None, repr=False)
    x0: np.ndarray | None = field(default=None, repr=False)
    t: np.ndarray = field(init=False)

    def __post_init__(self):
        self.t = np.arange(len(self.x)) * self.h
        m = self.solver.model
        if self.history_functions is None:
            self.history_functions = numeric_history(self.history, self.values, m.r(self.values), m.n)
        self._hist = self.history_functions
        if self.x0 is None:
            self.x0 = np.array(self.history.value0.subs(self.values).evalf(), dtype=float).reshape(-1)
        self._x0 = self.x0

    @property
    def T(self) -> float:
        return float(self.t[-1])

    def __reduce__(self):  # the history's numpy functions are lambdified closures: rebuilt on load
        return (RFDESolution, (self.solver, self.h, self.x, self.coef, self.history, self.values, self.mesh,
                               None, self.x0))

    def __call__(self, tt) -> np.ndarray:
        """x at times tt (any shape; result shape tt.shape + (n,)): history for t < 0, phi(0) at 0.

        Raises ValueError for a time outside [-r, T] (or NaN).
        """
        tt = real_array(tt, "t")
        flat = tt.reshape(-1)
        n = self.x.shape[1]
        out = np.zeros((flat.size, n))
        self._check_range(flat)
        neg = fill_history(self._hist, flat, out)
        pos = ~neg
        if pos.any():
            tp = flat[pos] / self.h
            k = np.clip(np.floor(tp).astype(int), 0, len(self.coef) - 1)
            sig = tp - k
            beta = self.solver.tab.dense(sig)  # (m, s)
            C = self.coef[k]
            out[pos] = C[:, 0] + self.h * np.einsum("ml,mli->mi", beta, C[:, 1:])
        return out.reshape(tt.shape + (n,))

    def _check_range(self, flat: np.ndarray) -> None:
        """ValueError unless every time lies in [-r, T]: the history covers [-r, 0], the solution [0, T]."""
        r = self.mesh["r"]
        bad = flat[~((flat >= -r * (1 + 1e-12) - 1e-12) & (flat <= self.T * (1 + 1e-12) + 1e-12))]
        if bad.size:
            raise ValueError(f"t = {bad[0]} is outside [-r, T] = [{-r}, {self.T}]: the history is defined on "
                             "[-r, 0] and the solution was computed on [0, T] (solve with a larger T for later times)")

    def segment(self, t: float, theta: np.ndarray) -> np.ndarray:
        """The history segment x_t(theta) = x(t + theta) at the given theta in [-r, 0)."""
        return self(t + np.asarray(theta, dtype=float))


@dataclass
class FundamentalMatrix:
    """X(t): X(0) = I, X = 0 on [-r, 0); ``X(tt)`` has shape tt.shape + (n, n)."""

    columns: list

    @property
    def h(self) -> float:
        return self.columns[0].h

    @property
    def T(self) -> float:
        return self.columns[0].T

    def __call__(self, tt) -> np.ndarray:
        tt = real_array(tt, "t")
        self.columns[0]._check_range(tt.reshape(-1))   # X = 0 on [-r, 0) only; undefined before -r
        out = np.stack([c(np.maximum(tt, 0.0)) for c in self.columns], axis=-1)  # column i = X e_i
        return np.where((tt < 0)[..., None, None], 0.0, out)


def driver_source(name: str, n: int, s: int, J: int) -> str:
    """The C loop (template ``rfde_driver.c``): kernel weights once, then per step the convolution with
    the past and the step. ``name`` names the CasADi functions (``<name>_prep``, ``_wts``, ``_step``)."""
    delayed = "".join(f"    arg[{2 + j}] = Y + (M + k - mdel[{j}]) * SN;\n" for j in range(J))
    return render("rfde_driver.c", prefix=name, n=n, sn=s * n, cn=(s + 1) * n, nj=J, delayed_arguments=delayed)


_SOLVERS: BoundedCache[RFDESolver] = BoundedCache(32)   # by (model content, stages)


def compile_rfde(model: LinearRFDE, stages: int = 3) -> RFDESolver:
    """Compile ``model`` (C via CasADi, cached by content hash; reused for every h and params).

    Parameters
    ----------
    model : derive.LinearRFDE
    stages : int
        Gauss--Legendre stages s: order 2s at mesh points, s + 1 for the dense output.
    """
    if not isinstance(model, LinearRFDE):
        raise TypeError(f"compile_rfde expects a derive.LinearRFDE, got {type(model).__name__}")
    stages = positive_int(stages, "stages")
    return _SOLVERS.get((model.content_key, stages), lambda: RFDESolver(model, stages))


def solve_rfde(model: LinearRFDE, history: History, T: float, h: float, params: Mapping | None = None,
               stages: int = 3, forced: bool = True) -> RFDESolution:
    """Mild solution of ``model`` for ``history`` on [0, T]; see :meth:`RFDESolver.solve`.

    Examples
    --------
    >>> import sympy as sp
    >>> from dmech import derive, solvers
    >>> a, th = sp.symbols("a theta")
    >>> m = derive.LinearRFDE(A0=[[0]], delays=[(1, [[-a]])], params=[a], name="doc_nf")
    >>> sol = solvers.solve_rfde(m, derive.History.continuous([1], th), T=2, h=0.125, params={a: 1})
    >>> round(float(sol([1.5])[0, 0]), 12)   # exact on [1, 2]: 1 - t + (t - 1)^2 / 2 = -3/8
    -0.375
    """
    return compile_rfde(model, stages).solve(history, T, h, params, forced=forced)


def fundamental_matrix(model: LinearRFDE, T: float, h: float, params: Mapping | None = None,
                       stages: int = 3) -> FundamentalMatrix:
    """X(t) on [0, T]; see :meth:`RFDESolver.fundamental_matrix`."""
    return compile_rfde(model, stages).fundamental_matrix(T, h, params)
