"""The C templates of the delay-equation solvers compile on their own under strict warnings, and
render to the C the solvers build (docs/delay_equations.md)."""
from __future__ import annotations

import shutil
import subprocess

import pytest
import sympy as sp

from dmech import derive, solvers
from dmech.derive.models import delayed_oscillator, hayes
from dmech.solvers.native._codegen import generate_c
from dmech.solvers.native._templates import render, template_names
from dmech.solvers.rfde._solver import driver_source

STRICT = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c"]
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="needs gcc")


def _compile(tmp_path, files: dict[str, str], main: str) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    run = subprocess.run([GCC, *STRICT, main, "-o", "out.o"], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_the_rfde_templates_are_files():
    assert {"rfde_driver.c", "rfde_general_kernel.c"} <= set(template_names())


@needs_gcc
@pytest.mark.parametrize("make", [hayes, delayed_oscillator], ids=["one_delay", "distributed_two_dim"])
def test_driver_template_compiles_alone_with_the_casadi_header(tmp_path, make):
    """Rendered for a real model, with the header CasADi generates for its functions (the prototypes
    the driver calls), under -std=c99 -Wall -Wextra -pedantic -Werror."""
    solver = solvers.compile_rfde(make().model)
    name = f"{solver.model.name}_rfde{solver.stages}"
    _, header = generate_c([solver.prepare_function, solver.weights_function, solver.step_function], name)
    n, s, J = solver.model.n, solver.stages, len(solver.model.delays)
    _compile(tmp_path, {f"{name}.h": header, "run.c": driver_source(name, n, s, J)}, "run.c")


@needs_gcc
def test_driver_template_compiles_with_several_delays(tmp_path):
    a, th = sp.symbols("a theta")
    m = derive.LinearRFDE(A0=[[0, 1], [-1, 0]], delays=[(1, [[0, 0], [-a, 0]]), (sp.Rational(1, 2), [[a, 0], [0, 0]]),
                                                        (2, [[0, 0], [0, -a]])], params=[a], name="tmpl_three")
    solver = solvers.compile_rfde(m, stages=2)
    name = "tmpl_three_rfde2"
    _, header = generate_c([solver.prepare_function, solver.weights_function, solver.step_function], name)
    source = driver_source(name, 2, 2, 3)
    assert source.count("arg[2] = Y") == source.count("arg[3] = Y") == source.count("arg[4] = Y") == 1
    _compile(tmp_path, {f"{name}.h": header, "run.c": source}, "run.c")


@needs_gcc
def test_general_kernel_template_compiles_alone(tmp_path):
    _compile(tmp_path, {"kernel.c": render("rfde_general_kernel.c")}, "kernel.c")


def test_driver_source_fills_every_placeholder():
    text = driver_source("x_rfde3", 2, 3, 2)
    assert "${" not in text and "#define SN 6" in text and "#define CN 8" in text and "#define NJ 2" in text
    assert '#include "x_rfde3.h"' in text and "long long x_rfde3_run(" in text
