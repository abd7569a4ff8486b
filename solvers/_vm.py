"""The VM backend: runs in CasADi's virtual machine, ``mapaccum`` chunks of the Newton step.

A :class:`VMKernel` holds the chunk Functions of one Simulator (built on first use, kept in a
bounded cache shared by all its runs, so one Simulator runs from many threads) and runs a
trajectory chunk by chunk with the same failure rules as the compiled loop: a NaN residual row,
a residual above tol or a singular Newton matrix stops the run at that step.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ._cache import BoundedCache
from ._functions import StepFunctions
from ._kernel import RunResult, allocate, first_bad, keep_every, layout, singular

__all__ = ["VMKernel"]


class VMKernel:
    """The VM's chunk Functions for ``functions`` (see the module docstring)."""

    def __init__(self, functions: StepFunctions):
        self.functions = functions
        self.name = functions.eqs.name
        self.sizes = functions.sizes
        self.tol = functions.tol
        self._chunks: BoundedCache[ca.Function] = BoundedCache(8)
        self._jacobians: BoundedCache[ca.Function] = BoundedCache(8)

    def chunk(self, n: int) -> ca.Function:
        """n steps of ``step`` in one mapaccum, with a residual norm that is NaN when any row is
        (CasADi's norm_inf skips NaN, which would pass a NaN row as converged)."""
        return self._chunks.get(n, lambda: self._make_chunk(n))

    def _make_chunk(self, n: int) -> ca.Function:
        F = self.functions
        st = F.step
        X, ZG, U, P, H = (ca.MX.sym(st.name_in(i), st.sparsity_in(i)) for i in range(5))
        xn, zgn, z, rn, inv = st(X, ZG, U, P, H)
        r = F.residual(z, X, U, P, H)
        rn = ca.if_else(ca.norm_1(r) <= np.inf, rn, np.nan) if r.numel() else rn
        step = ca.Function("dmech_step", [X, ZG, U, P, H], [xn, zgn, z, rn, inv])
        acc = step.mapaccum("acc", n, 2)
        x0, zg0 = ca.MX.sym("x0", st.size_in(0)), ca.MX.sym("zg0", st.size_in(1))
        Us = ca.MX.sym("U", st.size1_in(2), n)
        p, h = ca.MX.sym("p", st.size_in(3)), ca.MX.sym("h")
        out = acc(x0, zg0, Us, ca.repmat(p, 1, n), ca.repmat(h, 1, n))
        return ca.Function(f"{self.name}_vm{n}", [x0, zg0, Us, p, h], out)

    def newton_matrices(self, n: int) -> ca.Function:
        """The Newton matrix (the residual's Jacobian in the unknowns), mapped over n steps."""
        return self._jacobians.get(n, lambda: self.functions.jacobian.map(n))

    def run_chunks(self, x0, zg0, U, p, h, steps, k, bar, chunk: int = 1000) -> RunResult:
        """One run of ``steps`` steps, keeping every k-th."""
        s = self.sizes
        nx, nz, nu, ninv = s["x"], s["z"], s["u"], s["inv"]
        m = steps // k
        buf = allocate(self.name, s, steps, 1 if k == 1 else k, 0)
        (X, Z, R, TOL, INV, NIT), _ = layout(buf, m, nx, nz, ninv)
        R[:] = 0.0
        TOL[:] = self.tol
        X[0] = x0
        x, zg, g = x0, zg0, 0
        while g < steps:
            c = min(chunk, steps - g)
            Uc = U[g:g + c].T.reshape(nu, c)
            Xc, ZGc, Zc, Rc, INVc = (np.asarray(o) for o in self.chunk(c)(x, zg, Uc, p, h))
            Xn = Xc.T.reshape(c, nx)
            Zn, Rn, INVn = Zc.T.reshape(c, nz), Rc.reshape(c), INVc.T.reshape(c, ninv)
            Xprev = np.vstack([np.asarray(x, dtype=float).reshape(1, nx), Xn[:-1]])
            fail, reason = first_bad(Xn, Zn, Rn, INVn), "nonfinite"   # as the C driver (failure code 5)
            tol_bad = ~(Rn <= self.tol)
            if tol_bad.any() and (fail < 0 or int(np.argmax(tol_bad)) < fail):
                fail, reason = int(np.argmax(tol_bad)), "tol"
            upto = c if fail < 0 else fail + 1
            J = np.asarray(self.newton_matrices(c)(Zn.T, Xprev.T, Uc, p, h)).reshape(nz, c, nz)
            sing = singular(J.transpose(1, 0, 2)[:upto])
            if sing.any() and (fail < 0 or int(np.argmax(sing)) < fail):
                fail, reason = int(np.argmax(sing)), "singular"
                upto = fail + 1
            Xs = np.vstack([Xprev[:1], Xn])
            keep_every(g, upto, k, (Xs, Zn, Rn, np.full(c, self.tol), INVn, np.zeros(c, dtype=np.int64)),
                       (X, Z, R, TOL, INV, NIT))
            if fail >= 0:
                fa = g + fail
                return RunResult(X[:(fa + 1) // k + 1], Z[:fa // k + 1], R[:fa // k + 1], INV[:fa // k + 1],
                                 U[::k][:fa // k + 1], {}, fa, reason, float(Rn[fail]), self.tol)
            x, zg = Xn[-1], ZGc[:, -1]
            g += c
            bar.update(c)
        return RunResult(X, Z, R, INV, U[::k] if k > 1 else U, {})

    def run_members(self, x0, zg0, U, P, h, steps, threads, chunk: int = 1000):
        """Every member (x0: (B, nx)) at once: the chunk Function ``map``-ped over the members
        with CasADi's thread pool. Returns X, Z, R, INV and the first failed step of each member."""
        s = self.sizes
        B = x0.shape[0]
        nx, nz, nu = s["x"], s["z"], s["u"]
        X = np.empty((B, steps + 1, nx))
        Z = np.empty((B, steps, nz))
        R = np.empty((B, steps))
        INV = np.empty((B, steps, s["inv"]))
        sing = np.zeros((B, steps), dtype=bool)
        X[:, 0] = x0
        x, zg, k = x0.T, zg0.T, 0
        Pm = P.T
        while k < steps:
            n = min(chunk, steps - k)
            run = self.chunk(n)
            f = run.map(B, "thread", threads) if B > 1 else run
            Uk = np.broadcast_to(U[:, k:k + n, :], (B, n, nu))  # -> (nu, n) per member, side by side
            Um = np.ascontiguousarray(Uk.transpose(2, 0, 1).reshape(nu, B * n))
            Xc, ZGc, Zc, Rc, INVc = (np.asarray(o) for o in f(x, zg, Um, Pm, h))
            X[:, k + 1:k + n + 1] = Xc.T.reshape(B, n, nx)
            Z[:, k:k + n] = Zc.T.reshape(B, n, nz)
            R[:, k:k + n] = Rc.reshape(B, n)
            INV[:, k:k + n] = INVc.T.reshape(B, n, s["inv"])
            if nz:
                Xprev = X[:, k:k + n].reshape(B * n, nx).T
                Pk = np.repeat(P, n, axis=0).T if P.shape[0] > 1 else Pm
                J = np.asarray(self.newton_matrices(B * n)(Zc, Xprev, Um, Pk, h)).reshape(nz, B * n, nz)
                sing[:, k:k + n] = singular(J.transpose(1, 0, 2)).reshape(B, n)
            x, zg = X[:, k + n].T, ZGc.reshape(nz, B, n)[:, :, -1]
            k += n
        above = ~(R <= self.tol)  # NaN too
        fail = np.where(above.any(axis=1), above.argmax(axis=1), -1)
        for first in (_first_nonfinite(X, Z, R), np.where(sing.any(axis=1), sing.argmax(axis=1), -1)):
            fail = np.where((first >= 0) & ((fail < 0) | (first <= fail)), first, fail)
        return X, Z, R, INV, fail.astype(np.int64)


def _first_nonfinite(X, Z, R) -> np.ndarray:
    """Per member: the first step whose residual, unknowns or next state is not finite, else -1."""
    total = R + X[:, 1:].sum(axis=2) + Z.sum(axis=2)  # NaN or inf anywhere in a step -> not finite
    bad = ~np.isfinite(total)
    return np.where(bad.any(axis=1), bad.argmax(axis=1), -1)
