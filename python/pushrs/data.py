"""Push trials and datasets: validated arrays, lazily computed contact geometry, one file format.

A `Trial` is what one push recorded: finger poses A_t and object poses B_t, `(T, 7)` float64
`[x, y, z, qw, qx, qy, qz]`, sampled every `dt` seconds, plus the object's `Shape`. Trials from
other simulators or from real rigs are built from plain arrays the same way; closest points and
local contact frames come from the shape's geometry (`pushrs.geometry`).

A `Dataset` is a sequence of trials with the physics parameters, seed and failures of the
collection, of one shape or of several (`Dataset.shapes`); `Dataset.save` / `Dataset.load` use the
format of docs/data-format.md.

This module sits below the formats built on it (`pushrs.shards`, `pushrs.logs`) and imports
neither; `pushrs.io` above them opens any of them. `Dataset.open` and `from_log` are kept here
for their callers: `pushrs.io` binds them (`open_dataset`, `pushrs.logs.from_log`) when the
package is imported.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, ClassVar, overload

import numpy as np

from pushrs import pushers as _pushers
from pushrs import shapes as _shapes
from pushrs._core import __version__
from pushrs._io import atomic_savez
from pushrs._load import Archive, check_format
from pushrs.errors import DatasetFormatError
from pushrs.geometry import Proximity, as_pusher, local_frames, proximity_query

__all__ = [
    "DEFAULT_FINGER_RADIUS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "QUAT_NORM_TOLERANCE",
    "SINGLE_SHAPE_FORMAT_VERSION",
    "Dataset",
    "Trial",
    "from_log",
    "validate_poses",
]

#: Quaternions whose norm differs from 1 by more than this are rejected; smaller deviations
#: (float32 storage, rounding in other tools) are normalised away.
QUAT_NORM_TOLERANCE = 1e-3
#: Quaternions are renormalised only when their norm is off by more than this, so arrays that are
#: already unit to rounding (e.g. a loaded dataset) keep their exact bits.
_RENORMALISE_ABOVE = 1e-12
#: Finger sphere radius assumed when a trial does not say (the push world's fingertip).
DEFAULT_FINGER_RADIUS = 0.015
#: The `format` field of a pushrs dataset file's metadata.
FORMAT_NAME = "pushrs-dataset"
#: Newest version of the file format, the largest read; files with a larger version are refused.
#: Version 2 records each trial's pusher (version 1 files hold sphere fingers: they load as
#: spheres of their `finger_radius`); version 3 each trial's shape, and is written only for a
#: dataset of several shapes, so a file of one shape stays readable by a version-2 reader.
FORMAT_VERSION = 3
#: The version a dataset of one shape is written in.
SINGLE_SHAPE_FORMAT_VERSION = 2

def validate_poses(name: str, a: Any, *, min_rows: int = 2) -> np.ndarray:
    """Check and copy a (T, 7) pose array: finite, unit quaternions (normalised within tolerance).

    Raises:
        ValueError: naming `name`, for a non-numeric array, a shape other than (T, 7) with
            T >= min_rows, NaN/inf, or a quaternion norm off by more than QUAT_NORM_TOLERANCE.
    """
    try:
        arr = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(f"{name}: expected shape (T, 7), got {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(
            f"{name}: expected at least {min_rows} poses (T >= {min_rows}), got {arr.shape[0]}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name}: contains NaN or infinite values (first at row {bad})")
    norms = np.linalg.norm(arr[:, 3:], axis=1)
    dev = np.abs(norms - 1.0)
    if np.any(dev > QUAT_NORM_TOLERANCE):
        bad = int(np.argmax(dev))
        raise ValueError(
            f"{name}: quaternion at row {bad} has norm {norms[bad]:.6g}; expected unit quaternions "
            f"(tolerance {QUAT_NORM_TOLERANCE})"
        )
    fix = dev > _RENORMALISE_ABOVE
    if np.any(fix):
        arr[fix, 3:] /= norms[fix, None]
    return arr


class Trial:
    """One push: finger and object poses over T samples, with the object's shape.

    Args:
        shape: the object (`pushrs.shapes.Shape`) or a preset name.
        finger_pose: (T, 7) finger poses A_t [x, y, z, qw, qx, qy, qz]; the origin is the centre of
            the finger's sphere tip.
        object_pose: (T, 7) object poses B_t (the shape's object frame), same T.
        dt: sampling interval in seconds (> 0).
        meta: optional JSON-able dict (seed, push parameters, tracking errors...).
        finger_radius: radius of the finger's sphere tip in metres (default 1.5 cm); give either
            this or `pusher`.
        pusher: what pushed (`pushrs.pushers.Pusher`: sphere, rod or plate); `finger_pose` is then
            its pusher frame (pushrs.pushers). Default: a sphere of `finger_radius`.

    Attributes:
        pusher: the pusher.
        finger_radius: the sphere's radius for a sphere pusher, else None.

    Raises:
        ValueError: naming the argument, for arrays that are not (T, 7) with T >= 2, contain NaN or
            infinities, or hold quaternions whose norm is off by more than QUAT_NORM_TOLERANCE
            (smaller deviations are normalised); for T differing between the two; a non-positive
            `dt` or `finger_radius`; a `pusher` that is not a Pusher, or both `pusher` and a
            `finger_radius`.
    """

    def __init__(
        self,
        shape: _shapes.Shape | str,
        finger_pose: Any,
        object_pose: Any,
        dt: float,
        *,
        meta: dict[str, Any] | None = None,
        finger_radius: float | None = None,
        pusher: _pushers.Pusher | None = None,
    ) -> None:
        self.shape = _shapes.as_shape(shape)
        fp = validate_poses("finger_pose", finger_pose)
        op = validate_poses("object_pose", object_pose)
        if fp.shape != op.shape:
            raise ValueError(
                f"object_pose: expected shape {fp.shape} like finger_pose, got {op.shape}"
            )
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive number, got {dt}")
        if pusher is None:
            fr = DEFAULT_FINGER_RADIUS if finger_radius is None else float(finger_radius)
            if not (np.isfinite(fr) and fr > 0):
                raise ValueError(f"finger_radius: must be a positive number, got {fr}")
            pusher = _pushers.sphere(fr)
        elif not isinstance(pusher, _pushers.Pusher):
            raise ValueError(f"pusher: expected a pushrs.pushers.Pusher, got {pusher!r}")
        elif finger_radius is not None:
            raise ValueError("finger_radius: give either finger_radius or pusher, not both")
        if meta is not None and not isinstance(meta, dict):
            raise ValueError(f"meta: expected a dict or None, got {type(meta).__name__}")
        fp.flags.writeable = False
        op.flags.writeable = False
        self.finger_pose = fp
        self.object_pose = op
        self.dt = dt
        self.pusher = pusher
        self.finger_radius = pusher.radius if pusher.kind == "sphere" else None
        self.meta: dict[str, Any] = dict(meta or {})
        self._proximity: Proximity | None = None
        self._frames: tuple[np.ndarray, np.ndarray] | None = None

    def __repr__(self) -> str:
        return f"Trial({self.shape.name!r}, n_steps={self.n_steps}, dt={self.dt})"

    @property
    def n_steps(self) -> int:
        """Number of recorded poses T (the trial holds T - 1 motions)."""
        return int(self.finger_pose.shape[0])

    @property
    def time(self) -> np.ndarray:
        """(T,) sample times in seconds, starting at 0."""
        return np.arange(self.n_steps) * self.dt

    @property
    def proximity(self) -> Proximity:
        """Closest points and normals between the pusher and the object at every sample (lazy)."""
        if self._proximity is None:
            q = proximity_query(self.shape, self.pusher)
            self._proximity = q.query(self.finger_pose, self.object_pose)
        return self._proximity

    @property
    def finger_motion_dir(self) -> np.ndarray:
        """(T, 3) the finger's direction of motion: forward differences, the last row repeated."""
        d = np.diff(self.finger_pose[:, :3], axis=0)
        return np.concatenate([d, d[-1:]], axis=0)

    def _local_frames(self) -> tuple[np.ndarray, np.ndarray]:
        if self._frames is None:
            self._frames = local_frames(self.proximity, self.finger_motion_dir)
        return self._frames

    @property
    def finger_contact_frame(self) -> np.ndarray:
        """(T, 7) A^p_t, the finger's local frame at its closest point (docs/frames.md)."""
        return self._local_frames()[0]

    @property
    def object_contact_frame(self) -> np.ndarray:
        """(T, 7) B^p_t, the object's local frame at its closest point (docs/frames.md)."""
        return self._local_frames()[1]

    def equal(self, other: Trial) -> bool:
        """True when both trials hold the same shape, dt, pusher and bit-identical arrays."""
        return (
            self.shape == other.shape
            and self.dt == other.dt
            and self.pusher == other.pusher
            and np.array_equal(self.finger_pose, other.finger_pose)
            and np.array_equal(self.object_pose, other.object_pose)
        )


class Dataset(Sequence[Trial]):
    """A sequence of trials, with how they were made: of one shape, or of several.

    Each trial carries its own shape (`Trial.shape`), which is what a predictor learns from (the
    local experts live in contact frames, so what they learn carries from one shape to another).
    Given a `shape`, every trial must be of it; without one, the trials may be of several
    shapes, and then `shape` is None and `shapes` lists them.

    Args:
        trials: the trials.
        shape: the object every trial is of (default: the trials' one shape, or None when they
            are of several).
        physics: JSON-able physics parameters (`PhysicsParams.to_dict()`), or None.
        config: JSON-able trial configuration (`TrialConfig.to_dict()`), or None.
        seed: the collection's seed, or None.
        failures: list of {"seed": int, "error": str} for trials that failed.

    Attributes:
        shape: the shape of every trial, or None for a dataset of several shapes.
        shapes: the distinct shapes of the trials, in order of first appearance (for an empty
            dataset, its `shape`).

    Raises:
        TypeError: if an item of `trials` is not a `Trial`.
        ValueError: if a trial's shape differs from a given `shape`, or an empty dataset has no
            `shape`.
    """

    def __init__(
        self,
        trials: Sequence[Trial],
        *,
        shape: _shapes.Shape | str | None = None,
        physics: dict[str, Any] | None = None,
        config: dict[str, Any] | None = None,
        seed: int | None = None,
        failures: list[dict[str, Any]] | None = None,
    ) -> None:
        self._trials = list(trials)
        for i, t in enumerate(self._trials):
            if not isinstance(t, Trial):
                raise TypeError(f"trials: item {i} is a {type(t).__name__}, not a Trial")
        if shape is None:
            if not self._trials:
                raise ValueError("shape: needed for an empty dataset")
            found: list[_shapes.Shape] = []
            for t in self._trials:
                if not any(t.shape is f or t.shape == f for f in found):
                    found.append(t.shape)
            self.shapes: tuple[_shapes.Shape, ...] = tuple(found)
            self.shape: _shapes.Shape | None = found[0] if len(found) == 1 else None
        else:
            self.shape = _shapes.as_shape(shape)
            self.shapes = (self.shape,)
            for i, t in enumerate(self._trials):
                if t.shape != self.shape:
                    raise ValueError(f"trials: trial {i} has shape {t.shape.name!r}, "
                                     f"expected {self.shape.name!r}")
        self.physics = None if physics is None else dict(physics)
        self.config = None if config is None else dict(config)
        self.seed = seed
        self.failures = list(failures or [])

    def __repr__(self) -> str:
        name = " + ".join(sh.name for sh in self.shapes)
        return (f"Dataset({name!r}, {len(self)} trials, {self.n_samples} samples, "
                f"{len(self.failures)} failures)")

    def __len__(self) -> int:
        return len(self._trials)

    @overload
    def __getitem__(self, i: int) -> Trial: ...
    @overload
    def __getitem__(self, i: slice) -> list[Trial]: ...
    def __getitem__(self, i):  # type: ignore[no-untyped-def]
        return self._trials[i]

    def __iter__(self) -> Iterator[Trial]:
        return iter(self._trials)

    @property
    def n_samples(self) -> int:
        """Number of motions (learning samples): the sum over trials of T - 1."""
        return sum(t.n_steps - 1 for t in self._trials)

    @property
    def pusher(self) -> _pushers.Pusher | None:
        """The pusher of every trial, or None for an empty dataset or one of several pushers."""
        found = {t.pusher for t in self._trials}
        return found.pop() if len(found) == 1 else None

    # ------------------------------------------------------------------ file format

    def _metadata(self) -> dict[str, Any]:
        one = self.shape is not None
        trials = [{"dt": t.dt, "pusher": t.pusher.to_dict(), "meta": t.meta} for t in self]
        if not one:  # version 3: each trial's shape, an index into "shapes"
            for tm, t in zip(trials, self):
                tm["shape"] = next(k for k, sh in enumerate(self.shapes)
                                   if t.shape is sh or t.shape == sh)
        return {
            "format": FORMAT_NAME,
            "format_version": SINGLE_SHAPE_FORMAT_VERSION if one else FORMAT_VERSION,
            "library_version": __version__,
            "shape": self.shape.to_dict() if one else None,
            **({} if one else {"shapes": [sh.to_dict() for sh in self.shapes]}),
            "physics": self.physics,
            "config": self.config,
            "seed": self.seed,
            "failures": self.failures,
            "n_trials": len(self),
            "trials": trials,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the dataset to `path` (format: docs/data-format.md), atomically.

        The file is written to a temporary file in the same directory, flushed and fsynced, then
        renamed over `path` with `os.replace`; an interrupted save leaves no file under `path` (an
        existing file there stays as it was).

        Raises:
            OSError: if the directory is not writable.
            TypeError: if a trial's meta is not JSON-serialisable.
        """
        atomic_savez(os.fspath(path), **self._archive())

    def _archive(self) -> dict[str, np.ndarray]:
        """The entries of the file `save` writes (docs/data-format.md)."""
        meta = json.dumps(self._metadata(), allow_nan=False).encode("utf-8")
        counts = np.array([t.n_steps for t in self], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        empty = np.zeros((0, 7))
        arrays = {
            "metadata": np.frombuffer(meta, dtype=np.uint8),
            "offsets": offsets,
            "finger_pose": np.concatenate([t.finger_pose for t in self]) if len(self) else empty,
            "object_pose": np.concatenate([t.object_pose for t in self]) if len(self) else empty,
        }
        return arrays

    #: Reads a dataset file (as `load`) or a sharded dataset folder, lazily: the same function
    #: as `pushrs.io.open_dataset`, which binds it here (this module sits below the shard format).
    open: ClassVar[Callable[[str | os.PathLike[str]], Dataset]]

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Dataset:
        """Read a dataset written by `save` (any format version up to FORMAT_VERSION).

        The file is read under the checks of `pushrs._load.Archive`: a regular file only, every
        array's size and shape checked against the metadata before it is read.

        Raises:
            FileNotFoundError: if `path` does not exist.
            DatasetFormatError: (a `PushrsError` and a `ValueError`) naming the file, if it is not
                a regular file or not a pushrs dataset, is damaged (entries that disagree with the
                metadata or each other, offsets that skip or overlap rows, invalid trials), or has
                a newer format version than this library reads.
        """
        with Archive(path, DatasetFormatError, "pushrs dataset") as ar:
            meta = ar.json("metadata")
            version = check_format(ar, meta, FORMAT_NAME, FORMAT_VERSION, __version__)
            tmeta = meta.get("trials")
            if not isinstance(tmeta, list) or not all(isinstance(t, dict) for t in tmeta):
                ar.damaged("metadata 'trials' is not a list of objects")
            n_trials = meta.get("n_trials", len(tmeta))
            if n_trials != len(tmeta) or isinstance(n_trials, bool):
                ar.damaged(f"metadata 'n_trials' {n_trials!r} differs from the "
                           f"{len(tmeta)} trials listed")
            offsets = ar.array("offsets", "<i8", (len(tmeta) + 1,))
            if offsets[0] != 0 or np.any(np.diff(offsets) < 2):
                ar.damaged("offsets must start at 0 and grow by at least 2 rows per "
                           f"trial, got {offsets[:8].tolist()}{'...' if len(offsets) > 8 else ''}")
            n_rows = int(offsets[-1])
            fp_all = ar.array("finger_pose", "<f8", (n_rows, 7))
            op_all = ar.array("object_pose", "<f8", (n_rows, 7))
        try:
            shape, of_trial = _stored_shapes(meta, tmeta, version)
            trials = [
                Trial(of_trial[i], fp_all[offsets[i]:offsets[i + 1]],
                      op_all[offsets[i]:offsets[i + 1]], tm["dt"], meta=tm.get("meta") or {},
                      pusher=_trial_pusher(tm))
                for i, tm in enumerate(tmeta)
            ]
            for key, kind in (("physics", dict), ("config", dict), ("failures", list)):
                if meta.get(key) is not None and not isinstance(meta[key], kind):
                    raise ValueError(f"metadata {key!r} is not a JSON {kind.__name__}")
            seed = meta.get("seed")
            if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
                raise ValueError(f"metadata 'seed' is not an int or null: {seed!r}")
            return cls(trials, shape=shape, physics=meta.get("physics"),
                       config=meta.get("config"), seed=seed, failures=meta.get("failures") or [])
        except Exception as exc:
            raise DatasetFormatError(
                f"{os.fspath(path)!r} is a damaged pushrs dataset ({exc.__class__.__name__}: {exc})"
            ) from exc


def _stored_shapes(meta: dict[str, Any], tmeta: list[dict[str, Any]], version: int,
                   ) -> tuple[_shapes.Shape | None, list[_shapes.Shape]]:
    """The dataset's one shape (None for several) and each trial's, from a file's metadata:
    versions 1-2 and a version-3 file of one shape hold "shape"; one of several shapes holds
    "shapes" and, per trial, its index there."""
    if version < 3 or meta.get("shape") is not None:
        shape = _shapes.from_dict(meta["shape"])
        return shape, [shape] * len(tmeta)
    listed = meta.get("shapes")
    if not isinstance(listed, list) or not listed:
        raise ValueError("metadata has neither a 'shape' nor a list of 'shapes'")
    found = [_shapes.from_dict(d) for d in listed]
    of_trial = []
    for i, tm in enumerate(tmeta):
        k = tm.get("shape")
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(found):
            raise ValueError(f"trial {i}'s 'shape' {k!r} is not an index into the "
                             f"{len(found)} shapes")
        of_trial.append(found[k])
    return None, of_trial


def _trial_pusher(tm: dict[str, Any]) -> _pushers.Pusher:
    """A stored trial's pusher: version 2's "pusher", or version 1's sphere of "finger_radius"."""
    if "pusher" in tm:
        return _pushers.from_dict(tm["pusher"])
    return as_pusher(tm.get("finger_radius", DEFAULT_FINGER_RADIUS))


#: Imports a tracking log (CSV/TSV or HDF5) as trials: `pushrs.logs.from_log`, which
#: `pushrs.io` binds here (this module sits below the log importer).
from_log: Callable[..., Dataset]
