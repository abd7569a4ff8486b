/* dmech stepping driver: <name>_run loops over the steps of a discrete scheme entirely in C.
 *
 * dmech prepends the model's name and block sizes (templates/driver_config.h: DMECH_NAME, NX, NZ,
 * NU, NINV) and compiles this file next to the C that CasADi generates for the model and the
 * header of the calling convention, dmech_abi.h (prototypes, failure codes, DMECH_NHIST):
 *   <name>_residual(z, x, u, p, h) -> (r, x_next, zg_next)   residual, and at the same iterate
 *                                                          the state update and next guess
 *   <name>_jacobian(z, x, u, p, h) -> dr/dz (dense, column-major), or for a large model its
 *                                    column blocks (DMECH_NJAC > 1: the functions DMECH_JAC_FUNCS
 *                                    write columns DMECH_JAC_COLS[b] .. DMECH_JAC_COLS[b+1]-1)
 *   <name>_invariants(z, x, u, p, h) -> inv
 *   <name>_residual_jacobian(z, x, u, p, h) -> (r, dr/dz)   with DMECH_RES_JAC: both at once, for
 *                                    the first iterate of each step, where both are needed
 * Without those defines the file still compiles on its own (e.g. for linting:
 * cc -std=c99 -Wall -Wextra -pedantic -c run_driver.c).
 *
 * Newton's method per step, converged when every residual row satisfies
 *     |r_i| <= tol + DMECH_RTOL * s_i,    s_i = sum_j |J_ij| max(1, |z_j|),
 * s_i being the size of the row's terms (J = dr/dz at the last factorised iterate): the absolute
 * tol binds where it is meaningful; where round-off alone exceeds it (small steps, large states)
 * the relative part does, so one setting works from h = 1e-6 to the stability limit.
 * DMECH_RTOL = 0 gives the absolute test. The residual is reported in units of tol, as
 * R = max_i |r_i| tol / (tol + DMECH_RTOL s_i) (= max|r| where the absolute part binds); a step
 * is accepted when R <= tol, after one more correction if only the relative part was met (that
 * takes the iterate to round-off, so rtol costs no accuracy). The Jacobian is kept while R falls tenfold per iteration (chord
 * steps). If even that is below round-off (DMECH_RTOL below ~16 eps), a step whose Newton
 * iteration stagnates below the round-off level 16 eps max_i(w_i s_i) is accepted there and the
 * level is reported in TOL.
 *
 * Failures are detected with bit-pattern finiteness tests, so they are reported correctly even
 * when the user compiles with -ffast-math (which lets the compiler assume no NaN or Inf).
 * The function keeps no static state: it may run in several threads at once.
 */
#include <float.h>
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
#ifndef NINV
#define NINV 1
#endif
#ifndef DMECH_RTOL
#define DMECH_RTOL 4e-15
#endif
#ifndef DMECH_KEEP_JAC
#define DMECH_KEEP_JAC 0   /* 1: keep the Newton matrix's factors from step to step (see below) */
#endif
#ifndef DMECH_RES_JAC
#define DMECH_RES_JAC 0    /* 1: <name>_residual_jacobian evaluates each step's first iterate */
#endif
#ifndef DMECH_KEEP_RATE
#define DMECH_KEEP_RATE 0.01   /* factors from an earlier step must contract the residual this much */
#endif
#ifndef DMECH_EXTRAP_GAIN
#define DMECH_EXTRAP_GAIN 0.5   /* a degree is used if it was this much better than the one below */
#endif

#include "dmech_abi.h"   /* DMECH_FN, the entry points' prototypes, failure codes, DMECH_NHIST */

/* doubles of the state <name>_run_carry carries between calls (see there) */
#define DMECH_CARRY DMECH_CARRY_SIZE(NZ)

#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize ("O3")   /* vectorise the small dense LU loops (the generated code needs no -O3) */
#endif

typedef int (*dmech_fn)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                        int mem);

/* The generated functions this driver calls (CasADi's calling convention). */
int DMECH_FN(residual)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int DMECH_FN(residual_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
typedef int (*dmech_work_fn)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#ifndef DMECH_NJAC   /* the Jacobian as one generated function */
int DMECH_FN(jacobian)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int DMECH_FN(jacobian_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#define DMECH_NJAC 1
#define DMECH_JAC_FUNCS {DMECH_FN(jacobian)}
#define DMECH_JAC_WORKS {DMECH_FN(jacobian_work)}
#define DMECH_JAC_COLS {0, NZ}
#endif
static const dmech_fn dmech_jac_funcs[DMECH_NJAC] = DMECH_JAC_FUNCS;
static const dmech_work_fn dmech_jac_works[DMECH_NJAC] = DMECH_JAC_WORKS;
static const int dmech_jac_cols[DMECH_NJAC + 1] = DMECH_JAC_COLS;
int DMECH_FN(invariants)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int DMECH_FN(invariants_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#if DMECH_RES_JAC
int DMECH_FN(residual_jacobian)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                                int mem);
int DMECH_FN(residual_jacobian_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#endif

/* Finite (not NaN, not +-Inf), decided on the bits: immune to -ffast-math / -ffinite-math-only. */
static int dmech_finite(double x) {
  uint64_t u;
  memcpy(&u, &x, sizeof u);
  return (u & 0x7ff0000000000000ULL) != 0x7ff0000000000000ULL;
}

static double dmech_abs(double x) { return x < 0 ? -x : x; }

static int dmech_all_finite(const double* a, int m) {
  int i;
  for (i = 0; i < m; ++i)
    if (!dmech_finite(a[i])) return 0;
  return 1;
}

/* LU factorisation with partial pivoting of A (column-major NZ x NZ) in place, LAPACK-style
   (whole rows swapped). Returns 0, or DMECH_SINGULAR when a pivot is zero or below
   NZ eps max|A| (the matrix is singular to working precision). Inner loops run down columns. */
static int dmech_lu_factor(double* A, int* piv, double anorm) {
  int i, j, k;
  const double tiny = NZ * DBL_EPSILON * anorm;
  for (k = 0; k < NZ; ++k) {
    double amax = 0.0, t, inv;
    int p = k;
    for (i = k; i < NZ; ++i)
      if (dmech_abs(A[i + k * NZ]) > amax) { amax = dmech_abs(A[i + k * NZ]); p = i; }
    if (!(amax > tiny)) return DMECH_SINGULAR;
    piv[k] = p;
    if (p != k)
      for (j = 0; j < NZ; ++j) { t = A[k + j * NZ]; A[k + j * NZ] = A[p + j * NZ]; A[p + j * NZ] = t; }
    inv = 1.0 / A[k + k * NZ];
    for (i = k + 1; i < NZ; ++i) A[i + k * NZ] *= inv;
    for (j = k + 1; j < NZ; ++j) {
      double akj = A[k + j * NZ];
      double* Aj = A + j * NZ;
      const double* Ak = A + k * NZ;
      for (i = k + 1; i < NZ; ++i) Aj[i] -= Ak[i] * akj;
    }
  }
  return 0;
}

/* Solve with the factors of dmech_lu_factor; b is overwritten by the solution. */
static void dmech_lu_solve(const double* A, const int* piv, double* b) {
  int i, j;
  for (i = 0; i < NZ; ++i) { double t = b[piv[i]]; b[piv[i]] = b[i]; b[i] = t; }
  for (j = 0; j < NZ; ++j) {
    const double* Aj = A + j * NZ;
    for (i = j + 1; i < NZ; ++i) b[i] -= Aj[i] * b[j];
  }
  for (j = NZ - 1; j >= 0; --j) {
    const double* Aj = A + j * NZ;
    b[j] /= Aj[j];
    for (i = 0; i < j; ++i) b[i] -= Aj[i] * b[j];
  }
}

/* The predictor's errors e_k are kept as backward differences at the last step,
   D[j] = nabla^j e (D[0] = e_{k-1}, D[1] = e_{k-1} - e_{k-2}, ...): the polynomial of degree m - 1
   through the last m errors takes the value D[0] + ... + D[m-1] at the next step (Newton's
   backward formula). dmech_push_error adds a new error e. */
static void dmech_push_error(double D[][NZ + 1], const double* e) {
  int i, j;
  for (i = 0; i < NZ; ++i) {
    double t = e[i], old;
    for (j = 0; j < DMECH_NHIST; ++j) { old = D[j][i]; D[j][i] = t; t -= old; }
  }
}

/* Work space shared by the generated functions of one run (nothing static: re-entrant). */
typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} dmech_work;

static int dmech_work_alloc(dmech_work* wk) {
  casadi_int a[DMECH_NJAC + 3], r[DMECH_NJAC + 3], iwn[DMECH_NJAC + 3], wn[DMECH_NJAC + 3];
  casadi_int sz_arg = 5, sz_res = 3, sz_iw = 0, sz_w = 0;
  int i, m = DMECH_NJAC + 2;
  DMECH_FN(residual_work)(&a[0], &r[0], &iwn[0], &wn[0]);
  DMECH_FN(invariants_work)(&a[1], &r[1], &iwn[1], &wn[1]);
  for (i = 0; i < DMECH_NJAC; ++i) dmech_jac_works[i](&a[i + 2], &r[i + 2], &iwn[i + 2], &wn[i + 2]);
#if DMECH_RES_JAC
  DMECH_FN(residual_jacobian_work)(&a[m], &r[m], &iwn[m], &wn[m]);
  ++m;
#endif
  for (i = 0; i < m; ++i) {
    if (a[i] > sz_arg) sz_arg = a[i];
    if (r[i] > sz_res) sz_res = r[i];
    if (iwn[i] > sz_iw) sz_iw = iwn[i];
    if (wn[i] > sz_w) sz_w = wn[i];
  }
  wk->arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (size_t) (sz_arg + 1));
  wk->res = (casadi_real**) malloc(sizeof(casadi_real*) * (size_t) (sz_res + 1));
  wk->iw = (casadi_int*) malloc(sizeof(casadi_int) * (size_t) (sz_iw + 1));
  wk->w = (casadi_real*) malloc(sizeof(casadi_real) * (size_t) (sz_w + 1));
  return wk->arg && wk->res && wk->iw && wk->w;
}

static void dmech_work_free(dmech_work* wk) {
  free((void*) wk->arg); free(wk->res); free(wk->iw); free(wk->w);
}

/* The residual's size in the convergence test, max_i w_i |r_i| with row weights w_i. */
static double dmech_measure(const double* r, const double* w) {
  double m = 0.0, v;
  int i;
  for (i = 0; i < NZ; ++i) {
    v = w[i] * dmech_abs(r[i]);
    if (v > m) m = v;
  }
  return m;
}

/* Run n steps from state x0 with first Newton guess zg0. U holds n*NU inputs (step-major), P
   the parameters, tol > 0 the absolute tolerance (see the top of this file for the test).
   Outputs: X (n+1)*NX states, Z n*NZ unknowns, R n residuals reached (in units of tol, see
   above), INV n*NINV invariants, NIT n Newton iterations, TOL n tolerances applied (tol, or the
   round-off level where that was larger). Returns -1 if every step
   converged, -2 if memory allocation failed, else the index k of the first failed step; its
   outputs are written (later ones are not) and NIT[k] = -code with a DMECH_* failure code.
   <name>_run_carry is the same with E (DMECH_CARRY doubles, in and out; NULL: none) carrying
   what one step hands to the next between calls: E[0..H*NZ-1] the backward differences of the
   predictor's last H = DMECH_NHIST errors (NZ each), then at e = E + H*NZ: e[0] how many errors
   are known, e[1] the degree of extrapolation, e[2] != 0 when the Newton matrix's factors of the
   last step are there, e[3] their round-off floor, e[4] != 0 when the last step's first guess
   met tol, then the row weights (NZ), the pivots (NZ) and the factors (NZ*NZ). Zeros: nothing
   carried. A run continued in calls that pass the same E is bit-identical to one call;
   <name>_run starts every call without it.

   With DMECH_KEEP_JAC (chosen by dmech where the Jacobian and its LU cost more than a few
   residuals: large systems) a step starts with the factors of the last step instead of a new
   Jacobian (without it, so does a step after one whose first guess already met tol: its one
   correction needs no new Jacobian), and refactorises when they contract the residual less than 1/DMECH_KEEP_RATE =
   100-fold per iteration (10-fold for factors of the step itself), the simplified Newton
   method of implicit Runge-Kutta codes.

   <name>_run_every is <name>_run_carry evaluating the invariants only at the steps k = first,
   first + every, ... (INV rows of the other steps are left as they are): a run that keeps every
   every-th step skips the rest (for a double pendulum they are about half of a step). */

long long DMECH_FN(run_carry)(long long n, const double* x0, const double* zg0, const double* U,
                              const double* P, double h, double tol, long long max_iter, double* X,
                              double* Z, double* R, double* INV, long long* NIT, double* TOL,
                              double* E) {
  return DMECH_FN(run_every)(n, 1, 0, x0, zg0, U, P, h, tol, max_iter, X, Z, R, INV, NIT, TOL, E);
}

long long DMECH_FN(run_every)(long long n, long long every, long long first, const double* x0,
                              const double* zg0, const double* U, const double* P, double h, double tol,
                              long long max_iter, double* X, double* Z, double* R, double* INV,
                              long long* NIT, double* TOL, double* E) {
  dmech_work wk;
  long long k, it, fail = -1;
  int i, j, code = 0;
  double *J, r_[NZ + 1], zg[NZ + 1], w_[NZ + 1], ones[NZ + 1], pk[NZ + 1], g_[NZ + 1], e_[NZ + 1];
  double D[DMECH_NHIST][NZ + 1], zsave[NZ + 1], xsave[NX + 1], gsave[NZ + 1], floor_kept = 0.0;
  int piv[NZ + 1], nh = 0, order = 0, kept = 0, guess_ok = 0;
  J = (double*) malloc(sizeof(double) * (NZ * NZ + 1));
  if (!dmech_work_alloc(&wk) || !J) { dmech_work_free(&wk); free(J); return -2; }
  memcpy(X, x0, sizeof(double) * NX);
  memcpy(zg, zg0, sizeof(double) * NZ);
  memset(D, 0, sizeof D);
  memset(zsave, 0, sizeof zsave); memset(xsave, 0, sizeof xsave); memset(gsave, 0, sizeof gsave);
  memset(piv, 0, sizeof piv); memset(w_, 0, sizeof w_);
  if (E) {
    const double* e = E + DMECH_NHIST * NZ;
    nh = (int) e[0];
    order = (int) e[1];
    if (nh < 0 || nh > DMECH_NHIST || order < 0 || order > nh) nh = order = 0;   /* not ours */
    for (j = 0; j < nh; ++j) memcpy(D[j], E + j * NZ, sizeof(double) * NZ);
    guess_ok = e[4] != 0.0;
    if (e[2] != 0.0) {
      kept = 1;
      floor_kept = e[3];
      memcpy(w_, e + 5, sizeof(double) * NZ);
      for (i = 0; i < NZ; ++i) piv[i] = (int) e[NZ + 5 + i];
      memcpy(J, e + 2 * NZ + 5, sizeof(double) * NZ * NZ);
    }
  }
  for (i = 0; i < NZ; ++i) ones[i] = 1.0;
  for (k = 0; k < n; ++k) {
    double* z = Z + k * NZ;
    double* xn = X + (k + 1) * NX;
    double rn = 0.0, thr = tol, rprev = 0.0, floor_ = 0.0, rbest = 0.0, rsave = DBL_MAX;
    int fresh, have_jac, polished, attempt, stale, jac_at_z = 0;
    long long nit = 0, itbest = 0;
    /* the first guess: the scheme's own predictor pk (e.g. 2 q_k - q_{k-1}) plus the error it
       will make, extrapolated from the errors e_j = z_j - p_j it made at the last `order` steps
       by a polynomial of degree order - 1 (order = 1: the last error; for positions that gives
       3 z_{k-1} - 3 z_{k-2} + z_{k-3}). Each extra degree raises the guess's order by one where
       the unknowns are smooth in t, and costs nothing else; `order` is the highest degree up to
       which each one more halved the error of the last step's guess (DMECH_EXTRAP_GAIN), so
       small steps extrapolate far and large or rough ones little.
       If Newton fails from it, the step is retried from pk alone, so the extrapolation can
       cost iterations but never a failure. */
    memcpy(pk, zg, sizeof(double) * NZ);
    for (i = 0; i < NZ; ++i) g_[i] = 0.0;
    for (j = 0; j < order; ++j)
      for (i = 0; i < NZ; ++i) g_[i] += D[j][i];
    wk.arg[0] = z; wk.arg[1] = X + k * NX; wk.arg[2] = U + k * NU; wk.arg[3] = P; wk.arg[4] = &h;
    for (attempt = 0; attempt < (order ? 2 : 1); ++attempt) {   /* (order 0: the guess is pk) */
      fresh = 0; polished = 0; rn = 0.0; thr = tol; rprev = 0.0; rbest = DBL_MAX; itbest = 0;
      rsave = DBL_MAX;
      for (i = 0; i < NZ; ++i) z[i] = attempt ? pk[i] : pk[i] + g_[i];
      /* the last step's factors: always with DMECH_KEEP_JAC, else after a step whose first
         guess already met tol (its correction needs no new Jacobian) */
      have_jac = stale = kept && !attempt && (DMECH_KEEP_JAC || guess_ok);
      if (have_jac) floor_ = floor_kept;
      else {
        floor_ = 0.0;
        for (i = 0; i < NZ; ++i) w_[i] = 1.0;        /* absolute until the row sizes are known */
      }
      code = 0;
      for (it = 0; ; ++it) {
        /* the residual, and at the same iterate the next state and guess (final at convergence);
           at a first iterate that will need a new Jacobian, the residual and the Jacobian (a step
           is never accepted there: see below, so the update comes from a later iterate) */
#if DMECH_RES_JAC
        jac_at_z = it == 0 && !have_jac;
        if (jac_at_z) {
          wk.res[0] = r_; wk.res[1] = J;
          if (DMECH_FN(residual_jacobian)(wk.arg, wk.res, wk.iw, wk.w, 0)) { code = DMECH_EVAL_ERROR; break; }
        } else
#endif
        {
          jac_at_z = 0;
          wk.res[0] = r_; wk.res[1] = xn; wk.res[2] = zg;
          if (DMECH_FN(residual)(wk.arg, wk.res, wk.iw, wk.w, 0)) { code = DMECH_EVAL_ERROR; break; }
        }
        if (!dmech_all_finite(r_, NZ)) { code = DMECH_NONFINITE_RES; break; }
        rn = dmech_measure(r_, w_);
        if (rn <= 0.5 * rbest) { rbest = rn; itbest = it; }
        if (it == 0 && !attempt) guess_ok = rn <= thr;
        /* every step takes at least one Newton correction: a first guess that already meets tol
           is still an extrapolation, whose error (up to tol at every step, and of one sign on a
           smooth solution) would add up over a long run; one correction takes it to round-off.
           So the Newton matrix is also evaluated and factorised at step 0, and a singular system
           is reported even when the first guess solves it (e.g. a zero mass matrix). */
        /* (a correction with factors of an earlier step counts if it contracted tenfold, or
           reached the round-off floor; else the factors are renewed and it is done again) */
        if (rn <= thr && it > 0 && !(stale && rn > 0.1 * rprev && rn > floor_)) {
          /* accepted by the relative part only: one more correction with the factors at hand (a
             solve and a residual) takes the iterate to round-off, so that rtol costs no accuracy */
          if (polished || dmech_measure(r_, ones) <= tol) break;
          polished = 1;
          rprev = rn;
          fresh = 0;
          dmech_lu_solve(J, piv, r_);
          for (i = 0; i < NZ; ++i) z[i] -= r_[i];
          continue;
        }
        if (rn > thr) {
          if (it >= max_iter) { code = DMECH_NOT_CONVERGED; break; }
          /* stagnated at round-off: no gain from new factors, or none for three iterations
             (round-off can make the iterates cycle, e.g. 2e-13, 2e-14, 2e-13, ...); accepted at
             the best iterate below the floor */
          if (rn <= floor_ && ((fresh && rn > 0.5 * rprev) || it - itbest >= 3)) {
            if (rsave < rn) {
              rn = rsave;
              memcpy(z, zsave, sizeof(double) * NZ);
              memcpy(xn, xsave, sizeof(double) * NX);
              memcpy(zg, gsave, sizeof(double) * NZ);
            }
            thr = rn;
            break;
          }
          if (rn <= floor_ && rn < rsave && !jac_at_z) {   /* the best iterate at round-off so far */
            rsave = rn;
            memcpy(zsave, z, sizeof(double) * NZ);
            memcpy(xsave, xn, sizeof(double) * NX);
            memcpy(gsave, zg, sizeof(double) * NZ);
          }
        }
        /* refactorise unless the last correction contracted 10x (kept factors get one try) */
        fresh = !have_jac || (it > 0 && rn > (stale ? DMECH_KEEP_RATE : 0.1) * rprev);
        if (fresh) {
          double amax = 0.0, ws = 0.0;
          stale = 0;
          for (j = 0; j < DMECH_NJAC && !jac_at_z; ++j) {   /* the Jacobian, block of columns by block */
            wk.res[0] = J + dmech_jac_cols[j] * NZ;
            if (dmech_jac_funcs[j](wk.arg, wk.res, wk.iw, wk.w, 0)) break;
          }
          if (!jac_at_z && j < DMECH_NJAC) { code = DMECH_EVAL_ERROR; break; }
          if (!dmech_all_finite(J, NZ * NZ)) { code = DMECH_NONFINITE_JAC; break; }
          for (i = 0; i < NZ; ++i) {                 /* row sizes s_i and weights w_i */
            double si = 0.0;
            for (j = 0; j < NZ; ++j) {
              double a = dmech_abs(J[i + j * NZ]), zj = dmech_abs(z[j]);
              si += a * (zj > 1.0 ? zj : 1.0);
              if (a > amax) amax = a;
            }
            w_[i] = tol / (tol + DMECH_RTOL * si);
            if (w_[i] * si > ws) ws = w_[i] * si;
          }
          floor_ = 16.0 * DBL_EPSILON * ws;
          code = dmech_lu_factor(J, piv, amax);
          if (code) break;
          if (!have_jac) {                           /* measure again in the weights just found */
            have_jac = 1;
            rn = dmech_measure(r_, w_);
            if (rn <= thr) polished = 1;             /* the correction below is the last one */
          }
        }
        rprev = rn;
        dmech_lu_solve(J, piv, r_);
        for (i = 0; i < NZ; ++i) z[i] -= r_[i];
      }
      nit += it;
      if (!code || code == DMECH_EVAL_ERROR) break;   /* else retry once from pk alone */
    }
    if (!code) {             /* the new error, and the degree of extrapolation for the next step */
      double last = 0.0;
      for (i = 0; i < NZ; ++i) g_[i] = e_[i] = z[i] - pk[i];
      for (j = 0, order = 0; j <= nh; ++j) {         /* g_: the error of degree j's guess */
        double m = 0.0;
        if (j > 0)
          for (i = 0; i < NZ; ++i) g_[i] -= D[j - 1][i];
        for (i = 0; i < NZ; ++i)
          if (dmech_abs(g_[i]) > m) m = dmech_abs(g_[i]);
        if (j > 0 && !(m <= DMECH_EXTRAP_GAIN * last)) break;   /* each degree must gain */
        order = j;
        last = m;
      }
      dmech_push_error(D, e_);
      if (nh < DMECH_NHIST) ++nh;
    } else nh = order = 0;
    kept = !code && have_jac;              /* J holds factors of this step (or an earlier one) */
    floor_kept = floor_;
    R[k] = rn;
    TOL[k] = thr;
    NIT[k] = nit;
    if (!code) {
      if (k >= first && (every <= 1 || (k - first) % every == 0)) {
        wk.res[0] = INV + k * NINV;
        if (DMECH_FN(invariants)(wk.arg, wk.res, wk.iw, wk.w, 0)) code = DMECH_EVAL_ERROR;
        else if (!dmech_all_finite(INV + k * NINV, NINV)) code = DMECH_NONFINITE_STATE;
      }
      if (!code && !dmech_all_finite(xn, NX)) code = DMECH_NONFINITE_STATE;
    }
    if (code) { NIT[k] = -code; fail = k; break; }
  }
  if (E) {
    double* e = E + DMECH_NHIST * NZ;
    for (j = 0; j < DMECH_NHIST; ++j) memcpy(E + j * NZ, D[j], sizeof(double) * NZ);
    e[0] = nh;
    e[1] = order;
    e[2] = kept ? 1.0 : 0.0;
    e[3] = floor_kept;
    e[4] = guess_ok ? 1.0 : 0.0;
    if (kept) {
      memcpy(e + 5, w_, sizeof(double) * NZ);
      for (i = 0; i < NZ; ++i) e[NZ + 5 + i] = (double) piv[i];
      memcpy(e + 2 * NZ + 5, J, sizeof(double) * NZ * NZ);
    }
  }
  dmech_work_free(&wk);
  free(J);
  return fail;
}

long long DMECH_FN(run)(long long n, const double* x0, const double* zg0, const double* U,
                        const double* P, double h, double tol, long long max_iter, double* X,
                        double* Z, double* R, double* INV, long long* NIT, double* TOL) {
  return DMECH_FN(run_carry)(n, x0, zg0, U, P, h, tol, max_iter, X, Z, R, INV, NIT, TOL, NULL);
}
