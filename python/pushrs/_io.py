"""Atomic file writes shared by datasets, models and experiment results.

Everything pushrs writes goes to a temporary file in the destination directory, is flushed and
fsynced, then renamed over the final name with `os.replace`: an interrupted write leaves either the
old file or no file under the final name, never a half-written one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from typing import IO, Any

import numpy as np

__all__ = ["atomic_savez", "atomic_write", "atomic_write_text"]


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
