"""Prediction error measures: E of Kopicki et al. eq. 15, the final-pose error, outcome agreement."""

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


__all__ = [
    "DEFAULT_N_POINTS",
    "errors_by_outcome",
    "final_error",
    "outcome_agreement",
    "point_distances",
    "trajectory_error",
]
