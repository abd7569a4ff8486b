/* Example: run double_pendulum from C. Build with `make` (or CMake), then
     ./double_pendulum_demo STEPS H d[4]... p[5]...
   with STEPS > 0, 0 < H <= DEMO_MAX_H, the initial data d = (q[2], v[2]) and the parameters p in
   manifest.json's order. Prints t = k H and the state x (4 values) of every step
   k = 0..STEPS; inputs (if any) are held at zero. Exit status: 0 done, 1 Newton failed,
   2 bad arguments, 3 evaluating the initial state failed, 4 out of memory, 5 initial data
   off the constraint set. (Written by dmech from solvers/native/templates/main.c.) */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include "double_pendulum_api.h"

#define DEMO_NX DOUBLE_PENDULUM_NX
#define DEMO_NZ DOUBLE_PENDULUM_NZ
#define DEMO_NU DOUBLE_PENDULUM_NU
#define DEMO_NP DOUBLE_PENDULUM_NP
#define DEMO_ND DOUBLE_PENDULUM_ND
#define DEMO_NINV DOUBLE_PENDULUM_NINV
#define DEMO_NCONS DOUBLE_PENDULUM_NCONS
#define DEMO_CONS_TOL DOUBLE_PENDULUM_CONS_TOL
/* values stored per step: X, Z, INV, U, and R, TOL, NIT */
#define DEMO_PER_STEP (DEMO_NX + DEMO_NZ + DEMO_NINV + DEMO_NU + 3)
/* the column of the carried clock (t_0, k) in the state of a time-dependent model, else -1 */
#define DEMO_CLOCK (-1)
/* the largest step H accepted: a step above it is almost surely a mistake of units (the program
   would run, and print times of 1e300); raise it here if the model's time unit needs it */
#define DEMO_MAX_H 1000000.0

/* the blocks of the initial-data residuals cons: what they check, their first and end entry */
static const struct {
  const char* what;
  int first, end;
} demo_constraints[] = {
  {"Legendre map", 0, 1},
  {NULL, 0, 0}
};

/* 0 when every initial-data residual is within DEMO_CONS_TOL (NaN fails too), as Simulator.run
   requires; else 5, with a message naming the violated constraint */
static int check_constraints(const double* cons) {
  int b, i;
  for (b = 0; demo_constraints[b].what; ++b)
    for (i = demo_constraints[b].first; i < demo_constraints[b].end; ++i)
      if (!(fabs(cons[i]) <= DEMO_CONS_TOL)) {
        fprintf(stderr, "initial data violate the %s: residual %.3g (> %g); give initial data on the constraint set\n",
                demo_constraints[b].what, cons[i], DEMO_CONS_TOL);
        return 5;
      }
  return 0;
}

/* rows x width + 1 elements of size bytes (zeroed when zero != 0); NULL when that many bytes
   cannot be addressed (checked before multiplying) or allocated */
static void* demo_alloc(long long rows, long long width, size_t size, int zero) {
  size_t count;
  if (rows < 0 || width < 0) return NULL;
  if (width > 0 && (unsigned long long) rows > (SIZE_MAX / size - 1) / (unsigned long long) width) return NULL;
  count = (size_t) rows * (size_t) width + 1;
  return zero ? calloc(count, size) : malloc(count * size);
}

int main(int argc, char** argv) {
  long long n, k, fail;
  int i, status = 0;
  char* end;
  double h, d[DEMO_ND + 1], P[DEMO_NP + 1], x0[DEMO_NX + 1], zg0[DEMO_NZ + 1], cons[DEMO_NCONS + 1];
  double *X, *Z, *R, *INV, *U, *TOL;
  long long* NIT;
  if (argc != 3 + DEMO_ND + DEMO_NP) {
    fprintf(stderr, "usage: %s STEPS H d[%d] p[%d]\n", argv[0], DEMO_ND, DEMO_NP);
    return 2;
  }
  n = strtoll(argv[1], &end, 10);
  if (end == argv[1] || *end || n <= 0) {
    fprintf(stderr, "STEPS must be a positive integer, got '%s'\n", argv[1]);
    return 2;
  }
  /* (n + 1) DEMO_PER_STEP values must be addressable: checked here, before any product is formed
     (strtoll saturates at LLONG_MAX, and n + 1 would overflow there) */
  if ((unsigned long long) n >= (SIZE_MAX / sizeof(double) - 1) / DEMO_PER_STEP) {
    fprintf(stderr, "STEPS must be a positive integer below %llu (its outputs, %d values per step, must fit "
            "in memory), got '%s'\n", (unsigned long long) ((SIZE_MAX / sizeof(double) - 1) / DEMO_PER_STEP),
            DEMO_PER_STEP, argv[1]);
    return 2;
  }
  h = strtod(argv[2], &end);
  if (end == argv[2] || *end || !(h > 0) || !isfinite(h) || h > DEMO_MAX_H) {
    fprintf(stderr, "H must be a positive finite number at most %g (DEMO_MAX_H in main.c), got '%s'\n",
            DEMO_MAX_H, argv[2]);
    return 2;
  }
  for (i = 0; i < DEMO_ND + DEMO_NP; ++i) {   /* every value a finite number ("abc" was read as 0) */
    double v = strtod(argv[3 + i], &end);
    if (end == argv[3 + i] || *end || !isfinite(v)) {
      fprintf(stderr, "%s %d must be a finite number, got '%s'\n", i < DEMO_ND ? "d" : "p",
              i < DEMO_ND ? i : i - DEMO_ND, argv[3 + i]);
      return 2;
    }
    if (i < DEMO_ND) d[i] = v; else P[i - DEMO_ND] = v;
  }
  if (double_pendulum_init_eval(d, P, &h, x0, zg0, cons)) {  /* initial data -> state, Newton guess */
    fprintf(stderr, "evaluating the initial state failed\n");
    return 3;
  }
  if (check_constraints(cons)) return 5;
  X = (double*) demo_alloc(n + 1, DEMO_NX, sizeof(double), 0);
  Z = (double*) demo_alloc(n, DEMO_NZ, sizeof(double), 0);
  R = (double*) demo_alloc(n, 1, sizeof(double), 0);
  INV = (double*) demo_alloc(n, DEMO_NINV, sizeof(double), 0);
  U = (double*) demo_alloc(n, DEMO_NU, sizeof(double), 1);
  NIT = (long long*) demo_alloc(n, 1, sizeof(long long), 0);
  TOL = (double*) demo_alloc(n, 1, sizeof(double), 0);
  if (!X || !Z || !R || !INV || !U || !NIT || !TOL) {
    fprintf(stderr, "out of memory: STEPS = %lld needs %.3g GB\n", n, (double) n * DEMO_PER_STEP * 8e-9);
    status = 4;
  } else {
    fail = double_pendulum_run(n, x0, zg0, U, P, h, DOUBLE_PENDULUM_TOL, DOUBLE_PENDULUM_MAX_ITER, X, Z, R, INV, NIT, TOL);
    if (fail == DOUBLE_PENDULUM_NO_MEMORY) {
      fprintf(stderr, "out of memory (the driver's work arrays)\n");
      status = 4;
    } else if (fail != DOUBLE_PENDULUM_RUN_OK) {
      fprintf(stderr, "Newton failed at step %lld (failure code %lld: see dmech_abi.h)\n", fail, -NIT[fail]);
      status = 1;
    } else
      for (k = 0; k <= n; ++k) {
#if DEMO_CLOCK >= 0
        printf("%.17g", X[k * DEMO_NX + DEMO_CLOCK] + X[k * DEMO_NX + DEMO_CLOCK + 1] * h);
#else
        printf("%.17g", k * h);
#endif
        for (i = 0; i < DEMO_NX; ++i) printf(" %.17g", X[k * DEMO_NX + i]);
        printf("\n");
      }
  }
  free(X); free(Z); free(R); free(INV); free(U); free(NIT); free(TOL);
  return status;
}
