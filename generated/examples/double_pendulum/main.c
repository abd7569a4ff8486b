/* Example: run double_pendulum from C. Build with `make` (or CMake), then
     ./double_pendulum_demo STEPS H d[4]... p[5]...
   with STEPS > 0, H > 0, the initial data d = (q[2], v[2]) and the parameters p in
   manifest.json's order. Prints t = k H and the state x (4 values) of every step
   k = 0..STEPS; inputs (if any) are held at zero. Exit status: 0 done, 1 Newton failed,
   2 bad arguments, 3 evaluating the initial state failed, 4 out of memory, 5 initial data
   off the constraint set. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "double_pendulum_api.h"

int main(int argc, char** argv) {
  long long n, k, fail;
  int i;
  char* end;
  double h, d[DOUBLE_PENDULUM_ND + 1], P[DOUBLE_PENDULUM_NP + 1], x0[DOUBLE_PENDULUM_NX + 1], zg0[DOUBLE_PENDULUM_NZ + 1], cons[DOUBLE_PENDULUM_NCONS + 1];
  double *X, *Z, *R, *INV, *U, *TOL;
  long long* NIT;
  if (argc != 3 + DOUBLE_PENDULUM_ND + DOUBLE_PENDULUM_NP) {
    fprintf(stderr, "usage: %s STEPS H d[%d] p[%d]\n", argv[0], DOUBLE_PENDULUM_ND, DOUBLE_PENDULUM_NP);
    return 2;
  }
  n = strtoll(argv[1], &end, 10);
  if (end == argv[1] || *end || n <= 0) {
    fprintf(stderr, "STEPS must be a positive integer, got '%s'\n", argv[1]);
    return 2;
  }
  h = strtod(argv[2], &end);
  if (end == argv[2] || *end || !(h > 0) || !isfinite(h)) {
    fprintf(stderr, "H must be a positive finite number, got '%s'\n", argv[2]);
    return 2;
  }
  for (i = 0; i < DOUBLE_PENDULUM_ND + DOUBLE_PENDULUM_NP; ++i) {   /* every value a finite number ("abc" was read as 0) */
    double v = strtod(argv[3 + i], &end);
    if (end == argv[3 + i] || *end || !isfinite(v)) {
      fprintf(stderr, "%s %d must be a finite number, got '%s'\n", i < DOUBLE_PENDULUM_ND ? "d" : "p",
              i < DOUBLE_PENDULUM_ND ? i : i - DOUBLE_PENDULUM_ND, argv[3 + i]);
      return 2;
    }
    if (i < DOUBLE_PENDULUM_ND) d[i] = v; else P[i - DOUBLE_PENDULUM_ND] = v;
  }
  if (double_pendulum_init_eval(d, P, &h, x0, zg0, cons)) {  /* initial data -> state, Newton guess */
    fprintf(stderr, "evaluating the initial state failed\n");
    return 3;
  }
  X = malloc(sizeof(double) * (n + 1) * DOUBLE_PENDULUM_NX); Z = malloc(sizeof(double) * (n * DOUBLE_PENDULUM_NZ + 1));
  R = malloc(sizeof(double) * n); INV = malloc(sizeof(double) * (n * DOUBLE_PENDULUM_NINV + 1));
  U = calloc(n * DOUBLE_PENDULUM_NU + 1, sizeof(double)); NIT = malloc(sizeof(long long) * n); TOL = malloc(sizeof(double) * n);
  if (!X || !Z || !R || !INV || !U || !NIT || !TOL) { fprintf(stderr, "out of memory\n"); return 4; }
  fail = double_pendulum_run(n, x0, zg0, U, P, h, DOUBLE_PENDULUM_TOL, DOUBLE_PENDULUM_MAX_ITER, X, Z, R, INV, NIT, TOL);
  if (fail != -1) { fprintf(stderr, "Newton failed at step %lld\n", fail); return 1; }
  for (k = 0; k <= n; ++k) {
    printf("%.17g", k * h);
    for (i = 0; i < DOUBLE_PENDULUM_NX; ++i) printf(" %.17g", X[k * DOUBLE_PENDULUM_NX + i]);
    printf("\n");
  }
  free(X); free(Z); free(R); free(INV); free(U); free(NIT); free(TOL);
  return 0;
}
