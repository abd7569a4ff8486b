/* double_pendulum: sizes, the stepping driver and plain wrappers of the generated functions (written by dmech). */
#ifndef DOUBLE_PENDULUM_API_H
#define DOUBLE_PENDULUM_API_H
#include "double_pendulum.h"
#ifdef __cplusplus
extern "C" {
#endif
#define DOUBLE_PENDULUM_NX 4
#define DOUBLE_PENDULUM_NZ 2
#define DOUBLE_PENDULUM_NU 0
#define DOUBLE_PENDULUM_NP 5
#define DOUBLE_PENDULUM_ND 4
#define DOUBLE_PENDULUM_NINV 1
#define DOUBLE_PENDULUM_NCONS 1
#define DOUBLE_PENDULUM_TOL 1e-12
#define DOUBLE_PENDULUM_MAX_ITER 50
/* |initial-data residual| above which the initial data are off the constraint set */
#define DOUBLE_PENDULUM_CONS_TOL 1e-09

#define DOUBLE_PENDULUM_CARRY 21
/* what double_pendulum_run returns when every step met tol, and when it could not allocate its work arrays */
#define DOUBLE_PENDULUM_RUN_OK (-1)
#define DOUBLE_PENDULUM_NO_MEMORY (-2)

/* the whole run: -1 when every step met tol, -2 out of memory, else the first failed step k
   (NIT[k] = -code, a failure code of dmech_abi.h) */
long long double_pendulum_run(long long n, const double* x0, const double* zg0, const double* U, const double* P, double h, double tol, long long max_iter, double* X, double* Z, double* R, double* INV, long long* NIT, double* TOL);
/* the same, continuing a run: E (DOUBLE_PENDULUM_CARRY doubles, zero before the first call) carries what one
   step hands the next (the Newton predictor's correction, kept Newton factors), so a run
   continued in calls from the last state and guess is bit-identical to one call */
long long double_pendulum_run_carry(long long n, const double* x0, const double* zg0, const double* U, const double* P, double h, double tol, long long max_iter, double* X, double* Z, double* R, double* INV, long long* NIT, double* TOL, double* E);
/* the same, evaluating the invariants only at steps first, first + every, ... (a run that
   keeps every every-th step need not evaluate the others) */
long long double_pendulum_run_every(long long n, long long every, long long first, const double* x0, const double* zg0, const double* U, const double* P, double h, double tol, long long max_iter, double* X, double* Z, double* R, double* INV, long long* NIT, double* TOL, double* E);

/* z[2], x[4], u[0], p[5], h[1] -> r[2], x_next[4], zg_next[2] (dense, column-major); 0 on success */
int double_pendulum_residual_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* x_next, casadi_real* zg_next);
/* z[2], x[4], u[0], p[5], h[1] -> r[2], drdz[4] (dense, column-major); 0 on success */
int double_pendulum_residual_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* drdz);
/* z[2], x[4], u[0], p[5], h[1] -> drdz[4] (dense, column-major); 0 on success */
int double_pendulum_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* drdz);
/* z[2], x[4], u[0], p[5], h[1] -> inv[1] (dense, column-major); 0 on success */
int double_pendulum_invariants_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* inv);
/* d[4], p[5], h[1] -> x0[4], zg0[2], cons[1] (dense, column-major); 0 on success */
int double_pendulum_init_eval(const casadi_real* d, const casadi_real* p, const casadi_real* h, casadi_real* x0, casadi_real* zg0, casadi_real* cons);

#ifdef __cplusplus
}
#endif
#endif
