"""Goals of a plan: a planar pose on the table, a full pose or a resting face, a region.

Every goal has `cost(poses)` (what the planner minimises over predicted final poses: weighted
distances, each weight one over its tolerance by default, so 1 is "just within tolerance"),
`reached(pose)`, `error(pose)` (the distances, for reports) and `check(shape)`, which raises
ValueError for a goal the arm cannot push an object to, before anything is simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pushrs.geometry import quat_angle, quat_to_mat
from pushrs.plan.push import REACH, yaw_of
from pushrs.shapes import Shape

__all__ = ["GOAL_REACH", "TABLE_HALF_SIZE", "FaceGoal", "PlanarGoal", "PoseGoal", "RegionGoal",
           "as_goal", "goal_from_dict"]

#: Half size (m) of the table plane of the push world (`world_xml`: a 3 m x 3 m plane).
TABLE_HALF_SIZE = 1.5
#: (min, max) distance (m) of a goal's centre from the arm's base axis: the finger, whose reach
#: is `REACH`, must touch the object's far side to push it in, its near side to push it out.
GOAL_REACH = (REACH[0] + 0.07, REACH[1] + 0.01)


def _finite(name: str, v: Any, n: int) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {v!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {v!r}")
    return arr


def _positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: must be a positive number, got {v!r}")
    return float(v)


def _check_xy(xy: np.ndarray, what: str) -> None:
    if np.any(np.abs(xy) > TABLE_HALF_SIZE):
        raise ValueError(f"goal: {what} {np.round(xy, 3).tolist()} is off the table "
                         f"(|x|, |y| <= {TABLE_HALF_SIZE} m)")
    r = float(np.hypot(*xy))
    lo, hi = GOAL_REACH
    if not lo <= r <= hi:
        raise ValueError(f"goal: {what} {np.round(xy, 3).tolist()} is {r:.3f} m from the arm's "
                         f"base, out of its reach ({lo:.2f} to {hi:.2f} m)")


def _poses(poses: np.ndarray) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    return p[None] if p.ndim == 1 else p


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class PlanarGoal:
    """The object's centre at (x, y) on the table with heading `yaw` (`pushrs.plan.yaw_of`).

    Attributes:
        x, y: metres, world frame.
        yaw: radians.
        tolerance: metres of the centre's distance counted as reached.
        yaw_tolerance: radians of heading error counted as reached.
        weights: (translation per metre, heading per radian) of the cost; default one over the
            tolerances.
    """

    x: float
    y: float
    yaw: float
    tolerance: float = 0.02
    yaw_tolerance: float = math.radians(15.0)
    weights: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        v = _finite("goal", [self.x, self.y, self.yaw], 3)
        for name, value in zip(("x", "y", "yaw"), v):
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "tolerance", _positive("tolerance", self.tolerance))
        object.__setattr__(self, "yaw_tolerance", _positive("yaw_tolerance", self.yaw_tolerance))
        w = (1 / self.tolerance, 1 / self.yaw_tolerance) if self.weights is None else self.weights
        w = _finite("weights", w, 2)
        if np.any(w < 0):
            raise ValueError(f"weights: must be non-negative, got {self.weights!r}")
        object.__setattr__(self, "weights", (float(w[0]), float(w[1])))

    def check(self, shape: Shape) -> None:
        """Raise ValueError if the goal is off the table or out of the arm's reach."""
        _check_xy(np.array([self.x, self.y]), "position")

    def errors(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(translation m (K,), heading rad (K,)) of poses (K, 7) or (7,)."""
        p = _poses(poses)
        dt = np.hypot(p[:, 0] - self.x, p[:, 1] - self.y)
        return dt, np.abs(_wrap(yaw_of(p) - self.yaw))

    def cost(self, poses: np.ndarray) -> np.ndarray:
        dt, dr = self.errors(poses)
        return self.weights[0] * dt + self.weights[1] * dr

    def reached(self, pose: np.ndarray) -> bool:
        dt, dr = self.errors(pose)
        return bool(dt[0] <= self.tolerance and dr[0] <= self.yaw_tolerance)

    def error(self, pose: np.ndarray) -> dict[str, float]:
        dt, dr = self.errors(pose)
        return {"translation": float(dt[0]), "rotation": float(dr[0])}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "planar", "x": self.x, "y": self.y, "yaw": self.yaw,
                "tolerance": self.tolerance, "yaw_tolerance": self.yaw_tolerance,
                "weights": list(self.weights)}


@dataclass(frozen=True)
class PoseGoal:
    """A full pose: the object's centre at `pose[:3]` (its height only through the rotation) and
    its orientation `pose[3:]` (full 3-D rotation angle).

    Attributes:
        pose: (7,) [x, y, z, qw, qx, qy, qz].
        tolerance: metres of the centre's horizontal distance counted as reached.
        rotation_tolerance: radians of rotation angle counted as reached.
        weights: (translation per metre, rotation per radian); default one over the tolerances.
    """

    pose: tuple[float, ...]
    tolerance: float = 0.02
    rotation_tolerance: float = math.radians(15.0)
    weights: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        p = _finite("pose", self.pose, 7)
        n = float(np.linalg.norm(p[3:]))
        if abs(n - 1.0) > 1e-3:
            raise ValueError(f"pose: expected a unit quaternion, got norm {n:.6g}")
        p[3:] /= n
        object.__setattr__(self, "pose", tuple(float(x) for x in p))
        object.__setattr__(self, "tolerance", _positive("tolerance", self.tolerance))
        object.__setattr__(self, "rotation_tolerance",
                           _positive("rotation_tolerance", self.rotation_tolerance))
        w = (1 / self.tolerance, 1 / self.rotation_tolerance) if self.weights is None \
            else self.weights
        w = _finite("weights", w, 2)
        if np.any(w < 0):
            raise ValueError(f"weights: must be non-negative, got {self.weights!r}")
        object.__setattr__(self, "weights", (float(w[0]), float(w[1])))

    def check(self, shape: Shape) -> None:
        _check_xy(np.array(self.pose[:2]), "position")

    def errors(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _poses(poses)
        g = np.asarray(self.pose)
        return np.hypot(p[:, 0] - g[0], p[:, 1] - g[1]), quat_angle(p[:, 3:], g[3:])

    def cost(self, poses: np.ndarray) -> np.ndarray:
        dt, dr = self.errors(poses)
        return self.weights[0] * dt + self.weights[1] * dr

    def reached(self, pose: np.ndarray) -> bool:
        dt, dr = self.errors(pose)
        return bool(dt[0] <= self.tolerance and dr[0] <= self.rotation_tolerance)

    def error(self, pose: np.ndarray) -> dict[str, float]:
        dt, dr = self.errors(pose)
        return {"translation": float(dt[0]), "rotation": float(dr[0])}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "pose", "pose": list(self.pose), "tolerance": self.tolerance,
                "rotation_tolerance": self.rotation_tolerance, "weights": list(self.weights)}


@dataclass(frozen=True)
class FaceGoal:
    """The object resting on a given face: its object-frame direction `down` points straight
    down, anywhere on the table (or, with `xy`, also near a place).

    Attributes:
        down: (3,) direction in the object's frame (normalised), e.g. the outward normal of the
            face it should rest on.
        tolerance: radians between `down` and world -z counted as reached.
        xy: optional (2,) place (m) the centre should also be near, within `xy_tolerance`.
        xy_tolerance: metres.
    """

    down: tuple[float, float, float]
    tolerance: float = math.radians(20.0)
    xy: tuple[float, float] | None = None
    xy_tolerance: float = 0.05

    def __post_init__(self) -> None:
        d = _finite("down", self.down, 3)
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            raise ValueError(f"down: expected a non-zero direction, got {self.down!r}")
        object.__setattr__(self, "down", tuple(float(x) for x in d / n))
        object.__setattr__(self, "tolerance", _positive("tolerance", self.tolerance))
        object.__setattr__(self, "xy_tolerance", _positive("xy_tolerance", self.xy_tolerance))
        if self.xy is not None:
            object.__setattr__(self, "xy", tuple(float(x) for x in _finite("xy", self.xy, 2)))

    def check(self, shape: Shape) -> None:
        if self.xy is not None:
            _check_xy(np.array(self.xy), "position")

    def errors(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _poses(poses)
        world_down = quat_to_mat(p[:, 3:]) @ np.asarray(self.down)
        ang = np.arccos(np.clip(-world_down[:, 2], -1.0, 1.0))
        dt = np.zeros(len(p)) if self.xy is None else np.hypot(p[:, 0] - self.xy[0],
                                                                p[:, 1] - self.xy[1])
        return dt, ang

    def cost(self, poses: np.ndarray) -> np.ndarray:
        dt, dr = self.errors(poses)
        return dr / self.tolerance + dt / self.xy_tolerance

    def reached(self, pose: np.ndarray) -> bool:
        dt, dr = self.errors(pose)
        return bool(dr[0] <= self.tolerance and (self.xy is None or dt[0] <= self.xy_tolerance))

    def error(self, pose: np.ndarray) -> dict[str, float]:
        dt, dr = self.errors(pose)
        return {"translation": float(dt[0]), "rotation": float(dr[0])}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "face", "down": list(self.down), "tolerance": self.tolerance,
                "xy": None if self.xy is None else list(self.xy),
                "xy_tolerance": self.xy_tolerance}


@dataclass(frozen=True)
class RegionGoal:
    """The object's centre anywhere in an axis-aligned rectangle of the table.

    Attributes:
        lo, hi: (2,) corners (m), lo < hi in x and y.
    """

    lo: tuple[float, float]
    hi: tuple[float, float]

    def __post_init__(self) -> None:
        lo, hi = _finite("lo", self.lo, 2), _finite("hi", self.hi, 2)
        if not np.all(lo < hi):
            raise ValueError(f"hi: expected hi > lo in x and y, got lo {self.lo!r}, hi {self.hi!r}")
        object.__setattr__(self, "lo", (float(lo[0]), float(lo[1])))
        object.__setattr__(self, "hi", (float(hi[0]), float(hi[1])))

    def check(self, shape: Shape) -> None:
        """Raise ValueError unless the region's nearest point to the arm's usual workspace is
        reachable: off the table, or wholly out of reach."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        if np.any(lo < -TABLE_HALF_SIZE) or np.any(hi > TABLE_HALF_SIZE):
            raise ValueError(f"goal: region {self.lo!r}-{self.hi!r} reaches off the table "
                             f"(|x|, |y| <= {TABLE_HALF_SIZE} m)")
        # Reachable if some point of the rectangle lies in the goal annulus: check a grid.
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 21), np.linspace(lo[1], hi[1], 21))
        r = np.hypot(gx, gy)
        if not np.any((r >= GOAL_REACH[0]) & (r <= GOAL_REACH[1])):
            raise ValueError(f"goal: region {self.lo!r}-{self.hi!r} is out of the arm's reach "
                             f"({GOAL_REACH[0]:.2f} to {GOAL_REACH[1]:.2f} m from its base)")

    def errors(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _poses(poses)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        out = np.maximum(lo - p[:, :2], 0.0) + np.maximum(p[:, :2] - hi, 0.0)
        return np.linalg.norm(out, axis=1), np.zeros(len(p))

    def cost(self, poses: np.ndarray) -> np.ndarray:
        p = _poses(poses)
        centre = 0.5 * (np.asarray(self.lo) + np.asarray(self.hi))
        # Outside: the distance to the region (per cm); inside, a small pull to the centre breaks
        # ties so candidates do not end on the edge.
        dt, _ = self.errors(p)
        return 100.0 * dt + np.linalg.norm(p[:, :2] - centre, axis=1)

    def reached(self, pose: np.ndarray) -> bool:
        return bool(self.errors(pose)[0][0] == 0.0)

    def error(self, pose: np.ndarray) -> dict[str, float]:
        return {"translation": float(self.errors(pose)[0][0]), "rotation": 0.0}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "region", "lo": list(self.lo), "hi": list(self.hi)}


Goal = PlanarGoal | PoseGoal | FaceGoal | RegionGoal
_KINDS = {"planar": PlanarGoal, "pose": PoseGoal, "face": FaceGoal, "region": RegionGoal}


def goal_from_dict(d: dict[str, Any]) -> Goal:
    """Rebuild a goal from its `to_dict()`.

    Raises:
        ValueError: for an unknown kind or bad fields.
    """
    d = dict(d)
    kind = d.pop("kind", None)
    if kind not in _KINDS:
        raise ValueError(f"goal: unknown kind {kind!r}; expected one of {sorted(_KINDS)}")
    for k in ("weights", "pose", "down", "xy", "lo", "hi"):
        if isinstance(d.get(k), list):
            d[k] = tuple(d[k])
    try:
        return _KINDS[kind](**d)
    except TypeError as exc:
        raise ValueError(f"goal: {exc}") from None


def as_goal(goal: Any) -> Goal:
    """A goal from a goal object, a dict (`goal_from_dict`), 3 numbers (x, y, yaw in radians:
    a `PlanarGoal`) or 7 numbers (a `PoseGoal`).

    Raises:
        ValueError: for anything else, naming `goal`.
    """
    if isinstance(goal, (PlanarGoal, PoseGoal, FaceGoal, RegionGoal)):
        return goal
    if isinstance(goal, dict):
        return goal_from_dict(goal)
    try:
        arr = np.asarray(goal, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"goal: expected a goal object, (x, y, yaw) or a (7,) pose, got "
                         f"{goal!r}") from None
    if arr.shape == (3,):
        return PlanarGoal(*arr)
    if arr.shape == (7,):
        return PoseGoal(tuple(arr))
    raise ValueError(f"goal: expected a goal object, (x, y, yaw) or a (7,) pose, got shape "
                     f"{arr.shape}")
