"""Contact between the finger and a predicted object: the horizontal push-out, and the contact
rules that choose a step's motion among the product's modes with it.

One push-out serves the predictor's ``"rescore"`` rule and
:class:`pushrs.baselines.FollowPredictor`: while the finger is more than ``depth + tolerance``
inside the object, translate the object by the smallest horizontal translation whose component
along the contact normal removes the excess, at most ``max_iterations`` times, and not where the
normal is (nearly) vertical (the finger presses down and the table holds the object).
"""

from __future__ import annotations

import numpy as np

from pushrs import se3
from pushrs.geometry import Proximity
from pushrs.model.config import (
    CONTACT_MAX_ITERATIONS,
    CONTACT_MIN_HORIZONTAL,
    CONTACT_TOLERANCE,
    PENETRATION_MARGIN,
)


def push_out(query, finger_pose, object_poses, depth: float = 0.0, *,
             tolerance: float = CONTACT_TOLERANCE, max_iterations: int = CONTACT_MAX_ITERATIONS,
             min_horizontal: float = CONTACT_MIN_HORIZONTAL):
    """Translate object poses horizontally, by the smallest amount, until the finger at
    ``finger_pose`` is at most ``depth`` metres inside each (the hard contact constraint).

    For each pose: with the signed distance ``d`` and normal ``n`` (object -> finger) of
    ``query`` (a :class:`pushrs.geometry.ProximityQuery`), while the excess ``e = -d - depth`` is
    above ``tolerance``, translate the object by ``-e / |n_h|^2 * n_h`` with
    ``n_h = (n_x, n_y, 0)``: the smallest horizontal translation whose component along ``n`` is
    ``e`` (the object stays on the table; orientation and height are kept). It stops after
    ``max_iterations`` steps, or when ``|n_h|`` is below ``min_horizontal``.

    Args:
        query: the shape's and pusher's proximity query.
        finger_pose: (7,) the finger's pose.
        object_poses: (k, 7) object poses.
        depth: penetration allowed, metres (the learned contact depth).
        tolerance, max_iterations, min_horizontal: as above (default: the predictor's
            :data:`pushrs.model.config.CONTACT_TOLERANCE`, ``CONTACT_MAX_ITERATIONS``,
            ``CONTACT_MIN_HORIZONTAL``).

    Returns:
        ``(poses, moved)``: the (k, 7) corrected poses and a (k,) mask of those that changed.
    """
    poses, moved, _ = push_out_first(query, finger_pose, object_poses, depth, tolerance,
                                     max_iterations, min_horizontal)
    return poses, moved


def push_out_first(query, finger_pose, object_poses, depth: float = 0.0,
                   tolerance: float = CONTACT_TOLERANCE,
                   max_iterations: int = CONTACT_MAX_ITERATIONS,
                   min_horizontal: float = CONTACT_MIN_HORIZONTAL):
    """:func:`push_out`, also returning the proximity of the finger and all k poses as given
    (the first query)."""
    poses = np.array(object_poses, dtype=np.float64, copy=True)
    if poses.ndim == 2 and len(poses) == 1:
        moved, asked = push_out_pose(query, np.asarray(finger_pose, dtype=np.float64)[None],
                                     poses, depth, tolerance, max_iterations, min_horizontal)
        return poses, np.array([moved]), asked
    fingers = np.repeat(np.asarray(finger_pose, dtype=np.float64)[None], len(poses), axis=0)
    moved = np.zeros(len(poses), dtype=bool)
    active = np.ones(len(poses), dtype=bool)
    asked = None
    for it in range(max_iterations):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        prox = query.query(fingers[idx], poses[idx])
        if it == 0:
            asked = prox
        excess = -prox.distance - depth
        n_h = prox.normal.copy()
        n_h[:, 2] = 0.0
        h2 = np.einsum("ij,ij->i", n_h, n_h)
        go = (excess > tolerance) & (h2 >= min_horizontal**2)
        active[idx[~go]] = False
        sel = idx[go]
        poses[sel, :3] -= (excess[go] / h2[go])[:, None] * n_h[go]
        moved[sel] = True
    return poses, moved, asked


def push_out_pose(query, finger, pose, depth: float = 0.0,
                  tolerance: float = CONTACT_TOLERANCE,
                  max_iterations: int = CONTACT_MAX_ITERATIONS,
                  min_horizontal: float = CONTACT_MIN_HORIZONTAL):
    """:func:`push_out` of one pose ((7,) or (1, 7), changed in place) in scalar arithmetic: the
    array code's operations in the same order (bit for bit, golden rollouts), without its
    per-row overhead; most steps of a rollout push out one mode, and ``follow`` one object.

    Returns:
        ``(moved, first)``: whether the pose changed, and the proximity of the finger and the
        pose as given.
    """
    row = pose.reshape(1, 7)
    moved = False
    asked = None
    min_h2 = min_horizontal**2
    for it in range(max_iterations):
        prox = query.query(finger, row)
        if it == 0:
            asked = prox
        d = float(prox.distance[0])
        nx, ny = prox.normal[0, :2].tolist()
        excess = -d - depth
        h2 = nx * nx + ny * ny + 0.0 * 0.0  # einsum over (n_x, n_y, 0), as the array code
        if not (excess > tolerance and h2 >= min_h2):
            break
        c = excess / h2
        x, y, z = row[0, :3].tolist()
        row[0, :3] = (x - c * nx, y - c * ny, z - c * 0.0)
        moved = True
    return moved, asked


def push_out_motions(query, b, a1, modes: np.ndarray, depth: float):
    """The motions ``modes`` (k, 6) from the object pose ``b`` corrected by :func:`push_out`
    against the finger at ``a1`` to ``depth``; which of them changed; and the proximity of
    ``a1`` and the modes' poses as push-out first queried it (all k rows; those of the modes
    that moved are not at their corrected pose)."""
    poses = se3.compose(np.repeat(b[None], len(modes), axis=0), se3.exp(modes))
    fixed, moved, first = push_out_first(query, a1, poses, depth)
    out = modes.copy()
    if moved.any():
        out[moved] = se3.log(se3.relative(np.repeat(b[None], int(moved.sum()), axis=0),
                                          fixed[moved]))
    return out, moved, first


def rescore(query, b, a1, modes: np.ndarray, depth: float, score):
    """The ``"rescore"`` rule: every mode pushed out (:func:`push_out`) and rescored by
    ``score(motions) -> (k,) log scores``, best first; modes the push-out could not bring within
    ``depth`` (a finger pressing straight down) come after those it could, least penetrating
    first.

    Returns:
        ``(modes, scores, after)``: the ordered corrected modes and scores, and the proximity of
        ``a1`` and the best mode's pose (one row), which the next step of a rollout needs: every
        mode's pose is queried here anyway.
    """
    fixed, moved, first = push_out_motions(query, b, a1, modes, depth)
    scores = score(fixed)
    if len(fixed) == 1:  # nothing to order: the proximity of its final pose
        if not moved[0]:
            return fixed, scores, first
        pose = se3.compose(b, se3.exp(fixed[0]))
        return fixed, scores, query.query(a1[None], pose[None])
    # The modes that did not move are at the poses push-out queried (the same numbers): only
    # the moved ones are queried again.
    dist = first.distance.copy()
    again = None
    if moved.any():
        poses = se3.compose(np.repeat(b[None], int(moved.sum()), axis=0), se3.exp(fixed[moved]))
        fingers = np.repeat(a1[None], len(poses), axis=0)
        again = query.query(fingers, poses)
        dist[moved] = again.distance
    ok = dist >= -(depth + CONTACT_TOLERANCE + 1e-9)
    order = np.lexsort((-np.where(ok, scores, dist), ~ok))
    # The best mode's proximity: the row queried at its final pose, which is the pose the step
    # predicts (se3.compose of the same motion, row for row the same numbers).
    best = int(order[0])
    after = again.row(int(np.count_nonzero(moved[:best]))) if moved[best] else first.row(best)
    return fixed[order], scores[order], after


def least_penetrating(query, b, a1, modes: np.ndarray, depth: float):
    """The ``"least"`` rule: the index of the first mode (best first) whose pose keeps the finger
    ``a1`` outside the object within ``depth + PENETRATION_MARGIN``, else of the one that
    penetrates least; and the proximity of ``a1`` and that mode's pose (one row). The best mode
    is queried first and the others only when it penetrates (the same answer as querying all)."""
    first = query.query(a1[None], se3.compose(b[None], se3.exp(modes[:1])))
    limit = -(depth + PENETRATION_MARGIN)
    if first.distance[0] >= limit:
        return 0, first
    poses = se3.compose(np.repeat(b[None], len(modes), axis=0), se3.exp(modes))
    fingers = np.repeat(a1[None], len(modes), axis=0)
    rest = query.query(fingers[1:], poses[1:])
    dist = np.r_[first.distance, rest.distance]
    ok = np.flatnonzero(dist >= limit)
    best = int(ok[0]) if len(ok) else int(np.argmax(dist))
    return best, (first if best == 0 else rest.row(best - 1))


def gather_proximity(query, a, b, known) -> Proximity:
    """The proximity of K steps (finger ``a``, object ``b``, (K, 7)): ``known[i]`` (one row)
    where given, the others queried in one call."""
    missing = [i for i, p in enumerate(known) if p is None]
    if len(missing) == len(known):
        return query.query(a, b)
    asked = query.query(a[missing], b[missing]) if missing else None
    rows = {i: asked.row(j) for j, i in enumerate(missing)}
    return Proximity.concat([known[i] if known[i] is not None else rows[i]
                             for i in range(len(known))])
