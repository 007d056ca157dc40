"""`identify_friction_end_poses`: the engine's frictions fitted to pushes recorded by their start
and end only (the identified-MuJoCo row of the MIT experiment)."""

from __future__ import annotations

import numpy as np
import pytest

from pushrs import Trial, pushers, shapes
from pushrs.baselines.identify import (
    _resampled_finger,
    identify_friction_end_poses,
    replay_end_poses,
)
from pushrs.sim.params import PhysicsParams

BLOCK = shapes.prism([[0.04, 0.03], [-0.04, 0.03], [-0.04, -0.03], [0.04, -0.03]], 0.02,
                     name="block")
PROBE = pushers.sphere(0.00475)


def _pushes(offsets):
    """Two-pose pushes along +x into the block's -x face at these y offsets, 3 cm in 3.05 s (a
    duration no multiple of the physics step), their end poses to be filled in."""
    out = []
    b0 = np.array([0.3, 0.0, 0.01, 1, 0, 0, 0])
    for y in offsets:
        f = np.zeros((2, 7))
        f[:, 2], f[:, 3] = 0.01, 1.0
        f[:, 1] = y
        f[:, 0] = [0.3 - 0.04 - 0.00475 - 0.002, 0.3 - 0.04 - 0.00475 + 0.028]
        out.append(Trial(BLOCK, f, np.stack([b0, b0]), 3.05, pusher=PROBE))
    return out


def test_resampled_line_keeps_the_path():
    t = _pushes([0.01])[0]
    f = _resampled_finger(t, 0.1)
    assert len(f) == 31  # 3.05 s in 0.1 s steps, rounded: 30 intervals
    np.testing.assert_allclose(f[[0, -1]], t.finger_pose, atol=1e-15)
    np.testing.assert_allclose(np.diff(f[:, 0]), 0.03 / 30, rtol=1e-9)


@pytest.mark.slow
def test_fit_reproduces_pushes_the_engine_made():
    truth = PhysicsParams(object_density=7900.0, table_friction=0.4, finger_friction=0.15)
    trials = _pushes([0.0, 0.015, -0.02])
    ends = replay_end_poses(trials, truth)
    made = [Trial(t.shape, t.finger_pose, np.stack([t.object_pose[0], e]), t.dt,
                  pusher=t.pusher) for t, e in zip(trials, ends)]
    # the pushes move and turn the block (an off-centre push turns it)
    assert np.all(ends[:, 0] - 0.3 > 0.015)
    assert abs(2 * np.arctan2(ends[1, 6], ends[1, 3])) > np.radians(2)
    fitted, record = identify_friction_end_poses(
        made, physics=PhysicsParams(object_density=7900.0), grid=(0.1, 0.2, 0.4, 0.8),
        return_record=True)
    assert record["error_m"] < 2e-4  # the end poses reproduced to 0.2 mm
    at_defaults = identify_friction_end_poses(
        made, physics=PhysicsParams(object_density=7900.0), grid=(0.5,), bounds=(0.3, 0.5),
        maxfev=1, return_record=True)[1]["error_m"]
    assert record["error_m"] < 0.5 * at_defaults
    again = replay_end_poses(made, fitted)
    np.testing.assert_allclose(again[:, :2], ends[:, :2], atol=5e-4)


def test_bad_settings():
    t = _pushes([0.0])
    with pytest.raises(ValueError, match="max_trials"):
        identify_friction_end_poses(t, max_trials=0)
    with pytest.raises(ValueError, match="grid"):
        identify_friction_end_poses(t, grid=(5.0,))
    with pytest.raises(ValueError, match="dataset"):
        identify_friction_end_poses([])
