"""Sections of the main demo (``python -m solvers.demo``).

Each module here defines ``TITLE: str`` and ``run(outdir: pathlib.Path) -> list[str]``, which
derives, compiles and runs its examples, writes plots into ``outdir`` and returns report lines.
Modules run in the order of their ``ORDER`` integer (default 100).
"""
