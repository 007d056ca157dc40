"""Closest points, contact normals and local contact frames between the finger and an object.

The finger is a `pushrs.pushers.Pusher` (by default a sphere of radius `finger_radius` centred at
the finger pose's origin; a rod, two rods or a plate placed by the finger pose as the pusher frame
of pushrs.pushers); the object is a `pushrs.shapes.Shape` at a pose. `ProximityQuery` builds a
small MuJoCo model holding the pusher and the shape's geoms on mocap bodies and calls
`mujoco.mj_geomDistance` for every finger/object geom pair, keeping the nearest. A shape of several
convex pieces (a non-convex prism's parts) is the union of its pieces: while the pusher's centre
(a rod's axis) is outside the object, the nearest piece gives the union's exact distance. `local_frames` turns the result into the frames A^p
(at the finger's closest point) and B^p (at the object's closest point) of docs/frames.md.

Poses are `(T, 7)` float64 `[x, y, z, qw, qx, qy, qz]` (MuJoCo order).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from pushrs import pushers as _pushers
from pushrs.rotations import (  # noqa: F401  (re-exported: the public names of this module)
    mat_to_quat,
    quat_angle,
    quat_conj,
    quat_mul,
    quat_to_mat,
    transform_points,
)

if TYPE_CHECKING:
    from pushrs.shapes import Shape

__all__ = ["DISTMAX", "Proximity", "ProximityQuery", "as_pusher", "local_frames"]

#: Distances are exact up to this many metres (mj_geomDistance's `distmax`); farther pairs report
#: DISTMAX. 1 m is larger than any finger/object separation in the push world.
DISTMAX = 1.0

#: When |up x n| is below this, world up is (nearly) parallel to the normal and cannot fix the frame's
#: x axis; the finger's motion direction (then world x) is used instead.
DEGENERATE_SIN = 1e-3

_UP = np.array([0.0, 0.0, 1.0])
_WORLD_X = np.array([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------- proximity


@dataclass(frozen=True)
class Proximity:
    """Closest points between the pusher and the object over T steps (world coordinates).

    Attributes:
        distance: (T,) signed surface distance in metres; negative when they interpenetrate.
        finger_point: (T, 3) the pusher's closest point (on its surface).
        object_point: (T, 3) the object's closest point (on its surface).
        normal: (T, 3) unit contact normal pointing from the object towards the finger.
    """

    distance: np.ndarray
    finger_point: np.ndarray
    object_point: np.ndarray
    normal: np.ndarray

    def __len__(self) -> int:
        return int(self.distance.shape[0])

    def row(self, i: int) -> Proximity:
        """Row ``i`` as a result of one row."""
        return Proximity(self.distance[i:i + 1], self.finger_point[i:i + 1],
                         self.object_point[i:i + 1], self.normal[i:i + 1])

    @staticmethod
    def concat(parts) -> Proximity:
        """One result of the rows of ``parts`` (results), in order."""
        return Proximity(*(np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(Proximity)))


def _check_poses(name: str, pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.ndim == 1:
        pose = pose[None, :]
    if pose.ndim != 2 or pose.shape[1] != 7:
        raise ValueError(f"{name}: expected shape (T, 7), got {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return pose


def as_pusher(finger: _pushers.Pusher | float) -> _pushers.Pusher:
    """A `Pusher` from a pusher or a sphere's radius in metres (a `finger_radius`).

    Raises:
        ValueError: naming `finger_radius` for a radius that is not a positive finite number.
    """
    if isinstance(finger, _pushers.Pusher):
        return finger
    try:
        r = float(finger)
    except (TypeError, ValueError):
        raise ValueError(f"finger_radius: expected a pushrs.pushers.Pusher or a sphere radius, "
                         f"got {finger!r}") from None
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"finger_radius: must be positive, got {r}")
    return _pushers.sphere(r)


class ProximityQuery:
    """Pusher/object closest-point queries through `mujoco.mj_geomDistance`.

    One MjModel/MjData is built per query object and reused for every step, so a 101-step trial
    takes a few milliseconds.

    Args:
        shape: the object (a `pushrs.shapes.Shape`).
        finger_radius: the pusher (a `pushrs.pushers.Pusher`), or the radius in metres (> 0) of a
            sphere tip.

    Attributes:
        pusher: the pusher.
        finger_radius: the sphere's radius for a sphere pusher, else None.

    Raises:
        ValueError: if `finger_radius` is not positive.
    """

    def __init__(self, shape: Shape, finger_radius: _pushers.Pusher | float) -> None:
        self.pusher = as_pusher(finger_radius)
        self.shape = shape
        self.finger_radius = self.pusher.radius if self.pusher.kind == "sphere" else None
        finger_geom = self.pusher.mjcf_geom("finger", 'contype="0" conaffinity="0"')
        xml = f"""
<mujoco model="pushrs-proximity">
  <asset>{shape.mjcf_assets("obj")}</asset>
  <worldbody>
    <body name="finger" mocap="true">
      {finger_geom}
    </body>
    <body name="object" mocap="true">
      {shape.mjcf_geoms("obj", contype=0, conaffinity=0)}
    </body>
  </worldbody>
</mujoco>"""
        self._model = mujoco.MjModel.from_xml_string(xml)
        self._data = mujoco.MjData(self._model)
        self._finger_geom = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_GEOM, "finger")
        finger_body = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_BODY, "finger")
        self._finger_geoms = [  # one but for two rods: the geoms in rod_bases order
            g for g in range(self._model.ngeom) if self._model.geom_bodyid[g] == finger_body]
        obj_body = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._object_geoms = [
            g for g in range(self._model.ngeom) if self._model.geom_bodyid[g] == obj_body
        ]
        self._fromto = np.zeros(6)
        self._radius = self.pusher.radius
        self._core_length = self.pusher.core_length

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
        one = self._query_one(finger_pose, object_pose)
        if one is not None:
            return one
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
        which = np.zeros(n, dtype=np.int64)  # the nearest finger geom (one of two rods)
        fromto = self._fromto
        for t in range(n):
            d.mocap_pos[0] = fp[t, :3]
            d.mocap_quat[0] = fp[t, 3:]
            d.mocap_pos[1] = op[t, :3]
            d.mocap_quat[1] = op[t, 3:]
            mujoco.mj_kinematics(m, d)
            best = np.inf
            for k, f in enumerate(self._finger_geoms):
                for g in self._object_geoms:
                    dg = mujoco.mj_geomDistance(m, d, f, g, DISTMAX, fromto)
                    if dg < best:
                        best = dg
                        which[t] = k
                        fpt[t] = fromto[:3]
                        opt[t] = fromto[3:]
            dist[t] = best
        if self.pusher.kind == "plate":
            return self._box_normals(fp, dist, fpt, opt)
        # The normal: from the object's closest point to the nearest point of the sphere's centre
        # (the rod's axis; of two rods the nearer's). Valid whether the two are apart or
        # interpenetrate (as long as the centre stays outside the object, i.e. the depth is below
        # the radius); the finger point is then re-derived on the surface along -normal.
        centre = fp[:, :3]
        if self.pusher.kind == "two_rods":  # each rod's axis starts at its base point
            rot = quat_to_mat(fp[:, 3:])
            centre = centre + np.einsum("tij,tj->ti", rot, self.pusher.rod_bases[which])
        if self.pusher.kind in ("rod", "two_rods"):  # the axis runs core_length along -z
            axis = -quat_to_mat(fp[:, 3:])[:, :, 2]
            s = np.clip(np.sum((opt - centre) * axis, axis=1), 0.0, self.pusher.core_length)
            centre = centre + s[:, None] * axis
        v = centre - opt
        norm = np.linalg.norm(v, axis=1)
        normal = np.zeros((n, 3))
        ok = norm > 1e-12
        normal[ok] = v[ok] / norm[ok, None]
        bad = ~ok
        if bad.any():  # centre on the surface: fall back on the fromto direction
            w = fpt[bad] - opt[bad]
            wn = np.linalg.norm(w, axis=1)
            normal[bad] = np.where(wn[:, None] > 1e-12, w / np.maximum(wn, 1e-300)[:, None], _UP)
        fpt = centre - self._radius * normal
        return Proximity(distance=dist, finger_point=fpt, object_point=opt, normal=normal)

    def _query_one(self, finger_pose, object_pose) -> Proximity | None:
        """:meth:`query` of one finger and one object pose (each (7,) or (1, 7) float64) in
        scalar arithmetic, for a sphere or a rod: the same operations in the same order as the
        array code (bit for bit, tested), without its per-call overhead (a rollout queries one
        row at a time, hundreds of times). None for anything else, which :meth:`query`'s array
        code then handles (and rejects with its messages)."""
        if not (self.pusher.kind in ("sphere", "rod")
                and isinstance(finger_pose, np.ndarray) and isinstance(object_pose, np.ndarray)
                and finger_pose.dtype == np.float64 and object_pose.dtype == np.float64
                and finger_pose.size == 7 and object_pose.size == 7
                and finger_pose.shape[-1] == 7 and object_pose.shape[-1] == 7
                and finger_pose.ndim <= 2 and object_pose.ndim <= 2):
            return None
        fp = finger_pose.ravel().tolist()
        op = object_pose.ravel().tolist()
        if not math.isfinite(sum(fp) + sum(op)):
            return None  # NaN or inf (or a huge sum): the array code decides
        m, d = self._model, self._data
        d.mocap_pos[0] = fp[:3]
        d.mocap_quat[0] = fp[3:]
        d.mocap_pos[1] = op[:3]
        d.mocap_quat[1] = op[3:]
        mujoco.mj_kinematics(m, d)
        fromto = self._fromto
        best = math.inf
        f = o = None
        for g in self._object_geoms:
            dg = mujoco.mj_geomDistance(m, d, self._finger_geom, g, DISTMAX, fromto)
            if dg < best:
                best = dg
                f = fromto[:3].tolist()
                o = fromto[3:].tolist()
        c = fp[:3]
        if self.pusher.kind == "rod":
            w, x, y, z = fp[3:]
            a = [-(2 * (x * z + w * y)), -(2 * (y * z - w * x)), -(1 - 2 * (x * x + y * y))]
            s = (o[0] - c[0]) * a[0] + (o[1] - c[1]) * a[1] + (o[2] - c[2]) * a[2]
            s = max(s, 0.0)  # np.clip's maximum, then minimum
            length = self._core_length
            s = min(s, length)
            c = [c[k] + s * a[k] for k in range(3)]
        v = [c[k] - o[k] for k in range(3)]
        norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if norm > 1e-12:
            n = [v[k] / norm for k in range(3)]
        else:
            w3 = [f[k] - o[k] for k in range(3)]
            wn = math.sqrt(w3[0] * w3[0] + w3[1] * w3[1] + w3[2] * w3[2])
            n = [w3[k] / max(wn, 1e-300) for k in range(3)] if wn > 1e-12 else _UP.tolist()
        r = self._radius
        return Proximity(distance=np.array([best]),
                         finger_point=np.array([[c[k] - r * n[k] for k in range(3)]]),
                         object_point=np.array([o]), normal=np.array([n]))

    @staticmethod
    def _box_normals(fp: np.ndarray, dist: np.ndarray, fpt: np.ndarray,
                     opt: np.ndarray) -> Proximity:
        # A box has no centre to aim at: the normal is mj_geomDistance's own direction, from the
        # object's point to the pusher's, divided by the signed distance (which flips it when they
        # interpenetrate); where they just touch, the direction from the object's point to the
        # plate's centre.
        n = len(dist)
        normal = np.empty((n, 3))
        far = np.abs(dist) > 1e-9
        normal[far] = (fpt[far] - opt[far]) / dist[far, None]
        if np.any(~far):
            w = fp[~far, :3] - opt[~far]
            wn = np.linalg.norm(w, axis=1)
            normal[~far] = np.where(wn[:, None] > 1e-12, w / np.maximum(wn, 1e-300)[:, None], _UP)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return Proximity(distance=dist, finger_point=fpt.copy(), object_point=opt, normal=normal)


_QUERY_CACHE_SIZE = 32
_query_cache: dict[tuple[Shape, _pushers.Pusher], ProximityQuery] = {}


def proximity_query(shape: Shape, finger_radius: _pushers.Pusher | float) -> ProximityQuery:
    """A `ProximityQuery` for `shape` and a pusher (or a sphere's radius), built once and reused.

    Building one compiles a MuJoCo model (milliseconds); datasets and the predictor query the same
    few shapes at every step, so they share these. At most 32 are kept.
    """
    key = (shape, as_pusher(finger_radius))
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
