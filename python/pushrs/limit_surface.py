"""The field's quasi-static pushing model: an ellipsoidal limit surface with a point pusher.

`LimitSurfacePredictor` predicts planar pushes the way the pushing literature's standard physics
model does (Goyal, Ruina & Papadopoulos 1991; Lynch, Maekawa & Tanie 1992): the object slides
quasi-statically on the table, so the wrench w = (f_x, f_y, tau) the pusher applies lies on the
limit surface, and the object's body twist xi = (v_x, v_y, omega) is normal to it. With the
ellipsoid H(w) = w^T A w, A = diag(1, 1, 1 / rho^2), the twist is xi ~ A w. The pressure is
uniform over the object's footprint, so the centre of friction is the footprint's centroid and
rho, the ratio of the largest friction torque to the largest friction force, is the footprint's
mean distance from its centroid (integrated over the outline).

A point pusher touches the object at p with inward normal n and friction mu: the forces it can
apply span the friction cone n +- mu t, whose twists A w move the contact point along the two
edges of the *motion cone*. A pusher velocity inside the motion cone sticks (the contact point
moves with the pusher); outside, the contact slides and the force lies on the nearer cone edge.

The rollout moves the pusher along its path in steps of at most `STEP` metres; at each step
where the pusher's disc (its radius, in the table plane) overlaps the footprint, the object takes
the twist of the contact (at the footprint's point closest to the pusher's centre) scaled so that
the overlap is removed. Everything is planar: heights and tilts are kept as given.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import optimize
from scipy.spatial import ConvexHull

from pushrs import pushers, shapes
from pushrs.data import validate_poses

__all__ = ["MU_RANGE", "STEP", "LimitSurfacePredictor", "footprint", "planar_error"]

#: Largest pusher displacement (m) between two evaluations of the contact: 0.5 mm, a tenth of
#: the MIT probe's radius, so that a push of 5 cm takes 100 steps.
STEP = 5e-4
#: Pusher-object friction coefficients `fit` searches.
MU_RANGE = (0.0, 1.0)
#: Grid points of `fit`'s coarse search over `MU_RANGE`, before the bounded refinement.
_MU_GRID = 11
#: Cells per side of the grid that integrates |r| over the footprint for rho.
_RHO_GRID = 400


def footprint(shape: shapes.Shape) -> np.ndarray:
    """(M, 2) the shape's footprint on the table, counter-clockwise, in the object frame: the
    outline of a prism, else the convex hull of the shape's points projected on x-y."""
    pts = np.asarray(shape.params["outline"] if shape.kind == "prism" else
                     shape.hull_points[:, :2], dtype=np.float64)
    return pts[ConvexHull(pts).vertices]


def _friction_geometry(poly: np.ndarray) -> tuple[np.ndarray, float]:
    """The centroid of the convex polygon ``poly`` and its mean distance from it (rho)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2
    centroid = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * area)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    u = (np.arange(_RHO_GRID) + 0.5) / _RHO_GRID
    gx, gy = np.meshgrid(lo[0] + u * (hi[0] - lo[0]), lo[1] + u * (hi[1] - lo[1]))
    g = np.stack([gx.ravel(), gy.ravel()], axis=1)
    e = np.roll(poly, -1, axis=0) - poly
    out_n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    inside = np.all(g @ out_n.T <= np.sum(out_n * poly, axis=1)[None], axis=1)
    rho = float(np.linalg.norm(g[inside] - centroid, axis=1).mean())
    return centroid, rho


def _yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad) of (N, 4) quaternions [w, x, y, z] about world z."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def planar_error(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m, in the table plane) and wrapped yaw error (rad) of (N, 7) poses."""
    p = np.atleast_2d(predicted)
    t = np.atleast_2d(truth)
    d = np.linalg.norm(p[:, :2] - t[:, :2], axis=1)
    a = _yaw(p[:, 3:]) - _yaw(t[:, 3:])
    return d, np.abs(np.arctan2(np.sin(a), np.cos(a)))


class _Footprint:
    """A shape's footprint, centroid and rho, with the batched contact query."""

    def __init__(self, shape: shapes.Shape) -> None:
        self.poly = footprint(shape)
        self.centroid, self.rho = _friction_geometry(self.poly)
        self.a = self.poly                                  # (M, 2) edge starts
        self.e = np.roll(self.poly, -1, axis=0) - self.poly  # (M, 2) edge vectors
        self.ee = np.sum(self.e * self.e, axis=1)
        # Outward unit normals of the edges (the polygon is counter-clockwise) and their lines'
        # offsets: n . x - offset is the distance of x past each edge's line.
        self.out_n = np.stack([self.e[:, 1], -self.e[:, 0]], axis=1) / np.sqrt(self.ee)[:, None]
        self.offset = np.sum(self.out_n * self.a, axis=1)

    def closest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (N, 2) points: the signed distance to the footprint (negative inside), the
        closest boundary point (N, 2) and the unit normal (N, 2) pointing into the footprint.

        The footprint is convex, so a point's distance is at least its largest distance past an
        edge's line, and (for the points within a few edge lengths of the boundary that touch a
        pusher) the closest point lies on that edge or one of its two neighbours."""
        h = q @ self.out_n.T - self.offset[None]             # (N, M) distance past each line
        k = np.argmax(h, axis=1)
        m = len(self.a)
        cand = np.stack([(k - 1) % m, k, (k + 1) % m], axis=1)   # (N, 3)
        a, e, ee = self.a[cand], self.e[cand], self.ee[cand]
        d = q[:, None, :] - a
        s = np.clip(np.sum(d * e, axis=2) / ee, 0.0, 1.0)
        c = a + s[..., None] * e
        dist2 = np.sum((q[:, None, :] - c) ** 2, axis=2)
        j = np.argmin(dist2, axis=1)
        rows = np.arange(len(q))
        cp = c[rows, j]
        dist = np.sqrt(dist2[rows, j])
        inside = h[rows, k] <= 0
        n = cp - q
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        # The centre exactly on the boundary: the inward normal of the nearest edge.
        n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-300), -self.out_n[k])
        n = np.where(inside[:, None], -n, n)
        return np.where(inside, -dist, dist), cp, n


def _twists(r: np.ndarray, n: np.ndarray, v: np.ndarray, mu: float, rho: float) -> np.ndarray:
    """(N, 3) body twists at the centre of friction for contacts at ``r`` (N, 2, from the
    centroid) with inward normals ``n`` and pusher velocities ``v`` (object frame), by the motion
    cone; each scaled so that the contact point moves by one unit along ``n``."""
    a = np.array([1.0, 1.0, 1.0 / rho**2])
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)

    def jt(f):  # the wrench of a force f at r
        return np.stack([f[:, 0], f[:, 1], r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]], axis=1)

    def jv(xi):  # the velocity of the point r under twist xi
        return np.stack([xi[:, 0] - xi[:, 2] * r[:, 1], xi[:, 1] + xi[:, 2] * r[:, 0]], axis=1)

    vn = np.sum(v * n, axis=1)
    # A pusher moving away from (or along) the face pushes along its normal.
    v = np.where((vn > 1e-12)[:, None], v, n)
    # Sticking: the force f whose twist A J^T f moves the contact point with the pusher,
    # K f = v with K = J A J^T (2 x 2 per contact, positive definite). K maps the friction cone
    # onto the motion cone, so v is inside the motion cone exactly when f is inside the friction
    # cone; otherwise the contact slides and the force is the cone's edge on f's side.
    k11 = a[0] + a[2] * r[:, 1] ** 2
    k22 = a[1] + a[2] * r[:, 0] ** 2
    k12 = -a[2] * r[:, 0] * r[:, 1]
    det = k11 * k22 - k12 * k12
    f = np.stack([(k22 * v[:, 0] - k12 * v[:, 1]) / det,
                  (k11 * v[:, 1] - k12 * v[:, 0]) / det], axis=1)
    fn, ft = np.sum(f * n, axis=1), np.sum(f * t, axis=1)
    slide = ~(np.abs(ft) <= mu * fn)
    edge = n + (mu * np.where(ft >= 0, 1.0, -1.0))[:, None] * t
    xi = a * jt(np.where(slide[:, None], edge, f))
    un = np.sum(jv(xi) * n, axis=1)
    return xi / un[:, None]


def _rollout(fp: _Footprint, b0: np.ndarray, fingers: np.ndarray, radius: float,
             mu: float) -> np.ndarray:
    """(N, T, 7) object poses for (N, 7) start poses and (N, T, 2) pusher centres."""
    n_t = fingers.shape[1]
    out = np.repeat(b0[:, None, :], n_t, axis=1)
    th = _yaw(b0[:, 3:])
    cth, sth = np.cos(th), np.sin(th)
    pos = b0[:, :2] + np.stack([cth * fp.centroid[0] - sth * fp.centroid[1],
                                sth * fp.centroid[0] + cth * fp.centroid[1]], axis=1)
    for t in range(n_t - 1):
        p0, p1 = fingers[:, t], fingers[:, t + 1]
        k = max(1, math.ceil(float(np.linalg.norm(p1 - p0, axis=1).max()) / STEP))
        for j in range(1, k + 1):
            prev = p0 + (j - 1) / k * (p1 - p0)
            cur = p0 + j / k * (p1 - p0)
            c, s = np.cos(th), np.sin(th)

            def to_object(w, c=c, s=s):  # world vectors into the centroid frame
                return np.stack([c * w[:, 0] + s * w[:, 1], -s * w[:, 0] + c * w[:, 1]], axis=1)

            q = to_object(cur - pos) + fp.centroid
            sd, cp, nrm = fp.closest(q)
            depth = radius - sd
            touch = depth > 0
            if not touch.any():
                continue
            xi = _twists(cp[touch] - fp.centroid, nrm[touch], to_object(cur - prev)[touch],
                         mu, fp.rho) * depth[touch, None]
            mid = th[touch] + xi[:, 2] / 2
            cm, sm = np.cos(mid), np.sin(mid)
            pos[touch] += np.stack([cm * xi[:, 0] - sm * xi[:, 1],
                                    sm * xi[:, 0] + cm * xi[:, 1]], axis=1)
            th[touch] += xi[:, 2]
        c, s = np.cos(th), np.sin(th)
        out[:, t + 1, :2] = pos - np.stack([c * fp.centroid[0] - s * fp.centroid[1],
                                            s * fp.centroid[0] + c * fp.centroid[1]], axis=1)
        out[:, t + 1, 3:] = _turned(b0[:, 3:], th - _yaw(b0[:, 3:]))
    return out


def _turned(q: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions ``q`` turned by ``dyaw`` about world z (rotation applied on the left)."""
    hw, hz = np.cos(dyaw / 2), np.sin(dyaw / 2)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([hw * w - hz * z, hw * x - hz * y, hw * y + hz * x, hw * z + hz * w], axis=1)


def _pusher_radius(pusher: pushers.Pusher) -> float:
    if pusher.kind not in ("sphere", "rod"):
        raise ValueError(f"pusher: the limit surface takes a point pusher (a sphere or a rod), "
                         f"got {pusher}")
    return float(pusher.radius)


class LimitSurfacePredictor:
    """Quasi-static ellipsoidal limit surface, uniform pressure, a point pusher (module doc).

    Args:
        mu: pusher-object friction coefficient; None (default) fits it in `fit`.

    Attributes:
        mu: the friction used (fitted by `fit` unless given).
        pusher: the learning trials' pusher (after `fit`).
        fit_error: mean of position error + rho x angle error (m) on the learning trials at the
            fitted `mu` (None when `mu` was given).
    """

    def __init__(self, mu: float | None = None) -> None:
        if mu is not None:
            mu = float(mu)
            if not (math.isfinite(mu) and mu >= 0):
                raise ValueError(f"mu: must be a non-negative number, got {mu}")
        self.mu = mu
        self._fixed_mu = mu is not None
        self.pusher: pushers.Pusher | None = None
        self.fit_error: float | None = None
        self._footprints: dict[Any, _Footprint] = {}

    def __repr__(self) -> str:
        return f"LimitSurfacePredictor(mu={self.mu!r})"

    def _fp(self, shape: shapes.Shape) -> _Footprint:
        key = str(shape.to_dict())
        if key not in self._footprints:
            self._footprints[key] = _Footprint(shape)
        return self._footprints[key]

    def fit(self, dataset) -> LimitSurfacePredictor:
        """Take the pusher of ``dataset`` (a `pushrs.Dataset` or trials, any shapes) and, unless
        `mu` was given, fit the friction on them: the `mu` in `MU_RANGE` that minimises the mean
        of each trial's end-pose position error plus rho times its angle error (a grid, then a
        bounded scalar search). Returns self.

        Raises:
            ValueError: for no trials, several pushers, or a pusher that is not a point.
        """
        trials = list(dataset)
        if not trials:
            raise ValueError("dataset: expected at least one trial, got none")
        pusher = trials[0].pusher
        if any(t.pusher != pusher for t in trials):
            raise ValueError("dataset: expected one pusher for all trials")
        _pusher_radius(pusher)
        self.pusher = pusher
        if self._fixed_mu:
            return self
        groups: dict[str, list] = {}
        for t in trials:
            groups.setdefault(str(t.shape.to_dict()), []).append(t)

        def loss(mu: float) -> float:
            total = 0.0
            for group in groups.values():
                fp = self._fp(group[0].shape)
                ends = self._ends(group, mu)
                d, a = planar_error(ends, np.stack([t.object_pose[-1] for t in group]))
                total += float(np.sum(d + fp.rho * a))
            return total / len(trials)

        grid = np.linspace(*MU_RANGE, _MU_GRID)
        losses = [loss(m) for m in grid]
        i = int(np.argmin(losses))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        res = optimize.minimize_scalar(loss, bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-3})
        best = (float(res.x), float(res.fun)) if res.fun < losses[i] else (grid[i], losses[i])
        self.mu, self.fit_error = float(best[0]), float(best[1])
        return self

    def _ends(self, trials, mu: float) -> np.ndarray:
        """(N, 7) end poses of ``trials`` (one shape, equal lengths or not) rolled out at ``mu``."""
        by_len: dict[int, list[int]] = {}
        for i, t in enumerate(trials):
            by_len.setdefault(t.n_steps, []).append(i)
        out = np.empty((len(trials), 7))
        fp = self._fp(trials[0].shape)
        radius = _pusher_radius(trials[0].pusher)
        for idx in by_len.values():
            b0 = np.stack([trials[i].object_pose[0] for i in idx])
            fingers = np.stack([trials[i].finger_pose[:, :2] for i in idx])
            out[idx] = _rollout(fp, b0, fingers, radius, mu)[:, -1]
        return out

    def end_poses(self, trials) -> np.ndarray:
        """(N, 7) the end pose of each trial's pusher path rolled out from its first object
        pose, each with its own shape (a `pushrs.Dataset` or trials of any shapes).

        Raises:
            RuntimeError: if not fitted.
        """
        self._require_fitted()
        trials = list(trials)
        out = np.empty((len(trials), 7))
        groups: dict[str, list[int]] = {}
        for i, t in enumerate(trials):
            groups.setdefault(str(t.shape.to_dict()), []).append(i)
        for idx in groups.values():
            out[idx] = self._ends([trials[i] for i in idx], float(self.mu))
        return out

    def _require_fitted(self) -> None:
        if self.pusher is None or self.mu is None:
            raise RuntimeError("LimitSurfacePredictor is not fitted: call fit(dataset) first")

    def predict_trajectories(self, shape, initial_poses, finger_poses, *, seed=None,
                             ) -> np.ndarray:
        """(K, T, 7) object poses for K pushes side by side: (K, 7) start poses and (K, T, 7)
        pusher poses (only their x, y are used). ``seed`` is accepted for the common interface;
        the prediction is deterministic.

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
        """
        self._require_fitted()
        shape = shapes.as_shape(shape)
        b = np.asarray(initial_poses, dtype=np.float64)
        f = np.asarray(finger_poses, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 7 or not np.all(np.isfinite(b)):
            raise ValueError(f"initial_poses: expected (K, 7) finite poses, got {b.shape}")
        if f.ndim != 3 or f.shape[0] != len(b) or f.shape[2] != 7 or not np.all(np.isfinite(f)):
            raise ValueError(f"finger_poses: expected ({len(b)}, T, 7) finite poses, "
                             f"got {f.shape}")
        return _rollout(self._fp(shape), b, f[:, :, :2], _pusher_radius(self.pusher),
                        float(self.mu))

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           ) -> np.ndarray:
        """Object poses (T, 7) along ``finger_pose`` (T, 7); row 0 is ``initial_object_pose``.

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
        """
        b = np.asarray(initial_object_pose, dtype=np.float64)
        if b.shape != (7,) or not np.all(np.isfinite(b)):
            raise ValueError(f"initial_object_pose: expected 7 finite numbers, got {b.shape}")
        fingers = validate_poses("finger_pose", finger_pose, min_rows=1)
        return self.predict_trajectories(shape, b[None], fingers[None])[0]
