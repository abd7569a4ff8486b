/* dmech_abi.h: the calling convention of dmech's generated libraries (shipped by dmech next to
 * every generated source; do not edit). Its one definition is solvers/native/_abi.py; a test
 * (tests/test_templates.py) checks every value and prototype here against it.
 *
 * Included by the driver templates after the model's #defines (templates/driver_config.h), whose
 * DMECH_FN_<suffix> name the model's functions <name>_<suffix>; without them the prototypes name
 * DMECH_NAME_<suffix> (default dmech_model_<suffix>).
 */
#ifndef DMECH_ABI_H
#define DMECH_ABI_H

/* The generation of this convention (part of the cache key of every library). */
#define DMECH_ABI_VERSION 5

/* Return values of <name>_run and <name>_simulate: -1 when every step met tol, -2 out of memory,
   the other negative codes from <name>_simulate's start from initial data, else (>= 0) the index
   of the first failed step. */
#define DMECH_RUN_OK (-1)
#define DMECH_NO_MEMORY (-2)
#define DMECH_INIT_FAILED (-3)      /* the generated init function reported an evaluation error */
#define DMECH_INCONSISTENT (-4)     /* the initial data's consistency residuals are above cons_tol */
#define DMECH_STATE_NONFINITE (-5)  /* the initial state computed from the data is not finite */
#define DMECH_DATA_NONFINITE (-6)   /* the initial data are not finite */

/* Failure codes, written as -code into NIT[k] of the failed step k. */
#define DMECH_NOT_CONVERGED 1    /* residual above tol after max_iter iterations */
#define DMECH_SINGULAR 2         /* Newton matrix singular (zero or negligible pivot) */
#define DMECH_NONFINITE_JAC 3    /* Newton matrix not finite */
#define DMECH_NONFINITE_RES 4    /* residual not finite */
#define DMECH_NONFINITE_STATE 5  /* next state (or invariants) not finite */
#define DMECH_EVAL_ERROR 6       /* a generated function returned an error */

/* How many of the predictor's past errors are kept: the first guess extrapolates them with a
   polynomial of degree up to DMECH_NHIST - 1 (see <name>_run_carry). */
#define DMECH_NHIST 4
/* Doubles of the state <name>_run_carry carries between calls, for nz unknowns. */
#define DMECH_CARRY_SIZE(nz) ((nz) * (nz) + (DMECH_NHIST + 2) * (nz) + 5)

/* The packed buffer B of <name>_simulate_packed: DMECH_HDR header slots, then the blocks. */
#define DMECH_HDR 12
#define DMECH_SLOT_H 0           /* in: the step h */
#define DMECH_SLOT_TOL 1         /* in: the Newton tolerance */
#define DMECH_SLOT_MAX_ITER 2    /* in: Newton iterations per step */
#define DMECH_SLOT_CONS_TOL 3    /* in: largest |consistency residual| of accepted initial data */
#define DMECH_SLOT_MODE 4        /* in: DMECH_MODE_* bits */
#define DMECH_SLOT_NONFINITE 5   /* out: the failed step's outputs are not finite */
#define DMECH_SLOT_ABOVE_TOL 6   /* out: steps accepted at a tolerance above tol (round-off) */
#define DMECH_SLOT_NEWTON 7      /* out: Newton iterations of all steps of a run that met tol */
#define DMECH_SLOT_ENERGY 8      /* in: the energy's column in the invariants, -1 for none */
#define DMECH_SLOT_E_MIN 9       /* out: the energy's smallest value over a run that met tol */
#define DMECH_SLOT_E_MAX 10      /* out: its largest value */
#define DMECH_SLOT_E_JUMP 11     /* out: its largest change in one step */
#define DMECH_MODE_CHECK 1       /* check the consistency residuals of the initial data */
#define DMECH_MODE_START 2       /* start from the x0 and zg in B instead of initial data */

#ifndef DMECH_FN
#ifdef DMECH_FN_run
/* dmech defines DMECH_FN_<suffix> as <name>_<suffix> for every function the templates use
   (templates/driver_config.h): a model name that is itself a macro (linux, unix, NULL) is then
   never expanded */
#define DMECH_FN(suffix) DMECH_FN_##suffix
#else
#ifndef DMECH_NAME
#define DMECH_NAME dmech_model
#endif
#define DMECH_CAT_(a, b) a##_##b
#define DMECH_CAT(a, b) DMECH_CAT_(a, b)
#define DMECH_FN(suffix) DMECH_CAT(DMECH_NAME, suffix)
#endif
#endif

/* The entry points (templates/run_driver.c: run, run_carry, run_every; templates/batch_driver.c:
   simulate, simulate_packed, run_many). */
long long DMECH_FN(run)(long long n, const double* x0, const double* zg0, const double* U, const double* P,
                        double h, double tol, long long max_iter, double* X, double* Z, double* R, double* INV,
                        long long* NIT, double* TOL);
long long DMECH_FN(run_carry)(long long n, const double* x0, const double* zg0, const double* U,
                              const double* P, double h, double tol, long long max_iter, double* X, double* Z,
                              double* R, double* INV, long long* NIT, double* TOL, double* E);
long long DMECH_FN(run_every)(long long n, long long every, long long first, const double* x0,
                              const double* zg0, const double* U, const double* P, double h, double tol,
                              long long max_iter, double* X, double* Z, double* R, double* INV,
                              long long* NIT, double* TOL, double* E);
long long DMECH_FN(simulate)(long long n, const double* D, const double* x0in, const double* zgin,
                             const double* U, const double* P, double h, double tol, long long max_iter,
                             double cons_tol, int check, double* X, double* Z, double* R, double* INV,
                             long long* NIT, double* TOL, double* x0, double* zg, double* cons,
                             long long* INFO);
long long DMECH_FN(simulate_packed)(long long n, double* B, const double* U);
long long DMECH_FN(run_many)(long long b0, long long b1, long long n, const double* D, long long sD,
                             double* x0, double* zg, const double* U, long long sU, const double* P,
                             long long sP, double h, double tol, long long max_iter, double cons_tol,
                             long long check, double* X, double* Z, double* R, double* INV,
                             long long* NIT, double* TOL, double* cons, long long* FAIL, long long* INFO);

#endif
