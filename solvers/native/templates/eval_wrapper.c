int ${function}_eval(${params}) {
  const casadi_real* inputs[] = {${inputs}};
  casadi_real* outputs[] = {${outputs}};
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  int mem, flag = 1;
  ${function}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1));
  res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {
    for (i = 0; i < sz_arg; ++i) arg[i] = i < ${n_in} ? inputs[i] : 0;
    for (i = 0; i < sz_res; ++i) res[i] = i < ${n_out} ? outputs[i] : 0;
    mem = ${function}_checkout();
    flag = ${function}(arg, res, iw, w, mem);
    ${function}_release(mem);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}
