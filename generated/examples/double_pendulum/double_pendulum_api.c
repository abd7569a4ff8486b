/* Plain wrappers of the generated functions (written by dmech). */
#include <stdlib.h>
#include "double_pendulum_api.h"

int double_pendulum_residual_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* x_next, casadi_real* zg_next) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  double_pendulum_residual_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
    arg[0] = z;
    arg[1] = x;
    arg[2] = u;
    arg[3] = p;
    arg[4] = h;
    res[0] = r;
    res[1] = x_next;
    res[2] = zg_next;
    mem = double_pendulum_residual_checkout();
    flag = double_pendulum_residual(arg, res, iw, w, mem);
    double_pendulum_residual_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_residual_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* drdz) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  double_pendulum_residual_jacobian_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
    arg[0] = z;
    arg[1] = x;
    arg[2] = u;
    arg[3] = p;
    arg[4] = h;
    res[0] = r;
    res[1] = drdz;
    mem = double_pendulum_residual_jacobian_checkout();
    flag = double_pendulum_residual_jacobian(arg, res, iw, w, mem);
    double_pendulum_residual_jacobian_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* drdz) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  double_pendulum_jacobian_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
    arg[0] = z;
    arg[1] = x;
    arg[2] = u;
    arg[3] = p;
    arg[4] = h;
    res[0] = drdz;
    mem = double_pendulum_jacobian_checkout();
    flag = double_pendulum_jacobian(arg, res, iw, w, mem);
    double_pendulum_jacobian_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_invariants_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* inv) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  double_pendulum_invariants_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
    arg[0] = z;
    arg[1] = x;
    arg[2] = u;
    arg[3] = p;
    arg[4] = h;
    res[0] = inv;
    mem = double_pendulum_invariants_checkout();
    flag = double_pendulum_invariants(arg, res, iw, w, mem);
    double_pendulum_invariants_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_init_eval(const casadi_real* d, const casadi_real* p, const casadi_real* h, casadi_real* x0, casadi_real* zg0, casadi_real* cons) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  double_pendulum_init_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
    arg[0] = d;
    arg[1] = p;
    arg[2] = h;
    res[0] = x0;
    res[1] = zg0;
    res[2] = cons;
    mem = double_pendulum_init_checkout();
    flag = double_pendulum_init(arg, res, iw, w, mem);
    double_pendulum_init_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}
