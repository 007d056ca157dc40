"""The one way pushrs reads its `.npz` files: checked before anything is allocated.

Datasets (`Dataset.load`) and models (`PushPredictor.load`) are ZIP archives of `.npy` arrays
plus a JSON metadata entry. `Archive` opens such a file under one discipline, so that a hostile
or damaged file gives one clear exception and never a crash, a hang or a memory blow-up:

- only a regular file is read: a FIFO, a device (`/dev/zero`), a directory or a link to one is
  refused before a byte is read (the file is opened non-blocking and checked with `fstat`);
- the ZIP directory is read first, and every entry's declared uncompressed size is checked
  against hard ceilings and against what the file can hold (`MAX_DEFLATE_RATIO` times its
  compressed size) before it is unpacked;
- every `.npy` header is parsed (`numpy.lib.format`, no pickles) and its dtype, shape and size are
  checked against what the caller derived from the metadata *before* the array is read; the
  declared size must equal the entry's size, and the entry is read exactly, its CRC checked;
- every failure raises the caller's error type (a `ValueError` subclass: `DatasetFormatError`,
  `ModelFormatError`) with a message naming the file and what is wrong.

The formats themselves (which entries, which metadata keys) stay with their readers in data.py and
predictor.py; new metadata keys need no change here.
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np
from numpy.lib import format as npy_format

if TYPE_CHECKING:
    from typing_extensions import Self

__all__ = [
    "MAX_DEFLATE_RATIO",
    "MAX_ENTRY_BYTES",
    "MAX_METADATA_BYTES",
    "Archive",
    "check_format",
]

#: Largest uncompressed size of one array entry (bytes). A paper-scale model holds ~10^6 samples
#: of ~20 float64 columns (160 MB); larger files are refused rather than risk exhausting memory.
MAX_ENTRY_BYTES = 8 << 30
#: Largest uncompressed size of a JSON metadata entry (bytes); real ones are a few hundred bytes
#: per trial, so this allows ~10^5 trials.
MAX_METADATA_BYTES = 64 << 20
#: pushrs writes uncompressed archives; entries compressed by other tools may expand at most this
#: much (float poses and samples deflate by less than 3x; a zip bomb by ~1000x).
MAX_DEFLATE_RATIO = 32
#: Largest `.npy` header read (numpy's own default limit).
_MAX_NPY_HEADER = 10000


class Archive:
    """A pushrs `.npz` file opened for checked reading (a context manager).

    Args:
        path: the file.
        error: the exception type raised for every problem with the file (a ValueError subclass).
        what: the format's name in messages ("pushrs dataset", "pushrs model").

    Raises:
        FileNotFoundError: if `path` does not exist.
        error: if it is not a regular file, not a ZIP archive, or its directory is damaged.
    """

    def __init__(self, path: str | os.PathLike[str], error: type[ValueError], what: str) -> None:
        self.path = os.fspath(path)
        self.error = error
        self.what = what
        self._file = None
        self._zip: zipfile.ZipFile | None = None
        try:
            fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        except FileNotFoundError:
            raise
        except OSError as exc:
            self.fail(f"cannot be opened ({exc.strerror or exc})")
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                self.fail(f"is not a regular file (a {_kind(st.st_mode)}); expected a {what}")
            self.size = st.st_size
            self._file = os.fdopen(fd, "rb")
        except BaseException:
            if self._file is None:
                os.close(fd)
            raise
        try:
            self._zip = zipfile.ZipFile(self._file)
            self._infos = {i.filename: i for i in self._zip.infolist()}
        except self.error:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise self.error(f"{self.path!r} is not a {what} (not an .npz archive: "
                             f"{_describe(exc)})") from exc

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._zip is not None:
            self._zip.close()
            self._zip = None
        if self._file is not None:
            self._file.close()
            self._file = None

    def fail(self, message: str) -> NoReturn:
        """Raise the archive's error type: "'<path>' <message>"."""
        raise self.error(f"{self.path!r} {message}")

    def damaged(self, message: str) -> NoReturn:
        """Raise the archive's error type: "'<path>' is a damaged <what>: <message>"."""
        self.fail(f"is a damaged {self.what}: {message}")

    def has(self, name: str) -> bool:
        """Whether the archive holds the array `name` (entry `name.npy`)."""
        return f"{name}.npy" in self._infos

    def _info(self, name: str, max_bytes: int) -> zipfile.ZipInfo:
        info = self._infos.get(f"{name}.npy")
        if info is None:
            self.fail(f"is not a {self.what} (no {name} entry)")
        if info.compress_type == zipfile.ZIP_STORED:
            if info.file_size != info.compress_size:
                self.damaged(f"entry {name!r} is stored with {info.compress_size} bytes "
                             f"but declares {info.file_size}")
        elif info.compress_type == zipfile.ZIP_DEFLATED:
            if info.file_size > MAX_DEFLATE_RATIO * max(info.compress_size, 1):
                self.damaged(f"entry {name!r} would expand {info.compress_size} bytes "
                             f"to {info.file_size} (more than {MAX_DEFLATE_RATIO}x)")
        else:
            self.damaged(f"entry {name!r} uses unsupported compression {info.compress_type}")
        if info.compress_size > self.size:
            self.damaged(f"entry {name!r} declares {info.compress_size} bytes, more "
                         f"than the file's {self.size}")
        if info.file_size > max_bytes:
            self.fail(f"is refused: entry {name!r} declares {info.file_size} bytes, more than "
                      f"the limit of {max_bytes}")
        return info

    def array(
        self,
        name: str,
        dtype: str,
        shape: Sequence[int | None],
        *,
        max_bytes: int = MAX_ENTRY_BYTES,
    ) -> np.ndarray:
        """Read the array `name` after checking its header.

        Args:
            name: the entry (without ".npy").
            dtype: the expected dtype ("<f8", "<i8", "|u1"); the other byte order is accepted.
            shape: the expected shape; None where any length is allowed.
            max_bytes: ceiling on the array's size in bytes.

        Returns:
            The array, C-ordered, read-only.
        """
        info = self._info(name, max_bytes)
        want = np.dtype(dtype)
        try:
            with self._zip.open(info) as f:
                version = npy_format.read_magic(f)
                if version == (1, 0):
                    header = npy_format.read_array_header_1_0(f, max_header_size=_MAX_NPY_HEADER)
                elif version in ((2, 0), (3, 0)):
                    header = npy_format.read_array_header_2_0(f, max_header_size=_MAX_NPY_HEADER)
                else:
                    raise ValueError(f"unsupported .npy version {version}")
                got_shape, fortran, got_dtype = header
                offset = f.tell()
                if got_dtype not in (want, want.newbyteorder()) or got_dtype.hasobject:
                    self.damaged(f"entry {name!r} has dtype {got_dtype}, expected {want}")
                if fortran and len(got_shape) > 1:
                    self.damaged(f"entry {name!r} is Fortran-ordered")
                if len(got_shape) != len(shape) or any(
                    g < 0 or (w is not None and g != w) for g, w in zip(got_shape, shape)
                ):
                    expected = "(" + ", ".join("N" if w is None else str(w) for w in shape) + (
                        ",)" if len(shape) == 1 else ")")
                    self.damaged(f"entry {name!r} has shape {tuple(got_shape)}, "
                                 f"expected {expected}")
                nbytes = math.prod(got_shape) * got_dtype.itemsize
                if offset + nbytes != info.file_size:
                    self.damaged(f"entry {name!r} declares shape {tuple(got_shape)} "
                                 f"({nbytes} bytes) but holds {info.file_size - offset}")
                data = f.read(nbytes)
                if len(data) != nbytes or f.read(1):
                    self.damaged(f"entry {name!r} is truncated")
        except self.error:
            raise
        except Exception as exc:
            raise self.error(f"{self.path!r} is a damaged {self.what}: entry {name!r} cannot be "
                             f"read ({_describe(exc)})") from exc
        arr = np.frombuffer(data, dtype=got_dtype).reshape(got_shape)
        return arr if got_dtype == want else arr.astype(want)

    def json(self, name: str, *, max_bytes: int = MAX_METADATA_BYTES) -> dict[str, Any]:
        """Read the uint8 entry `name` as a UTF-8 JSON object (no NaN or infinities)."""
        raw = self.array(name, "|u1", (None,), max_bytes=max_bytes).tobytes()
        try:
            text = raw.decode("utf-8")
            doc = json.loads(text, parse_constant=_refuse_constant)
        except Exception as exc:
            raise self.error(f"{self.path!r} is a damaged {self.what}: entry {name!r} is not "
                             f"valid JSON ({_describe(exc)})") from exc
        if not isinstance(doc, dict):
            self.damaged(f"entry {name!r} is a JSON {type(doc).__name__}, expected an object")
        return doc


def check_format(archive: Archive, meta: dict[str, Any], name: str, version: int,
                 library: str) -> int:
    """Check the `format` and `format_version` fields; returns the file's version.

    Raises:
        archive.error: for another format, a version that is not an int >= 1, or one newer than
            `version` (the message says to upgrade).
    """
    if meta.get("format") != name:
        archive.fail(f"is not a {archive.what} (format field {meta.get('format')!r})")
    got = meta.get("format_version")
    if isinstance(got, bool) or not isinstance(got, int) or got < 1:
        archive.fail(f"has a bad format_version {got!r}")
    if got > version:
        archive.fail(f"has format version {got}, newer than the {version} this pushrs "
                     f"{library} reads; upgrade pushrs")
    return got


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO"),
                       (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
                       (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _refuse_constant(name: str) -> NoReturn:
    raise ValueError(f"non-finite number {name}")
