"""The exported example program (solvers/native/templates/main.c) under gcc's address and
undefined-behaviour sanitizers: a STEPS whose outputs cannot be addressed is refused before any
size is multiplied (2^61 steps allocated 32 bytes and wrote past them; 2^62 and LLONG_MAX
overflowed signed arithmetic), an H above DEMO_MAX_H (1e6) is refused, an allocation that fails is
"out of memory", and a normal run is clean and matches Python."""
from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from dmech import derive, solvers
from dmech.solvers.native._export import MAX_STEP

GCC = shutil.which("gcc")
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]


def _sanitizers_work(tmp) -> bool:
    probe = tmp / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    out = subprocess.run([GCC, *SANITIZE, "-o", str(tmp / "probe"), str(probe)], capture_output=True)
    return out.returncode == 0 and subprocess.run([str(tmp / "probe")], capture_output=True).returncode == 0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    if GCC is None:
        pytest.skip("needs gcc")
    tmp = tmp_path_factory.mktemp("main")
    if not _sanitizers_work(tmp):
        pytest.skip("gcc's address and undefined-behaviour sanitizers are not available")
    ex = derive.models.double_pendulum()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    folder = solvers.export_c(eqs, tmp / "dp")
    n = eqs.name
    exe = folder / "demo_sanitized"
    subprocess.run([GCC, *SANITIZE, "-o", str(exe), "main.c", f"{n}.c", f"{n}_run.c", f"{n}_api.c", "-lm"],
                   cwd=folder, check=True, capture_output=True, text=True)
    return ex, eqs, exe


def _run(demo, steps, h, env=None):
    ex, eqs, exe = demo
    p = [repr(ex.params[s]) for s in eqs.params]
    return subprocess.run([str(exe), str(steps), str(h), "1.0", "0.5", "0.0", "0.2", *p], capture_output=True,
                          text=True, timeout=120, env=dict(os.environ, **(env or {})))


def test_a_normal_run_is_clean_under_the_sanitizers_and_matches_python(demo):
    ex, eqs, _ = demo
    out = _run(demo, 100, 0.01)
    assert out.returncode == 0, out.stderr[-3000:]
    data = np.loadtxt(out.stdout.splitlines())
    tr = solvers.compile(eqs).run(q0=[1.0, 0.5], v0=[0.0, 0.2], h=0.01, steps=100, params=ex.params)
    assert data.shape == (101, 5) and np.abs(data[:, 1:3] - tr["q"]).max() <= 1e-12


@pytest.mark.parametrize("steps", [2**61, 2**62, 2**63 - 1, 2**63, 10**30])
def test_steps_whose_outputs_cannot_be_addressed_are_refused_before_any_product(demo, steps):
    out = _run(demo, steps, 0.01)
    assert out.returncode == 2 and out.stdout == "", (out.returncode, out.stderr[-3000:])
    assert "STEPS must be a positive integer below" in out.stderr and "must fit in memory" in out.stderr
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr


def test_steps_that_cannot_be_allocated_are_out_of_memory(demo):
    out = _run(demo, 2**45, 0.01, env={"ASAN_OPTIONS": "allocator_may_return_null=1"})
    assert out.returncode == 4 and "out of memory: STEPS = 35184372088832 needs" in out.stderr, out.stderr[-3000:]
    assert "runtime error" not in out.stderr


@pytest.mark.parametrize("h", ["1e300", "1e7", "inf", "-1e-3", "0"])
def test_h_must_be_positive_finite_and_at_most_max_h(demo, h):
    out = _run(demo, 3, h)
    assert out.returncode == 2 and out.stdout == "", (h, out.returncode, out.stderr)
    assert f"H must be a positive finite number at most {MAX_STEP:g}" in out.stderr


def test_h_at_the_bound_is_accepted(demo):
    out = _run(demo, 3, repr(MAX_STEP))
    assert out.returncode in (0, 1), out.stderr[-3000:]    # runs (Newton may fail at such a step)
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr
