"""E of eq. 15, the final-pose error and outcome agreement, against closed forms."""

import numpy as np
import pytest

from pushrs import metrics, shapes


def _still(t: int) -> np.ndarray:
    pose = np.zeros((t, 7))
    pose[:, 3] = 1.0
    return pose


def test_identical_trajectories_have_zero_error():
    shape = shapes.preset("box")
    pose = _still(20)
    assert metrics.trajectory_error(shape, pose, pose) == 0.0
    assert metrics.final_error(shape, pose, pose) == 0.0


def test_translation_error_is_the_offset():
    shape = shapes.preset("polyflap")
    true, pred = _still(11), _still(11)
    pred[1:, 0] = 0.03  # 3 cm off from t = 1 on
    assert metrics.trajectory_error(shape, true, pred) == pytest.approx(0.03, rel=1e-12)


def test_error_averages_over_steps_after_the_first():
    shape = shapes.preset("box")
    true, pred = _still(5), _still(5)
    pred[4, 2] = 0.04  # only the last of the 4 steps t = 1..4 is off
    assert metrics.trajectory_error(shape, true, pred) == pytest.approx(0.01, rel=1e-12)
    assert metrics.final_error(shape, true, pred) == pytest.approx(0.04, rel=1e-12)


def test_rotation_error_matches_independent_points():
    shape = shapes.preset("box")
    true, pred = _still(2), _still(2)
    angle = 0.3
    pred[1, 3:] = [np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]  # yaw by 0.3 rad
    pts = shape.sample_points(metrics.DEFAULT_N_POINTS, np.random.default_rng(7))
    c, s = np.cos(angle), np.sin(angle)
    rotated = pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    expected = np.linalg.norm(rotated - pts, axis=1).mean()
    assert metrics.trajectory_error(shape, true, pred, seed=7) == pytest.approx(expected, 1e-12)


def test_outcome_agreement_counts_matches():
    still = _still(30)
    moved = _still(30)
    moved[10:, 0] = np.linspace(0, 0.1, 20)
    assert metrics.outcome_agreement([still, moved], [still, moved]) == 1.0
    assert metrics.outcome_agreement([still, moved], [still, still]) == 0.5


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((3, 6)), "pred_pose"),
        (np.full((4, 7), np.nan), "pred_pose"),
    ],
)
def test_bad_poses_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        metrics.trajectory_error(shapes.preset("box"), _still(4), bad)


def test_length_mismatch_is_an_error():
    with pytest.raises(ValueError, match="pred_pose"):
        metrics.trajectory_error(shapes.preset("box"), _still(4), _still(5))


def test_bad_point_count():
    with pytest.raises(ValueError, match="n_points"):
        metrics.trajectory_error(shapes.preset("box"), _still(4), _still(4), n_points=0)
