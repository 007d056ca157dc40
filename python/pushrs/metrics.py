"""Prediction error measures: E of Kopicki et al. eq. 15, the final-pose error, outcome agreement;
and scores of predictive distributions (docs/uncertainty.md): the negative log predictive density,
the coverage of central regions, the energy score of the final pose, the Brier score of outcome
classes."""

from __future__ import annotations

import numpy as np

from pushrs import outcomes
from pushrs.data import validate_poses
from pushrs.geometry import quat_to_mat

DEFAULT_N_POINTS = 100
"""Points attached to the object per trial in E; the mean over 100 points is stable to ~1%."""


def _object_points(shape, n_points: int, seed) -> np.ndarray:
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise ValueError(f"n_points: expected a positive integer, got {n_points!r}")
    rng = np.random.default_rng(seed)
    return np.asarray(shape.sample_points(int(n_points), rng), dtype=np.float64)


def _world_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (M, 3) in the body frame moved by poses (T, 7): (T, M, 3)."""
    return np.einsum("tij,mj->tmi", quat_to_mat(pose[:, 3:]), points) + pose[:, None, :3]


def point_distances(shape, true_pose, pred_pose, *, n_points=DEFAULT_N_POINTS, seed=0):
    """Mean distance per step between points attached to the true and the predicted object.

    Args:
        shape: the object's :class:`pushrs.shapes.Shape`; points are drawn uniformly in its volume.
        true_pose: (T, 7) simulated object poses.
        pred_pose: (T, 7) predicted object poses.
        n_points: number of random points N.
        seed: seed of the point draw.

    Returns:
        (T,) mean Euclidean distance in metres at each step.

    Raises:
        ValueError: if the pose arrays are malformed or differ in length.
    """
    true_pose = validate_poses("true_pose", true_pose)
    pred_pose = validate_poses("pred_pose", pred_pose)
    if true_pose.shape != pred_pose.shape:
        raise ValueError(
            f"pred_pose: expected shape {true_pose.shape} like true_pose, got {pred_pose.shape}"
        )
    points = _object_points(shape, n_points, seed)
    diff = _world_points(true_pose, points) - _world_points(pred_pose, points)
    return np.linalg.norm(diff, axis=2).mean(axis=1)


def trajectory_error(shape, true_pose, pred_pose, *, n_points=DEFAULT_N_POINTS, seed=0) -> float:
    """E of eq. 15 for one trial, in metres.

    Random points are attached to the object (drawn in its volume, in the object frame) and moved
    with the simulated and the predicted poses; E is their mean Euclidean distance over the points
    and over the steps ``t = 1 .. T-1`` (at ``t = 0`` the two poses coincide by construction).
    The experiments average E over trials and report it in centimetres.

    Args:
        shape: the object's shape.
        true_pose: (T, 7) simulated object poses ``[x, y, z, qw, qx, qy, qz]``.
        pred_pose: (T, 7) predicted object poses.
        n_points: number of points N attached to the object.
        seed: seed of the point draw (the same points for every method compared on a trial).

    Returns:
        E in metres.
    """
    d = point_distances(shape, true_pose, pred_pose, n_points=n_points, seed=seed)
    return float(d[1:].mean()) if d.shape[0] > 1 else 0.0


def final_error(shape, true_pose, pred_pose, *, n_points=DEFAULT_N_POINTS, seed=0) -> float:
    """Mean distance between the attached points at the last step, in metres."""
    d = point_distances(shape, true_pose, pred_pose, n_points=n_points, seed=seed)
    return float(d[-1])


def outcome_agreement(true_poses, pred_poses) -> float:
    """Fraction of trials whose outcome class (none/slide/tilt/topple) prediction gets right.

    Args:
        true_poses: sequence of (T, 7) simulated trajectories.
        pred_poses: sequence of (T, 7) predicted trajectories, one per simulated one.

    Returns:
        The agreement rate in [0, 1].
    """
    if len(true_poses) != len(pred_poses):
        raise ValueError(
            f"pred_poses: expected {len(true_poses)} trajectories, got {len(pred_poses)}"
        )
    if not true_poses:
        raise ValueError("true_poses: expected at least one trajectory, got none")
    hits = [outcomes.classify(t) == outcomes.classify(p) for t, p in zip(true_poses, pred_poses)]
    return float(np.mean(hits))


def errors_by_outcome(true_poses, errors) -> dict[str, float | None]:
    """Mean error per outcome class of the *simulated* trajectories (none/slide/tilt/topple).

    Args:
        true_poses: sequence of (T, 7) simulated trajectories (classified by
            :func:`pushrs.outcomes.classify`).
        errors: one error per trajectory (any unit).

    Returns:
        {class: mean error of the trials of that class, or None where there are none}, in the
        order of :data:`pushrs.outcomes.OUTCOMES`.
    """
    errors = np.asarray(errors, dtype=np.float64)
    if len(true_poses) != errors.shape[0]:
        raise ValueError(f"errors: expected {len(true_poses)} values, got {errors.shape[0]}")
    labels = np.array([outcomes.classify(t) for t in true_poses])
    return {k: (float(errors[labels == k].mean()) if np.any(labels == k) else None)
            for k in outcomes.OUTCOMES}


# ---------------------------------------------------------------------------------------------
# Scores of predictive distributions (docs/uncertainty.md defines each, with its unit).

COVERAGE_LEVELS = (0.5, 0.9)
"""The nominal levels of the central regions whose coverage the experiments report."""

POSITION_TOLERANCE = 1e-3
"""Metres by which the region of the sampled final positions is widened: a distribution whose
draws all coincide (an object the model says no push reaches) covers truths within about a
millimetre, the simulation's resting creep, not only the exact point."""

YAW_TOLERANCE = float(np.radians(0.5))
"""Radians by which a sampled yaw interval is widened on each side, for the same reason."""


def _samples(samples, name: str, ndim: int) -> np.ndarray:
    arr = np.asarray(samples, dtype=np.float64)
    if arr.ndim != ndim or arr.shape[0] < 2:
        raise ValueError(f"{name}: expected {ndim} dimensions with at least 2 draws, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr


def _levels(levels) -> tuple[float, ...]:
    out = tuple(float(v) for v in levels)
    if not out or not all(0.0 < v < 1.0 for v in out):
        raise ValueError(f"levels: expected numbers in (0, 1), got {levels!r}")
    return out


def nlpd(log_densities) -> float:
    """Negative log predictive density: minus the mean of the log densities the predictive
    distributions give the true values (nats; the density's unit is that of the values, e.g.
    per m^3 rad^3 for motions). A density of zero (log -inf) gives an NLPD of infinity; NaN
    and +inf are refused."""
    v = np.asarray(log_densities, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError("log_densities: expected at least one value, got none")
    if np.isnan(v).any() or np.isposinf(v).any():
        raise ValueError("log_densities: expected numbers below +inf, got NaN or +inf")
    return float(-v.mean())


def region_coverage(samples, truth, levels=COVERAGE_LEVELS, *, tolerance: float = 0.0) -> dict:
    """Whether ``truth`` lies in the central regions of the draws ``samples``.

    For (n,) draws the central ``level`` region is the interval between their ``(1 - level) / 2``
    and ``(1 + level) / 2`` quantiles. For (n, d) draws it is the ellipsoid of Mahalanobis
    distance (from the draws' mean, under their covariance) at most the ``level`` quantile of the
    draws' own distances. Either region is widened by ``tolerance``: a truth outside it counts as
    covered when it lies within ``tolerance`` of the interval's end, or of its radial projection
    onto the ellipsoid (towards the mean).

    Returns:
        {level: bool}.
    """
    levels = _levels(levels)
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance: expected a finite number >= 0, got {tolerance!r}")
    x = np.asarray(samples, dtype=np.float64)
    y = np.asarray(truth, dtype=np.float64)
    if x.ndim == 1:
        x = _samples(x, "samples", 1)
        if y.shape != ():
            raise ValueError(f"truth: expected a scalar for (n,) samples, got shape {y.shape}")
        out = {}
        for lv in levels:
            lo, hi = np.quantile(x, [(1 - lv) / 2, (1 + lv) / 2])
            out[lv] = bool(lo - tolerance <= y <= hi + tolerance)
        return out
    x = _samples(x, "samples", 2)
    if y.shape != (x.shape[1],):
        raise ValueError(f"truth: expected shape ({x.shape[1]},), got {y.shape}")
    mean = x.mean(axis=0)
    cov = np.atleast_2d(np.cov(x, rowvar=False))
    # A jitter far below any tolerance keeps coinciding draws' covariance invertible.
    cov = cov + (1e-9 * max(float(np.trace(cov)), 1e-12)) * np.eye(x.shape[1])
    inv = np.linalg.inv(cov)
    d = x - mean
    own = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", d, inv, d), 0.0))
    e = y - mean
    dy = float(np.sqrt(max(e @ inv @ e, 0.0)))
    out = {}
    for lv in levels:
        r = float(np.quantile(own, lv))
        gap = 0.0 if dy <= r else float(np.linalg.norm(e)) * (1.0 - r / dy)
        out[lv] = bool(gap <= tolerance)
    return out


def wrap_angle(a):
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def yaw(pose) -> np.ndarray:
    """Yaw (rotation about world z of the object's x axis, radians) of poses (..., 7)."""
    q = np.asarray(pose, dtype=np.float64)[..., 3:]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def final_pose_coverage(sampled_final, true_final, levels=COVERAGE_LEVELS) -> dict:
    """Coverage of the true final pose by the central regions of sampled final poses.

    Args:
        sampled_final: (n, 7) drawn final poses.
        true_final: (7,) the true final pose.

    Returns:
        {"position": {level: bool}, "yaw": {level: bool}}: the horizontal position (x, y) in
        the draws' Mahalanobis regions (:data:`POSITION_TOLERANCE`), the yaw in their central
        interval (:data:`YAW_TOLERANCE`), angles taken relative to the draws' circular mean.
    """
    x = _samples(sampled_final, "sampled_final", 2)
    if x.shape[1] != 7:
        raise ValueError(f"sampled_final: expected shape (n, 7), got {x.shape}")
    y = validate_poses("true_final", np.asarray(true_final, dtype=np.float64)[None],
                       min_rows=1)[0]
    yaws = yaw(x)
    centre = np.arctan2(np.sin(yaws).mean(), np.cos(yaws).mean())
    return {
        "position": region_coverage(x[:, :2], y[:2], levels, tolerance=POSITION_TOLERANCE),
        "yaw": region_coverage(wrap_angle(yaws - centre), float(wrap_angle(yaw(y) - centre)),
                               levels, tolerance=YAW_TOLERANCE),
    }


def energy_score(samples, truth) -> float:
    """Energy score of draws (n, d) against ``truth`` (d,): ``mean_i |X_i - y| - 1 / (2 n (n -
    1)) sum_{i != j} |X_i - X_j|`` (Euclidean norm; the unbiased estimate of ``E|X - y| -
    E|X - X'| / 2``). Proper: its expectation over ``y ~ G`` is least for draws from ``G``. Unit:
    that of the values; smaller is better."""
    x = _samples(samples, "samples", 2)
    y = np.asarray(truth, dtype=np.float64)
    if y.shape != (x.shape[1],):
        raise ValueError(f"truth: expected shape ({x.shape[1]},), got {y.shape}")
    n = len(x)
    first = np.linalg.norm(x - y, axis=1).mean()
    # pairwise distances through the Gram matrix: (n, n) memory, not (n, n, d)
    c = x - x.mean(axis=0)  # centred: the Gram form loses no digits to an offset
    sq = np.einsum("ij,ij->i", c, c)
    d2 = np.maximum(sq[:, None] + sq[None] - 2.0 * (c @ c.T), 0.0)
    np.fill_diagonal(d2, 0.0)
    pair = np.sqrt(d2).sum() / (n * (n - 1))
    return float(first - 0.5 * pair)


def pose_embedding(shape, poses, *, n_points: int = DEFAULT_N_POINTS, seed=0) -> np.ndarray:
    """Poses (n, 7) as vectors (n, 3 N) of ``N`` attached points (those of E, eq. 15) scaled by
    ``1 / sqrt(N)``: the Euclidean distance of two embeddings is the root mean square distance
    between the points the two poses place, in metres."""
    poses = validate_poses("poses", poses)
    points = _object_points(shape, n_points, seed)
    return _world_points(poses, points).reshape(len(poses), -1) / np.sqrt(len(points))


def pose_energy_score(shape, sampled_final, true_final, *, n_points: int = DEFAULT_N_POINTS,
                      seed=0) -> float:
    """Energy score (metres) of drawn final poses (n, 7) against the true one (7,), the poses
    compared through :func:`pose_embedding` (the attached points of E): for one draw it is the
    root mean square point distance of the prediction."""
    x = _samples(sampled_final, "sampled_final", 2)
    emb = pose_embedding(shape, np.vstack([x, np.asarray(true_final, dtype=np.float64)[None]]),
                         n_points=n_points, seed=seed)
    return energy_score(emb[:-1], emb[-1])


def brier_score(probabilities, true_class: str) -> float:
    """Brier score of outcome-class probabilities against the true class: ``sum_c (p_c -
    1[c = true])^2`` over :data:`pushrs.outcomes.OUTCOMES`, in [0, 2]; smaller is better.

    Args:
        probabilities: {class: probability} (missing classes 0) or (4,) in the order of
            :data:`pushrs.outcomes.OUTCOMES`, summing to 1.
        true_class: one of :data:`pushrs.outcomes.OUTCOMES`.
    """
    if true_class not in outcomes.OUTCOMES:
        raise ValueError(f"true_class: expected one of {outcomes.OUTCOMES}, got {true_class!r}")
    if isinstance(probabilities, dict):
        bad = [k for k in probabilities if k not in outcomes.OUTCOMES]
        if bad:
            raise ValueError(f"probabilities: unknown class {bad[0]!r}")
        p = np.array([float(probabilities.get(k, 0.0)) for k in outcomes.OUTCOMES])
    else:
        p = np.asarray(probabilities, dtype=np.float64)
    if p.shape != (len(outcomes.OUTCOMES),) or not np.all(np.isfinite(p)) or np.any(p < 0) \
            or abs(p.sum() - 1.0) > 1e-9:
        raise ValueError(f"probabilities: expected {len(outcomes.OUTCOMES)} non-negative values "
                         f"summing to 1, got {p}")
    o = np.array([k == true_class for k in outcomes.OUTCOMES], dtype=np.float64)
    return float(np.sum((p - o) ** 2))


__all__ = [
    "COVERAGE_LEVELS",
    "DEFAULT_N_POINTS",
    "POSITION_TOLERANCE",
    "YAW_TOLERANCE",
    "brier_score",
    "energy_score",
    "errors_by_outcome",
    "final_error",
    "final_pose_coverage",
    "nlpd",
    "outcome_agreement",
    "point_distances",
    "pose_embedding",
    "pose_energy_score",
    "region_coverage",
    "trajectory_error",
    "wrap_angle",
    "yaw",
]
