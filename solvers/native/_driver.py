"""The C stepping driver compiled next to CasADi's generated code.

``<name>_run`` (``templates/run_driver.c``, a plain C file that also compiles on its own) loops
over the steps entirely in C. Each step solves the residual with Newton's method — residual and
dense Jacobian from the generated ``<name>_residual`` and ``<name>_jacobian``, LU with partial
pivoting in the driver — and stops when every residual row satisfies |r_i| <= tol + rtol s_i,
s_i the size of the row's terms; see the template's header and docs/core_pipeline.md. The
residual function also returns the state update and the next Newton guess at the same iterate,
so the converged step needs no further evaluation; ``<name>_invariants`` gives the invariants.
A failed step is reported with its index and a failure code (:data:`FAILURES`), decided with
bit-pattern finiteness tests that hold under ``-ffast-math``. The calling convention (prototypes,
codes, sizes) is :mod:`._abi`; its names are re-exported here for the modules that import them
from this one.
"""
from __future__ import annotations

from collections.abc import Sequence

from ._abi import FAILURES, NAMED_FUNCTIONS, NHIST, carry_size, casadi_prototypes, failure_reason
from ._templates import render, template_text

__all__ = ["driver_source", "driver_template", "driver_config", "carry_size", "FAILURES", "failure_reason", "NHIST",
           "DRIVER_FUNCTIONS"]

#: the suffixes of every <name>_<suffix> function the driver template names through DMECH_FN
DRIVER_FUNCTIONS = ("run", "run_carry", "run_every", "residual", "residual_work", "jacobian", "jacobian_work",
                    "residual_jacobian", "residual_jacobian_work", "invariants", "invariants_work")


def driver_template() -> str:
    """The driver's C source as shipped (``templates/run_driver.c``)."""
    return template_text("run_driver.c")


def driver_config(name: str, sizes: dict[str, int], what: str, template: str) -> str:
    """The ``#define`` lines a driver template is compiled with (``templates/driver_config.h``):
    the model's name, ``DMECH_FN_<suffix>`` for every function the templates name, the block sizes.
    ``sizes`` has x, z, u, inv and optionally p, d, cons (0 when absent)."""
    functions = "".join(f"#define DMECH_FN_{f} {name}_{f}\n" for f in NAMED_FUNCTIONS)
    return render("driver_config.h", what=what, name=name, template=template, function_defines=functions,
                  nx=sizes["x"], nz=sizes["z"], nu=sizes["u"], np=sizes.get("p", 0), nd=sizes.get("d", 0),
                  ncons=sizes.get("cons", 0), ninv=sizes["inv"])


def driver_source(name: str, sizes: dict[str, int], rtol: float = 4e-15, jacobian_columns: Sequence[int] = (),
                  keep_jacobian: bool = False, residual_jacobian: bool = False) -> str:
    """C source of ``<name>_run`` for equations with the given block sizes and relative
    tolerance (the template with its ``#define`` lines filled in). It includes ``dmech_abi.h``,
    which every build and export ships next to it.

    ``jacobian_columns``: the column offsets of the Jacobian's blocks ``<name>_jacobian<k>`` (see
    :func:`dmech.solvers._functions.jacobian_blocks`); empty for the one ``<name>_jacobian``.
    ``keep_jacobian``: keep the Newton matrix's factors from step to step (``DMECH_KEEP_JAC``;
    see ``StepFunctions.keep_jacobian`` for when dmech chooses it). ``residual_jacobian``: each
    step's first iterate is evaluated by ``<name>_residual_jacobian`` (``DMECH_RES_JAC``; see
    ``StepFunctions.fuse_first``).

    Examples
    --------
    >>> src = driver_source("pendulum", {"x": 2, "z": 1, "u": 0, "inv": 1})
    >>> "#define DMECH_FN_run pendulum_run" in src and src.endswith(driver_template())
    True
    """
    blocks = ""
    if jacobian_columns:
        k = len(jacobian_columns) - 1
        fns = [f"{name}_jacobian{b}" for b in range(k)]
        blocks = render("driver_jacobian_blocks.h", njac=k, prototypes="".join(map(casadi_prototypes, fns)),
                        functions=", ".join(fns), works=", ".join(f"{f}_work" for f in fns),
                        columns=", ".join(map(str, jacobian_columns)))
    options = render("driver_options.h", rtol=repr(float(rtol)), keep_jacobian=int(bool(keep_jacobian)),
                     residual_jacobian=int(bool(residual_jacobian)), jacobian_blocks=blocks)
    return driver_config(name, sizes, "stepping driver", "run_driver.c") + options + driver_template()
