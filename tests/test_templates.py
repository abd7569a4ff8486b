"""Every C, Make and CMake text is a template file of solvers/native/templates/: each C template
compiles alone (as it stands, and rendered with a small model's values next to its generated
header) with strict warnings, and the calling convention's C header agrees with its Python
definition (solvers/native/_abi.py) value for value and prototype for prototype."""
from __future__ import annotations

import ctypes
import re
import shutil
import subprocess

import pytest

from dmech import derive, solvers
from dmech.solvers.native import _abi
from dmech.solvers.native._batch_driver import batch_source
from dmech.solvers.native._driver import DRIVER_FUNCTIONS, driver_source, driver_template
from dmech.solvers.native._templates import TEMPLATES, render, template_names, template_text

STRICT = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror"]
CC = shutil.which("gcc") or solvers.find_compiler()
needs_cc = pytest.mark.skipif(CC is None, reason="needs a C compiler")


def _compile(folder, source, flags=STRICT, extra=()):
    out = subprocess.run([CC, *flags, *extra, "-c", str(source), "-o", str(folder / "t.o")],
                         capture_output=True, text=True)
    assert out.returncode == 0, f"{source.name}:\n{out.stderr[-3000:]}"


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    """The pendulum exported (its CasADi header, the rendered templates) and its equations."""
    ex = derive.models.pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    return eqs, solvers.export_c(eqs, tmp_path_factory.mktemp("templates") / "pendulum")


@needs_cc
@pytest.mark.parametrize("name", ["run_driver.c", "batch_driver.c"])
def test_driver_templates_compile_alone_as_they_stand(name, tmp_path):
    for flags in (STRICT, ["-O2", "-ffast-math", "-Werror"]):
        _compile(tmp_path, TEMPLATES / name, flags)


@needs_cc
def test_every_rendered_c_template_compiles_alone_with_strict_warnings(pendulum, tmp_path):
    """The exported pendulum holds every C template rendered (driver, its config and options,
    the ABI header, main.c, the API header and its wrappers); the batch entry points and a
    Jacobian in column blocks are rendered here. Each compiles on its own (CasADi's own
    ``pendulum.c`` is not a template and is not held to these flags)."""
    eqs, folder = pendulum
    name = eqs.name
    sizes = solvers.build_functions(eqs).sizes
    (folder / f"{name}_batch.c").write_text(batch_source(name, sizes))
    (folder / f"{name}_blocks.c").write_text(driver_source(name, {**sizes, "z": 2}, 1e-15, (0, 1, 2), True, True))
    units = [f"{name}_run.c", f"{name}_batch.c", f"{name}_blocks.c", f"{name}_api.c", "main.c"]
    for unit in units:
        _compile(tmp_path, folder / unit, extra=["-I", str(folder)])
    header = tmp_path / "headers.c"
    header.write_text(f'#include "dmech_abi.h"\n#include "{name}_api.h"\n')
    _compile(tmp_path, header, extra=["-I", str(folder)])
    # every template is one of those (or a build file checked below)
    used = {"run_driver.c", "batch_driver.c", "driver_config.h", "driver_options.h", "driver_jacobian_blocks.h",
            "dmech_abi.h", "main.c", "model_api.h", "model_api.c", "eval_wrapper.h", "eval_wrapper.c",
            "Makefile.in", "CMakeLists.txt.in"}
    assert {n for n in template_names() if not n.startswith("rfde_")} == used


@needs_cc
@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_build_files_render_to_valid_make_and_cmake(pendulum):
    eqs, folder = pendulum
    make = (folder / "Makefile").read_text()
    assert "$(CC) $(CFLAGS) -o $@" in make and "dmech_abi.h" in make and "$$" not in make
    dry = subprocess.run(["make", "-n", "-B", f"CC={CC}"], cwd=folder, capture_output=True, text=True)
    assert dry.returncode == 0 and f"-o {eqs.name}_demo main.c" in dry.stdout, dry.stderr
    cmake = (folder / "CMakeLists.txt").read_text()
    assert "${CMAKE_CURRENT_SOURCE_DIR}" in cmake and f"add_library({eqs.name} STATIC" in cmake


def test_a_missing_value_is_an_error():
    with pytest.raises(KeyError):
        render("eval_wrapper.h", doc="x")


def test_driver_names_every_function_through_its_own_define():
    """A model named like a predefined macro (linux, NULL) is never expanded: every
    ``<name>_<suffix>`` the templates use has its ``DMECH_FN_<suffix>`` define."""
    used = set(re.findall(r"DMECH_FN\((\w+)\)", driver_template())) - {"suffix"}
    assert used == set(DRIVER_FUNCTIONS)
    every = set()
    for name in ("run_driver.c", "batch_driver.c", "dmech_abi.h"):
        every |= set(re.findall(r"DMECH_FN\((\w+)\)", template_text(name))) - {"suffix"}
    assert every == set(_abi.NAMED_FUNCTIONS)
    src = driver_source("linux", {"x": 2, "z": 1, "u": 0, "inv": 1})
    assert all(f"#define DMECH_FN_{f} linux_{f}\n" in src for f in _abi.NAMED_FUNCTIONS)


# -- the calling convention: one definition, the C header checked against it ----------------------------

def _header_defines() -> dict[str, str]:
    return dict(re.findall(r"^#define (DMECH_[A-Z_]+) (\(?-?\d+\)?)", template_text("dmech_abi.h"), re.M))


def test_abi_header_defines_exactly_the_python_values():
    found = {k: int(v.strip("()")) for k, v in _header_defines().items()}
    assert found == _abi.C_DEFINES
    assert _abi.HEADER == 12 and _abi.START_CODES[_abi.NO_MEMORY] == "memory"


@needs_cc
def test_abi_header_values_and_carry_size_as_the_c_compiler_sees_them(tmp_path):
    prog = tmp_path / "abi.c"
    prints = "".join(f'  printf("{k} %d\\n", (int) ({k}));\n' for k in _abi.C_DEFINES)
    prints += "".join(f'  printf("carry{nz} %d\\n", (int) DMECH_CARRY_SIZE({nz}));\n' for nz in range(6))
    prog.write_text(f'#include <stdio.h>\n#include "dmech_abi.h"\nint main(void) {{\n{prints}  return 0;\n}}\n')
    exe = tmp_path / "abi"
    subprocess.run([CC, *STRICT, "-I", str(TEMPLATES), "-o", str(exe), str(prog)], check=True,
                   capture_output=True, text=True)
    got = dict(line.split() for line in subprocess.run([str(exe)], check=True, capture_output=True,
                                                       text=True).stdout.splitlines())
    assert {k: int(got[k]) for k in _abi.C_DEFINES} == _abi.C_DEFINES
    assert [int(got[f"carry{nz}"]) for nz in range(6)] == [_abi.carry_size(nz) for nz in range(6)]


def test_abi_header_prototypes_are_the_python_prototypes():
    text = template_text("dmech_abi.h")
    decls = re.findall(r"^long long DMECH_FN\((\w+)\)\((.*?)\);", text, re.M | re.S)
    assert [d[0] for d in decls] == list(_abi.ENTRIES)
    for entry, params in decls:
        c = f"long long m_{entry}({' '.join(params.split())});"
        assert c == _abi.prototype("m", entry), entry
        assert len(_abi.ENTRY_POINTS[entry][1]) == params.count(",") + 1


@needs_cc
def test_python_prototypes_agree_with_the_header_for_the_compiler(tmp_path):
    """Redeclaring each entry point with the Python prototype next to the header's declaration:
    any difference of a type is a compile error (conflicting types)."""
    src = tmp_path / "protos.c"
    defines = "".join(f"#define DMECH_FN_{f} m_{f}\n" for f in _abi.NAMED_FUNCTIONS)
    src.write_text(defines + '#include "dmech_abi.h"\n' + "\n".join(_abi.prototype("m", e) for e in _abi.ENTRIES) + "\n")
    _compile(tmp_path, src, extra=["-I", str(TEMPLATES)])


def test_ctypes_types_follow_the_prototypes():
    run_every = _abi.ENTRIES["run_every"]
    restype, argtypes = _abi.ENTRY_POINTS["run_every"]
    assert restype is ctypes.c_longlong and len(argtypes) == 17
    assert argtypes[:3] == [ctypes.c_longlong] * 3 and argtypes[7:10] == [ctypes.c_double, ctypes.c_double,
                                                                         ctypes.c_longlong]
    assert [t for t, _ in run_every.params][3] == "const double*" and argtypes[3] is ctypes.c_void_p
    assert _abi.ENTRY_POINTS["simulate"][1][10] is ctypes.c_int
