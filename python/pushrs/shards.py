"""Sharded datasets: a collection written as it goes, one atomically renamed file per batch.

A sharded dataset is a folder (docs/data-format.md, "Sharded datasets"):

- ``collection.json``: what is being collected (shape, number of trials, seed, trial config,
  physics), written once, atomically, when the collection starts;
- ``shard-IIIIIII.npz``: one `Dataset.save` archive per batch of finished trials, plus two
  entries that plain readers ignore: ``indices`` (the collection index of each trial in the
  shard) and ``done`` (every index the shard finishes, failed trials included). ``IIIIIII`` is
  the smallest index in ``done``, so names never collide.

Every file is written to a temporary name and renamed (`pushrs._io`), so a killed collection
leaves only whole shards. `open_sharded` reads the headers of the shards and loads a shard's
poses only when one of its trials is asked for.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from pushrs import _files
from pushrs import shapes as _shapes
from pushrs._io import atomic_savez, atomic_write_text
from pushrs._load import Archive
from pushrs.data import Dataset, Trial
from pushrs.errors import DatasetFormatError

__all__ = [
    "MANIFEST",
    "SHARD_FORMAT",
    "ShardStore",
    "ShardedDataset",
    "is_sharded",
    "open_sharded",
]

#: File name of a sharded dataset's description.
MANIFEST = "collection.json"
#: The `format` field of the manifest.
SHARD_FORMAT = "pushrs-collection"
SHARD_FORMAT_VERSION = 1
_SHARD_PREFIX = "shard-"
#: Largest `n_trials` a manifest may declare (what `pushrs collect --trials` allows).
MAX_TRIALS = 1_000_000
#: Manifest fields a resumed collection must match (with "shard_size": shards of two sizes
#: would overlap).
IDENTITY = ("shape", "n_trials", "seed", "config", "physics", "pusher", "trial", "shard_size")
#: Shards a `ShardedDataset` keeps loaded at once (a shard of 100 trials of 101 samples is
#: about 1 MB).
_CACHED_SHARDS = 4


def is_sharded(path: str | os.PathLike[str]) -> bool:
    """True when `path` is a folder holding a sharded dataset's manifest."""
    return os.path.isfile(os.path.join(os.fspath(path), MANIFEST))


def _shard_files(folder: str) -> list[str]:
    return sorted(f for f in os.listdir(folder)
                  if f.startswith(_SHARD_PREFIX) and f.endswith(".npz"))


def _read_manifest(folder: str) -> dict[str, Any]:
    path = os.path.join(folder, MANIFEST)
    manifest = _files.read_json(path, "pushrs collection manifest", error=DatasetFormatError)
    if not isinstance(manifest, dict) or manifest.get("format") != SHARD_FORMAT:
        raise DatasetFormatError(f"{path!r} is not a pushrs collection manifest")
    version = manifest.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= SHARD_FORMAT_VERSION:
        raise DatasetFormatError(f"{path!r}: unsupported format_version {version!r}")
    n = manifest.get("n_trials")
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_TRIALS:
        raise DatasetFormatError(f"{path!r}: n_trials must be an int in [0, {MAX_TRIALS}], got "
                                 f"{n!r}")
    return manifest


def _read_header(path: str) -> dict[str, Any]:
    """A shard's metadata, trial indices, finished indices and offsets, without the poses.

    Read under the `.npz` loader's checks (`pushrs._load.Archive`: regular file, sizes checked
    against the file before anything is unpacked)."""
    with Archive(path, DatasetFormatError, "pushrs dataset shard") as ar:
        meta = ar.json("metadata")
        indices = ar.array("indices", "<i8", (None,))
        done = ar.array("done", "<i8", (None,))
        offsets = ar.array("offsets", "<i8", (len(indices) + 1,))
    return {"meta": meta, "indices": indices, "done": done, "offsets": offsets}


class ShardStore:
    """The writing side of a sharded dataset (used by `pushrs.sim.collect(..., out=DIR)`).

    Args:
        folder: the dataset's folder (created if missing).
        manifest: what is collected: JSON-able {"shape", "n_trials", "seed", "config",
            "physics"}, and "trial" (the trial function's name) for trials other than the
            paper's.
        resume: continue the collection already in `folder`; otherwise `folder` must not hold
            one yet. Every `IDENTITY` field must match the folder's manifest; a "shard_size" of
            None takes the folder's (a new folder: `default_shard_size`).

    The store holds the folder's write lock (`pushrs._files.FolderLock`) until `close`.

    Raises:
        ValueError: naming `out`, when `folder` holds a collection and `resume` is False, or
            holds a different collection than `manifest` describes.
        pushrs._files.FolderBusyError: when another process writes into `folder`.
    """

    def __init__(self, folder: str | os.PathLike[str], manifest: dict[str, Any], *,
                 resume: bool, default_shard_size: int | None = None) -> None:
        self.folder = os.fspath(folder)
        want = {"format": SHARD_FORMAT, "format_version": SHARD_FORMAT_VERSION, **manifest}
        os.makedirs(self.folder, exist_ok=True)
        self.done: set[int] = set()
        # One writer at a time: held until `close` (or this process ends).
        self.lock = _files.FolderLock(self.folder)
        try:
            self._start(want, resume, default_shard_size)
        except BaseException:
            self.lock.release()
            raise

    def _start(self, want: dict[str, Any], resume: bool, default_shard_size: int | None) -> None:
        if is_sharded(self.folder):
            if not resume:
                raise ValueError(f"out: {self.folder!r} already holds a collection; pass "
                                 "resume=True (--resume) to continue it, or choose another folder")
            have = _read_manifest(self.folder)
            if want.get("shard_size") is None or "shard_size" not in have:
                want["shard_size"] = have.get("shard_size")  # the folder's (older: unrecorded)
            for key in IDENTITY:
                if have.get(key) != want.get(key):
                    raise ValueError(
                        f"out: {self.folder!r} holds a different collection ({key} differs: "
                        f"{have.get(key)!r} there, {want.get(key)!r} asked for)")
            for f in os.listdir(self.folder):  # temporary files of a write that was killed
                if f.startswith(".pushrs-") and f.endswith(".tmp"):
                    os.unlink(os.path.join(self.folder, f))
            for f in _shard_files(self.folder):
                self.done.update(int(i) for i in _read_header(os.path.join(self.folder, f))["done"])
        else:
            if any(f.startswith(_SHARD_PREFIX) for f in os.listdir(self.folder)):
                raise ValueError(f"out: {self.folder!r} holds shards but no {MANIFEST}")
            if want.get("shard_size") is None:
                want["shard_size"] = default_shard_size
            atomic_write_text(os.path.join(self.folder, MANIFEST),
                              json.dumps(want, indent=1, allow_nan=False))
        self.shard_size = want.get("shard_size")

    def close(self) -> None:
        """Release the folder's write lock (idempotent)."""
        self.lock.release()

    def write(self, dataset: Dataset, indices: list[int], done: list[int]) -> str:
        """Write one shard atomically: `dataset`'s trials are collection trials `indices`; the
        shard finishes every index in `done` (failed trials included). Returns its path."""
        if len(indices) != len(dataset):
            raise ValueError(f"indices: expected {len(dataset)}, got {len(indices)}")
        if not done:
            raise ValueError("done: a shard finishes at least one trial")
        name = f"{_SHARD_PREFIX}{min(done):07d}.npz"
        path = os.path.join(self.folder, name)
        atomic_savez(path, **dataset._archive(),
                     indices=np.asarray(indices, dtype=np.int64),
                     done=np.asarray(sorted(done), dtype=np.int64))
        self.done.update(done)
        return path


class ShardedDataset(Dataset):
    """A sharded dataset read lazily: its trials, in collection order, across all shards.

    Built by `pushrs.io.open_dataset(folder)` (or `open_sharded`). Lengths and sample counts come from the shards'
    headers; a shard's poses are loaded the first time one of its trials is asked for (the last
    few shards stay cached). Everything else behaves like a `Dataset` (`save` writes one file).

    Every shard must belong to the manifest's collection (its shape, seed, physics, config and
    pusher, indices in range, the name of its first trial); a collection with unfinished trials
    is refused unless `partial` is True.

    Attributes:
        folder: the dataset's folder.
        n_planned: the number of trials the collection was asked for.
        complete: True when every planned trial is finished (a trial or a failure).
        missing: the collection indices no shard finishes (empty when complete).
    """

    def __init__(self, folder: str | os.PathLike[str], *, partial: bool = False) -> None:
        folder = os.fspath(folder)
        manifest = _read_manifest(folder)
        try:
            shape = _shapes.from_dict(manifest["shape"])
            n_planned = int(manifest["n_trials"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetFormatError(f"{folder!r}: damaged manifest ({exc})") from exc
        super().__init__([], shape=shape, physics=manifest.get("physics"),
                         config=manifest.get("config"), seed=manifest.get("seed"))
        self.folder = folder
        self.n_planned = n_planned
        self._paths: list[str] = []
        owners, locals_, indices, steps = [], [], [], []
        done: set[int] = set()
        failures: list[dict[str, Any]] = []
        for k, name in enumerate(_shard_files(folder)):
            path = os.path.join(folder, name)
            head = _read_header(path)
            _check_shard(path, name, head, manifest, n_planned)
            self._paths.append(path)
            n = len(head["indices"])
            owners.append(np.full(n, k, dtype=np.int64))
            locals_.append(np.arange(n, dtype=np.int64))
            indices.append(head["indices"])
            steps.append(np.diff(head["offsets"]))
            overlap = done.intersection(int(i) for i in head["done"])
            if overlap:
                raise DatasetFormatError(f"{path!r}: trial {min(overlap)} is in two shards")
            done.update(int(i) for i in head["done"])
            failures.extend(head["meta"].get("failures") or [])
        cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64))
        all_indices = cat(indices)
        order = np.argsort(all_indices, kind="stable")
        self._index = all_indices[order]
        self._owner = cat(owners)[order]
        self._local = cat(locals_)[order]
        self._steps = cat(steps)[order]
        self.failures = sorted(failures, key=lambda f: (f.get("index", -1), f.get("attempt", 0)))
        self.complete = done >= set(range(n_planned))
        self.missing = sorted(set(range(n_planned)) - done)
        if self.missing and not partial:
            raise DatasetFormatError(
                f"{folder!r} is an incomplete collection: {len(self.missing)} of {n_planned} "
                f"trials are in no shard ({_ranges(self.missing)}); resume it (--resume), or "
                "read the rest with pushrs.shards.open_sharded(folder, partial=True)")
        self._load_shard = functools.lru_cache(maxsize=_CACHED_SHARDS)(self._load_shard_uncached)

    def __repr__(self) -> str:
        return (f"ShardedDataset({self.folder!r}, {len(self)} trials of {self.n_planned} planned, "
                f"{len(self._paths)} shards, {len(self.failures)} failures)")

    def _load_shard_uncached(self, k: int) -> Dataset:
        return Dataset.load(self._paths[k])

    def __len__(self) -> int:
        return len(self._index)

    def _trial(self, i: int) -> Trial:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"trial index {i} out of range for {n} trials")
        i %= n
        return self._load_shard(int(self._owner[i]))[int(self._local[i])]

    def __getitem__(self, i):  # type: ignore[no-untyped-def]
        if isinstance(i, slice):
            return [self._trial(k) for k in range(*i.indices(len(self)))]
        return self._trial(int(i))

    def __iter__(self) -> Iterator[Trial]:
        for k in range(len(self)):
            yield self._trial(k)

    @property
    def indices(self) -> np.ndarray:
        """(n,) collection index of each trial (trial i used `trial_seeds(seed, n_planned)[i]`)."""
        return self._index.copy()

    @property
    def n_samples(self) -> int:
        return int(np.sum(self._steps - 1)) if len(self) else 0


def open_sharded(folder: str | os.PathLike[str], *, partial: bool = False) -> ShardedDataset:
    """Read a sharded dataset lazily (see `ShardedDataset`).

    A collection with trials in no shard (interrupted, or a shard deleted) is refused unless
    `partial`; then `missing` lists the collection indices that are not there.
    """
    return ShardedDataset(folder, partial=partial)


def _ranges(indices: list[int], most: int = 4) -> str:
    """"0-99, 200-299, ..." for sorted ints."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:most])
    return text + (", ..." if len(runs) > most else "")


def _check_shard(path: str, name: str, head: dict[str, Any], manifest: dict[str, Any],
                 n_planned: int) -> None:
    """Refuse a shard that does not belong to the collection `manifest` describes."""
    done, indices, meta = head["done"], head["indices"], head["meta"]

    def foreign(what: str) -> DatasetFormatError:
        return DatasetFormatError(f"{path!r} is not a shard of this collection ({what})")

    if len(done) == 0 or np.any(done < 0) or np.any(done >= n_planned):
        raise foreign(f"its trials are not in 0..{n_planned - 1}")
    if name != f"{_SHARD_PREFIX}{int(done.min()):07d}.npz":
        raise foreign("its name does not match its first trial")
    if not set(indices.tolist()) <= set(done.tolist()):
        raise foreign("it holds trials it does not finish")
    for key in ("shape", "seed", "physics", "config"):
        if meta.get(key) != manifest.get(key):
            raise foreign(f"{key} differs from the manifest's")
    pusher = manifest.get("pusher")
    trials = meta.get("trials")
    if pusher is not None and isinstance(trials, list) and any(
            not isinstance(t, dict) or t.get("pusher") != pusher for t in trials):
        raise foreign("its pusher differs from the manifest's")

