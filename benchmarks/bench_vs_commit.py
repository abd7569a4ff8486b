"""This checkout against another commit, side by side in one run: steps, builds and OCP solves.

``python benchmarks/bench_vs_commit.py COMMIT [--rounds 5]`` checks ``COMMIT`` out into a
temporary git worktree and times the same workload in fresh processes of each checkout,
alternating (before, this, before, this, ...) so that machine load affects both alike; it prints
the median of each, the ratio of the medians and the ratio of the minima. Written for the restructure of the numeric layer
(the code before it is imported as top-level ``derive``/``solvers``, after it as ``dmech``).
Not a test.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKLOAD = r'''
import json, sys, tempfile, time
import numpy as np
if sys.argv[1] == "old":   # the layout before the restructure: top-level packages from PYTHONPATH
    import derive, solvers
else:
    from dmech import derive, solvers
out = {}
ex = derive.models.double_pendulum()
eqs = derive.euler_lagrange(ex.model, "midpoint")
sim = solvers.compile(eqs)
kw = dict(q0=[1.0, 0.5], v0=[0.0, 0.3], h=0.01, params=ex.params)
sim.run(steps=100, **kw)
def best(f, rep):
    ts = []
    for _ in range(rep):
        t0 = time.perf_counter(); f(); ts.append(time.perf_counter() - t0)
    return min(ts)
out["run 100 steps [us]"] = best(lambda: sim.run(steps=100, **kw), 200) * 1e6
out["run 10^5 steps [us/step]"] = best(lambda: sim.run(steps=100_000, **kw), 5) / 1e5 * 1e6
q0 = np.random.default_rng(1).uniform(-1, 1, (2000, 2))
out["batch 2000 x 500 [ms]"] = best(lambda: sim.run_batch(q0=q0, v0=np.zeros((2000, 2)), h=0.01, steps=500,
                                                          params=ex.params, threads=2), 3) * 1e3
vm = solvers.compile(eqs, backend="vm")
vm.run(steps=10, **kw)
out["vm run 2000 steps [ms]"] = best(lambda: vm.run(steps=2000, **kw), 5) * 1e3
with tempfile.TemporaryDirectory() as tmp:
    t0 = time.perf_counter()
    chain = derive.models.pendulum_chain(10)
    solvers.compile(derive.euler_lagrange(chain.model, "midpoint"), directory=tmp)
    out["build 10-link chain cold [s]"] = time.perf_counter() - t0
cp = derive.models.cart_pole()
ceqs = derive.euler_lagrange(cp.model, "midpoint")
(u,) = ceqs.inputs["u"]
x = cp.model.q[0]
prob = solvers.TrajectoryProblem(ceqs, N=100, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                                 final={"q": [1.0, np.pi], "v": [0, 0]}, bounds={u: (-20, 20), x: (-2, 2)})
prob.solve(cp.params)
out["OCP cart-pole N=100 solve [ms]"] = best(lambda: prob.solve(cp.params), 5) * 1e3
t0 = time.perf_counter()
solvers.TrajectoryProblem(ceqs, N=200, T=2.0, running_cost=u**2, initial={"q": [0, 0], "v": [0, 0]},
                          final={"q": [1.0, np.pi], "v": [0, 0]}, bounds={u: (-20, 20), x: (-2, 2)})
out["OCP N=200 build [ms]"] = (time.perf_counter() - t0) * 1e3
print(json.dumps(out))
'''


def run(checkout: Path, cache: str, old: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env |= {"DMECH_CACHE": cache} | ({"PYTHONPATH": str(checkout)} if old else {})
    proc = subprocess.run([sys.executable, "-c", WORKLOAD, "old" if old else "new"], cwd=checkout, env=env, capture_output=True, text=True,
                          check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("commit")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--old-layout", action="store_true", default=True,
                    help="the commit imports as top-level derive/solvers (default: yes)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", str(before), a.commit], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            results = {"before": [], "this": []}
            for _ in range(a.rounds):
                results["before"].append(run(before, str(Path(tmp) / "cache-before"), a.old_layout))
                results["this"].append(run(ROOT, str(Path(tmp) / "cache-this"), False))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(before)], cwd=ROOT, check=False)
    # the median says what a typical run costs, the minimum what the code costs with the least
    # interference from the machine (this VM's neighbours move single runs by +-30 %)
    print(f"{a.commit} (before) vs this checkout: {a.rounds} fresh processes each, alternating")
    print(f"{'':34s} {'before':>10s} {'this':>10s} {'median ratio':>13s} {'min ratio':>10s}")
    for key in results["this"][0]:
        b = [r[key] for r in results["before"]]
        t = [r[key] for r in results["this"]]
        print(f"{key:34s} {statistics.median(b):10.3f} {statistics.median(t):10.3f} "
              f"{statistics.median(t) / statistics.median(b):13.3f} {min(t) / min(b):10.3f}")

if __name__ == "__main__":
    main()
