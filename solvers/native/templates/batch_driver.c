/* dmech run entry points: <name>_simulate, <name>_simulate_packed and <name>_run_many start runs
 * from initial data and loop over the members of a batch, compiled next to the stepping driver
 * (run_driver.c) and the C that CasADi generates for the model.
 *
 * dmech prepends the model's name and block sizes (templates/driver_config.h: DMECH_NAME, NX, NZ,
 * NU, NP, ND, NC, NINV). Without them the file still compiles on its own (e.g. for linting:
 * cc -std=c99 -Wall -Wextra -pedantic -c batch_driver.c). The prototypes, return codes and the
 * packed buffer's header slots are in dmech_abi.h.
 *
 * <name>_simulate is one whole run in C: it checks the initial data, evaluates the generated
 * <name>_init (initial state, first Newton guess, consistency residuals), checks those, runs
 * <name>_run and scans the outputs for non-finite values and for steps accepted above tol.
 * Nothing is static: every function may run in several threads at once. Finiteness is decided
 * on the bits, so the checks hold under -ffast-math.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef DMECH_NAME
#define DMECH_NAME dmech_model
#endif
#ifndef NX
#define NX 2
#endif
#ifndef NZ
#define NZ 1
#endif
#ifndef NU
#define NU 0
#endif
#ifndef NP
#define NP 1
#endif
#ifndef ND
#define ND 2
#endif
#ifndef NC
#define NC 1
#endif
#ifndef NINV
#define NINV 1
#endif

#include "dmech_abi.h"   /* DMECH_FN, the entry points' prototypes, return codes, header slots */

/* The generated init function (CasADi's calling convention, casadi_int = long long int). */
int DMECH_FN(init)(const double** arg, double** res, long long int* iw, double* w, int mem);
int DMECH_FN(init_work)(long long int* sz_arg, long long int* sz_res, long long int* sz_iw, long long int* sz_w);

static int dmech_bits_finite(double x) {
  uint64_t u;
  memcpy(&u, &x, sizeof u);
  return (u & 0x7ff0000000000000ULL) != 0x7ff0000000000000ULL;
}

static int dmech_rows_finite(const double* a, long long m) {
  long long i;
  for (i = 0; i < m; ++i)
    if (!dmech_bits_finite(a[i])) return 0;
  return 1;
}

/* x0, zg0 and the consistency residuals from the initial data D (the generated init). */
static long long dmech_start(const double* D, const double* P, double h, double cons_tol, int check,
                             double* x0, double* zg, double* cons) {
  long long int sa, sr, siw, sw;
  const double** arg;
  double** res;
  long long int* iw;
  double* w;
  double dummy[1];
  int i, rc;
  if (!dmech_rows_finite(D, ND)) return DMECH_DATA_NONFINITE;
  DMECH_FN(init_work)(&sa, &sr, &siw, &sw);
  arg = (const double**) malloc(sizeof(double*) * (size_t) (sa + 3));
  res = (double**) malloc(sizeof(double*) * (size_t) (sr + 3));
  iw = (long long int*) malloc(sizeof(long long int) * (size_t) (siw + 1));
  w = (double*) malloc(sizeof(double) * (size_t) (sw + 1));
  if (!arg || !res || !iw || !w) {
    free((void*) arg); free(res); free(iw); free(w);
    return DMECH_NO_MEMORY;
  }
  arg[0] = D; arg[1] = P; arg[2] = &h;
  res[0] = x0; res[1] = zg; res[2] = NC ? cons : dummy;
  rc = DMECH_FN(init)(arg, res, iw, w, 0);
  free((void*) arg); free(res); free(iw); free(w);
  if (rc) return DMECH_INIT_FAILED;
  if (check)
    for (i = 0; i < NC; ++i)   /* NaN fails too */
      if (!dmech_bits_finite(cons[i]) || cons[i] > cons_tol || cons[i] < -cons_tol) return DMECH_INCONSISTENT;
  if (!dmech_rows_finite(x0, NX)) return DMECH_STATE_NONFINITE;
  return DMECH_RUN_OK;
}

/* One run: from initial data D (x0in == NULL) or from the state x0in and guess zgin. x0, zg,
   cons receive the start actually used. Returns DMECH_RUN_OK when every step met tol, a code of
   dmech_start (-2..-6), or the first failed step k: the driver's failure (NIT[k] = -code), or
   the first step whose residual, unknowns or next state is not finite (INFO[0] = 1 then).
   INFO[1] = number of steps accepted at a tolerance above tol (Newton stagnated at round-off). */
long long DMECH_FN(simulate)(long long n, const double* D, const double* x0in, const double* zgin,
                             const double* U, const double* P, double h, double tol, long long max_iter,
                             double cons_tol, int check, double* X, double* Z, double* R, double* INV,
                             long long* NIT, double* TOL, double* x0, double* zg, double* cons,
                             long long* INFO) {
  long long rc, k, last, bad = -1;
  INFO[0] = 0; INFO[1] = 0;
  if (x0in) {   /* the start is given (in place when x0 == x0in) */
    if (x0 != x0in) memcpy(x0, x0in, sizeof(double) * NX);
    if (zg != zgin) memcpy(zg, zgin, sizeof(double) * NZ);
  } else {
    rc = dmech_start(D, P, h, cons_tol, check, x0, zg, cons);
    if (rc != DMECH_RUN_OK) return rc;
  }
  rc = DMECH_FN(run)(n, x0, zg, U, P, h, tol, max_iter, X, Z, R, INV, NIT, TOL);
  if (rc == DMECH_NO_MEMORY) return DMECH_NO_MEMORY;
  last = rc < 0 ? n : rc + 1;
  for (k = 0; k < last; ++k)
    if (!dmech_bits_finite(R[k]) || !dmech_rows_finite(Z + k * NZ, NZ) || !dmech_rows_finite(X + (k + 1) * NX, NX)) {
      bad = k;
      break;
    }
  if (bad >= 0 && (rc < 0 || bad <= rc)) { rc = bad; INFO[0] = 1; }
  last = rc < 0 ? n : rc;
  for (k = 0; k < last; ++k)
    if (TOL[k] > tol) ++INFO[1];
  return rc;
}

/* <name>_simulate on one buffer B (one ctypes call with three arguments from Python):
   B = [DMECH_HDR header slots (dmech_abi.h: h, tol, max_iter, cons_tol, mode, then the outputs
        nonfinite and above_tol), P (NP), D (ND), x0 (NX), zg (NZ), cons (NC), X ((n+1) NX),
        Z (n NZ), R (n), TOL (n), INV (n NINV), NIT (n, as int64)]; B[DMECH_SLOT_NEWTON] receives
   the sum of NIT of a run that met tol, and with B[DMECH_SLOT_ENERGY] = c >= 0 the slots
   DMECH_SLOT_E_MIN/E_MAX/E_JUMP the range and largest one-step change of INV column c.
   mode DMECH_MODE_CHECK: check the consistency residuals; DMECH_MODE_START: start from the x0
   and zg in B. */
long long DMECH_FN(simulate_packed)(long long n, double* B, const double* U) {
  long long info[2], rc;
  double* P = B + DMECH_HDR;
  double* D = P + NP;
  double* x0 = D + ND;
  double* zg = x0 + NX;
  double* cons = zg + NZ;
  double* X = cons + NC;
  double* Z = X + (n + 1) * NX;
  double* R = Z + n * NZ;
  double* TOL = R + n;
  double* INV = TOL + n;
  long long* NIT = (long long*) (INV + n * NINV);
  int mode = (int) B[DMECH_SLOT_MODE];
  rc = DMECH_FN(simulate)(n, D, (mode & DMECH_MODE_START) ? x0 : NULL, zg, U, P, B[DMECH_SLOT_H],
                          B[DMECH_SLOT_TOL], (long long) B[DMECH_SLOT_MAX_ITER], B[DMECH_SLOT_CONS_TOL],
                          mode & DMECH_MODE_CHECK, X, Z, R, INV, NIT, TOL, x0, zg, cons, info);
  B[DMECH_SLOT_NONFINITE] = (double) info[0];
  B[DMECH_SLOT_ABOVE_TOL] = (double) info[1];
  B[DMECH_SLOT_NEWTON] = 0.0;
  if (rc == DMECH_RUN_OK) {   /* their sum: many iterations per step point to unresolved steps */
    long long k, total = 0;
    for (k = 0; k < n; ++k) total += NIT[k];
    B[DMECH_SLOT_NEWTON] = (double) total;
    if (B[DMECH_SLOT_ENERGY] >= 0 && n > 0) {   /* the energy's range and largest one-step change */
      const double* E = INV + (long long) B[DMECH_SLOT_ENERGY];
      double lo = E[0], hi = E[0], jump = 0.0;
      for (k = 1; k < n; ++k) {
        double e = E[k * NINV], d = e - E[(k - 1) * NINV];
        if (e < lo) lo = e;
        if (e > hi) hi = e;
        if (d < 0) d = -d;
        if (d > jump) jump = d;
      }
      B[DMECH_SLOT_E_MIN] = lo;
      B[DMECH_SLOT_E_MAX] = hi;
      B[DMECH_SLOT_E_JUMP] = jump;
    }
  }
  return rc;
}

/* Members b0 <= b < b1 of a batch, one after another through <name>_simulate. Inputs advance
   by their stride per member (stride 0: shared by every member); D == NULL starts every member
   from its x0 and zg rows instead of initial data. Outputs are member-major; FAIL[b] receives
   <name>_simulate's return value, INFO[2 b .. 2 b + 1] its INFO. Returns the number of failed
   members in the range. */
long long DMECH_FN(run_many)(long long b0, long long b1, long long n, const double* D, long long sD,
                             double* x0, double* zg, const double* U, long long sU, const double* P,
                             long long sP, double h, double tol, long long max_iter, double cons_tol,
                             long long check, double* X, double* Z, double* R, double* INV,
                             long long* NIT, double* TOL, double* cons, long long* FAIL, long long* INFO) {
  long long b, nfail = 0;
  for (b = b0; b < b1; ++b) {
    double* xb = x0 + b * NX;
    double* zb = zg + b * NZ;
    FAIL[b] = DMECH_FN(simulate)(n, D ? D + b * sD : NULL, D ? NULL : xb, zb, U + b * sU, P + b * sP, h, tol,
                                 max_iter, cons_tol, (int) check, X + b * (n + 1) * NX, Z + b * n * NZ, R + b * n,
                                 INV + b * n * NINV, NIT + b * n, TOL + b * n, xb, zb, cons + b * NC, INFO + 2 * b);
    if (FAIL[b] != DMECH_RUN_OK) ++nfail;
  }
  return nfail;
}
