"""Standalone C for embedding: sources, a header for every function, an example program and its
build files, with no Python needed to build or run them.

``export_c(eqs, folder)`` writes

==========================  ===================================================================
``<name>.c``, ``<name>.h``  CasADi's generated functions (``<name>_residual``, ``_init``, ...)
``<name>_run.c``            the stepping driver ``<name>_run`` (the whole N-step loop)
``dmech_abi.h``             the calling convention the driver is compiled with (codes, prototypes)
``<name>_api.h/.c``         sizes (``<NAME>_NX`` ...), the prototype of ``<name>_run`` and, for
                            every generated function ``f``, a plain wrapper ``f_eval(in..., out...)``
                            that manages CasADi's work arrays itself
``main.c``                  an example: initial data (checked against the constraints, as
                            ``Simulator.run`` does) and parameters from the command line, the
                            run, t and the state printed one step per line
``Makefile``, ``CMakeLists.txt``  build ``<name>_demo`` (``make``, or ``cmake -B build && cmake --build build``)
``manifest.json``           argument layout, scheme, versions
==========================  ===================================================================

Every C, Make and CMake text is a template of ``templates/`` (``main.c``, ``model_api.h``,
``model_api.c``, ``eval_wrapper.h/.c``, ``Makefile.in``, ``CMakeLists.txt.in``); each file is
written to a temporary file and renamed into place, so an interrupted export never leaves a
half-written file. See docs/embedding_c.md.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import casadi as ca

from dmech.derive import DiscreteEquations
from dmech.solvers._functions import StepFunctions, build_functions

from ._abi import CONSISTENCY_TOL, FAILURES, NO_MEMORY, RUN_OK, carry_size, prototype
from ._codegen import generate_c
from ._driver import driver_source
from dmech.solvers._files import public_mode, write_atomic
from ._templates import render, template_text

__all__ = ["export_c", "manifest", "exported_functions", "CONSISTENCY_TOL", "MAX_STEP"]

#: The largest step H the exported example program accepts (``DEMO_MAX_H`` in its main.c): a step
#: above it is almost surely a mistake of units; the user raises it in main.c if a model needs it.
MAX_STEP = 1e6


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


def _wrapper(fn: ca.Function) -> tuple[str, str]:
    """Prototype and definition of ``<f>_eval(in..., out...)`` (dense inputs and outputs)."""
    ins = [fn.name_in(i) for i in range(fn.n_in())]
    outs = [fn.name_out(i) for i in range(fn.n_out())]
    params = ", ".join([f"const casadi_real* {a}" for a in ins] + [f"casadi_real* {r}" for r in outs])
    doc = ", ".join(f"{a}[{fn.numel_in(i)}]" for i, a in enumerate(ins)) + " -> " + \
        ", ".join(f"{r}[{fn.numel_out(i)}]" for i, r in enumerate(outs))
    values = dict(function=fn.name(), params=params, doc=doc, inputs=", ".join(ins) or "0",
                  outputs=", ".join(outs) or "0", n_in=len(ins), n_out=len(outs))
    return render("eval_wrapper.h", **values), render("eval_wrapper.c", **values)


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
    blocks, o = [], 0
    for what, size in consistency.items():
        blocks.append(f"  {{{_c_string(what)}, {o}, {o + size}}},\n")
        o += size
    return render("main.c", name=name, NAME=name.upper(), nd=s["d"], np=s["p"], nx=s["x"],
                  data_layout=", ".join(f"{b}[{n}]" for b, n in data) or "none",
                  t_doc="t = k H" if clock is None else "t = t0 + k H (t0 in d)",
                  clock="(-1)" if clock is None else clock, max_h=repr(MAX_STEP), constraint_blocks="".join(blocks))


def export_c(eqs: DiscreteEquations, directory: str | Path, *, tol: float = 1e-12, max_iter: int = 50) -> Path:
    """Write standalone C for ``eqs`` into ``directory`` (no compilation); see the module table.

    Parameters
    ----------
    eqs : DiscreteEquations
    directory : path
        Created if needed; existing files of the same names are replaced (each one atomically).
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
    wrappers = [_wrapper(fn) for fn in functions]
    clock, o = None, 0   # column of the carried clock (t_0, k) of non-autonomous equations
    for block, size in eqs.state.sizes.items():
        if block == "clock" and eqs.time is not None:
            clock = o
        o += size
    api_h = render("model_api.h", name=name, NAME=name.upper(), nx=s["x"], nz=s["z"], nu=s["u"], np=s["p"],
                   nd=s["d"], ninv=s["inv"], ncons=s["cons"], tol=repr(f.tol), max_iter=f.max_iter,
                   cons_tol=repr(CONSISTENCY_TOL), carry=carry_size(s["z"]), run_ok=RUN_OK, no_memory=NO_MEMORY,
                   run=prototype(name, "run"), run_carry=prototype(name, "run_carry"),
                   run_every=prototype(name, "run_every"), wrappers="".join(p for p, _ in wrappers))
    api_c = render("model_api.c", name=name, wrappers="\n".join(b for _, b in wrappers))
    sources = " ".join([f"{name}.c", f"{name}_run.c", f"{name}_api.c"])
    headers = " ".join([f"{name}.h", f"{name}_api.h", "dmech_abi.h"])
    files = {f"{name}.c": source, f"{name}.h": header, f"{name}_run.c": driver, "dmech_abi.h": template_text("dmech_abi.h"),
             f"{name}_api.h": api_h, f"{name}_api.c": api_c,
             "main.c": _main_c(name, s, list(eqs.initial_data.sizes.items()), f.consistency_sizes, clock),
             "Makefile": render("Makefile.in", name=name, sources=sources, headers=headers),
             "CMakeLists.txt": render("CMakeLists.txt.in", name=name, sources=sources)}
    mode = public_mode()
    for fn, text in files.items():
        write_atomic(folder / fn, text, mode)
    digest = hashlib.sha256("".join(files[k] for k in sorted(files)).encode()).hexdigest()
    info = {"name": name, "source_sha256": digest, "casadi": ca.__version__,
            "functions": [fn.name() for fn in functions], "files": sorted(files)} | manifest(eqs, f)
    write_atomic(folder / "manifest.json", json.dumps(info, indent=2, default=str) + "\n", mode)
    return folder
