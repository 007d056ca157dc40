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

A two-point pusher (`LimitSurfacePredictor(spacing=..., radius=...)`: two round rods, as Zhou's
two-finger rig) places its rods at the pusher frame's origin +- spacing / 2 along the frame's y
axis in the table plane. Where one rod overlaps the footprint it acts as the point pusher; where
both do, the step solves the two contacts together (Lynch, Maekawa & Tanie 1992): each contact
sticks (its point moves with its rod), slides on one edge of its friction cone, or separates, and
the step takes the first combination, in the order stick-stick, stick-slide, slide-slide,
single contact, whose forces lie in their cones, whose slips oppose their friction and whose
separated contact does not penetrate. The two sticking contacts' squeezing force is indeterminate
(the least-norm forces are taken); the twist is the same.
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


def _centroid_in_world(fp: _Footprint, xy: np.ndarray, th: np.ndarray) -> np.ndarray:
    """(N, 2) the footprint's centroid in the world for objects at (N, 2) positions and (N,)
    yaws."""
    c, s = np.cos(th), np.sin(th)
    return xy + np.stack([c * fp.centroid[0] - s * fp.centroid[1],
                          s * fp.centroid[0] + c * fp.centroid[1]], axis=1)


def _rollout(fp: _Footprint, b0: np.ndarray, fingers: np.ndarray, radius: float,
             mu: float) -> np.ndarray:
    """(N, T, 7) object poses for (N, 7) start poses and (N, T, 2) pusher centres."""
    n_t = fingers.shape[1]
    out = np.repeat(b0[:, None, :], n_t, axis=1)
    th = _yaw(b0[:, 3:])
    pos = _centroid_in_world(fp, b0[:, :2], th)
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


#: Contact modes of the two-point step, in the order they are tried: (mode of rod 0, of rod 1),
#: each "stick", "+" / "-" (sliding on the friction cone's edge n +- mu t) or "off".
_MODES2 = (("stick", "stick"),
           *((m, s) for s in ("+", "-") for m in ("stick",)), *((s, "stick") for s in "+-"),
           *((a, b) for a in "+-" for b in "+-"),
           ("stick", "off"), ("off", "stick"), *((s, "off") for s in "+-"),
           *(("off", s) for s in "+-"))


def _jac(r: np.ndarray) -> np.ndarray:
    """(N, 2, 3) velocity of the points ``r`` (N, 2, from the centroid) under a body twist."""
    j = np.zeros((len(r), 2, 3))
    j[:, 0, 0] = 1.0
    j[:, 1, 1] = 1.0
    j[:, 0, 2] = -r[:, 1]
    j[:, 1, 2] = r[:, 0]
    return j


def _two_contact(r, n, u, depth, mu: float, rho: float) -> tuple[np.ndarray, np.ndarray]:
    """Body twists (N, 3) of N objects touched by two rods at once (module doc), and which rows
    found a consistent contact mode.

    ``r``, ``n``: (2, N, 2) the contact points (from the centroid) and inward normals of the two
    rods; ``u``: (2, N, 2) the rods' displacements in the object frame; ``depth``: (2, N) their
    overlaps with the footprint, which the twist removes."""
    m = r.shape[1]
    a = np.array([1.0, 1.0, 1.0 / rho**2])
    t = np.stack([-n[..., 1], n[..., 0]], axis=-1)
    jac = [_jac(r[0]), _jac(r[1])]
    out = np.zeros((m, 3))
    done = np.zeros(m, dtype=bool)
    scale = np.maximum(np.abs(depth).max(axis=0), np.abs(u).max(axis=(0, 2)))
    tol = 1e-9 * scale + 1e-15
    for modes in _MODES2:
        todo = ~done
        if not todo.any():
            break
        cols, rows, rhs, spans = [], [], [], []
        for k, mode in enumerate(modes):
            if mode == "stick":
                basis = [n[k], t[k]]
                rows += [(k, n[k]), (k, t[k])]
                rhs += [depth[k], np.sum(u[k] * t[k], axis=1)]
            elif mode in "+-":
                sign = 1.0 if mode == "+" else -1.0
                basis = [n[k] + sign * mu * t[k]]
                rows.append((k, n[k]))
                rhs.append(depth[k])
            else:
                basis = []
            spans.append(len(cols))
            cols += [(k, b) for b in basis]
        # Twist per unit of each force column: A J_k^T b.
        tw = [a * np.einsum("nij,ni->nj", jac[k], b) for k, b in cols]
        # mat[row, col]: the row's contact-point motion (along its direction e) per unit force.
        mat = np.stack([np.stack([np.sum(e * np.einsum("nij,nj->ni", jac[i], w), axis=1)
                                  for w in tw], axis=1) for i, e in rows], axis=1)
        lam = np.einsum("nij,nj->ni", np.linalg.pinv(mat), np.stack(rhs, axis=1))
        xi = np.einsum("ni,nij->nj", lam, np.stack(tw, axis=1))
        if modes == ("stick", "stick"):
            lam = _squeeze(mat, lam, mu)
        ok = np.linalg.norm(np.einsum("nij,nj->ni", mat, lam) - np.stack(rhs, axis=1),
                            axis=1) <= 1e-6 * scale + 1e-15
        for k, mode in enumerate(modes):
            v = np.einsum("nij,nj->ni", jac[k], xi)
            lo = spans[k]
            if mode == "stick":
                fn, ft = lam[:, lo], lam[:, lo + 1]
                ok &= (fn >= -tol) & (np.abs(ft) <= mu * fn + tol)
            elif mode in "+-":
                sign = 1.0 if mode == "+" else -1.0
                ok &= (lam[:, lo] >= -tol) & (sign * np.sum((u[k] - v) * t[k], axis=1) >= -tol)
            else:
                ok &= np.sum(v * n[k], axis=1) >= depth[k] - tol
        take = todo & ok
        out[take] = xi[take]
        done |= take
    return out, done


def _squeeze(mat: np.ndarray, lam: np.ndarray, mu: float) -> np.ndarray:
    """The two sticking contacts' forces [fn0, ft0, fn1, ft1] (N, 4) moved along the squeeze
    (the null space of ``mat``, forces that move nothing) to the point nearest ``lam`` inside
    both friction cones, where there is one (else ``lam``): the least-norm forces may leave a
    cone although another split of the same twist's wrench lies inside both."""
    _, sv, vt = np.linalg.svd(mat)
    z = vt[:, -1]                                      # (N, 4) the squeeze direction
    null = sv[:, -1] <= 1e-9 * np.maximum(sv[:, 0], 1e-300)
    # Cone constraints g . lam >= 0: fn >= 0, mu fn - ft >= 0, mu fn + ft >= 0 per contact.
    g = np.array([[1, 0, 0, 0], [mu, -1, 0, 0], [mu, 1, 0, 0],
                  [0, 0, 1, 0], [0, 0, mu, -1], [0, 0, mu, 1]], dtype=np.float64)
    gl, gz = lam @ g.T, z @ g.T                        # (N, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -gl / gz
    lo = np.max(np.where(gz > 1e-12, bound, -np.inf), axis=1)
    hi = np.min(np.where(gz < -1e-12, bound, np.inf), axis=1)
    # A constraint the squeeze does not change must hold as it is.
    fixed_ok = np.all((np.abs(gz) > 1e-12) | (gl >= -1e-15), axis=1)
    ok = null & fixed_ok & (lo <= hi)
    alpha = np.where(ok, np.clip(0.0, lo, hi), 0.0)
    alpha = np.where(np.isfinite(alpha), alpha, 0.0)
    return lam + alpha[:, None] * z


def _rod_centres(fingers: np.ndarray, spacing: float) -> np.ndarray:
    """(2, N, T, 2) the two rods' centres for (N, T, 7) pusher poses: the origin +- spacing / 2
    along the frame's y axis, projected on the table."""
    w, x, y, z = (fingers[..., 3 + i] for i in range(4))
    axis = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z)], axis=-1)
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    c = fingers[..., :2]
    return np.stack([c + spacing / 2 * axis, c - spacing / 2 * axis])


def _rollout_two(fp: _Footprint, b0: np.ndarray, rods: np.ndarray, jumps: np.ndarray,
                 radius: float, mu: float) -> np.ndarray:
    """(N, T, 7) object poses for (N, 7) start poses, the two rods' centres (2, N, T, 2) and
    (N, T) flags of the samples the pusher jumps to without touching (a repositioning)."""
    n_t = rods.shape[2]
    out = np.repeat(b0[:, None, :], n_t, axis=1)
    th = _yaw(b0[:, 3:])
    pos = _centroid_in_world(fp, b0[:, :2], th)
    for t in range(n_t - 1):
        p0, p1 = rods[:, :, t], rods[:, :, t + 1]
        live = ~jumps[:, t + 1]
        travel = np.linalg.norm(p1 - p0, axis=2).max(axis=0)
        k = max(1, math.ceil(float(travel[live].max(initial=0.0)) / STEP))
        for j in range(1, k + 1) if live.any() else ():
            prev = p0 + (j - 1) / k * (p1 - p0)
            cur = p0 + j / k * (p1 - p0)
            c, s = np.cos(th), np.sin(th)

            def to_object(w, c=c, s=s):  # world vectors into the centroid frame
                return np.stack([c * w[..., 0] + s * w[..., 1],
                                 -s * w[..., 0] + c * w[..., 1]], axis=-1)

            q = to_object(cur - pos[None]) + fp.centroid
            hits = [fp.closest(q[i]) for i in range(2)]
            depth = np.stack([radius - h[0] for h in hits])
            act = (depth > 0) & live[None]
            if not act.any():
                continue
            r = np.stack([h[1] for h in hits]) - fp.centroid
            nrm = np.stack([h[2] for h in hits])
            u = to_object(cur - prev)
            xi = np.zeros((len(b0), 3))
            both = act[0] & act[1]
            one = act.any(axis=0) & ~both
            if both.any():
                xi2, found = _two_contact(r[:, both], nrm[:, both], u[:, both], depth[:, both],
                                          mu, fp.rho)
                idx = np.flatnonzero(both)
                xi[idx[found]] = xi2[found]
                # No consistent mode (degenerate geometry): the deeper contact alone.
                lost = idx[~found]
                act[np.argmin(depth[:, lost], axis=0), lost] = False
                one[lost] = True
            if one.any():
                i = np.where(act[0], 0, 1)
                rows = np.flatnonzero(one)
                ii = i[rows]
                xi[rows] = _twists(r[ii, rows], nrm[ii, rows], u[ii, rows], mu,
                                   fp.rho) * depth[ii, rows][:, None]
            mid = th + xi[:, 2] / 2
            cm, sm = np.cos(mid), np.sin(mid)
            pos += np.stack([cm * xi[:, 0] - sm * xi[:, 1], sm * xi[:, 0] + cm * xi[:, 1]],
                            axis=1)
            th += xi[:, 2]
        c, s = np.cos(th), np.sin(th)
        out[:, t + 1, :2] = pos - np.stack([c * fp.centroid[0] - s * fp.centroid[1],
                                            s * fp.centroid[0] + c * fp.centroid[1]], axis=1)
        out[:, t + 1, 3:] = _turned(b0[:, 3:], th - _yaw(b0[:, 3:]))
    return out


def _jump_flags(trials, n_t: int) -> np.ndarray:
    """(N, n_t) True at the samples where a trial's pusher repositions (meta "action_starts",
    past the first) and past each trial's end (its padding)."""
    flags = np.zeros((len(trials), n_t), dtype=bool)
    for i, t in enumerate(trials):
        for s in t.meta.get("action_starts", [])[1:]:
            if 0 < s < n_t:
                flags[i, s] = True
        flags[i, t.n_steps:] = True
    return flags


def _pusher_radius(pusher: pushers.Pusher) -> float:
    if pusher.kind not in ("sphere", "rod"):
        raise ValueError(f"pusher: the limit surface takes a point pusher (a sphere or a rod), "
                         f"got {pusher}")
    return float(pusher.radius)


def _minimise(loss) -> tuple[float, float]:
    """(mu, loss) at the minimum of ``loss`` over `MU_RANGE`: a grid of `_MU_GRID` points, then
    a bounded scalar search between the best point's neighbours."""
    grid = np.linspace(*MU_RANGE, _MU_GRID)
    losses = [loss(m) for m in grid]
    i = int(np.argmin(losses))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(loss, bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-3})
    best = (float(res.x), float(res.fun)) if res.fun < losses[i] else (grid[i], losses[i])
    return float(best[0]), float(best[1])


def _by_shape(trials) -> dict[str, list]:
    """The trials grouped by shape (in first-seen order), so each footprint is integrated once."""
    groups: dict[str, list] = {}
    for t in trials:
        groups.setdefault(str(t.shape.to_dict()), []).append(t)
    return groups


class LimitSurfacePredictor:
    """Quasi-static ellipsoidal limit surface, uniform pressure, a point or a two-point pusher
    (module doc).

    Args:
        mu: pusher-object friction coefficient; None (default) fits it in `fit`.
        spacing: None (default) for the trials' own point pusher (a sphere or a rod); else a
            two-point pusher, two rods `spacing` metres apart (centre to centre) along the pusher
            frame's y axis, whatever pusher the trials record.
        radius: the two rods' tip radius (m); required with `spacing`.

    Attributes:
        mu: the friction used (fitted by `fit` unless given).
        pusher: the learning trials' pusher (after `fit`).
        fit_error: mean of position error + rho x angle error (m) on the learning trials at the
            fitted `mu` (None when `mu` was given).
    """

    def __init__(self, mu: float | None = None, *, spacing: float | None = None,
                 radius: float | None = None) -> None:
        if mu is not None:
            mu = float(mu)
            if not (math.isfinite(mu) and mu >= 0):
                raise ValueError(f"mu: must be a non-negative number, got {mu}")
        if spacing is not None or radius is not None:
            for name, v in (("spacing", spacing), ("radius", radius)):
                if v is None or not (math.isfinite(float(v)) and float(v) > 0):
                    raise ValueError(f"{name}: a two-point pusher needs a positive spacing and "
                                     f"radius (m), got {v}")
            spacing, radius = float(spacing), float(radius)
        self.spacing = spacing
        self.radius = radius
        self.mu = mu
        self._fixed_mu = mu is not None
        self.pusher: pushers.Pusher | None = None
        self.fit_error: float | None = None
        self._footprints: dict[Any, _Footprint] = {}

    def __repr__(self) -> str:
        if self.spacing is None:
            return f"LimitSurfacePredictor(mu={self.mu!r})"
        return (f"LimitSurfacePredictor(mu={self.mu!r}, spacing={self.spacing!r}, "
                f"radius={self.radius!r})")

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
        if self.spacing is None:
            _pusher_radius(pusher)
        self.pusher = pusher
        if self._fixed_mu:
            return self
        if self.spacing is not None:
            return self._fit_two(trials)
        groups = _by_shape(trials)

        def loss(mu: float) -> float:
            total = 0.0
            for group in groups.values():
                fp = self._fp(group[0].shape)
                ends = self._ends(group, mu)
                d, a = planar_error(ends, np.stack([t.object_pose[-1] for t in group]))
                total += float(np.sum(d + fp.rho * a))
            return total / len(trials)

        self.mu, self.fit_error = _minimise(loss)
        return self

    def _fit_two(self, trials) -> LimitSurfacePredictor:
        """The two-point pusher's friction: the `mu` that minimises the mean over the trials of
        the mean over their samples of position error plus rho times angle error."""
        groups = _by_shape(trials)

        def loss(mu: float) -> float:
            total = 0.0
            for group in groups.values():
                fp = self._fp(group[0].shape)
                for t, pred in zip(group, self._trajectories(group, mu)):
                    d, a = planar_error(pred[1: t.n_steps], t.object_pose[1:])
                    total += float(np.mean(d + fp.rho * a)) if len(d) else 0.0
            return total / len(trials)

        self.mu, self.fit_error = _minimise(loss)
        return self

    def _trajectories(self, trials, mu: float) -> list[np.ndarray]:
        """Each trial's (T_i, 7) object poses rolled out from its first pose at ``mu`` (one
        shape; the two-point pusher rolls every trial out at once, padded to the longest)."""
        fp = self._fp(trials[0].shape)
        if self.spacing is None:
            radius = _pusher_radius(trials[0].pusher)
            return [_rollout(fp, t.object_pose[:1], t.finger_pose[None, :, :2], radius, mu)[0]
                    for t in trials]
        n_t = max(t.n_steps for t in trials)
        fingers = np.stack([np.concatenate([t.finger_pose, np.repeat(t.finger_pose[-1:],
                                                                     n_t - t.n_steps, axis=0)])
                            for t in trials])
        b0 = np.stack([t.object_pose[0] for t in trials])
        out = _rollout_two(fp, b0, _rod_centres(fingers, self.spacing), _jump_flags(trials, n_t),
                           self.radius, mu)
        return [out[i, : t.n_steps] for i, t in enumerate(trials)]

    def trajectories(self, trials) -> list[np.ndarray]:
        """Each trial's (T_i, 7) object poses rolled out from its first pose along its pusher
        path (trials of any shapes; a trial's meta "action_starts" marks the samples where the
        pusher repositions without touching).

        Raises:
            RuntimeError: if not fitted.
        """
        self._require_fitted()
        trials = list(trials)
        out: list[np.ndarray | None] = [None] * len(trials)
        groups: dict[str, list[int]] = {}
        for i, t in enumerate(trials):
            groups.setdefault(str(t.shape.to_dict()), []).append(i)
        for idx in groups.values():
            for i, traj in zip(idx, self._trajectories([trials[i] for i in idx],
                                                       float(self.mu))):
                out[i] = traj
        return out

    def _ends(self, trials, mu: float) -> np.ndarray:
        """(N, 7) end poses of ``trials`` (one shape, equal lengths or not) rolled out at ``mu``."""
        by_len: dict[int, list[int]] = {}
        for i, t in enumerate(trials):
            by_len.setdefault(t.n_steps, []).append(i)
        if self.spacing is not None:
            return np.stack([p[-1] for p in self._trajectories(trials, mu)])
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
                             jumps=None) -> np.ndarray:
        """(K, T, 7) object poses for K pushes side by side: (K, 7) start poses and (K, T, 7)
        pusher poses (their x, y, and for the two-point pusher their yaw). ``seed`` is accepted
        for the common interface; the prediction is deterministic. ``jumps`` (two-point pusher
        only): (K, T) flags of the samples the pusher moves to without touching.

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
        if self.spacing is not None:
            flags = (np.zeros(f.shape[:2], dtype=bool) if jumps is None
                     else np.asarray(jumps, dtype=bool))
            if flags.shape != f.shape[:2]:
                raise ValueError(f"jumps: expected shape {f.shape[:2]}, got {flags.shape}")
            return _rollout_two(self._fp(shape), b, _rod_centres(f, self.spacing), flags,
                                self.radius, float(self.mu))
        if jumps is not None:
            raise ValueError("jumps: only for a two-point pusher (spacing=...)")
        return _rollout(self._fp(shape), b, f[:, :, :2], _pusher_radius(self.pusher),
                        float(self.mu))

    def predict_steps(self, shape, object_poses, finger_poses, next_finger_poses, *,
                      jumps=None) -> np.ndarray:
        """(K, 7) the object poses after one step of K pushes side by side, each from its own
        (arbitrary) object pose ``object_poses[k]`` as the pusher moves from ``finger_poses[k]``
        to ``next_finger_poses[k]`` (all (K, 7)): the rollout of a two-sample path, so a whole
        push (a trial of two poses) is one step. ``jumps`` (two-point pusher only): (K,) flags
        of the steps the pusher moves without touching (the object stays).

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
        """
        a = np.asarray(finger_poses, dtype=np.float64)
        a1 = np.asarray(next_finger_poses, dtype=np.float64)
        if a.shape != a1.shape:
            raise ValueError(f"next_finger_poses: expected the shape of finger_poses {a.shape}, "
                             f"got {a1.shape}")
        flags = None
        if jumps is not None:
            flags = np.zeros((len(a), 2), dtype=bool)
            flags[:, 1] = np.asarray(jumps, dtype=bool).reshape(-1)
        return self.predict_trajectories(shape, object_poses, np.stack([a, a1], axis=1),
                                         jumps=flags)[:, -1]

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
