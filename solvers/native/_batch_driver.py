"""The C entry points that start runs from initial data and loop over batches, compiled next to
the stepping driver (:mod:`._driver`).

``<name>_simulate`` (``templates/batch_driver.c``) is one whole run in C: it checks the initial
data, evaluates the generated ``<name>_init`` (initial state, first Newton guess, consistency
residuals), checks those, runs ``<name>_run`` and scans the outputs for non-finite values and for
steps accepted above tol. A single run is one ctypes call of ``<name>_simulate_packed`` on one
packed buffer (header slots :data:`._abi.HEADER`, ``SLOT_*``), and ``<name>_run_many`` calls the
same core for a range of batch members (Python threads call it on disjoint ranges), so a run and a
batch member do exactly the same arithmetic. Nothing is static: every function may run in several
threads at once. The calling convention is :mod:`._abi`; ``HEADER`` and ``START_CODES`` are
re-exported here for the modules that import them from this one.
"""
from __future__ import annotations

from ._abi import HEADER, START_CODES
from ._driver import driver_config
from ._templates import template_text

__all__ = ["batch_source", "HEADER", "START_CODES"]


def batch_source(name: str, sizes: dict[str, int]) -> str:
    """C source of ``<name>_simulate``, ``<name>_simulate_packed`` and ``<name>_run_many``
    (``sizes``: x, z, u, p, d, cons, inv).

    Examples
    --------
    >>> src = batch_source("pendulum", {"x": 2, "z": 1, "u": 0, "p": 2, "d": 2, "cons": 0, "inv": 1})
    >>> "#define DMECH_FN_run_many pendulum_run_many" in src
    True
    """
    return driver_config(name, sizes, "run entry points", "batch_driver.c") + template_text("batch_driver.c")
