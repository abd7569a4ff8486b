/* dmech stepping driver for double_pendulum (generated; do not edit). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "double_pendulum.h"

#define NX 4
#define NZ 2
#define NU 0
#define NINV 1

/* Run n steps from state x0 with first Newton guess zg0. U holds n*NU inputs (step-major),
   P the parameters. Outputs: X (n+1)*NX states, Z n*NZ unknowns, R n residual norms,
   INV n*NINV invariants. Returns -1 if every step met tol, else the index of the first failed
   step (its outputs are written; later ones are not). Returns -2 if memory allocation fails. */
long long double_pendulum_run(long long n, const double* x0, const double* zg0, const double* U,
                     const double* P, double h, double tol,
                     double* X, double* Z, double* R, double* INV) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  long long k, i, fail = -1;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  casadi_real zg[NZ + 1], zgn[NZ + 1];
  int mem;
  double_pendulum_step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (sz_arg + 1));
  res = (casadi_real**) malloc(sizeof(casadi_real*) * (sz_res + 1));
  iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw + 1));
  w = (casadi_real*) malloc(sizeof(casadi_real) * (sz_w + 1));
  if (!arg || !res || !iw || !w) { free(arg); free(res); free(iw); free(w); return -2; }
  double_pendulum_step_incref();
  mem = double_pendulum_step_checkout();
  memcpy(X, x0, sizeof(double) * NX);
  memcpy(zg, zg0, sizeof(double) * NZ);
  for (k = 0; k < n; ++k) {
    arg[0] = X + k * NX; arg[1] = zg; arg[2] = U + k * NU; arg[3] = P; arg[4] = &h;
    res[0] = X + (k + 1) * NX; res[1] = zgn; res[2] = Z + k * NZ; res[3] = R + k; res[4] = INV + k * NINV;
    if (double_pendulum_step(arg, res, iw, w, mem)) { fail = k; break; }
    if (!(R[k] <= tol)) { fail = k; break; }          /* also catches NaN */
    for (i = 0; i < NX; ++i) if (!isfinite(X[(k + 1) * NX + i])) break;
    if (i < NX) { fail = k; break; }
    memcpy(zg, zgn, sizeof(double) * NZ);
  }
  double_pendulum_step_release(mem);
  double_pendulum_step_decref();
  free(arg); free(res); free(iw); free(w);
  return fail;
}
