"""One discipline for every file pushrs reads or writes beside its `.npz` archives.

`pushrs._load` checks datasets and models; this module gives the other readers (tracking logs,
HDF5 logs, meshes, shard headers, JSON resume files) and the writers the same guarantees:

- `open_regular`: a regular file only (a FIFO, a device such as `/dev/zero`, a directory or a
  link to one is refused after a non-blocking open and an `fstat`, so a FIFO cannot hang), its
  size checked against a ceiling before a byte is read;
- `check_hdf5_dataset` / `hdf5_member`: HDF5 members read only from the file itself (no external
  storage, external or soft links, virtual datasets), their declared size checked against the
  bytes the file stores for them and a ceiling before anything is allocated;
- `refuse_same_file`: an output that is one of the inputs (the same file after resolving links)
  is refused before any work, so a command never replaces what it reads;
- `FolderLock`: one writer at a time in a folder (an OS lock, released by the kernel when the
  holder dies), the second told who holds it.

Every refusal is a ValueError (or the caller's subclass) naming the file, so the CLI prints it as
one line.
"""

from __future__ import annotations

import io
import json
import math
import os
import socket
import stat
import struct
import zlib
from collections.abc import Iterable
from typing import IO, TYPE_CHECKING, Any

from pushrs._load import _kind, _refuse_constant
from pushrs.errors import PushrsError

if TYPE_CHECKING:
    from typing_extensions import Self

__all__ = [
    "MAX_HDF5_ARRAY_BYTES",
    "MAX_HDF5_EXPANSION",
    "MAX_HDF5_OBJECTS",
    "MAX_JSON_BYTES",
    "MAX_LOG_BYTES",
    "MAX_MESH_BYTES",
    "FolderBusyError",
    "FolderLock",
    "check_hdf5_dataset",
    "hdf5_member",
    "open_regular",
    "read_json",
    "read_regular",
    "refuse_same_file",
    "same_file",
]

#: Largest CSV/TSV tracking log read (bytes). Logs are read row by row into float arrays of the
#: mapped columns (at most 8 bytes per field kept), so memory stays below ~4x this; a day of
#: 100 Hz tracking is ~100 MB.
MAX_LOG_BYTES = 1 << 30
#: Largest array read from an HDF5 log, as float64 (bytes): 2.5 * 10^7 rows of 5 columns.
MAX_HDF5_ARRAY_BYTES = 1 << 30
#: A compressed (chunked, filtered) HDF5 dataset may declare at most this many times the bytes
#: the file stores for it: float poses deflate by less than 3x, a gzip bomb by ~1000x.
MAX_HDF5_EXPANSION = 32
#: Largest number of groups and datasets walked in one HDF5 file (the MIT files hold ~10^3).
MAX_HDF5_OBJECTS = 100_000
#: Largest mesh file read (bytes): a 10^6-face binary STL is 50 MB.
MAX_MESH_BYTES = 256 << 20
#: Largest JSON file read (manifests, resume files).
MAX_JSON_BYTES = 64 << 20
#: Largest MATLAB .mat file read (bytes); the MIT push dataset's records are below 100 kB.
MAX_MAT_BYTES = 256 << 20
#: A .mat file's zlib-compressed variables may inflate to at most this many times the file's
#: size (the MIT records inflate 2.4-3.4x; a zlib bomb ~1000x), and to at most MAX_LOG_BYTES.
MAX_MAT_EXPANSION = 32


class FolderBusyError(PushrsError, RuntimeError):
    """Another process holds the folder's write lock (`FolderLock`); the message names it."""


def open_regular(path: str | os.PathLike[str], what: str, max_bytes: int, *,
                 error: type[ValueError] = ValueError) -> IO[bytes]:
    """Open `path` for binary reading if it is a regular file of at most `max_bytes` bytes.

    The file is opened non-blocking (a FIFO cannot hang the open) and checked with `fstat` on the
    open descriptor (no race with a rename). The returned file blocks as usual.

    Raises:
        FileNotFoundError: if `path` does not exist.
        error: naming `path` and `what` (e.g. "tracking log"), for anything but a regular file,
            one that cannot be opened, or one larger than `max_bytes`.
    """
    path = os.fspath(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise error(f"{path!r} cannot be opened ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path!r} is not a regular file (a {_kind(st.st_mode)}); expected a "
                        f"{what}")
        if st.st_size > max_bytes:
            raise error(f"{path!r} is refused: {st.st_size} bytes, more than the {max_bytes} "
                        f"a {what} may have")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike[str], what: str, max_bytes: int, *,
                 error: type[ValueError] = ValueError) -> bytes:
    """The bytes of the regular file `path` (`open_regular`), read to the size `fstat` gave."""
    with open_regular(path, what, max_bytes, error=error) as f:
        size = os.fstat(f.fileno()).st_size
        data = f.read(size + 1)
    if len(data) > size:  # grew while being read: not what was checked
        raise error(f"{os.fspath(path)!r} changed while it was read ({what})")
    return data


def check_mat_expansion(data: bytes, path: str, *, error: type[ValueError] = ValueError) -> int:
    """The bytes a MATLAB v5 file's variables take once inflated, refusing a zlib bomb.

    Walks the top-level data elements after the 128-byte header and inflates each compressed
    one (``miCOMPRESSED``) in bounded chunks, so nothing larger than a chunk is ever held. Files
    that are not v5 (v4 has no compression; v7.3 is HDF5, which the reader refuses) pass with 0.

    Raises:
        error: naming `path` when the inflated size exceeds ``MAX_MAT_EXPANSION`` times the file's
            size (or ``MAX_LOG_BYTES``), or a compressed element is damaged.
    """
    if len(data) < 128 or data[126:128] not in (b"IM", b"MI"):
        return 0
    order = "<" if data[126:128] == b"IM" else ">"
    limit = min(MAX_MAT_EXPANSION * len(data), MAX_LOG_BYTES)
    pos, total = 128, 0
    while pos + 8 <= len(data):
        kind, n = struct.unpack(order + "II", data[pos:pos + 8])
        if kind >> 16:  # a small element: its size and data fit in these 8 bytes
            pos += 8
            continue
        body = memoryview(data)[pos + 8:pos + 8 + n]
        if kind == MAT_COMPRESSED:
            inflate = zlib.decompressobj()
            pending = bytes(body)
            try:
                while pending:
                    chunk = inflate.decompress(pending, 1 << 20)
                    total += len(chunk)
                    if total > limit:
                        raise error(f"{path!r} is refused: its compressed variables inflate to "
                                    f"more than {limit} bytes ({MAX_MAT_EXPANSION}x the file)")
                    pending = inflate.unconsumed_tail
                    if not chunk and not pending:
                        break
            except zlib.error as exc:
                raise error(f"{path!r}: a compressed variable is damaged ({exc})") from None
            pos += 8 + n
        else:
            total += n
            pos += 8 + n + (-n) % 8
        if total > limit:
            raise error(f"{path!r} is refused: its variables take more than {limit} bytes")
    return total


#: The MAT v5 data type of a zlib-compressed element.
MAT_COMPRESSED = 15


def read_json(path: str | os.PathLike[str], what: str, max_bytes: int = MAX_JSON_BYTES, *,
              error: type[ValueError] = ValueError) -> Any:
    """A UTF-8 JSON document from the regular file `path`; NaN and infinities are refused."""
    raw = read_regular(path, what, max_bytes, error=error)
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise error(f"{os.fspath(path)!r} is not a valid {what} ({type(exc).__name__}: "
                    f"{exc})") from None


def text_lines(f: IO[bytes]) -> io.TextIOWrapper:
    """`f` as UTF-8 text for `csv.reader` (newline="" as the csv module wants)."""
    return io.TextIOWrapper(f, encoding="utf-8", newline="")


# ---------------------------------------------------------------------------------------- HDF5


def hdf5_member(group: Any, key: str, path: str) -> Any:
    """``group[key]`` if it is a hard link inside the file, else a ValueError naming it.

    External links would read another file, soft links may point anywhere in this one (or form
    cycles); both are refused.
    """
    import h5py

    link = group.get(key, getlink=True)
    if link is None:
        return None
    if not isinstance(link, h5py.HardLink):
        kind = type(link).__name__
        raise ValueError(  # noqa: TRY004 (a bad file, not a bad argument type)
            f"path: {path!r} member {group.name.rstrip('/')}/{key} is a {kind}; "
            "only members stored in the file itself are read")
    return group[key]


def hdf5_groups(f: Any, path: str) -> list[Any]:
    """The file's groups (itself first) reached by hard links, at most `MAX_HDF5_OBJECTS` walked.

    Raises:
        ValueError: for an external or soft link anywhere, or more objects than the ceiling (a
            group reached by several hard links, a cycle among them, is walked once).
    """
    import h5py

    out, todo, seen = [], [f], 0
    visited = {f.id}  # h5py's ids compare by the object: a group reached twice is walked once
    while todo:
        g = todo.pop(0)
        out.append(g)
        for key in g:
            seen += 1
            if seen > MAX_HDF5_OBJECTS:
                raise ValueError(f"path: {path!r} is refused: more than {MAX_HDF5_OBJECTS} "
                                 "HDF5 objects")
            member = hdf5_member(g, key, path)
            if isinstance(member, h5py.Group) and member.id not in visited:
                visited.add(member.id)
                todo.append(member)
    return out


def check_hdf5_dataset(ds: Any, path: str, file_size: int, *,
                       max_bytes: int = MAX_HDF5_ARRAY_BYTES) -> None:
    """Refuse an HDF5 dataset that is not plain numbers stored in the file, or too big to read.

    Checked before any data is read: a numeric dtype; no external storage and not virtual; its
    size as float64 at most `max_bytes`; the bytes the file stores for it at most the file's
    size; without filters the stored bytes at least the declared ones (no rows made of fill
    values), with filters (gzip...) at most `MAX_HDF5_EXPANSION` times the stored bytes.
    """
    name = ds.name
    if ds.dtype.kind not in "fiu":
        raise ValueError(f"path: {path!r} {name}: expected numbers, got dtype {ds.dtype}")
    if ds.external:
        raise ValueError(f"path: {path!r} {name} keeps its data in external files "
                         f"{[e[0] for e in ds.external]!r}; only data stored in the file is read")
    if ds.is_virtual:
        raise ValueError(f"path: {path!r} {name} is a virtual dataset (data from other files); "
                         "only data stored in the file is read")
    n = math.prod(ds.shape or ())
    as_float = n * 8
    if as_float > max_bytes:
        raise ValueError(f"path: {path!r} {name} is refused: shape {ds.shape} is {as_float} "
                         f"bytes as float64, more than the limit of {max_bytes}")
    declared = n * ds.dtype.itemsize
    stored = ds.id.get_storage_size()
    if stored > file_size:
        raise ValueError(f"path: {path!r} {name} claims {stored} stored bytes, more than the "
                         f"file's {file_size}")
    filtered = ds.id.get_create_plist().get_nfilters() > 0
    if filtered:
        if declared > MAX_HDF5_EXPANSION * max(stored, 1):
            raise ValueError(f"path: {path!r} {name} would expand {stored} stored bytes to "
                             f"{declared} (more than {MAX_HDF5_EXPANSION}x)")
    elif stored < declared:
        raise ValueError(f"path: {path!r} {name} declares shape {ds.shape} ({declared} bytes) "
                         f"but stores {stored}")


# ----------------------------------------------------------------------------- outputs, locks


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether `a` and `b` are one file (or folder): the same inode, or the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def refuse_same_file(out: str | os.PathLike[str] | None,
                     inputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
                     name: str = "--out") -> None:
    """A ValueError naming both when the output `out` is one of `inputs` ((argument, path)).

    Also when `out` lies inside an input folder (a sharded dataset) or an input lies inside the
    output folder.
    """
    if out is None:
        return
    real_out = os.path.realpath(out)
    for arg, path in inputs:
        if path is None:
            continue
        real_in = os.path.realpath(path)
        inside = (real_out.startswith(real_in.rstrip(os.sep) + os.sep)
                  or real_in.startswith(real_out.rstrip(os.sep) + os.sep))
        if same_file(out, path) or inside:
            raise ValueError(f"{name}: {os.fspath(out)!r} is the input {arg} "
                             f"{os.fspath(path)!r}; it would be overwritten: choose another "
                             "output")


LOCK_NAME = "collection.lock"


def _holder(fd: int, wait: float = 1.0) -> str:
    """What the lock file says about its holder (who may be writing it right now)."""
    import time

    end = time.monotonic() + wait
    while True:
        text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
        if text.endswith(tuple("abcdefghijklmnopqrstuvwxyz0123456789")) and text.startswith(
                "pid ") or time.monotonic() > end:
            return text or "holder unknown"
        time.sleep(0.01)


class FolderLock:
    """An exclusive `fcntl.flock` on `LOCK_NAME` in `folder`, held until `release` (or exit).

    The lock file records the holder's pid and host; a second writer gets a `FolderBusyError`
    naming them. The kernel drops the lock when the holder dies (even by SIGKILL), so a stale
    lock file never blocks a later writer.
    """

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        import fcntl

        self._fd: int | None = None
        self.folder = os.fspath(folder)
        self.path = os.path.join(self.folder, LOCK_NAME)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                raise FolderBusyError(
                    f"out: {self.folder!r} is being written by another collection ({holder}); "
                    "wait for it to end or choose another folder") from None
            text = f"pid {os.getpid()} on {socket.gethostname()}\n".encode()
            os.pwrite(fd, text, 0)
            os.ftruncate(fd, len(text))
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def release(self) -> None:
        """Drop the lock (idempotent); the lock file stays."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()
