/* Plain wrappers of the generated functions (written by dmech). */
#include <stdlib.h>
#include "double_pendulum_api.h"

int double_pendulum_residual_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* x_next, casadi_real* zg_next) {
  const casadi_real* inputs[] = {z, x, u, p, h};
  casadi_real* outputs[] = {r, x_next, zg_next};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  double_pendulum_residual_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < 5 ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < 3 ? outputs[i] : 0;
    mem = double_pendulum_residual_checkout();
    flag = double_pendulum_residual(arg, res, iw, w, mem);
    double_pendulum_residual_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_residual_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* r, casadi_real* drdz) {
  const casadi_real* inputs[] = {z, x, u, p, h};
  casadi_real* outputs[] = {r, drdz};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  double_pendulum_residual_jacobian_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < 5 ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < 2 ? outputs[i] : 0;
    mem = double_pendulum_residual_jacobian_checkout();
    flag = double_pendulum_residual_jacobian(arg, res, iw, w, mem);
    double_pendulum_residual_jacobian_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_jacobian_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* drdz) {
  const casadi_real* inputs[] = {z, x, u, p, h};
  casadi_real* outputs[] = {drdz};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  double_pendulum_jacobian_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < 5 ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < 1 ? outputs[i] : 0;
    mem = double_pendulum_jacobian_checkout();
    flag = double_pendulum_jacobian(arg, res, iw, w, mem);
    double_pendulum_jacobian_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_invariants_eval(const casadi_real* z, const casadi_real* x, const casadi_real* u, const casadi_real* p, const casadi_real* h, casadi_real* inv) {
  const casadi_real* inputs[] = {z, x, u, p, h};
  casadi_real* outputs[] = {inv};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  double_pendulum_invariants_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < 5 ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < 1 ? outputs[i] : 0;
    mem = double_pendulum_invariants_checkout();
    flag = double_pendulum_invariants(arg, res, iw, w, mem);
    double_pendulum_invariants_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

int double_pendulum_init_eval(const casadi_real* d, const casadi_real* p, const casadi_real* h, casadi_real* x0, casadi_real* zg0, casadi_real* cons) {
  const casadi_real* inputs[] = {d, p, h};
  casadi_real* outputs[] = {x0, zg0, cons};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  double_pendulum_init_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < 3 ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < 3 ? outputs[i] : 0;
    mem = double_pendulum_init_checkout();
    flag = double_pendulum_init(arg, res, iw, w, mem);
    double_pendulum_init_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}

