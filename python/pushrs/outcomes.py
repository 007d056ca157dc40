"""Qualitative outcome of a push from the object's trajectory: none, slide, tilt or topple."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any

import numpy as np

from pushrs.geometry import quat_angle, quat_to_mat

__all__ = [
    "OUTCOMES",
    "STILL_ANGLE_DEG",
    "STILL_DISTANCE",
    "TILT_ANGLE_DEG",
    "TOPPLE_ANGLE_DEG",
    "class_probabilities",
    "classify",
    "outcome_counts",
]

#: The labels `classify` returns, from least to most disruptive.
OUTCOMES = ("none", "slide", "tilt", "topple")
#: Below this displacement (m) of the object's origin the object counts as not moved: well above
#: the solver's resting creep (~microns), below any deliberate push.
STILL_DISTANCE = 0.005
#: Below this rotation (degrees) the object counts as not rotated.
STILL_ANGLE_DEG = 2.0
#: The object tilted when its initial up axis leaned by more than this (degrees) at some time:
#: more than resting-contact wobble, less than any real lift of an edge.
TILT_ANGLE_DEG = 5.0
#: The object toppled when its initial up axis ends more than this (degrees) from world up: it
#: came to rest on another face (faces of boxes and polyflaps differ by >= 45 degrees).
TOPPLE_ANGLE_DEG = 45.0


def _check(object_pose: Any) -> np.ndarray:
    p = np.asarray(object_pose, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 7 or p.shape[0] < 2:
        raise ValueError(f"object_pose: expected shape (T >= 2, 7), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("object_pose: contains NaN or infinite values")
    return p


def tilt_angles(object_pose: np.ndarray) -> np.ndarray:
    """(T,) angle in degrees between world up and the object's initial up axis at each time.

    The initial up axis is the object-frame direction that points up at t = 0; a slide (any
    rotation about world z) keeps it vertical.
    """
    p = _check(object_pose)
    rot = quat_to_mat(p[:, 3:] / np.linalg.norm(p[:, 3:], axis=1, keepdims=True))
    up0 = rot[0].T @ np.array([0.0, 0.0, 1.0])  # object frame
    up_t = rot @ up0  # world
    return np.degrees(np.arccos(np.clip(up_t[:, 2], -1.0, 1.0)))


def classify(
    object_pose: Any,
    *,
    still_distance: float = STILL_DISTANCE,
    still_angle_deg: float = STILL_ANGLE_DEG,
    tilt_angle_deg: float = TILT_ANGLE_DEG,
    topple_angle_deg: float = TOPPLE_ANGLE_DEG,
) -> str:
    """Classify an object trajectory.

    In order: "topple" if the initial up axis ends more than `topple_angle_deg` from world up (the
    object settled on another face); "tilt" if it leaned more than `tilt_angle_deg` at some time
    (and came back); "none" if the origin never moved more than `still_distance` and the
    orientation never turned more than `still_angle_deg` from the initial one; "slide" otherwise.

    Args:
        object_pose: (T, 7) object poses [x, y, z, qw, qx, qy, qz], T >= 2.
        still_distance, still_angle_deg, tilt_angle_deg, topple_angle_deg: thresholds (m, degrees).

    Returns:
        One of OUTCOMES.

    Raises:
        ValueError: for a malformed `object_pose`.
    """
    p = _check(object_pose)
    tilt = tilt_angles(p)
    if tilt[-1] > topple_angle_deg:
        return "topple"
    if tilt.max() > tilt_angle_deg:
        return "tilt"
    moved = np.linalg.norm(p[:, :3] - p[0, :3], axis=1).max()
    q = p[:, 3:] / np.linalg.norm(p[:, 3:], axis=1, keepdims=True)
    turned = np.degrees(quat_angle(q, q[0])).max()
    if moved < still_distance and turned < still_angle_deg:
        return "none"
    return "slide"


def outcome_counts(trials: Iterable[Any], **thresholds: float) -> dict[str, int]:
    """Number of trials of each outcome: {"none": n, "slide": n, "tilt": n, "topple": n}.

    Args:
        trials: a `pushrs.Dataset` or any iterable of objects with `.object_pose` (T, 7).
        **thresholds: passed on to `classify`.
    """
    c = Counter(classify(t.object_pose, **thresholds) for t in trials)
    return {k: int(c.get(k, 0)) for k in OUTCOMES}


def class_probabilities(trajectories: Iterable[Any], **thresholds: float) -> dict[str, float]:
    """The fraction of trajectories (each (T, 7)) of each outcome class, e.g. of trajectories
    drawn from a predictive distribution: {"none": p, "slide": p, "tilt": p, "topple": p}.

    Raises:
        ValueError: for no trajectories or a malformed one.
    """
    labels = [classify(t, **thresholds) for t in trajectories]
    if not labels:
        raise ValueError("trajectories: expected at least one trajectory, got none")
    c = Counter(labels)
    return {k: c.get(k, 0) / len(labels) for k in OUTCOMES}
