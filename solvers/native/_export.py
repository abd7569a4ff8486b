"""Standalone C for embedding: sources, a header for every function, an example program and its
build files, with no Python needed to build or run them.

``export_c(eqs, folder)`` writes

==========================  ===================================================================
``<name>.c``, ``<name>.h``  CasADi's generated functions (``<name>_residual``, ``_init``, ...)
``<name>_run.c``            the stepping driver ``<name>_run`` (the whole N-step loop)
``<name>_api.h/.c``         sizes (``<NAME>_NX`` ...), the prototype of ``<name>_run`` and, for
                            every generated function ``f``, a plain wrapper ``f_eval(in..., out...)``
                            that manages CasADi's work arrays itself
``main.c``                  an example: initial data (checked against the constraints, as
                            ``Simulator.run`` does) and parameters from the command line, the
                            run, t and the state printed one step per line
``Makefile``, ``CMakeLists.txt``  build ``<name>_demo`` (``make``, or ``cmake -B build && cmake --build build``)
``manifest.json``           argument layout, scheme, versions
==========================  ===================================================================
"""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import casadi as ca

from dmech.derive import DiscreteEquations

from ._codegen import generate_c
from ._driver import FAILURES, carry_size, driver_source
from dmech.solvers._functions import StepFunctions, build_functions

__all__ = ["export_c", "manifest", "exported_functions"]


def exported_functions(f: StepFunctions) -> list[ca.Function]:
    """The generated functions a compiled simulator (and an exported folder) contains."""
    return f.c_functions()


def manifest(eqs: DiscreteEquations, f: StepFunctions) -> dict:
    """Layout and provenance written next to the generated code."""
    return {
        "scheme": eqs.scheme, "rule": eqs.rule, "order": eqs.order, "reference": eqs.reference,
        "tol": f.tol, "rtol": f.rtol, "max_iter": f.max_iter,
        "layout": {
            "x (state)": {k: [str(s) for s in v] for k, v in eqs.state},
            "z (unknowns)": {k: [str(s) for s in v] for k, v in eqs.unknowns},
            "u (inputs)": {k: [str(s) for s in v] for k, v in eqs.inputs},
            "p (params)": [str(s) for s in eqs.params],
            "d (initial data)": {k: [str(s) for s in v] for k, v in eqs.initial_data},
            "inv (invariants)": f.invariant_sizes,
        },
        "driver": f"long long {eqs.name}_run(n, x0, zg0, U, P, h, tol, max_iter, X, Z, R, INV, NIT, TOL): "
                  "-1 on success, -2 if out of memory, else the first failed step k with NIT[k] = -code; "
                  "converged when |r_i| <= tol + rtol s_i for every row",
        "driver_failure_codes": {str(k): v for k, v in FAILURES.items()},
    }


def _run_prototype(name: str, driver: str, entry: str = "run") -> str:
    """The declaration of ``<name>_<entry>`` taken from the driver's definition."""
    m = re.search(rf"^[A-Za-z_][\w \*]*\b{name}_{entry}\s*\([^)]*\)", driver, re.M)
    if m is None:
        raise RuntimeError(f"the stepping driver does not define {name}_{entry}")
    return " ".join(m.group(0).split()) + ";"


def _wrapper(fn: ca.Function) -> tuple[str, str]:
    """Prototype and definition of ``<f>_eval(in..., out...)`` (dense inputs and outputs)."""
    f = fn.name()
    ins = [f"const casadi_real* {fn.name_in(i)}" for i in range(fn.n_in())]
    outs = [f"casadi_real* {fn.name_out(i)}" for i in range(fn.n_out())]
    doc = ", ".join(f"{fn.name_in(i)}[{fn.numel_in(i)}]" for i in range(fn.n_in())) + " -> " + \
        ", ".join(f"{fn.name_out(i)}[{fn.numel_out(i)}]" for i in range(fn.n_out()))
    proto = f"int {f}_eval({', '.join(ins + outs)})"
    body = f"""{proto} {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 1;
  {f}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg + 1)); res = malloc(sizeof(*res) * (sz_res + 1));
  iw = malloc(sizeof(*iw) * (sz_iw + 1)); w = malloc(sizeof(*w) * (sz_w + 1));
  if (arg && res && iw && w) {{
    for (i = 0; i < sz_arg; ++i) arg[i] = 0;
    for (i = 0; i < sz_res; ++i) res[i] = 0;
{''.join(f"    arg[{i}] = {fn.name_in(i)};" + chr(10) for i in range(fn.n_in()))}{''.join(f"    res[{i}] = {fn.name_out(i)};" + chr(10) for i in range(fn.n_out()))}    mem = {f}_checkout();
    flag = {f}(arg, res, iw, w, mem);
    {f}_release(mem);
  }}
  free(arg); free(res); free(iw); free(w);
  return flag;
}}
"""
    return f"/* {doc} (dense, column-major); 0 on success */\n{proto};", body


#: |residual| above which the example program refuses the initial data: Simulator.run's test
#: (solvers/_simulate.py, ``_check_consistency``)
CONSISTENCY_TOL = 1e-9


def _c_string(text: str) -> str:
    """A C string literal of ``text`` (UTF-8; quotes, backslashes and non-ASCII bytes escaped)."""
    out = []
    for b in text.encode():
        c = chr(b)
        out.append(c if 32 <= b < 127 and c not in '"\\?' else f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def _main_c(name: str, s: dict[str, int], data: list[tuple[str, int]], consistency: dict[str, int],
            clock: int | None) -> str:
    """The example program. ``data``: the initial-data blocks (name, size); ``consistency``: the
    initial-data residual blocks; ``clock``: the column of the carried clock (t_0, k) in the
    state of non-autonomous equations, else None."""
    N = name.upper()
    layout = ", ".join(f"{b}[{n}]" for b, n in data) or "none"
    if clock is None:
        t_doc, t_expr = "t = k H", "k * h"
    else:   # the times the steps used, as Trajectory.t: t_0 + k h from the carried clock
        t_doc, t_expr = "t = t0 + k H (t0 in d)", f"X[k * {N}_NX + {clock}] + X[k * {N}_NX + {clock + 1}] * h"
    helper, check, o = "", "", 0
    if consistency:
        helper = f"""
static int off_constraints(const char* what, double residual) {{
  fprintf(stderr, "initial data violate the %s: residual %.3g (> %g); give initial data on the constraint set\\n",
          what, residual, {N}_CONS_TOL);
  return 5;
}}
"""
        check = "  /* refuse initial data off the constraint set, as Simulator.run does (NaN fails too) */\n"
    for cname, size in consistency.items():
        check += (f"  for (i = {o}; i < {o + size}; ++i)\n"
                  f"    if (!(fabs(cons[i]) <= {N}_CONS_TOL)) return off_constraints({_c_string(cname)}, cons[i]);\n")
        o += size
    return f"""/* Example: run {name} from C. Build with `make` (or CMake), then
     ./{name}_demo STEPS H d[{s['d']}]... p[{s['p']}]...
   with STEPS > 0, H > 0, the initial data d = ({layout}) and the parameters p in
   manifest.json's order. Prints {t_doc} and the state x ({s['x']} values) of every step
   k = 0..STEPS; inputs (if any) are held at zero. Exit status: 0 done, 1 Newton failed,
   2 bad arguments, 3 evaluating the initial state failed, 4 out of memory, 5 initial data
   off the constraint set. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "{name}_api.h"
{helper}
int main(int argc, char** argv) {{
  long long n, k, fail;
  int i;
  char* end;
  double h, d[{N}_ND + 1], P[{N}_NP + 1], x0[{N}_NX + 1], zg0[{N}_NZ + 1], cons[{N}_NCONS + 1];
  double *X, *Z, *R, *INV, *U, *TOL;
  long long* NIT;
  if (argc != 3 + {N}_ND + {N}_NP) {{
    fprintf(stderr, "usage: %s STEPS H d[%d] p[%d]\\n", argv[0], {N}_ND, {N}_NP);
    return 2;
  }}
  n = strtoll(argv[1], &end, 10);
  if (end == argv[1] || *end || n <= 0) {{
    fprintf(stderr, "STEPS must be a positive integer, got '%s'\\n", argv[1]);
    return 2;
  }}
  h = strtod(argv[2], &end);
  if (end == argv[2] || *end || !(h > 0) || !isfinite(h)) {{
    fprintf(stderr, "H must be a positive finite number, got '%s'\\n", argv[2]);
    return 2;
  }}
  for (i = 0; i < {N}_ND + {N}_NP; ++i) {{   /* every value a finite number ("abc" was read as 0) */
    double v = strtod(argv[3 + i], &end);
    if (end == argv[3 + i] || *end || !isfinite(v)) {{
      fprintf(stderr, "%s %d must be a finite number, got '%s'\\n", i < {N}_ND ? "d" : "p",
              i < {N}_ND ? i : i - {N}_ND, argv[3 + i]);
      return 2;
    }}
    if (i < {N}_ND) d[i] = v; else P[i - {N}_ND] = v;
  }}
  if ({name}_init_eval(d, P, &h, x0, zg0, cons)) {{  /* initial data -> state, Newton guess */
    fprintf(stderr, "evaluating the initial state failed\\n");
    return 3;
  }}
{check}  X = malloc(sizeof(double) * (n + 1) * {N}_NX); Z = malloc(sizeof(double) * (n * {N}_NZ + 1));
  R = malloc(sizeof(double) * n); INV = malloc(sizeof(double) * (n * {N}_NINV + 1));
  U = calloc(n * {N}_NU + 1, sizeof(double)); NIT = malloc(sizeof(long long) * n); TOL = malloc(sizeof(double) * n);
  if (!X || !Z || !R || !INV || !U || !NIT || !TOL) {{ fprintf(stderr, "out of memory\\n"); return 4; }}
  fail = {name}_run(n, x0, zg0, U, P, h, {N}_TOL, {N}_MAX_ITER, X, Z, R, INV, NIT, TOL);
  if (fail != -1) {{ fprintf(stderr, "Newton failed at step %lld\\n", fail); return 1; }}
  for (k = 0; k <= n; ++k) {{
    printf("%.17g", {t_expr});
    for (i = 0; i < {N}_NX; ++i) printf(" %.17g", X[k * {N}_NX + i]);
    printf("\\n");
  }}
  free(X); free(Z); free(R); free(INV); free(U); free(NIT); free(TOL);
  return 0;
}}
"""


def export_c(eqs: DiscreteEquations, directory: str | Path, *, tol: float = 1e-12, max_iter: int = 50) -> Path:
    """Write standalone C for ``eqs`` into ``directory`` (no compilation); see the module table.

    Parameters
    ----------
    eqs : DiscreteEquations
    directory : path
        Created if needed; existing files of the same names are overwritten.
    tol, max_iter : float, int
        The Newton tolerance and iteration limit ``main.c`` passes to ``<name>_run``.

    Returns
    -------
    Path
        ``directory``. Build the example there with ``make`` (or CMake): it needs only a C99
        compiler and the C library.
    """
    f = build_functions(eqs, tol=tol, max_iter=max_iter)
    name, s = eqs.name, f.sizes
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    functions = exported_functions(f)
    source, header = generate_c(functions, name)
    driver = driver_source(name, s, f.rtol, f.jacobian_columns, f.keep_jacobian, f.fuse_first)
    N = name.upper()
    wrappers = [_wrapper(fn) for fn in functions]
    clock, o = None, 0   # column of the carried clock (t_0, k) of non-autonomous equations
    for block, size in eqs.state.sizes.items():
        if block == "clock" and eqs.time is not None:
            clock = o
        o += size
    sizes = {"NX": s["x"], "NZ": s["z"], "NU": s["u"], "NP": s["p"], "ND": s["d"], "NINV": s["inv"],
             "NCONS": s["cons"]}
    api_h = (f"/* {name}: sizes, the stepping driver and plain wrappers of the generated functions "
             f"(written by dmech). */\n#ifndef {N}_API_H\n#define {N}_API_H\n#include \"{name}.h\"\n"
             "#ifdef __cplusplus\nextern \"C\" {\n#endif\n"
             + "".join(f"#define {N}_{k} {v}\n" for k, v in sizes.items())
             + f"#define {N}_TOL {f.tol!r}\n#define {N}_MAX_ITER {f.max_iter}\n"
             + "/* |initial-data residual| above which the initial data are off the constraint set */\n"
             + f"#define {N}_CONS_TOL {CONSISTENCY_TOL!r}\n\n"
             + f"#define {N}_CARRY {carry_size(s['z'])}\n\n"
             + "/* the whole run: -1 when every step met tol, else the first failed step */\n"
             + _run_prototype(name, driver) + "\n"
             + f"/* the same, continuing a run: E ({N}_CARRY doubles, zero before the first call) carries what one\n"
             + "   step hands the next (the Newton predictor's correction, kept Newton factors), so a run\n"
             + "   continued in calls from the last state and guess is bit-identical to one call */\n"
             + _run_prototype(name, driver, "run_carry") + "\n"
             + "/* the same, evaluating the invariants only at steps first, first + every, ... (a run that\n"
             + "   keeps every every-th step need not evaluate the others) */\n"
             + _run_prototype(name, driver, "run_every") + "\n\n"
             + "\n".join(p for p, _ in wrappers)
             + "\n#ifdef __cplusplus\n}\n#endif\n#endif\n")
    api_c = f"/* Plain wrappers of the generated functions (written by dmech). */\n#include <stdlib.h>\n" \
            f"#include \"{name}_api.h\"\n\n" + "\n".join(b for _, b in wrappers)
    sources = [f"{name}.c", f"{name}_run.c", f"{name}_api.c"]
    makefile = (f"# Builds the example {name}_demo with no Python (written by dmech).\nCC ?= cc\nCFLAGS ?= -O2\n\n"
                f"{name}_demo: main.c {' '.join(sources)} {name}.h {name}_api.h\n"
                f"\t$(CC) $(CFLAGS) -o $@ main.c {' '.join(sources)} -lm\n\nclean:\n\trm -f {name}_demo\n")
    cmake = (f"cmake_minimum_required(VERSION 3.10)\nproject({name} C)\n"
             f"add_library({name} STATIC {' '.join(sources)})\n"
             f"target_include_directories({name} PUBLIC ${{CMAKE_CURRENT_SOURCE_DIR}})\n"
             f"add_executable({name}_demo main.c)\n"
             f"target_link_libraries({name}_demo PRIVATE {name})\nif(UNIX)\n  target_link_libraries({name} PUBLIC m)\nendif()\n")
    main_c = _main_c(name, s, list(eqs.initial_data.sizes.items()), f.consistency_sizes, clock)
    files = {f"{name}.c": source, f"{name}.h": header, f"{name}_run.c": driver, f"{name}_api.h": api_h,
             f"{name}_api.c": api_c, "main.c": main_c, "Makefile": makefile, "CMakeLists.txt": cmake}
    for fn, text in files.items():
        (folder / fn).write_text(text)
    digest = hashlib.sha256("".join(files[k] for k in sorted(files)).encode()).hexdigest()
    info = {"name": name, "source_sha256": digest, "casadi": ca.__version__,
            "functions": [fn.name() for fn in functions], "files": sorted(files)} | manifest(eqs, f)
    (folder / "manifest.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
    return folder
