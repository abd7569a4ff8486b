"""Interrupts end a study and keep what finished; timeout= bounds each member.

SIGINT (Ctrl-C, a notebook's "interrupt kernel") to the sweeping process used to land only when a
hanging member ended (its worker processes were joined), and a Ctrl-C inside Ipopt became an
OptimizationError('NonIpopt_Exception_Thrown') that a sweep recorded as a failed point before
running on. The signal tests run in a subprocess, so a late signal cannot reach pytest itself."""
from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dmech import derive, solvers

ROOT = Path(__file__).resolve().parents[1]


def sleepy(a: float) -> float:
    """A member that takes ``a`` seconds (module level: it pickles to the workers)."""
    time.sleep(a)
    return a * 10


def _run(script: str, timeout: float = 240) -> str:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], cwd=ROOT, capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


_INTERRUPT = """
    import os, signal, threading, time
    import numpy as np
    from dmech import solvers
    from tests.test_sweep_interrupts import sleepy
    fired = []
    def interrupt(after):
        time.sleep(after)
        fired.append(time.perf_counter())
        os.kill(os.getpid(), signal.SIGINT)
"""


@pytest.mark.slow
def test_sigint_ends_a_process_sweep_with_a_hanging_member_at_once():
    """Four members on two worker processes, one sleeping 120 s: SIGINT after the quick ones have
    finished ends the sweep within seconds (it waited for the hanging member), the finished
    members' results are in the exception's dataset, the hanging one is marked."""
    out = _run(_INTERRUPT + """
    threading.Thread(target=interrupt, args=(12.0,), daemon=True).start()
    try:
        solvers.sweep(sleepy, {"a": [0.01, 0.02, 120.0, 0.03]}, workers=2, chunk_size=1)
    except solvers.SweepInterrupted as e:
        ds = e.dataset
        print("late", time.perf_counter() - fired[0])
        print("values", list(np.asarray(ds["result"]) if "result" in ds else []))
        print("errors", list(np.asarray(ds["error"])))
    """)
    lines = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert float(lines["late"]) < 5.0, out
    errors = eval(lines["errors"])
    assert errors[2] == "interrupted: not run" and errors[0] == errors[1] == errors[3] == "", out


@pytest.mark.slow
def test_sigint_inside_ipopt_ends_a_problem_sweep():
    """A sweep over trajectory problems in this process (workers=1): SIGINT during a solve is a
    SolveInterrupted from the solve (not an OptimizationError 'may be infeasible'), which ends
    the sweep as SweepInterrupted with the members solved before it."""
    out = _run("""
    import os, signal, threading, time
    import numpy as np
    from dmech import derive, solvers
    from tests.test_optimal_control import swing_up
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    prob = swing_up(eqs, ex, 1500)
    t = time.perf_counter()
    solvers.sweep(prob, {"m1": [1.0]}, params=ex.params, workers=1)
    one = time.perf_counter() - t                   # one member of such a sweep
    def interrupt():
        time.sleep(2.5 * one)
        os.kill(os.getpid(), signal.SIGINT)
    threading.Thread(target=interrupt, daemon=True).start()
    t = time.perf_counter()
    try:
        solvers.sweep(prob, {"m1": np.linspace(0.9, 1.1, 40)}, params=ex.params, workers=1, chunk_size=40)
        print("not interrupted")
    except solvers.SweepInterrupted as e:
        ds = e.dataset
        print("cause", type(e.__cause__).__name__)
        print("solved", int(np.sum(np.asarray(ds["success"]) == 1)))
        print("after", time.perf_counter() - t, one)
    """)
    lines = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert lines["cause"] == "SolveInterrupted", out
    assert int(lines["solved"]) >= 1, out
    after, one = map(float, lines["after"].split())
    assert after < 2.5 * one + 5.0 and after < 40 * one, out     # it did not run the 40 points


def test_timeout_ends_one_member_and_the_study_goes_on():
    t = time.perf_counter()
    ds = solvers.sweep(sleepy, {"a": [0.01, 60.0, 0.02]}, workers=1, chunk_size=3, timeout=2.0)
    assert time.perf_counter() - t < 30
    assert list(np.asarray(ds["error"])) == ["", "timed out after 2 s", ""]
    np.testing.assert_array_equal(np.asarray(ds["result"])[[0, 2]], [0.1, 0.2])


@pytest.mark.slow
def test_timeout_ends_an_ipopt_solve():
    """A trajectory problem's member past its timeout ends inside Ipopt (its interrupt check) and is
    recorded as timed out; the study then solves the next point."""
    ex = derive.models.cart_pole()
    eqs = derive.euler_lagrange(ex.model, "midpoint")
    (u,) = eqs.inputs["u"]
    x = ex.model.q[0]
    big = solvers.TrajectoryProblem(eqs, N=4000, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                    final={"q": [1.0, np.pi], "v": [0, 0]}, bounds={u: (-20, 20), x: (-2, 2)})
    ds = solvers.sweep(big, points={"m1": [1.0]}, params=ex.params, workers=1, timeout=0.05)
    assert list(np.asarray(ds["error"])) == ["timed out after 0.05 s"]


@pytest.mark.parametrize("timeout", [0, -1.0, float("inf"), float("nan"), True, "1"])
def test_bad_timeouts_are_named(timeout):
    with pytest.raises(ValueError, match="timeout must be a positive finite number"):
        solvers.sweep(sleepy, {"a": [0.0]}, timeout=timeout)


def test_timeout_is_refused_where_it_cannot_act():
    ex = derive.models.pendulum()
    sim = solvers.compile(derive.euler_lagrange(ex.model, "midpoint"), backend="vm")
    with pytest.raises(ValueError, match="simulator's members run together"):
        solvers.sweep(sim, {"g": [9.8]}, h=0.1, steps=10, q0=[1.0], v0=[0.0], params=ex.params, timeout=1.0)

    def local(a):
        return a
    with pytest.raises(TypeError, match="must pickle"):
        solvers.sweep(local, {"a": [1.0]}, timeout=1.0)


def test_interrupt_exceptions_pickle():
    e = solvers.ocp.SolveInterrupted("stopped", 7)
    back = pickle.loads(pickle.dumps(e))
    assert isinstance(back, KeyboardInterrupt) and back.iterations == 7 and str(back) == "stopped"
    s = pickle.loads(pickle.dumps(solvers.SweepInterrupted("stopped", None)))
    assert isinstance(s, KeyboardInterrupt) and s.dataset is None
