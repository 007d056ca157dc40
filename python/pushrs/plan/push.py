"""A push the way a user thinks of one: where the finger meets the object, which way, how far, how fast.

A `Push` is relative to the object: `angle` picks the point of the object's outline, at the
finger's `height`, met by the ray from the object's centre at `angle` from the object's heading
(its yaw, `yaw_of`); `direction` turns the push away from the inward normal there. The finger
starts `APPROACH` metres back from that contact point along the push direction, passes the contact
point and goes `length` further, with a minimum-jerk profile (as the learning trials,
`pushrs.sim.TrialConfig`) at mean speed `speed`, then rests for `SETTLE_TIME` seconds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pushrs.geometry import proximity_query, quat_to_mat, transform_points
from pushrs.shapes import Shape, as_shape
from pushrs.sim.trials import FingerPath
from pushrs.sim.world import FINGER_PITCH_DEG

__all__ = [
    "APPROACH",
    "BOUNDS",
    "BOUNDS_HI",
    "BOUNDS_LO",
    "FINGER_RADIUS",
    "HEIGHT_MARGIN",
    "REACH",
    "SETTLE_TIME",
    "Push",
    "contact_point",
    "finger_orientation",
    "random_push",
    "reachable",
    "yaw_of",
    "yaw_quat",
]

#: Radius (m) of the push world's fingertip sphere (`PhysicsParams.finger_radius`).
FINGER_RADIUS = 0.015
#: Gap (m) between the finger sphere and the contact point where the finger starts: short, so a
#: rollout spends few steps before contact, long enough for the finger to be clear of the object.
APPROACH = 0.03
#: Seconds the finger rests at the end of the push, so the object comes to rest before the next.
SETTLE_TIME = 0.5
#: The finger's centre stays this far (m) above the table and below the object's top.
HEIGHT_MARGIN = 0.005
#: Ranges of the push parameters searched by the planner: angle (rad), direction (rad from the
#: inward normal), length (m past the contact point), speed (m/s, mean over the path: the learning
#: trials' 23-27 cm in 2-5 s are 5-13 cm/s) and height (fraction of the range of finger heights).
BOUNDS = {
    "angle": (-math.pi, math.pi),
    "direction": (-math.radians(60.0), math.radians(60.0)),
    "length": (0.01, 0.15),
    "speed": (0.05, 0.12),
    "height": (0.0, 1.0),
}
#: `BOUNDS` as (5,) arrays of the lower and upper ends, in the order of `Push.to_vector`.
BOUNDS_LO = np.array([b[0] for b in BOUNDS.values()])
BOUNDS_HI = np.array([b[1] for b in BOUNDS.values()])
#: (min, max) horizontal distance (m) of a fingertip target from the arm's base axis that the arm
#: reaches at pushing heights (docs/world.md: x ~ 0.10-0.50 m at table height).
REACH = (0.11, 0.49)
#: Steps (m) of the search for the outline from outside the object inwards, then bisected.
_OUTLINE_STEP = 0.005
_OUTLINE_BISECT = 6


def yaw_of(pose: np.ndarray) -> np.ndarray:
    """Heading on the table of object poses: (..., 7) -> (...) radians.

    The angle of the object's x axis projected on the table; where x points (nearly) straight up
    or down, of its y axis minus 90 degrees.
    """
    pose = np.asarray(pose, dtype=np.float64)
    r = quat_to_mat(pose[..., 3:])
    x_flat = np.hypot(r[..., 0, 0], r[..., 1, 0]) > 0.1
    yaw_x = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    yaw_y = np.arctan2(r[..., 1, 1], r[..., 0, 1]) - math.pi / 2
    return np.where(x_flat, yaw_x, (yaw_y + math.pi) % (2 * math.pi) - math.pi)


def yaw_quat(yaw: float) -> np.ndarray:
    """(4,) the quaternion [w, x, y, z] of a turn by `yaw` radians about the table's normal."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def finger_orientation(points: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of the fingertip frame the arm's IK gives at fingertip points (N, 3).

    z along the finger, `FINGER_PITCH_DEG` below horizontal along the point's azimuth from the
    base; x in the vertical plane through the finger, pointing down and back; y = z x x
    (`pushrs.sim.World.finger_axis_for`; within ~0.5 degrees of the IK's frame).
    """
    from pushrs.geometry import mat_to_quat

    points = np.asarray(points, dtype=np.float64)
    az = np.arctan2(points[:, 1], points[:, 0])
    ph = math.radians(FINGER_PITCH_DEG)
    z = np.stack([math.cos(ph) * np.cos(az), math.cos(ph) * np.sin(az),
                  np.full(len(az), -math.sin(ph))], axis=1)
    x = np.stack([-math.sin(ph) * np.cos(az), -math.sin(ph) * np.sin(az),
                  np.full(len(az), -math.cos(ph))], axis=1)
    y = np.cross(z, x)
    return mat_to_quat(np.stack([x, y, z], axis=2))


def height_range(shape: Shape, object_pose: np.ndarray,
                 finger_radius: float = FINGER_RADIUS) -> tuple[float, float]:
    """(lo, hi) heights (m) of the finger's centre that touch the object at `object_pose`."""
    top = float(transform_points(object_pose, shape.hull_points)[:, 2].max())
    lo = finger_radius + HEIGHT_MARGIN
    return lo, max(lo, top - HEIGHT_MARGIN)


def contact_point(shape: Shape, object_pose: np.ndarray, angle: float, height: float,
                  finger_radius: float = FINGER_RADIUS) -> tuple[np.ndarray, np.ndarray] | None:
    """Where the finger sphere, centred at `height`, first touches the object coming in along the
    ray from the object's centre at `angle` (radians from the object's heading).

    Returns:
        (centre (3,), normal (2,)): the sphere's centre touching the outline and the unit
        horizontal outward normal there; None when the ray at that height misses the object.
    """
    pose = np.asarray(object_pose, dtype=np.float64)
    az = float(yaw_of(pose)) + angle
    u = np.array([math.cos(az), math.sin(az)])
    reach = float(np.linalg.norm(shape.extent)) / 2 + finger_radius + _OUTLINE_STEP
    s = np.arange(reach, -_OUTLINE_STEP / 2, -_OUTLINE_STEP)
    prox = proximity_query(shape, finger_radius)
    ident = np.tile([1.0, 0.0, 0.0, 0.0], (len(s), 1))

    def centres(d: np.ndarray) -> np.ndarray:
        return np.c_[pose[:2] + d[:, None] * u, np.full(len(d), height)]

    gap = prox.query(np.c_[centres(s), ident], np.tile(pose, (len(s), 1))).distance
    hit = np.flatnonzero(gap <= 0.0)
    if len(hit) == 0 or hit[0] == 0:
        return None
    out, inside = s[hit[0] - 1], s[hit[0]]
    for _ in range(_OUTLINE_BISECT):
        mid = 0.5 * (out + inside)
        g = prox.query(np.r_[centres(np.array([mid]))[0], 1.0, 0, 0, 0], pose).distance[0]
        out, inside = (mid, inside) if g > 0 else (out, mid)
    c = centres(np.array([out]))[0]
    p = prox.query(np.r_[c, 1.0, 0, 0, 0], pose)
    n = p.normal[0, :2]
    norm = float(np.linalg.norm(n))
    n = n / norm if norm > 1e-9 else u
    return c, n


@dataclass(frozen=True)
class Push:
    """One straight push, relative to the object (see the module's docstring).

    Attributes:
        angle: radians from the object's heading (`yaw_of`) of the ray from its centre that picks
            the contact point on its outline (0: the object's +x side, pi/2: its +y side).
        direction: radians between the push and the inward normal at the contact point,
            counter-clockwise seen from above (0: straight into the object).
        length: metres the finger travels past the contact point (> 0).
        speed: mean speed of the finger along its path in m/s (> 0).
        height: the finger centre's height above the table as a fraction of the heights that touch
            the object, in [0, 1] (0: lowest, the sphere just above the table; 1: the object's top).
    """

    angle: float
    direction: float = 0.0
    length: float = 0.08
    speed: float = 0.08
    height: float = 0.3

    def __post_init__(self) -> None:
        for name in ("angle", "direction", "length", "speed", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not abs(self.direction) < math.pi / 2:
            raise ValueError(f"direction: expected |direction| < pi/2 (into the object), got "
                             f"{self.direction!r}")
        for name in ("length", "speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if not 0.0 <= self.height <= 1.0:
            raise ValueError(f"height: expected a fraction in [0, 1], got {self.height!r}")

    @classmethod
    def from_vector(cls, v: np.ndarray) -> Push:
        """The push of a parameter vector [angle, direction, length, speed, height] (clipped to
        `BOUNDS`, the angle wrapped to [-pi, pi))."""
        v = np.asarray(v, dtype=np.float64)
        angle = (v[0] + math.pi) % (2 * math.pi) - math.pi
        c = np.clip(v, BOUNDS_LO, BOUNDS_HI)
        return cls(angle, c[1], c[2], c[3], c[4])

    def to_vector(self) -> np.ndarray:
        """(5,) [angle, direction, length, speed, height]."""
        return np.array([self.angle, self.direction, self.length, self.speed, self.height])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict; `Push(**d)` rebuilds it."""
        return asdict(self)

    def finger_line(self, shape: Shape | str, object_pose: np.ndarray,
                    finger_radius: float = FINGER_RADIUS) -> FingerPath | None:
        """The straight `pushrs.sim.FingerPath` of this push on the object at `object_pose`, or
        None when the finger at this height misses the object along this ray."""
        shape = as_shape(shape)
        pose = np.asarray(object_pose, dtype=np.float64)
        lo, hi = height_range(shape, pose, finger_radius)
        z = lo + self.height * (hi - lo)
        hit = contact_point(shape, pose, self.angle, z, finger_radius)
        if hit is None:
            return None
        c, n = hit
        a = math.atan2(-n[1], -n[0]) + self.direction
        d = np.array([math.cos(a), math.sin(a), 0.0])
        start = c - APPROACH * d
        end = c + self.length * d
        duration = (APPROACH + self.length) / self.speed
        return FingerPath(tuple(start), tuple(end), t_start=0.0, duration=duration)

    def n_steps(self, dt: float) -> int:
        """Samples T of `to_finger_path` at interval `dt` (t = 0 and the settling rest included)."""
        duration = (APPROACH + self.length) / self.speed + SETTLE_TIME
        return math.ceil(duration / dt - 1e-9) + 1

    def to_finger_path(self, shape: Shape | str, object_pose: np.ndarray, dt: float = 0.1,
                       finger_radius: float = FINGER_RADIUS) -> np.ndarray:
        """(T, 7) finger poses [x, y, z, qw, qx, qy, qz] every `dt` seconds: the approach from
        `APPROACH` back from the contact point, the push, and `SETTLE_TIME` at rest; T =
        `n_steps(dt)`. The orientation is the arm's (`finger_orientation`).

        Raises:
            ValueError: if `dt` is not positive, `object_pose` is malformed, or the finger at
                this height misses the object along this push's ray.
        """
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be positive, got {dt!r}")
        pose = np.asarray(object_pose, dtype=np.float64)
        if pose.shape != (7,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"object_pose: expected 7 finite numbers, got shape {pose.shape}")
        line = self.finger_line(shape, pose, finger_radius)
        if line is None:
            raise ValueError(f"push: the finger misses the object at angle {self.angle:.3f} rad "
                             f"and height fraction {self.height:.2f}")
        t = np.arange(self.n_steps(dt)) * dt
        pts = line.position(t)
        return np.c_[pts, finger_orientation(pts)]


def random_push(shape: Shape | str, object_pose: np.ndarray, rng: np.random.Generator, *,
                finger_radius: float = FINGER_RADIUS,
                max_draws: int = 200) -> tuple[Push, FingerPath] | None:
    """A push drawn uniformly within `BOUNDS` among those that touch the object at `object_pose`
    with both ends of the finger's line in the arm's reach, and its line (`Push.finger_line`);
    None when `max_draws` draws find none. What random pushes (`pushrs.plan.RandomPlanner`) and
    the planner-style learning trials (`pushrs.plan.planner_trial`) execute."""
    shape = as_shape(shape)
    for _ in range(max_draws):
        push = Push.from_vector(rng.uniform(BOUNDS_LO, BOUNDS_HI))
        line = push.finger_line(shape, object_pose, finger_radius)
        if line is not None and reachable(line):
            return push, line
    return None


def reachable(line: FingerPath) -> bool:
    """Whether both ends of a straight fingertip line lie in the arm's reach (`REACH`); the
    reach region is an annulus, so a line between two inside points may still cut the inner
    circle, which is checked too."""
    a, b = np.asarray(line.start)[:2], np.asarray(line.end)[:2]
    lo, hi = REACH
    if not (lo <= np.linalg.norm(a) <= hi and lo <= np.linalg.norm(b) <= hi):
        return False
    ab = b - a
    s = np.clip(-(a @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
    return bool(np.linalg.norm(a + s * ab) >= lo)
