"""Import tracking logs of real pushes: two streams with their own clocks, dropouts, jitter.

A log holds an *object* stream (poses from vision: planar ``(x, y, yaw)`` or full ``(x, y, z, qw,
qx, qy, qz)``) and a *pusher* stream (fingertip positions ``(x, y)`` or ``(x, y, z)`` from the
robot), each with its own timestamps. `from_log` reads one (CSV/TSV with a column map, or HDF5 in
the MIT pushing dataset's layout) and `from_streams` takes the arrays; both turn it into pushrs
trials sampled every `dt`:

1. units to metres, radians and seconds;
2. dropouts (rows with NaN, or equal to a sentinel such as all-zero) removed;
3. optional running median over `smooth` samples (per stream, yaw unwrapped);
4. the pusher's clock shifted by `offset` onto the object's (given, or estimated: see
   `estimate_offset`);
5. the log cut into trials: by an action-id column, or at pauses of the pusher, and always at
   gaps longer than `max_gap` in either stream (shorter gaps are interpolated);
6. each trial resampled to `dt` (linear in position, slerp in orientation) and planar poses
   lifted to 7-D at a height above the table.

docs/data-format.md ("Importing logs") describes every option and the file layouts.
"""

from __future__ import annotations

import array
import csv
import itertools
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pushrs import _files
from pushrs import shapes as _shapes
from pushrs.data import DEFAULT_FINGER_RADIUS, Dataset, Trial

__all__ = [
    "ANGLE_UNITS",
    "DEFAULT_COLUMNS",
    "LENGTH_UNITS",
    "MIT_STREAMS",
    "Stream",
    "estimate_offset",
    "from_log",
    "from_streams",
    "read_csv",
    "read_hdf5",
    "read_json",
]

#: Metres per unit of length.
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Radians per unit of angle.
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}
#: Seconds per unit of time.
TIME_UNITS = {"s": 1.0, "ms": 0.001, "us": 1e-6, "ns": 1e-9}
#: The column map's keys and their default column names (a header naming them needs no map).
DEFAULT_COLUMNS = {
    "object_time": "object_time", "object_x": "object_x", "object_y": "object_y",
    "object_yaw": "object_yaw", "pusher_time": "pusher_time", "pusher_x": "pusher_x",
    "pusher_y": "pusher_y",
}
#: Keys a column map may add: full object poses instead of yaw, a pusher height, an action id.
OPTIONAL_COLUMNS = ("object_z", "object_qw", "object_qx", "object_qy", "object_qz", "pusher_z",
                    "action")
#: Largest CSV/TSV log read (bytes); it is read row by row, keeping 8 bytes per mapped field.
MAX_CSV_BYTES = _files.MAX_LOG_BYTES
#: Largest HDF5 log read (bytes).
MAX_HDF5_BYTES = _files.MAX_LOG_BYTES
#: Longest header row read (characters).
_MAX_HEADER_CHARS = 1 << 20
#: Ranges of `from_streams`' size arguments: `dt` (s), `max_offset` (s; the offset search tries
#: 2 * max_offset / OFFSET_STEP offsets), `smooth` (samples), `max_gap` (s).
DT_RANGE = (1e-4, 10.0)
MAX_OFFSET = 10.0
MAX_SMOOTH = 1001
MAX_GAP = 3600.0
#: Coordinates (m, after units) and timestamps (s) beyond these are refused: no tracked push is
#: that far away or that long, and larger finite values overflow the resampling and rotations.
MAX_COORDINATE = 1e3
MAX_TIME = 1e10
#: Object speeds (m/s) above this mark the samples the offset estimate compares.
MOVING_SPEED = 0.005
#: Resolution (s) of the offset search before its parabolic refinement.
OFFSET_STEP = 0.002
#: Fraction of the smallest squared velocity differences the offset estimate averages: the
#: rest, where the object starts or stops moving (contact begins or ends), is not "moving with
#: the tip" and would bias the estimate.
TRIM = 0.75


@dataclass
class Stream:
    """One tracked stream: times `t` (N,) in seconds and values (N, D) in metres/radians.

    Object streams have D = 3 (x, y, yaw) or 7 (x, y, z, qw, qx, qy, qz); pusher streams D = 2
    (x, y) or 3 (x, y, z). Rows may hold NaN (dropouts); `t` must be finite.
    """

    t: np.ndarray
    values: np.ndarray


def _check_stream(name: str, t: Any, values: Any,
                  dims: tuple[int, ...]) -> tuple[Stream, np.ndarray]:
    """The stream sorted by time, repeated timestamps dropped, and the rows it kept."""
    try:
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        v = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not numeric ({exc})") from exc
    if v.ndim != 2 or v.shape[1] not in dims:
        raise ValueError(f"{name}: expected shape (N, D) with D in {dims}, got {v.shape}")
    if len(t) != len(v):
        raise ValueError(f"{name}: {len(t)} timestamps for {len(v)} rows")
    if len(t) < 2:
        raise ValueError(f"{name}: fewer than 2 valid rows in a stream ({len(t)} rows)")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: timestamps must be finite (first bad row "
                         f"{int(np.argmax(~np.isfinite(t)))})")
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # repeated timestamps: keep the first
    return Stream(t[keep], v[keep]), order[keep]


def _check_sizes(dt: Any, max_offset: Any, max_gap: Any, smooth: Any) -> None:
    """Refuse size arguments outside `DT_RANGE`, `MAX_OFFSET`, `MAX_GAP`, `MAX_SMOOTH`."""
    for name, value, lo, hi in (("dt", dt, *DT_RANGE), ("max_offset", max_offset, 0, MAX_OFFSET),
                                ("max_gap", max_gap, 0, MAX_GAP)):
        try:
            ok = not isinstance(value, bool) and lo < float(value) <= hi
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"{name}: expected seconds in ({lo:g}, {hi:g}], got {value!r}")
    if smooth is not None and (isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 3
                               or smooth % 2 == 0 or smooth > MAX_SMOOTH):
        raise ValueError(f"smooth: expected an odd window of 3 to {MAX_SMOOTH} samples, got "
                         f"{smooth!r}")


def _check_magnitudes(obj: Stream, pus: Stream, ok_o: np.ndarray, ok_p: np.ndarray) -> None:
    """Refuse finite values so large that resampling and rotations overflow (`MAX_COORDINATE`,
    `MAX_TIME`), in SI units."""
    for name, stream, ok in (("object", obj, ok_o), ("pusher", pus, ok_p)):
        if np.any(np.abs(stream.t) > MAX_TIME):
            raise ValueError(f"{name}_time: timestamps beyond {MAX_TIME:g} s")
        planar = name == "object" and stream.values.shape[1] == 3
        coords = stream.values[ok][:, :2 if planar else 3]
        if coords.size and np.max(np.abs(coords)) > MAX_COORDINATE:
            raise ValueError(f"{name}_values: coordinates beyond {MAX_COORDINATE:g} m (check "
                             "--units)")
        if planar and np.any(np.abs(stream.values[ok][:, 2]) > MAX_TIME):
            raise ValueError(f"object_yaw: angles beyond {MAX_TIME:g} rad")
        if name == "object" and stream.values.shape[1] == 7:
            q = stream.values[ok][:, 3:7]
            n = np.linalg.norm(q, axis=1) if len(q) else q
            if len(q) and (np.any(np.abs(q) > MAX_COORDINATE) or np.any(n < 1e-6)):
                raise ValueError("object_values: quaternions must have a norm in [1e-6, 1e3]")


def _valid_rows(v: np.ndarray, sentinel: float | None) -> np.ndarray:
    ok = np.all(np.isfinite(v), axis=1)
    if sentinel is not None:
        ok &= ~np.all(v == sentinel, axis=1)
    return ok


def _smooth(v: np.ndarray, window: int, angle_cols: Sequence[int]) -> np.ndarray:
    """Running median of `window` samples per column (angles unwrapped first)."""
    from scipy.ndimage import median_filter  # here: scipy.ndimage costs `import pushrs` ~50 ms

    out = v.copy()
    for c in angle_cols:
        out[:, c] = np.unwrap(out[:, c])
    return median_filter(out, size=(window, 1), mode="nearest")


def _speed_velocity(t: np.ndarray, xy: np.ndarray, k: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (N - 2k, 2) by differences over ±k samples, at times (N - 2k,)."""
    dt = t[2 * k:] - t[:-2 * k]
    return t[k:-k], (xy[2 * k:] - xy[:-2 * k]) / dt[:, None]


def estimate_offset(obj: Stream, pusher: Stream, *, max_offset: float = 1.0,
                    sentinel: float | None = None) -> float:
    """Seconds to add to the pusher's timestamps to put them on the object's clock.

    While the object is pushed it moves with the fingertip, so the object's planar velocity and
    the pusher's are equal at the right offset. The estimate minimises the mean squared
    difference of the two velocities (differences over ±2 samples) over the samples where the
    object moves faster than `MOVING_SPEED`, first on a grid of `OFFSET_STEP` over
    [-max_offset, max_offset], then by a parabola through the best grid point and its neighbours.
    Smooth the streams first for noisy logs (`from_streams` estimates after smoothing).

    Raises:
        ValueError: if the object never moves, or too few samples remain.
    """
    ok_o = _valid_rows(obj.values, sentinel)
    ok_p = _valid_rows(pusher.values, sentinel)
    to, xo = obj.t[ok_o], obj.values[ok_o, :2]
    tp, xp = pusher.t[ok_p], pusher.values[ok_p, :2]
    if len(to) < 8 or len(tp) < 8:
        raise ValueError("offset: too few valid samples to estimate the time offset")
    tv, vo = _speed_velocity(to, xo)
    # velocities straddling a dropout are not velocities
    gap = np.maximum(to[4:] - to[:-4], 1e-12) > 8 * np.median(np.diff(to))
    moving = (np.linalg.norm(vo, axis=1) > MOVING_SPEED) & ~gap
    if moving.sum() < 4:
        raise ValueError("offset: the object never moves; give the offset instead of estimating it")
    tv, vo = tv[moving], vo[moving]
    h = float(np.median(np.diff(tp)))
    grid = np.arange(-max_offset, max_offset + OFFSET_STEP / 2, OFFSET_STEP)

    def cost(delta: float) -> float:
        s = tv - delta
        inside = (s - 2 * h >= tp[0]) & (s + 2 * h <= tp[-1])
        if inside.sum() < 4:
            return np.inf
        s = s[inside]
        fwd = np.stack([np.interp(s + 2 * h, tp, xp[:, j]) for j in range(2)], axis=1)
        back = np.stack([np.interp(s - 2 * h, tp, xp[:, j]) for j in range(2)], axis=1)
        vp = (fwd - back) / (4 * h)
        r = np.sort(np.sum((vo[inside] - vp) ** 2, axis=1))
        return float(np.mean(r[: max(4, int(TRIM * len(r)))]))

    costs = np.array([cost(d) for d in grid])
    if not np.any(np.isfinite(costs)):
        raise ValueError("offset: the streams do not overlap in time")
    k = int(np.argmin(costs))
    best = float(grid[k])
    if 0 < k < len(grid) - 1 and np.all(np.isfinite(costs[k - 1:k + 2])):
        a, b, c = costs[k - 1:k + 2]
        denom = a - 2 * b + c
        if denom > 0:
            best += 0.5 * OFFSET_STEP * (a - c) / denom
    return best


def _segments(t: np.ndarray, ok: np.ndarray, max_gap: float) -> list[tuple[float, float]]:
    """Time intervals covered by valid samples with no gap longer than `max_gap`."""
    tv = t[ok]
    if len(tv) < 2:
        return []
    breaks = np.flatnonzero(np.diff(tv) > max_gap)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(tv) - 1]])
    return [(float(tv[s]), float(tv[e])) for s, e in zip(starts, ends) if e > s]


def _intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float,
                                                                                        float]]:
    out = []
    for s0, e0 in a:
        for s1, e1 in b:
            s, e = max(s0, s1), min(e0, e1)
            if e > s:
                out.append((s, e))
    return sorted(out)


def _pause_cuts(pusher: Stream, ok: np.ndarray, speed: float, min_pause: float) -> list[float]:
    """Times in the middle of every pause: the pusher slower than `speed` for >= `min_pause`."""
    t, xy = pusher.t[ok], pusher.values[ok, :2]
    if len(t) < 6:
        return []
    tv, v = _speed_velocity(t, xy)
    still = np.linalg.norm(v, axis=1) < speed
    cuts = []
    i = 0
    while i < len(still):
        if still[i]:
            j = i
            while j + 1 < len(still) and still[j + 1]:
                j += 1
            if tv[j] - tv[i] >= min_pause and i > 0 and j < len(still) - 1:
                cuts.append(0.5 * (tv[i] + tv[j]))
            i = j + 1
        else:
            i += 1
    return cuts


def _object_poses(t_out: np.ndarray, t: np.ndarray, v: np.ndarray, height: float) -> np.ndarray:
    """(n, 7) object poses at `t_out` from valid samples (t, v) (v: planar or 7-D)."""
    out = np.empty((len(t_out), 7))
    for j in range(2):
        out[:, j] = np.interp(t_out, t, v[:, j])
    if v.shape[1] == 3:
        yaw = np.interp(t_out, t, np.unwrap(v[:, 2]))
        out[:, 2] = height
        out[:, 3] = np.cos(yaw / 2)
        out[:, 4:6] = 0.0
        out[:, 6] = np.sin(yaw / 2)
        return out
    out[:, 2] = np.interp(t_out, t, v[:, 2])
    q = v[:, 3:7] / np.linalg.norm(v[:, 3:7], axis=1, keepdims=True)
    rots = Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy: (x, y, z, w)
    xyzw = Slerp(t, rots)(t_out).as_quat()
    out[:, 3] = xyzw[:, 3]
    out[:, 4:7] = xyzw[:, :3]
    out[out[:, 3] < 0, 3:] *= -1  # one hemisphere (q and -q are the same rotation)
    return out


def _pusher_poses(t_out: np.ndarray, t: np.ndarray, v: np.ndarray, height: float) -> np.ndarray:
    out = np.zeros((len(t_out), 7))
    for j in range(v.shape[1]):
        out[:, j] = np.interp(t_out, t, v[:, j])
    if v.shape[1] == 2:
        out[:, 2] = height
    out[:, 3] = 1.0
    return out


def _travel(v: np.ndarray) -> float:
    """Largest planar distance (m) of an object stream's samples from its first."""
    return float(np.max(np.linalg.norm(v[:, :2] - v[0, :2], axis=1)))


def _resting_height(shape: _shapes.Shape, table_z: float) -> float:
    """Height of the object frame's origin when the object rests upright on the table."""
    return table_z - float(np.min(shape.hull_points[:, 2]))


def from_streams(
    shape: _shapes.Shape | str,
    object_t: Any,
    object_values: Any,
    pusher_t: Any,
    pusher_values: Any,
    *,
    dt: float = 0.1,
    offset: float | str | None = "estimate",
    max_offset: float = 1.0,
    max_gap: float = 0.25,
    sentinel: float | None = None,
    smooth: int | None = None,
    length_unit: str = "m",
    angle_unit: str = "rad",
    time_unit: str = "s",
    height: float | None = None,
    table_z: float = 0.0,
    pusher_height: float | None = None,
    finger_radius: float = DEFAULT_FINGER_RADIUS,
    action: Any = None,
    split: str | None = None,
    pause_speed: float = 0.005,
    min_pause: float = 0.5,
    min_duration: float = 0.5,
    min_motion: float = 0.005,
    source: str | None = None,
) -> Dataset:
    """Trials sampled every `dt` from an object stream and a pusher stream (module docstring).

    Args:
        shape: the pushed object (a `Shape`, a preset name, or an .obj/.stl path).
        object_t, object_values: (N,) times and (N, 3) planar (x, y, yaw) or (N, 7) poses.
        pusher_t, pusher_values: (M,) times and (M, 2) (x, y) or (M, 3) fingertip positions.
        dt: sampling interval of the trials (s, > 0).
        offset: seconds added to the pusher's times to put them on the object's clock; a number,
            "estimate" (`estimate_offset`, within ±max_offset), or None for 0.
        max_gap: longer gaps (s) in either stream end a trial; shorter ones are interpolated.
        sentinel: a value that marks a dropout when a whole row equals it (e.g. 0.0); rows with
            NaN are always dropouts.
        smooth: running-median window in samples (odd, >= 3), or None.
        length_unit, angle_unit, time_unit: units of the input ("m", "cm", "mm"; "rad", "deg";
            "s", "ms", "us", "ns").
        height: z (m) of planar object poses (default: the object resting upright on the table).
        table_z: the table's height (m), for the default `height` and `pusher_height`.
        pusher_height: z (m) of planar pusher positions (default: table_z + finger_radius).
        finger_radius: the fingertip's radius (m).
        action: (N,) action id per object row; each run of one id becomes its own trial(s).
        split: None (action ids and gaps only) or "pauses": also cut at every pause of the
            pusher (slower than `pause_speed` m/s for at least `min_pause` s), in its middle.
        min_duration: shorter pieces (s) are dropped.
        min_motion: with split="pauses", pieces in which the object moves less than this (m)
            are dropped (the pusher moving between pushes).
        source: recorded in each trial's meta.

    Returns:
        A `Dataset` of the trials in time order; each trial's meta holds `source`, `t_start`
        (object clock, s), `offset` (s), `action` (or None) and `filled` (dropout samples
        interpolated).

    Raises:
        ValueError: naming the argument, for malformed arrays, unknown units, bad numbers, or a
            log that yields no trial.
    """
    shape = _shapes.as_shape(shape)
    if length_unit not in LENGTH_UNITS:
        raise ValueError(f"length_unit: expected one of {sorted(LENGTH_UNITS)}, got "
                         f"{length_unit!r}")
    if angle_unit not in ANGLE_UNITS:
        raise ValueError(f"angle_unit: expected one of {sorted(ANGLE_UNITS)}, got {angle_unit!r}")
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit: expected one of {sorted(TIME_UNITS)}, got {time_unit!r}")
    for name, value in (("dt", dt), ("max_gap", max_gap), ("max_offset", max_offset),
                        ("finger_radius", finger_radius)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: must be a positive number, got {value!r}")
    _check_sizes(dt, max_offset, max_gap, smooth)
    if split not in (None, "pauses"):
        raise ValueError(f"split: expected None or 'pauses', got {split!r}")
    if not (offset is None or offset == "estimate" or isinstance(offset, (int, float))):
        raise ValueError(f"offset: expected a number of seconds, 'estimate' or None, got "
                         f"{offset!r}")

    obj, kept = _check_stream("object_values", object_t, object_values, (3, 7))
    pus, _ = _check_stream("pusher_values", pusher_t, pusher_values, (2, 3))
    act = None
    if action is not None:
        act = np.asarray(action).reshape(-1)
        if len(act) != len(np.asarray(object_t).reshape(-1)):
            raise ValueError(f"action: expected one id per object row, got {len(act)}")
        act = act[kept]
    ts, ls = TIME_UNITS[time_unit], LENGTH_UNITS[length_unit]
    ok_o = _valid_rows(obj.values, sentinel)
    ok_p = _valid_rows(pus.values, sentinel)
    obj.t, pus.t = obj.t * ts, pus.t * ts
    obj.values = obj.values.copy()
    if obj.values.shape[1] == 3:
        obj.values[:, :2] *= ls
        obj.values[:, 2] *= ANGLE_UNITS[angle_unit]
    else:
        obj.values[:, :3] *= ls
    pus.values = pus.values * ls
    _check_magnitudes(obj, pus, ok_o, ok_p)
    obj = Stream(obj.t[ok_o], obj.values[ok_o])
    pus = Stream(pus.t[ok_p], pus.values[ok_p])
    if act is not None:
        act = act[ok_o]
    if len(obj.t) < 2 or len(pus.t) < 2:
        raise ValueError("object_values: fewer than 2 valid rows in a stream (all dropouts?)")
    if smooth is not None:
        angles = [2] if obj.values.shape[1] == 3 else []
        obj.values = _smooth(obj.values, smooth, angles)
        pus.values = _smooth(pus.values, smooth, [])
    if offset == "estimate":
        delta = estimate_offset(obj, pus, max_offset=max_offset)
    else:
        delta = float(offset or 0.0)
    pus.t = pus.t + delta

    all_o = np.ones(len(obj.t), dtype=bool)
    pieces = _intersect(_segments(obj.t, all_o, max_gap),
                        _segments(pus.t, np.ones(len(pus.t), dtype=bool), max_gap))
    cuts: list[float] = []
    if act is not None:
        change = np.flatnonzero(act[1:] != act[:-1])
        cuts += [0.5 * (obj.t[c] + obj.t[c + 1]) for c in change]
    if split == "pauses":
        cuts += _pause_cuts(pus, np.ones(len(pus.t), dtype=bool), pause_speed, min_pause)
    for c in sorted(cuts):
        pieces = [p for s, e in pieces for p in (((s, c), (c, e)) if s < c < e else ((s, e),))]

    if height is None:
        height = _resting_height(shape, table_z)
    if pusher_height is None:
        pusher_height = table_z + finger_radius
    raw_dt = float(np.median(np.diff(obj.t)))
    trials = []
    for s, e in pieces:
        # resample from the samples inside the piece only (never across a cut or a gap)
        in_o = (obj.t >= s) & (obj.t <= e)
        in_p = (pus.t >= s) & (pus.t <= e)
        if in_o.sum() < 2 or in_p.sum() < 2:
            continue
        to, tp = obj.t[in_o], pus.t[in_p]
        s, e = max(to[0], tp[0]), min(to[-1], tp[-1])
        if e - s < max(min_duration, dt):
            continue
        if split == "pauses" and _travel(obj.values[in_o]) < min_motion:
            continue
        t_out = s + dt * np.arange(int(np.floor((e - s) / dt + 1e-9)) + 1)
        a_id = None
        if act is not None:
            a_id = act[in_o][0].item()
            if isinstance(a_id, float) and a_id.is_integer():
                a_id = int(a_id)
        expected = round((e - s) / raw_dt) + 1 if raw_dt > 0 else 0
        meta = {"source": source, "t_start": float(s), "offset": float(delta),
                "action": a_id if a_id is None or isinstance(a_id, (int, float, str)) else str(a_id),
                "filled": max(0, expected - int(in_o.sum()))}
        trials.append(Trial(shape, _pusher_poses(t_out, tp, pus.values[in_p], pusher_height),
                            _object_poses(t_out, to, obj.values[in_o], height), dt, meta=meta,
                            finger_radius=finger_radius))
    if not trials:
        raise ValueError(f"{source or 'log'}: no trial of at least {max(min_duration, dt)} s "
                         "with both streams tracked")
    return Dataset(trials, shape=shape)


def read_csv(path: str | os.PathLike[str], columns: Mapping[str, str | int] | None = None, *,
             delimiter: str | None = None, names: Sequence[str] | None = None,
             skip_rows: int = 0) -> dict[str, np.ndarray]:
    """Read the columns of a CSV/TSV log named by a column map into arrays.

    Args:
        path: a text file with one header row (or none, given `names`); fields may be empty or
            "nan" (dropouts).
        columns: map from the keys of `DEFAULT_COLUMNS` / `OPTIONAL_COLUMNS` to the file's column
            names (or 0-based indices); keys left out use `DEFAULT_COLUMNS`. Give either
            `object_yaw` or all of `object_z`, `object_qw`..`object_qz`.
        delimiter: field separator (default: tab for .tsv, else sniffed from "," ";" tab).
        names: the names of the columns of a file without a header row, in order (every line
            is then data); `columns` maps keys to these names, and a name that is a key needs
            no entry. One name may be given for several keys through `columns` (a shared time
            column: ``{"pusher_time": "time", "object_time": "time"}``).
        skip_rows: data lines to discard first (after the header, if any), e.g. 1 for a log
            whose first row is a stale sample.

    Returns:
        key -> (N,) array (float64; `action` as read, as strings unless all numeric).

    The file is read row by row (`pushrs._files.open_regular`: a regular file only, at most
    `MAX_CSV_BYTES`), keeping only the mapped columns.

    Raises:
        ValueError: naming the file and column, for a missing column, a non-numeric field or an
            unknown key, a file that is not a regular file, not UTF-8 text or too large.
        FileNotFoundError: if `path` does not exist.
    """
    path = os.fspath(path)
    names = _check_names(names)
    if isinstance(skip_rows, bool) or not isinstance(skip_rows, int) or skip_rows < 0:
        raise ValueError(f"skip_rows: expected a count >= 0, got {skip_rows!r}")
    cmap = dict(DEFAULT_COLUMNS)
    for key, col in (columns or {}).items():
        if key not in DEFAULT_COLUMNS and key not in OPTIONAL_COLUMNS:
            raise ValueError(f"columns: unknown key {key!r}; expected some of "
                             f"{sorted(DEFAULT_COLUMNS) + list(OPTIONAL_COLUMNS)}")
        cmap[key] = col
    for n in names or ():  # a headerless file's names that are optional keys are read too
        if n in OPTIONAL_COLUMNS and n not in cmap:
            cmap[n] = n
    if "object_qw" in cmap and "object_yaw" not in (columns or {}):
        del cmap["object_yaw"]  # full poses replace the yaw column
    with _files.open_regular(path, "tracking log", MAX_CSV_BYTES) as raw:
        try:
            return _read_csv_rows(path, _files.text_lines(raw), cmap, delimiter, names,
                                  skip_rows)
        except UnicodeDecodeError as exc:
            raise ValueError(f"path: {path!r} is not UTF-8 text ({exc})") from None
        except csv.Error as exc:
            raise ValueError(f"path: {path!r} is not a CSV/TSV log ({exc})") from None


def _check_names(names: Sequence[str] | None) -> list[str] | None:
    """The column names of a headerless log, checked: strings, none empty, none twice."""
    if names is None:
        return None
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"names: expected a list of column names, got {names!r}")
    out = [n.strip() for n in names]
    dup = sorted({n for n in out if out.count(n) > 1})
    if not out or "" in out or dup:
        raise ValueError(f"names: expected distinct non-empty column names, got {out[:50]}"
                         + (f" ({dup[0]!r} twice)" if dup else ""))
    return out


def _read_csv_rows(path: str, f: Any, cmap: dict[str, str | int], delimiter: str | None,
                   names: list[str] | None = None, skip_rows: int = 0) -> dict[str, np.ndarray]:
    """The mapped columns of the open log `f`, read row by row (only those columns are kept:
    8 bytes per number)."""
    first = f.readline(_MAX_HEADER_CHARS + 1)
    if len(first) > _MAX_HEADER_CHARS:
        raise ValueError(f"path: {path!r}: the header row is longer than {_MAX_HEADER_CHARS} "
                         "characters")
    if names is not None:  # no header: the first line is data, read again below
        f = itertools.chain([first], f)
    if delimiter is None:
        if path.lower().endswith(".tsv"):
            delimiter = "\t"
        else:
            try:
                delimiter = csv.Sniffer().sniff(first.split("\n", 1)[0],
                                                delimiters=",;\t").delimiter
            except csv.Error:
                delimiter = ","
    if names is not None:
        header = names
    else:
        header_rows = list(csv.reader([first.rstrip("\r\n")], delimiter=delimiter))
        header = [h.strip() for h in header_rows[0]] if header_rows else []
    columns: dict[str, int] = {}
    for key, col in cmap.items():
        if isinstance(col, int):
            j = col
            if not 0 <= j < len(header):
                raise ValueError(f"columns: {key} -> column {j} is outside the {len(header)} "
                                 f"columns of {path!r}")
        elif col in header:
            j = header.index(col)
        else:
            raise ValueError(f"columns: {path!r} has no column {col!r} (for {key}); its "
                             f"{'--columns' if names is not None else 'header'} "
                             f"{'are' if names is not None else 'is'} {header[:50]}")
        columns[key] = j
    numbers = {key: array.array("d") for key in columns if key != "action"}
    actions: list[str] = []
    reader = csv.reader(f, delimiter=delimiter)
    count = 0
    skipped = 0
    lead = 0 if names is not None else 1  # the header's line
    for r in reader:
        if not r or all(not c.strip() for c in r):
            continue
        if len(r) != len(header):
            raise ValueError(f"path: {path!r} line {reader.line_num + lead} has {len(r)} "
                             f"fields, {'the names' if names is not None else 'the header'} "
                             f"{len(header)}")
        if skipped < skip_rows:
            skipped += 1
            continue
        count += 1
        for key, j in columns.items():
            c = r[j].strip()
            if key == "action":
                actions.append(c)
                continue
            if c == "" or c.lower() == "nan":
                numbers[key].append(np.nan)
                continue
            try:
                numbers[key].append(float(c))
            except ValueError:
                raise ValueError(f"path: {path!r} row {count}, column {cmap[key]!r}: not a "
                                 f"number ({c[:40]!r})") from None
    if count == 0:
        raise ValueError(f"path: {path!r} has no data rows")
    out: dict[str, np.ndarray] = {key: np.frombuffer(v, dtype=np.float64)
                                  for key, v in numbers.items()}
    if "action" in columns:
        try:
            out["action"] = np.array([float(c) for c in actions])
        except ValueError:
            out["action"] = np.array(actions)
    return {key: out[key] for key in cmap}


def read_hdf5(path: str | os.PathLike[str]) -> list[dict[str, np.ndarray]]:
    """Read pushes stored in the MIT pushing dataset's HDF5 layout (needs h5py).

    Each push is a group (or the file's root) with two datasets whose rows start with a
    timestamp: ``tip_pose`` (M, >= 3) rows ``[t, x, y, ...]`` (the pusher; metres) and
    ``object_pose`` (N, >= 4) rows ``[t, x, y, yaw, ...]`` (metres, radians). Other datasets
    (``ft_wrench``...) are ignored.

    Returns:
        One dict per push, in the file's order of groups: {"object_t", "object_values" (N, 3),
        "pusher_t", "pusher_values" (M, 2), "name"}.

    Only what the file itself stores is read (`pushrs._files`): external storage, external
    and soft links and virtual datasets are refused, and every dataset's declared size is
    checked against the bytes stored for it and `pushrs._files.MAX_HDF5_ARRAY_BYTES` before it
    is read (a gzip bomb is refused).

    Raises:
        ValueError: if h5py is missing (`pip install pushrs[hdf5]`), the file is not a regular
            file or not HDF5, is damaged, reads outside itself, declares arrays too large for
            what it stores, or a push's arrays are missing or have too few columns.
        FileNotFoundError: if `path` does not exist.
    """
    try:
        import h5py
    except ImportError:
        raise ValueError("path: reading HDF5 logs needs h5py; install it with "
                         "`pip install pushrs[hdf5]`") from None
    path = os.fspath(path)
    with _files.open_regular(path, "HDF5 log", MAX_HDF5_BYTES) as raw:
        size = os.fstat(raw.fileno()).st_size
        try:
            f = h5py.File(raw, "r")
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            raise ValueError(f"path: {path!r} is not an HDF5 file ({exc})") from exc
        try:
            with f:
                pushes = _read_hdf5_pushes(f, path, size)
        except ValueError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, IndexError) as exc:
            # h5py's errors for damaged structures and chunks
            raise ValueError(f"path: {path!r} is a damaged HDF5 file ({type(exc).__name__}: "
                             f"{exc})") from exc
    if not pushes:
        raise ValueError(f"path: {path!r} holds no tip_pose/object_pose arrays (MIT layout)")
    return pushes


def _read_hdf5_pushes(f: Any, path: str, size: int) -> list[dict[str, Any]]:
    import h5py

    pushes = []
    for g in _files.hdf5_groups(f, path):
        tip_ds = _files.hdf5_member(g, "tip_pose", path)
        obj_ds = _files.hdf5_member(g, "object_pose", path)
        if tip_ds is None and obj_ds is None:
            continue
        for key, ds in (("tip_pose", tip_ds), ("object_pose", obj_ds)):
            if ds is None:
                raise ValueError(f"path: {path!r} group {g.name!r} has no {key!r} dataset")
            if not isinstance(ds, h5py.Dataset):
                raise ValueError(  # noqa: TRY004 (a bad file, not a bad argument type)
                    f"path: {path!r} {g.name}/{key} is not a dataset")
            _files.check_hdf5_dataset(ds, path, size)
        tip = np.asarray(tip_ds[()], dtype=np.float64)
        objp = np.asarray(obj_ds[()], dtype=np.float64)
        if tip.ndim != 2 or tip.shape[1] < 3:
            raise ValueError(f"path: {path!r} {g.name}/tip_pose: expected rows [t, x, y, ...]"
                             f", got shape {tip.shape}")
        if objp.ndim != 2 or objp.shape[1] < 4:
            raise ValueError(f"path: {path!r} {g.name}/object_pose: expected rows "
                             f"[t, x, y, yaw, ...], got shape {objp.shape}")
        push = {"object_t": objp[:, 0], "object_values": objp[:, 1:4],
                "pusher_t": tip[:, 0], "pusher_values": tip[:, 1:3], "name": g.name}
        ft_ds = _files.hdf5_member(g, "ft_wrench", path)
        if isinstance(ft_ds, h5py.Dataset):
            _files.check_hdf5_dataset(ft_ds, path, size)
            ft = np.asarray(ft_ds[()], dtype=np.float64)
            if ft.ndim == 2 and ft.shape[1] >= 4:
                push["ft_t"], push["ft_values"] = ft[:, 0], ft[:, 1:4]
        pushes.append(push)
    return pushes


#: The MIT pushing dataset's streams, each rows of a timestamp (s) and three numbers:
#: ``tip_pose`` [t, x, y, yaw] (the probe, metres and radians), ``object_pose`` [t, x, y, yaw]
#: (Vicon), ``ft_wrench`` [t, fx, fy, torque z] (N, N m). The layout of the dataset's own
#: converter (peterkty/pnpush, catkin_ws/src/pnpush_planning/src/analyze/
#: parse_bagfile_to_rawjson.py): one push per file, a JSON object or an HDF5 file's root
#: datasets of these names.
MIT_STREAMS = ("tip_pose", "object_pose", "ft_wrench")


def read_json(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a push stored in the MIT pushing dataset's JSON layout (`MIT_STREAMS`).

    The file is one JSON object with lists of rows ``tip_pose`` [t, x, y, yaw] (the pusher;
    metres, radians) and ``object_pose`` [t, x, y, yaw], and optionally ``ft_wrench``
    [t, fx, fy, torque z]; other keys are ignored.

    Returns:
        One dict (a list of one, as `read_hdf5`): {"object_t", "object_values" (N, 3),
        "pusher_t", "pusher_values" (M, 2), "name"}, and "ft_t", "ft_values" (K, 3) when the
        file has a wrench stream.

    Raises:
        ValueError: one line naming the file, for a file that is not a regular file or not
            JSON, not an object, a missing stream, or a stream that is not rows of numbers
            with a timestamp and at least three values.
        FileNotFoundError: if `path` does not exist.
    """
    path = os.fspath(path)
    raw = _files.read_regular(path, "MIT push log", _files.MAX_JSON_BYTES)
    try:  # NaN is allowed by the parser here: the streams' check names it
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ValueError(f"path: {path!r} is not a JSON file ({type(exc).__name__}: "
                         f"{str(exc)[:80]})") from None
    if not isinstance(doc, dict):
        raise ValueError(  # noqa: TRY004 (a bad file, not a bad argument type)
            f"path: {path!r} is not an MIT push log (a JSON {type(doc).__name__}, not an "
            f"object with {', '.join(MIT_STREAMS)})")
    out: dict[str, Any] = {"name": os.path.basename(path)}
    for key, prefix in (("tip_pose", "pusher"), ("object_pose", "object"), ("ft_wrench", "ft")):
        if key not in doc:
            if key == "ft_wrench":
                continue
            raise ValueError(f"path: {path!r} is not an MIT push log (no {key!r}; it holds "
                             f"{sorted(doc)[:20]})")
        rows = doc[key]
        width = {len(r) if isinstance(r, list) else -1 for r in rows} if isinstance(
            rows, list) else {-1}
        if not rows or len(width) != 1 or min(width) < 4 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool)
                for r in rows for v in r):
            raise ValueError(f"path: {path!r} {key}: expected rows of numbers [t, x, y, yaw], "
                             "all of one length >= 4")
        a = np.asarray(rows, dtype=np.float64)
        out[f"{prefix}_t"] = a[:, 0]
        out[f"{prefix}_values"] = a[:, 1:4] if prefix != "pusher" else a[:, 1:3]
    return [out]


_HDF5_EXTS = (".h5", ".hdf5", ".hdf")
_CSV_EXTS = (".csv", ".tsv", ".txt")
_JSON_EXTS = (".json",)


def from_log(
    path: str | os.PathLike[str],
    shape: _shapes.Shape | str,
    *,
    columns: Mapping[str, str | int] | None = None,
    delimiter: str | None = None,
    names: Sequence[str] | None = None,
    skip_rows: int = 0,
    split: str | None = None,
    **options: Any,
) -> Dataset:
    """Import a tracking log as trials sampled every `dt` (see `from_streams` for `options`).

    CSV/TSV files (.csv, .tsv, .txt) are read with `read_csv` and the column map `columns` (a
    file without a header row with its column `names`, `skip_rows` data rows dropped first); an
    `action` column splits the log into trials by action id. HDF5 (.h5, .hdf5) and JSON (.json)
    files are read in the MIT pushing dataset's layout (`read_hdf5`, `read_json`), each push its
    own trial(s); the MIT data are in metres and radians and their two streams share one clock,
    so `offset` defaults to 0 there.

    Raises:
        ValueError: for an unknown extension, a malformed file (naming the file and what is
            wrong), or bad options.
        FileNotFoundError: if `path` does not exist.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    _check_sizes(options.get("dt", 0.1), options.get("max_offset", 1.0),
                 options.get("max_gap", 0.25), options.get("smooth"))  # before reading
    if ext in _HDF5_EXTS + _JSON_EXTS:
        if columns is not None or names is not None or skip_rows:
            raise ValueError("columns: only for CSV/TSV logs")
        options.setdefault("offset", 0.0)
        trials: list[Trial] = []
        shape = _shapes.as_shape(shape)
        for push in (read_hdf5(path) if ext in _HDF5_EXTS else read_json(path)):
            data = from_streams(shape, push["object_t"], push["object_values"], push["pusher_t"],
                                push["pusher_values"], split=split,
                                source=f"{path}:{push['name']}", **options)
            trials.extend(data)
        return Dataset(trials, shape=shape)
    if ext not in _CSV_EXTS:
        raise ValueError(f"path: expected a .csv, .tsv, .txt, .json, .h5 or .hdf5 log, got "
                         f"{path!r}")
    cols = read_csv(path, columns, delimiter=delimiter, names=names, skip_rows=skip_rows)
    if "object_qw" in cols:
        needed = ("object_x", "object_y", "object_z", "object_qw", "object_qx", "object_qy",
                  "object_qz")
        missing = [k for k in needed if k not in cols]
        if missing:
            raise ValueError(f"columns: full object poses need {missing} too")
        obj = np.stack([cols[k] for k in needed], axis=1)
    else:
        obj = np.stack([cols["object_x"], cols["object_y"], cols["object_yaw"]], axis=1)
    pkeys = ["pusher_x", "pusher_y"] + (["pusher_z"] if "pusher_z" in cols else [])
    pus = np.stack([cols[k] for k in pkeys], axis=1)
    # A file with one time column for both streams leaves NaN where a stream has no sample.
    return from_streams(shape, cols["object_time"], obj, _finite_times(cols["pusher_time"]),
                        pus, action=cols.get("action"), split=split, source=path, **options)


def _finite_times(t: np.ndarray) -> np.ndarray:
    if np.all(np.isfinite(t)):
        return t
    raise ValueError("pusher_time: empty or non-finite timestamps; every row needs both times")
