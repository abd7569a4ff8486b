"""The main job: derive, compile and run the flagship examples; print a report; write plots.

Run with ``make demo``, ``python -m dmech [outdir] [--section NAME ...]`` or the
installed console script ``dmech-demo``. The plots need matplotlib (``pip install 'dmech[plot]'``).
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path
from types import ModuleType

from . import _demos


def sections() -> list[ModuleType]:
    """The demo's sections (modules of ``solvers._demos`` with a ``run``), in their order."""
    mods = [importlib.import_module(f"{_demos.__name__}.{m.name}") for m in pkgutil.iter_modules(_demos.__path__)]
    return sorted((m for m in mods if hasattr(m, "run")), key=lambda m: getattr(m, "ORDER", 100))


def _short(mod: ModuleType) -> str:
    return mod.__name__.rsplit(".", 1)[-1]


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the process exit code (1 if any section failed)."""
    all_sections = sections()
    parser = argparse.ArgumentParser(prog="dmech-demo", description=__doc__.splitlines()[0])
    parser.add_argument("outdir", nargs="?", default="demo_output", help="where the plots go (default demo_output)")
    parser.add_argument("--section", action="append", choices=[_short(m) for m in all_sections],
                        help="run only this section (repeatable); default: all, in order")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        import matplotlib
    except ImportError:
        print("the demo draws plots with matplotlib, which is not installed: pip install 'dmech[plot]'",
              file=sys.stderr)
        return 2
    matplotlib.use("Agg")
    outdir = Path(args.outdir).resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    chosen = [m for m in all_sections if not args.section or _short(m) in args.section]
    failures = 0
    t_all = time.perf_counter()
    for mod in chosen:
        title = getattr(mod, "TITLE", mod.__name__)
        print(f"\n== {title} " + "=" * max(0, 76 - len(title)), flush=True)
        t0 = time.perf_counter()
        try:
            for line in mod.run(outdir):
                print("  " + line)
        except Exception:  # report and go on with the other sections; exit code says it failed
            failures += 1
            traceback.print_exc()
        print(f"  ({time.perf_counter() - t0:.1f} s)", flush=True)
    print(f"\nplots written to {outdir}  (total {time.perf_counter() - t_all:.1f} s)")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
