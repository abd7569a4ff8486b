/* dmech: Gauss collocation step loop for linear RFDEs with arbitrary point delays (model independent). */
#include <math.h>
#include <string.h>

/* Per step k: Yd_j[i] = sum_q w[k,j,i,q] X[base[k,j,i] + q] (delayed values from the mesh, zero weights
   where the history supplies them through HF), K = G x_k + Minv HF_k + sum_j B_j Yd_j,
   x_{k+1} = x_k + h_k sum_l b_l K_l. Matrices are row-major, one set per distinct step size (hidx).
   Returns -1, or the first step with a non-finite value. */
long long dmech_rfde_general_run(long long N, long long n, long long s, long long J, long long Q,
    const double* h, const long long* hidx, const double* G, const double* B, const double* Minv,
    const double* HF, const long long* base, const double* w, const double* b, const double* x0,
    double* X, double* K, double* Yd, double* v) {
  long long k, j, i, q, a, c, l, sn = s * n;
  memcpy(X, x0, sizeof(double) * n);
  for (k = 0; k < N; ++k) {
    const double* Gk = G + hidx[k] * sn * n;
    const double* Mk = Minv + hidx[k] * sn * sn;
    const double* xk = X + k * n;
    double* Kk = K + k * sn;
    for (a = 0; a < sn; ++a) {
      double acc = 0.0;
      for (c = 0; c < n; ++c) acc += Gk[a * n + c] * xk[c];
      for (c = 0; c < sn; ++c) acc += Mk[a * sn + c] * HF[k * sn + c];
      Kk[a] = acc;
    }
    for (j = 0; j < J; ++j) {
      const double* Bj = B + (hidx[k] * J + j) * sn * sn;
      for (i = 0; i < s; ++i) {
        long long bi = base[(k * J + j) * s + i];
        const double* wi = w + ((k * J + j) * s + i) * Q;
        for (c = 0; c < n; ++c) {
          double acc = 0.0;
          if (bi >= 0) for (q = 0; q < Q; ++q) acc += wi[q] * X[(bi + q) * n + c];
          Yd[i * n + c] = acc;
        }
      }
      for (a = 0; a < sn; ++a) {
        double acc = 0.0;
        for (c = 0; c < sn; ++c) acc += Bj[a * sn + c] * Yd[c];
        Kk[a] += acc;
      }
    }
    for (c = 0; c < n; ++c) {
      double acc = xk[c];
      for (l = 0; l < s; ++l) acc += h[k] * b[l] * Kk[l * n + c];
      X[(k + 1) * n + c] = acc;
      if (!isfinite(acc)) return k;
    }
  }
  (void) v;
  return -1;
}
