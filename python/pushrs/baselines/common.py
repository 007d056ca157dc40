"""Input checks shared by the baselines."""

from __future__ import annotations

import math

import numpy as np

from pushrs import pushers
from pushrs.data import validate_poses


def learning_trials(dataset) -> list:
    trials = list(dataset)
    if not trials:
        raise ValueError("dataset: expected at least one trial, got none")
    return trials


def one_pusher(trials) -> pushers.Pusher:
    """The one pusher of ``trials`` (a sphere of ``finger_radius`` for format-1 data)."""
    pusher = trials[0].pusher
    if any(t.pusher != pusher for t in trials):
        raise ValueError("dataset: expected one pusher for all trials")
    return pusher


def one_dt(trials) -> float:
    dt = float(trials[0].dt)
    if any(not math.isclose(float(t.dt), dt) for t in trials):
        raise ValueError("dataset: expected one sampling interval dt for all trials")
    return dt


def check_inputs(initial_object_pose, finger_pose) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(initial_object_pose, dtype=np.float64)
    if b.shape != (7,) or not np.all(np.isfinite(b)):
        raise ValueError(f"initial_object_pose: expected 7 finite numbers, got shape {b.shape}")
    fingers = validate_poses("finger_pose", finger_pose, min_rows=1)
    return b, fingers
