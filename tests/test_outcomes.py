"""Outcome classes of object trajectories: none, slide, tilt, topple."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pushrs.outcomes import OUTCOMES, classify, outcome_counts, tilt_angles


def _traj(xyz, rotvecs):
    q = Rotation.from_rotvec(rotvecs).as_quat()  # scalar last
    return np.c_[xyz, q[:, 3], q[:, :3]]


T = 101
REST = np.tile([0.35, 0.0, 0.05], (T, 1))
S = np.linspace(0, 1, T)[:, None]
NO_TURN = np.zeros((T, 3))


def _about(axis, degrees):
    return np.radians(degrees)[:, None] * np.asarray(axis, float)[None, :]


def test_still_object_is_none():
    jitter = REST + np.random.default_rng(0).normal(scale=1e-4, size=(T, 3))
    assert classify(_traj(jitter, NO_TURN)) == "none"


def test_translation_and_yaw_are_slides():
    assert classify(_traj(REST + S * [0.1, 0.02, 0], NO_TURN)) == "slide"
    assert classify(_traj(REST, _about([0, 0, 1], np.linspace(0, 30, T)))) == "slide"
    # A slide of an object resting on a tilted face: yaw about world z after an initial tilt.
    base = Rotation.from_rotvec([0.6, 0.2, 0.0])
    rots = [(Rotation.from_rotvec([0, 0, a]) * base).as_rotvec() for a in np.linspace(0, 1, T)]
    assert classify(_traj(REST, np.array(rots))) == "slide"


def test_lean_and_return_is_tilt():
    lean = 20 * np.sin(np.pi * S[:, 0])
    assert classify(_traj(REST, _about([0, 1, 0], lean))) == "tilt"
    assert tilt_angles(_traj(REST, _about([0, 1, 0], lean))).max() == pytest.approx(20, abs=0.01)


def test_ending_on_another_face_is_topple():
    over = np.linspace(0, 90, T)
    assert classify(_traj(REST + S * [0.05, 0, 0], _about([1, 0, 0], over))) == "topple"


def test_thresholds_and_counts():
    small = _traj(REST + S * [0.003, 0, 0], NO_TURN)
    assert classify(small) == "none"
    assert classify(small, still_distance=0.001) == "slide"

    class Tr:
        def __init__(self, p):
            self.object_pose = p

    trials = [Tr(small), Tr(_traj(REST, _about([0, 1, 0], np.linspace(0, 90, T))))]
    assert outcome_counts(trials) == {"none": 1, "slide": 0, "tilt": 0, "topple": 1}
    assert tuple(outcome_counts([])) == OUTCOMES


def test_malformed_trajectories_are_refused():
    with pytest.raises(ValueError, match=r"object_pose: expected shape \(T >= 2, 7\)"):
        classify(np.zeros((1, 7)))
    with pytest.raises(ValueError, match="NaN"):
        classify(np.full((3, 7), np.nan))
