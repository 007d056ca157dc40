"""Closest points, contact normals and local contact frames between the finger and an object.

The finger is a sphere of radius `finger_radius` centred at the finger pose's origin; the object is
a `pushrs.shapes.Shape` at a pose. `ProximityQuery` builds a small MuJoCo model holding the finger
sphere and the shape's geoms on mocap bodies and calls `mujoco.mj_geomDistance` for every
finger/object geom pair, keeping the nearest. `local_frames` turns the result into the frames A^p
(at the finger's closest point) and B^p (at the object's closest point) of docs/frames.md.

Poses are `(T, 7)` float64 `[x, y, z, qw, qx, qy, qz]` (MuJoCo order).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

if TYPE_CHECKING:
    from pushrs.shapes import Shape

__all__ = ["DISTMAX", "Proximity", "ProximityQuery", "local_frames"]

#: Distances are exact up to this many metres (mj_geomDistance's `distmax`); farther pairs report
#: DISTMAX. 1 m is larger than any finger/object separation in the push world.
DISTMAX = 1.0

#: When |up x n| is below this, world up is (nearly) parallel to the normal and cannot fix the frame's
#: x axis; the finger's motion direction (then world x) is used instead.
DEGENERATE_SIN = 1e-3

_UP = np.array([0.0, 0.0, 1.0])
_WORLD_X = np.array([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------- quaternion helpers
# Small vectorised NumPy helpers for [w, x, y, z] quaternions, used by the push-world modules
# (which must not depend on the Rust core). Tested against mujoco.mju_* in tests/test_geometry.py.


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions: (..., 4) [w, x, y, z] -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions [w, x, y, z] with w >= 0 of rotation matrices: (..., 3, 3) -> (..., 4)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, r in enumerate(flat):
        mujoco.mju_mat2Quat(out[i], r.reshape(9))
    out[out[:, 0] < 0] *= -1.0
    return out.reshape(m.shape[:-2] + (4,))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of [w, x, y, z] quaternions, broadcasting: (..., 4)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion): (..., 4)."""
    q = np.array(q, dtype=np.float64)
    q[..., 1:] *= -1.0
    return q


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in [0, pi], between unit quaternions a and b: (..., 4) -> (...)."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points from a frame into the world: pose (7,), points (M, 3) -> (M, 3)."""
    pose = np.asarray(pose, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ quat_to_mat(pose[3:]).T + pose[:3]


# ---------------------------------------------------------------------------- proximity


@dataclass(frozen=True)
class Proximity:
    """Closest points between the finger sphere and the object over T steps (world coordinates).

    Attributes:
        distance: (T,) signed surface distance in metres; negative when they interpenetrate.
        finger_point: (T, 3) the finger's closest point (on the sphere's surface).
        object_point: (T, 3) the object's closest point (on its surface).
        normal: (T, 3) unit contact normal pointing from the object towards the finger.
    """

    distance: np.ndarray
    finger_point: np.ndarray
    object_point: np.ndarray
    normal: np.ndarray

    def __len__(self) -> int:
        return int(self.distance.shape[0])


def _check_poses(name: str, pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.ndim == 1:
        pose = pose[None, :]
    if pose.ndim != 2 or pose.shape[1] != 7:
        raise ValueError(f"{name}: expected shape (T, 7), got {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return pose


class ProximityQuery:
    """Finger-sphere/object closest-point queries through `mujoco.mj_geomDistance`.

    One MjModel/MjData is built per query object and reused for every step, so a 101-step trial
    takes a few milliseconds.

    Args:
        shape: the object (a `pushrs.shapes.Shape`).
        finger_radius: radius of the finger's sphere tip in metres (> 0).

    Raises:
        ValueError: if `finger_radius` is not positive.
    """

    def __init__(self, shape: Shape, finger_radius: float) -> None:
        if not (np.isfinite(finger_radius) and finger_radius > 0):
            raise ValueError(f"finger_radius: must be positive, got {finger_radius}")
        self.shape = shape
        self.finger_radius = float(finger_radius)
        xml = f"""
<mujoco model="pushrs-proximity">
  <asset>{shape.mjcf_assets("obj")}</asset>
  <worldbody>
    <body name="finger" mocap="true">
      <geom name="finger" type="sphere" size="{self.finger_radius!r}" contype="0" conaffinity="0"/>
    </body>
    <body name="object" mocap="true">
      {shape.mjcf_geoms("obj", contype=0, conaffinity=0)}
    </body>
  </worldbody>
</mujoco>"""
        self._model = mujoco.MjModel.from_xml_string(xml)
        self._data = mujoco.MjData(self._model)
        self._finger_geom = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_GEOM, "finger")
        obj_body = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._object_geoms = [
            g for g in range(self._model.ngeom) if self._model.geom_bodyid[g] == obj_body
        ]
        self._fromto = np.zeros(6)

    def query(self, finger_pose: np.ndarray, object_pose: np.ndarray) -> Proximity:
        """Closest points for each step.

        Args:
            finger_pose: (T, 7) or (7,) finger poses (the sphere's centre is the pose's origin).
            object_pose: (T, 7) or (7,) object poses, same T.

        Returns:
            A `Proximity` with T rows.

        Raises:
            ValueError: on mismatched shapes or non-finite values.
        """
        fp = _check_poses("finger_pose", finger_pose)
        op = _check_poses("object_pose", object_pose)
        if fp.shape[0] != op.shape[0]:
            raise ValueError(
                f"object_pose: expected {fp.shape[0]} rows like finger_pose, got {op.shape[0]}"
            )
        n = fp.shape[0]
        m, d = self._model, self._data
        dist = np.empty(n)
        fpt = np.empty((n, 3))
        opt = np.empty((n, 3))
        fromto = self._fromto
        for t in range(n):
            d.mocap_pos[0] = fp[t, :3]
            d.mocap_quat[0] = fp[t, 3:]
            d.mocap_pos[1] = op[t, :3]
            d.mocap_quat[1] = op[t, 3:]
            mujoco.mj_kinematics(m, d)
            best = np.inf
            for g in self._object_geoms:
                dg = mujoco.mj_geomDistance(m, d, self._finger_geom, g, DISTMAX, fromto)
                if dg < best:
                    best = dg
                    fpt[t] = fromto[:3]
                    opt[t] = fromto[3:]
            dist[t] = best
        # The normal: from the object's closest point to the sphere's centre. Valid whether the two
        # are apart or interpenetrate (as long as the centre stays outside the object, i.e. the depth
        # is below the radius); the finger point is then re-derived on the sphere along -normal.
        centre = fp[:, :3]
        v = centre - opt
        norm = np.linalg.norm(v, axis=1)
        normal = np.zeros((n, 3))
        ok = norm > 1e-12
        normal[ok] = v[ok] / norm[ok, None]
        bad = ~ok
        if np.any(bad):  # centre on the surface: fall back on the fromto direction
            w = fpt[bad] - opt[bad]
            wn = np.linalg.norm(w, axis=1)
            normal[bad] = np.where(wn[:, None] > 1e-12, w / np.maximum(wn, 1e-300)[:, None], _UP)
        fpt = centre - self.finger_radius * normal
        return Proximity(distance=dist, finger_point=fpt, object_point=opt, normal=normal)


_QUERY_CACHE_SIZE = 32
_query_cache: dict[tuple[Shape, float], ProximityQuery] = {}


def proximity_query(shape: Shape, finger_radius: float) -> ProximityQuery:
    """A `ProximityQuery` for `shape` and `finger_radius`, built once and reused.

    Building one compiles a MuJoCo model (milliseconds); datasets and the predictor query the same
    few shapes at every step, so they share these. At most 32 are kept.
    """
    key = (shape, float(finger_radius))
    query = _query_cache.get(key)
    if query is None:
        if len(_query_cache) >= _QUERY_CACHE_SIZE:
            _query_cache.clear()
        query = _query_cache[key] = ProximityQuery(shape, finger_radius)
    return query


def local_frames(
    proximity: Proximity, finger_motion_dir: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Local contact frames A^p (finger) and B^p (object) in world coordinates (docs/frames.md).

    Both frames share one rotation: z along the contact normal n (object -> finger); x along the
    component of world up orthogonal to n, or, where |up x n| < DEGENERATE_SIN, along the component of
    the finger's motion direction orthogonal to n (then world x, then world y); y = z x x. A^p sits at
    the finger's closest point, B^p at the object's closest point.

    Args:
        proximity: a `Proximity` with T rows.
        finger_motion_dir: (T, 3) or (3,) the finger's direction of motion (any length; zero rows
            fall back on world x).

    Returns:
        (A_p, B_p): two (T, 7) pose arrays [x, y, z, qw, qx, qy, qz] with qw >= 0.

    Raises:
        ValueError: if `finger_motion_dir` has the wrong shape.
    """
    n = np.asarray(proximity.normal, dtype=np.float64)
    t = n.shape[0]
    mdir = np.asarray(finger_motion_dir, dtype=np.float64)
    if mdir.ndim == 1:
        mdir = np.broadcast_to(mdir, (t, 3))
    if mdir.shape != (t, 3):
        raise ValueError(f"finger_motion_dir: expected shape ({t}, 3), got {mdir.shape}")
    x = np.empty((t, 3))
    todo = np.ones(t, dtype=bool)
    for cand in (np.broadcast_to(_UP, (t, 3)), mdir, np.broadcast_to(_WORLD_X, (t, 3)),
                 np.broadcast_to(np.array([0.0, 1.0, 0.0]), (t, 3))):
        c = np.nan_to_num(cand)
        proj = c - np.sum(c * n, axis=1, keepdims=True) * n
        pn = np.linalg.norm(proj, axis=1)
        cn = np.linalg.norm(c, axis=1)
        good = todo & (pn > DEGENERATE_SIN * np.maximum(cn, 1e-300)) & (cn > 0)
        x[good] = proj[good] / pn[good, None]
        todo &= ~good
        if not todo.any():
            break
    y = np.cross(n, x)
    rot = np.stack([x, y, n], axis=-1)  # columns are the frame's axes
    q = mat_to_quat(rot)
    a_p = np.concatenate([proximity.finger_point, q], axis=1)
    b_p = np.concatenate([proximity.object_point, q], axis=1)
    return a_p, b_p
