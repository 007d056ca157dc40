"""Renders of a trial with its prediction: non-blank, the solid object and the ghost where their
poses put them (checked against the camera's projection), the ghost following its pose."""

import os

import numpy as np
import pytest

import pushrs
from pushrs import render
from pushrs.sim.world import World

W, H = 240, 180


def orange(img):
    """Pixels of the solid object."""
    return (img[..., 0] > 150) & (img[..., 1] > 70) & (img[..., 1] < 170) & (img[..., 2] < 90)


def blue(img):
    """Pixels of the ghost (translucent blue fill or outline)."""
    b = img[..., 2].astype(int)
    return (b - img[..., 0] > 60) & (b - img[..., 1] > 25)


def _dilate(mask, n):
    out = mask.copy()
    for _ in range(n):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


@pytest.fixture(name="box_trial", scope="module")
def fixture_box_trial():
    """A made-up trial: an upright box at rest, the finger sliding towards its end along -x."""
    box = pushrs.shapes.preset("box")
    t = 5
    obj = np.tile([0.35, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0], (t, 1))
    finger = np.tile([0.50, 0.0, 0.03, 1.0, 0.0, 0.0, 0.0], (t, 1))
    finger[:, 0] -= np.linspace(0, 0.04, t)
    if not (os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY")):
        pytest.skip("no display and MUJOCO_GL unset")
    trial = pushrs.Trial(box, finger, obj, 0.1)
    try:
        render.trial(trial, step=0, width=16, height=12)
    except Exception as exc:  # noqa: BLE001 - any GL start-up failure (no libosmesa6, no EGL)
        pytest.skip(f"no OpenGL backend for MuJoCo ({exc.__class__.__name__}: {exc})")
    return trial


def _centroid(mask):
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()])


def _camera(trial):
    cam = render.frame_camera(trial)
    cam.distance = 0.7
    return cam


def _shifted(trial, dy):
    pred = trial.object_pose.copy()
    pred[:, 1] += dy
    return pred


def test_render_is_not_blank_and_shows_the_object_where_its_pose_says(box_trial):
    cam = _camera(box_trial)
    img = render.trial(box_trial, step=-1, width=W, height=H, camera=cam, caption=False)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 20, "a blank picture"
    solid = orange(img)
    assert solid.sum() > 300
    world = World(box_trial.shape)
    expected = render.project(box_trial.object_pose[-1:, :3], world, cam, W, H)[0]
    assert np.linalg.norm(_centroid(solid) - expected) < 12
    # The finger (red) is in the picture too, near its projected position.
    red = (img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)
    tip = render.project(box_trial.finger_pose[-1:, :3], world, cam, W, H)[0]
    assert red.sum() > 10 and np.linalg.norm(_centroid(red) - tip) < 15


def test_ghost_pixels_follow_the_predicted_pose(box_trial):
    cam = _camera(box_trial)
    world = World(box_trial.shape)
    centres = []
    for dy in (0.12, 0.22):
        pred = _shifted(box_trial, dy)
        img = render.trial(box_trial, pred, step=-1, width=W, height=H, camera=cam,
                           caption=False)
        ghost = blue(img)
        assert ghost.sum() > 200, "no ghost pixels"
        found = _centroid(ghost)
        expected = render.project(pred[-1:, :3], world, cam, W, H)[0]
        assert np.linalg.norm(found - expected) < 12
        centres.append(found)
        # The simulated object did not move: still orange at its own place.
        assert np.linalg.norm(_centroid(orange(img)) -
                              render.project(box_trial.object_pose[-1:, :3], world, cam, W,
                                             H)[0]) < 12
    # Moving the ghost 10 cm moves its pixels by about the projected distance.
    moved = np.linalg.norm(centres[1] - centres[0])
    exp = render.project(np.array([[0.35, 0.12, 0.06], [0.35, 0.22, 0.06]]), world, cam, W, H)
    assert abs(moved - np.linalg.norm(exp[1] - exp[0])) < 8 and moved > 20


def test_ghost_is_outlined_where_the_solid_object_hides_it(box_trial):
    cam = _camera(box_trial)
    plain = render.trial(box_trial, step=-1, width=W, height=H, camera=cam, caption=False)
    # A ghost exactly at the simulated pose: its outline is drawn on the object's silhouette.
    same = render.trial(box_trial, box_trial.object_pose, step=-1, width=W, height=H,
                        camera=cam, caption=False)
    outline = np.all(same == render.OUTLINE_RGB, axis=-1)
    assert outline.sum() > 50
    # The outline runs along the solid object's silhouette (where the picture changes when the
    # object is taken away).
    away = box_trial.object_pose.copy()
    away[:, :2] += 2.0
    gone = pushrs.Trial(box_trial.shape, box_trial.finger_pose, away, box_trial.dt)
    empty = render.trial(gone, step=-1, width=W, height=H, camera=cam, caption=False)
    silhouette = np.abs(plain.astype(int) - empty).max(axis=-1) > 40
    # (the rest is where the finger stands in front of the box: the outline is drawn over it)
    assert _dilate(silhouette, 2)[outline].mean() > 0.85
    assert np.linalg.norm(_centroid(outline) - _centroid(silhouette)) < 10


def test_video_frames_files_and_errors(box_trial, tmp_path):
    pred = _shifted(box_trial, 0.05)
    frames = render.trial(box_trial, pred, width=80, height=60, stride=2)
    assert frames.shape == (3, 60, 80, 3)  # samples 0, 2, 4
    assert render.save(frames, tmp_path / "v.gif") == str(tmp_path / "v.gif")
    assert (tmp_path / "v.gif").stat().st_size > 1000
    render.trial(box_trial, pred, out=tmp_path / "s.png", width=80, height=60)
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "s.png").shape == (60, 80, 3)
    with pytest.raises(ValueError, match="predicted_pose: expected shape"):
        render.trial(box_trial, pred[:3])
    with pytest.raises(ValueError, match="step: 5 out of range"):
        render.trial(box_trial, step=5)
    with pytest.raises(ValueError, match="out: expected a .png"):
        render.trial(box_trial, out=tmp_path / "x.bmp")
    with pytest.raises(TypeError, match="expected a pushrs.Trial"):
        render.trial("box")


def test_mp4_without_ffmpeg_falls_back_to_gif(box_trial, tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "imageio_ffmpeg" else real(name, *a))
    frames = np.zeros((2, 16, 16, 3), np.uint8)
    frames[1] = 255
    with pytest.warns(UserWarning, match="MP4 needs the imageio-ffmpeg package"):
        path = render.save(frames, tmp_path / "v.mp4")
    assert path == str(tmp_path / "v.gif") and os.path.exists(path)


def test_a_rod_trial_renders_with_its_rod(box_trial):
    rod = pushrs.pushers.rod(0.005, 0.1)
    trial = pushrs.Trial(box_trial.shape, box_trial.finger_pose, box_trial.object_pose,
                         box_trial.dt, pusher=rod)
    cam = _camera(box_trial)
    images = {}
    for name, t in (("sphere", box_trial), ("rod", trial)):
        img = render.trial(t, step=-1, width=W, height=H, camera=cam, caption=False)
        images[name] = (img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)
    # The 10 cm rod is drawn where the sphere was: more red pixels, and the worlds differ.
    assert images["rod"].sum() > images["sphere"].sum()
    still = pushrs.sim.render.render_trial(trial, -1, width=W, height=H)
    assert still.shape == (H, W, 3) and still.std() > 20
