/* dmech RFDE driver for ${prefix} (generated; do not edit). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "${prefix}.h"
#define NN ${n}
#define SN ${sn}
#define CN ${cn}
#define NJ ${nj}

typedef int (*fun_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);

/* N steps of size h. Y and C hold M + N rows (stage values, (x_k, K_k)); the first M rows are the
   zero past (the history enters through H, M*SN values for the steps with t < r). mdel: delay
   steps; mB: kernel width in steps. Returns -1 on success, the failing step, or -2 (no memory). */
long long ${prefix}_run(long long N, long long M, const long long* mdel, long long mB, const double* x0,
                     const double* H, const double* p, double h, double fs, double* X, double* Y, double* C) {
  casadi_int sa, sr, si, sw, a2, r2, i2, w2;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  double *W, G[SN * NN], Minv[SN * SN], S[SN], Z[SN], t, dd;
  long long k, d, i, c, fail = -1;
  (void) mdel;   /* no point delays (NJ = 0): unused */
  sa = sr = si = sw = 0;
  ${prefix}_prep_work(&a2, &r2, &i2, &w2); sa = a2; sr = r2; si = i2; sw = w2;
  ${prefix}_wts_work(&a2, &r2, &i2, &w2); if (a2 > sa) sa = a2; if (r2 > sr) sr = r2; if (i2 > si) si = i2; if (w2 > sw) sw = w2;
  ${prefix}_step_work(&a2, &r2, &i2, &w2); if (a2 > sa) sa = a2; if (r2 > sr) sr = r2; if (i2 > si) si = i2; if (w2 > sw) sw = w2;
  arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (sa + 1));
  res = (casadi_real**) malloc(sizeof(casadi_real*) * (sr + 1));
  iw = (casadi_int*) malloc(sizeof(casadi_int) * (si + 1));
  w = (casadi_real*) malloc(sizeof(casadi_real) * (sw + 1));
  W = (double*) malloc(sizeof(double) * (mB + 1) * SN * CN);
  if (!arg || !res || !iw || !w || !W) { free(arg); free(res); free(iw); free(w); free(W); return -2; }
  memset(Z, 0, sizeof(Z));
  arg[0] = p; arg[1] = &h; res[0] = G; res[1] = Minv;
  ${prefix}_prep(arg, res, iw, w, 0);
  for (d = 1; d <= mB; ++d) {
    dd = (double) d; arg[0] = p; arg[1] = &h; arg[2] = &dd; res[0] = W + d * SN * CN;
    ${prefix}_wts(arg, res, iw, w, 0);
  }
  memcpy(X, x0, sizeof(double) * NN);
  for (k = 0; k < N; ++k) {
    double* Ck = C + (M + k) * CN;
    memset(S, 0, sizeof(S));
    for (d = 1; d <= mB && d <= k; ++d) {            /* past steps of the distributed delay */
      const double* Wd = W + d * SN * CN; const double* cf = C + (M + k - d) * CN;
      for (c = 0; c < CN; ++c) { double v = cf[c]; const double* col = Wd + c * SN;
        for (i = 0; i < SN; ++i) S[i] += col[i] * v; }
    }
    t = (double) k * h;
    arg[0] = X + k * NN; arg[1] = &t;
${delayed_arguments}    arg[2 + NJ] = S; arg[3 + NJ] = (k < M) ? H + k * SN : Z; arg[4 + NJ] = Minv; arg[5 + NJ] = G;
    arg[6 + NJ] = p; arg[7 + NJ] = &h; arg[8 + NJ] = &fs;
    res[0] = X + (k + 1) * NN; res[1] = Ck + NN; res[2] = Y + (M + k) * SN;
    memcpy(Ck, X + k * NN, sizeof(double) * NN);
    if (${prefix}_step(arg, res, iw, w, 0)) { fail = k; break; }
    for (i = 0; i < NN; ++i) if (!isfinite(X[(k + 1) * NN + i])) break;
    if (i < NN) { fail = k; break; }
  }
  free(arg); free(res); free(iw); free(w); free(W);
  return fail;
}
