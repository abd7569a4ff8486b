"""Import time of dmech in fresh processes, against the 1.0 s target.

Each round starts a new interpreter (nothing cached in memory, the .pyc files on disk are warm) and
times ``import dmech`` inside it with ``time.perf_counter``; the interpreter's own start-up is
reported apart. Prints the median and the minimum of the rounds (the minimum is what the code
costs with the least interference from other jobs on the machine) and the largest imports of one
round by ``-X importtime``.

    .venv/bin/python benchmarks/bench_import.py [rounds]
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

TARGET = 1.0   # seconds, ``import dmech`` on the 2-core development machine, idle
CODE = "import time; t = time.perf_counter(); import dmech; print(time.perf_counter() - t)"


def import_seconds() -> tuple[float, float]:
    """(seconds spent in ``import dmech``, wall seconds of the whole process) in a fresh process."""
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CODE], check=True, capture_output=True, text=True,
                         cwd=os.path.expanduser("~")).stdout
    return float(out.split()[-1]), time.perf_counter() - start


def largest_imports(n: int = 8) -> list[tuple[float, str]]:
    """The ``n`` top-level-ish modules with the largest cumulative import time (seconds) in one process."""
    err = subprocess.run([sys.executable, "-X", "importtime", "-c", "import dmech"], check=True,
                         capture_output=True, text=True, cwd=os.path.expanduser("~")).stderr
    rows = []
    for line in err.splitlines()[1:]:
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            name = parts[2]
            depth = (len(name) - len(name.lstrip())) // 2
            if depth <= 3:
                rows.append((int(parts[1]) / 1e6, name.strip()))
    return sorted(rows, reverse=True)[:n]


def main(rounds: int = 9) -> None:
    import_seconds()   # warm the .pyc files
    runs = [import_seconds() for _ in range(rounds)]
    inside = [r[0] for r in runs]
    whole = [r[1] for r in runs]
    med, best = statistics.median(inside), min(inside)
    print(f"import dmech, {rounds} fresh processes (load average {os.getloadavg()[0]:.2f}):")
    print(f"  median {med:.3f} s   min {best:.3f} s   max {max(inside):.3f} s   target <= {TARGET:.1f} s"
          f"   -> {'met' if med <= TARGET else 'MISSED'} (median)")
    print(f"  whole process (interpreter start-up included): median {statistics.median(whole):.3f} s")
    print("  largest imports of one round (cumulative):")
    for sec, name in largest_imports():
        print(f"    {sec:6.3f} s  {name}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 9)
