"""The demo's Dask cluster shuts down without "Worker process still alive after 4.0 seconds, killing".

LocalCluster's own close gives each worker process 4 s to exit, then kills it with that warning; on
a loaded machine a worker that imported sympy and CasADi can take longer. The demo (solvers/_demos/
sweep.py) closes the client, then stops the workers waiting for their processes to exit
(``_stop_workers``), then the scheduler. A worker made slow to exit (an atexit handler sleeping 6 s)
shows the warning with the cluster's own close and not with the demo's order.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("distributed")

SCRIPT = textwrap.dedent("""
    import sys
    from distributed import Client, LocalCluster
    from dmech.solvers._demos.sweep import _stop_workers

    def slow_exit():
        import atexit, time
        atexit.register(time.sleep, 6)

    if __name__ == "__main__":
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
            with Client(cluster) as client:
                client.run(slow_exit)
                assert client.submit(sum, [1, 2]).result() == 3
            if sys.argv[1] == "demo":
                cluster.sync(_stop_workers, cluster, 60)
        print("closed")
""")
KILLING = "still alive after"


def _run(tmp_path, how: str) -> subprocess.CompletedProcess:
    script = tmp_path / "cluster.py"
    script.write_text(SCRIPT)
    return subprocess.run([sys.executable, str(script), how], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)


@pytest.mark.slow
def test_the_demos_shutdown_order_waits_for_the_workers(tmp_path):
    plain = _run(tmp_path, "plain")
    assert "closed" in plain.stdout, plain.stderr[-3000:]
    assert KILLING in plain.stderr          # the check sees the warning where it happens
    demo = _run(tmp_path, "demo")
    assert "closed" in demo.stdout, demo.stderr[-3000:]
    assert KILLING not in demo.stderr, demo.stderr[-3000:]
