"""The main job: derive, compile and run the flagship examples; print a report; write plots.

Run with ``make demo`` (or ``python -m solvers.demo [outdir]``).
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path

import matplotlib

matplotlib.use("Agg")


def sections():
    from . import _demos

    mods = [importlib.import_module(f"{_demos.__name__}.{m.name}") for m in pkgutil.iter_modules(_demos.__path__)]
    return sorted((m for m in mods if hasattr(m, "run")), key=lambda m: getattr(m, "ORDER", 100))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    outdir = Path(argv[0] if argv else "demo_output").resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    failures = 0
    t_all = time.perf_counter()
    for mod in sections():
        title = getattr(mod, "TITLE", mod.__name__)
        print(f"\n== {title} " + "=" * max(0, 76 - len(title)))
        t0 = time.perf_counter()
        try:
            for line in mod.run(outdir):
                print("  " + line)
        except Exception:  # report and go on with the other sections; exit code says it failed
            failures += 1
            traceback.print_exc()
        print(f"  ({time.perf_counter() - t0:.1f} s)")
    print(f"\nplots written to {outdir}  (total {time.perf_counter() - t_all:.1f} s)")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
