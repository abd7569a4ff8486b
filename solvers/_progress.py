"""Warnings, logging and progress reporting shared by every solver.

* Warning categories a user can filter: every dmech warning is a :class:`DmechWarning`;
  :class:`AccuracyWarning` (a tolerance could not be met as asked, results were accepted at a
  documented looser level) and :class:`FallbackWarning` (a slower path was taken) are also
  ``RuntimeWarning`` s, so existing filters on ``RuntimeWarning`` keep working::

      warnings.simplefilter("ignore", solvers.AccuracyWarning)

* :func:`warn_once` shows a warning once per object (e.g. once per ``Simulator``), not once per
  call: a loop of a thousand runs reports the round-off tolerance once.
* Logging goes to the ``"dmech"`` logger (silent unless you configure logging).
* :func:`progress` wraps a loop in a tqdm progress bar when ``verbose`` is true and tqdm is
  installed (``pip install 'dmech[progress]'``), else returns the loop unchanged; ``verbose=True``
  without tqdm warns once per process (:class:`DmechWarning`) naming that command.
* :func:`optional_import` imports an optional package when a call needs it, or raises an
  ``ImportError`` naming the extra that installs it (``pip install 'dmech[scale]'``).
"""
from __future__ import annotations

import importlib
import logging
import threading
import warnings
import weakref
from typing import Iterable, TypeVar

__all__ = ["DmechWarning", "AccuracyWarning", "FallbackWarning", "warn_once", "progress", "progress_bar", "logger",
           "optional_import", "EXTRAS"]

logger = logging.getLogger("dmech")
T = TypeVar("T")


class DmechWarning(UserWarning):
    """Base class of every warning dmech emits."""


class AccuracyWarning(DmechWarning, RuntimeWarning):
    """A tolerance was not reachable as asked; the result was accepted at a reported looser level."""


class FallbackWarning(DmechWarning, RuntimeWarning):
    """dmech took a slower path than asked (e.g. the virtual machine instead of compiled C)."""


_shown: "weakref.WeakKeyDictionary[object, set[str]]" = weakref.WeakKeyDictionary()
_lock = threading.Lock()


def warn_once(owner: object, key: str, message: str, category: type[Warning] = DmechWarning,
              stacklevel: int = 2) -> bool:
    """Warn with ``message`` unless ``owner`` already warned under ``key``; True if it warned.

    ``owner`` must be weak-referenceable (the record goes away with it).

    Examples
    --------
    >>> import warnings
    >>> class Sim: pass
    >>> s = Sim()
    >>> with warnings.catch_warnings(record=True) as w:
    ...     warnings.simplefilter("always")
    ...     shown = [warn_once(s, "tol", "tol below round-off", AccuracyWarning) for _ in range(3)]
    >>> shown, len(w), issubclass(w[0].category, RuntimeWarning)
    ([True, False, False], 1, True)
    """
    with _lock:
        keys = _shown.setdefault(owner, set())
        if key in keys:
            return False
        keys.add(key)
    warnings.warn(message, category, stacklevel=stacklevel + 1)
    logger.warning(message)
    return True


#: the extra of pyproject.toml that installs each optional package dmech imports when a call needs it
EXTRAS = {"xarray": "scale", "h5netcdf": "scale", "h5py": "scale", "dask": "scale", "distributed": "scale",
          "zarr": "scale", "tqdm": "progress", "matplotlib": "plot"}


def optional_import(module: str, what: str):
    """The module ``module`` (e.g. ``"xarray"``), imported now; if it is not installed, an
    ``ImportError`` saying that ``what`` needs it and which extra installs it.

    Examples
    --------
    >>> optional_import("numpy", "this example").__name__
    'numpy'
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        extra = EXTRAS.get(top)
        how = f"pip install 'dmech[{extra}]'" if extra else f"pip install {top}"
        raise ImportError(f"{what} needs {top}, which is not installed: {how}", name=top) from e


_tqdm_warned = False   # verbose=True without tqdm warns once per process


def _tqdm():
    """tqdm.auto.tqdm, or None (with a warning the first time) when tqdm is not installed."""
    global _tqdm_warned
    try:
        from tqdm.auto import tqdm
    except ImportError:
        with _lock:
            first, _tqdm_warned = not _tqdm_warned, True
        if first:
            message = ("verbose=True shows a progress bar only with tqdm, which is not installed: "
                       "pip install 'dmech[progress]'")
            warnings.warn(message, DmechWarning, stacklevel=4)
            logger.warning(message)
        return None
    return tqdm


def progress(iterable: Iterable[T], *, verbose: bool = False, total: int | None = None, desc: str = "") -> Iterable[T]:
    """``iterable`` with a tqdm progress bar when ``verbose`` (and tqdm is installed; without it
    the first such call warns)."""
    if not verbose:
        return iterable
    tqdm = _tqdm()
    if tqdm is None:
        return iterable
    return tqdm(iterable, total=total, desc=desc or None)


class _NoBar:
    """The progress bar when none is shown."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(total: int, *, verbose: bool = False, desc: str = "", unit: str = "it"):
    """A tqdm bar of ``total`` units when ``verbose`` (and tqdm is installed), else a bar that
    shows nothing (without tqdm the first such call warns); either way it has ``update(n)`` and
    ``close()`` and is a context manager."""
    if not verbose:
        return _NoBar()
    tqdm = _tqdm()
    if tqdm is None:
        return _NoBar()
    return tqdm(total=total, desc=desc or None, unit=unit)
