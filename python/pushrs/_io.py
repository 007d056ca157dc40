"""Atomic file writes shared by datasets, models and experiment results.

Everything pushrs writes goes to a temporary file in the destination directory, is flushed and
fsynced, then renamed over the final name with `os.replace`: an interrupted write leaves either the
old file or no file under the final name, never a half-written one.
"""

from __future__ import annotations

import glob
import os
import tempfile
import time
from collections.abc import Callable
from typing import IO, Any

import numpy as np

__all__ = [
    "STALE_TEMPORARY_AGE",
    "TEMPORARY_PATTERN",
    "atomic_savez",
    "atomic_write",
    "atomic_write_text",
    "remove_stale_temporaries",
]

#: Name pattern of the temporary files `atomic_write` creates next to its destination.
TEMPORARY_PATTERN = ".pushrs-*.tmp"
#: A temporary file older than this (seconds) belongs to no running write: a killed process left
#: it, and `remove_stale_temporaries` deletes it.
STALE_TEMPORARY_AGE = 24 * 3600.0


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> None:
    """Call `write(f)` on a temporary binary file, then atomically rename it to `path`."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".pushrs-", suffix=".tmp", dir=directory)
    try:
        # mkstemp creates the file owner-only; give it the permissions open() would have.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def atomic_savez(path: str | os.PathLike[str], **arrays: np.ndarray) -> None:
    """`np.savez` to `path` atomically (uncompressed; exact bits on reload)."""
    atomic_write(path, lambda f: np.savez(f, **arrays))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 `text` to `path` atomically."""
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def remove_stale_temporaries(
    directory: str | os.PathLike[str], max_age: float = STALE_TEMPORARY_AGE
) -> list[str]:
    """Delete the `.pushrs-*.tmp` files in `directory` older than `max_age` seconds.

    Returns:
        The paths removed (files that vanish meanwhile or cannot be removed are skipped).
    """
    removed = []
    now = time.time()
    for path in glob.glob(os.path.join(glob.escape(os.fspath(directory)), TEMPORARY_PATTERN)):
        try:
            if now - os.lstat(path).st_mtime > max_age:
                os.unlink(path)
                removed.append(path)
        except OSError:
            continue
    return removed
