"""Writing files so that a reader never sees half of one: a temporary file in the same folder,
renamed over the target (atomic on one file system). A write that fails mid-way (a full disk, an
interrupt) leaves the old file as it was and no temporary file behind. See docs/core_pipeline.md
("Reliability").
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator

__all__ = ["atomic_write", "write_atomic", "PRIVATE_FILE", "PRIVATE_FOLDER", "public_mode"]

#: modes of the compile cache's files and folders, whatever the umask: only their owner can read
#: or write them (a library planted in a cache is run when it is loaded)
PRIVATE_FILE = 0o600
PRIVATE_FOLDER = 0o700


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it process-wide, which
    another thread could observe); 0o022 where /proc does not say."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


def public_mode() -> int:
    """The mode of an ordinary new file under the current umask (``0o666 & ~umask``)."""
    return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: int | None = None) -> Iterator[BinaryIO]:
    """``with atomic_write(path) as fh``: write to a temporary file beside ``path``, then rename it
    over ``path`` (``os.replace``); on any error the temporary file is removed and ``path`` is left
    as it was. ``mode``: the permission bits of the result (default: what a plain ``open`` would
    have given under the current umask)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, public_mode() if mode is None else mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_atomic(path: str | Path, data: str | bytes, mode: int | None = None) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` with permission bits ``mode``, atomically (see
    :class:`atomic_write`).

    Raises
    ------
    OSError
        If the folder cannot be written; ``path`` is then unchanged.
    """
    with atomic_write(path, mode) as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
