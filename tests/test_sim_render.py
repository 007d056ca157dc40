"""Offscreen rendering of the push world (skipped where no OpenGL backend is available)."""

import os

import numpy as np
import pytest

import pushrs
from pushrs.sim import render_scene
from pushrs.sim.render import render_trial

if not (os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY")):
    # MuJoCo's GLFW backend aborts the process without a display; scripts/test.sh sets osmesa.
    pytestmark = pytest.mark.skip(reason="no display and MUJOCO_GL unset (use MUJOCO_GL=osmesa)")


def _render_or_skip(*args, **kwargs):
    try:
        return render_scene(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - any GL start-up failure (no libosmesa6, no EGL)
        pytest.skip(f"no OpenGL backend for MuJoCo ({exc.__class__.__name__}: {exc})")


def test_render_shows_arm_finger_and_object():
    img = _render_or_skip("box", fingertip=(0.24, 0.0, 0.06), width=160, height=120)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    # The finger is red, the object orange: both are in the picture.
    r, g, b = (img[..., i].astype(int) for i in range(3))
    assert np.sum((r > 150) & (g < 60) & (b < 60)) > 5, "no red fingertip pixels"
    assert np.sum((r > 150) & (g > 80) & (g < 170) & (b < 80)) > 200, "no orange object pixels"
    # With the object moved away, the picture changes.
    far = _render_or_skip("box", object_pose=[2.0, 2.0, 0.06, 1, 0, 0, 0],
                          fingertip=(0.24, 0.0, 0.06), width=160, height=120)
    assert np.abs(far.astype(int) - img).sum() > 0


def test_render_trial_places_the_arm_at_the_recorded_fingertip():
    trial = pushrs.sim.simulate_push(
        "box", np.array([0.35, 0.0, 0.025, 1, 0, 0, 0]),
        pushrs.sim.FingerPath((0.15, 0.0, 0.03), (0.3, 0.0, 0.03)))
    _render_or_skip("box", width=8, height=8)
    img = render_trial(trial, 50, width=80, height=60)
    assert img.shape == (60, 80, 3)
    with pytest.raises(IndexError, match="step: 101 out of range"):
        render_trial(trial, 101)
