"""LimitSurfacePredictor: closed-form cases, symmetry, the friction fit, and the real records."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_datasets import DATA, needs_data

from pushrs import Trial, pushers, shapes
from pushrs.limit_surface import LimitSurfacePredictor, footprint, planar_error

R = 0.00475
H = 0.013
RECT = shapes.prism([[0.05, 0.03], [-0.05, 0.03], [-0.05, -0.03], [0.05, -0.03]], H, name="r")


def _pose(x, y, theta):
    return np.array([x, y, H / 2, math.cos(theta / 2), 0, 0, math.sin(theta / 2)])


def _fingers(p0, p1):
    f = np.zeros((2, 7))
    f[:, :2] = [p0, p1]
    f[:, 2] = H / 2
    f[:, 3] = 1.0
    return f


def _trial(shape, b0, p0, p1, b1=None):
    b1 = b0 if b1 is None else b1
    return Trial(shape, _fingers(p0, p1), np.stack([b0, b1]), 1.0, pusher=pushers.sphere(R))


def _yaw(p):
    return 2 * math.atan2(p[6], p[3])


def _fitted(mu):
    return LimitSurfacePredictor(mu=mu).fit([_trial(RECT, _pose(0, 0, 0), [-0.06, 0], [0, 0])])


def test_push_through_the_centre_translates_without_turning():
    ls = _fitted(0.3)
    end = ls.predict_trajectory(RECT, _pose(0, 0, 0), _fingers([-0.05 - R, 0], [-0.01, 0]))[-1]
    # The probe ends touching the -x face: the object went 4 cm + R along x, nowhere else.
    np.testing.assert_allclose(end[:3], [0.04 + R, 0, H / 2], atol=2e-6)
    assert abs(_yaw(end)) < 1e-9


def test_mirror_image_pushes_turn_the_other_way():
    ls = _fitted(0.5)
    start = _pose(0.1, 0.2, 0.3)
    rot = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    ends = []
    for side in (1, -1):
        p0 = start[:2] + rot @ [-0.05 - R, side * 0.02]
        p1 = start[:2] + rot @ [0.0, side * 0.015]
        ends.append(ls.predict_trajectory(RECT, start, _fingers(p0, p1))[-1])
    local = [rot.T @ (e[:2] - start[:2]) for e in ends]
    assert _yaw(ends[0]) - 0.3 < -0.05  # pushed on the -x face at +y: turns clockwise,
    assert _yaw(ends[0]) - 0.3 == pytest.approx(-(_yaw(ends[1]) - 0.3), abs=1e-9)
    np.testing.assert_allclose(local[0] * [1, -1], local[1], atol=1e-9)


def test_friction_decides_between_sticking_and_sliding():
    start = _pose(0, 0, 0)
    fingers = _fingers([-0.05 - R, 0.02], [-0.02, 0.02])

    def contact_y(mu):  # where the probe touches the object at the end, in its frame
        end = _fitted(mu).predict_trajectory(RECT, start, fingers)[-1]
        th = _yaw(end)
        d = fingers[-1, :2] - end[:2]
        return -math.sin(th) * d[0] + math.cos(th) * d[1], th

    # High friction: the contact sticks; the probe rolls on the face as the object turns, which
    # moves the contact by R times the turn, and no more.
    y, th = contact_y(10.0)
    assert abs(th) > 0.1
    assert abs(y - 0.02) <= R * abs(th) + 1e-4
    # No friction: only the normal force, the face slides along the probe.
    y0, _ = contact_y(0.0)
    assert abs(y0 - 0.02) > 3 * (R * abs(th) + 1e-4)


def test_frictionless_point_force_moves_the_centre_along_the_normal():
    # With mu = 0 the wrench is the face normal's, so the twist at the centroid is
    # (f, r x f / rho^2): the centroid's velocity starts along the normal, +x here.
    ls = _fitted(0.0)
    end = ls.predict_trajectory(RECT, _pose(0, 0, 0), _fingers([-0.05 - R, 0.01],
                                                               [-0.05 - R + 0.001, 0.01]))[-1]
    assert end[0] > 9e-4 and abs(end[1]) < 2e-5 and _yaw(end) < 0


def test_centroid_off_the_frame_origin():
    # The same rectangle with its frame at a corner: the push through its centroid still
    # translates it, the object-frame origin carried along.
    corner = shapes.prism([[0.1, 0.06], [0, 0.06], [0, 0], [0.1, 0]], H, name="c")
    ls = _fitted(0.3)
    end = ls.predict_trajectory(corner, _pose(0, 0, 0), _fingers([-R, 0.03], [0.02, 0.03]))[-1]
    np.testing.assert_allclose(end[:2], [0.02 + R, 0], atol=2e-6)
    assert abs(_yaw(end)) < 1e-9


def test_fit_recovers_the_friction_of_its_own_pushes():
    truth = _fitted(0.4)
    rng = np.random.default_rng(1)
    trials = []
    for _ in range(30):
        th, off = rng.uniform(-math.pi, math.pi), rng.uniform(-0.025, 0.025)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        b0 = _pose(*rng.uniform(-0.1, 0.1, 2), th)
        f = _fingers(b0[:2] + rot @ [-0.05 - R, off],
                     b0[:2] + rot @ [-0.05 - R + 0.03, off + rng.uniform(-0.01, 0.01)])
        b1 = truth.predict_trajectory(RECT, b0, f)[-1]
        trials.append(Trial(RECT, f, np.stack([b0, b1]), 1.0, pusher=pushers.sphere(R)))
    ls = LimitSurfacePredictor().fit(trials)
    assert ls.mu == pytest.approx(0.4, abs=0.01)
    assert ls.fit_error < 1e-4


def test_footprint_and_errors():
    np.testing.assert_allclose(sorted(map(tuple, footprint(shapes.box(0.1, 0.06, 0.02)))),
                               [(-0.05, -0.03), (-0.05, 0.03), (0.05, -0.03), (0.05, 0.03)])
    with pytest.raises(RuntimeError, match="not fitted"):
        LimitSurfacePredictor().predict_trajectory(RECT, _pose(0, 0, 0), _fingers([0, 0], [1, 0]))
    with pytest.raises(ValueError, match="mu"):
        LimitSurfacePredictor(mu=-1)
    plate = Trial(RECT, _fingers([-0.06, 0], [0, 0]), np.stack([_pose(0, 0, 0)] * 2), 1.0,
                  pusher=pushers.plate(0.05, 0.01))
    with pytest.raises(ValueError, match="point pusher"):
        LimitSurfacePredictor().fit([plate])
    with pytest.raises(ValueError, match="finger_poses"):
        _fitted(0.2).predict_trajectories(RECT, np.zeros((2, 7)), np.zeros((3, 2, 7)))
    d, a = planar_error(_pose(0, 0, 3.1), _pose(0.003, 0.004, -3.1))
    assert d[0] == pytest.approx(0.005) and a[0] == pytest.approx(2 * math.pi - 6.2)


@needs_data
def test_close_to_the_files_ellipsoid_with_their_friction():
    from pushrs import datasets

    data = datasets.mit_push_eval(DATA / "motion_model_eval_logs" /
                                  "abs_ellip2_quadratic_v10.mat")
    ls = LimitSurfacePredictor(mu=data.config["mu"]).fit(data)
    b = np.stack([t.object_pose[0] for t in data])
    f = np.stack([t.finger_pose for t in data])
    d, a = planar_error(ls.predict_trajectories(data.shape, b, f)[:, -1],
                        datasets.model_end_poses(data))
    # Zhou's ellipsoid was fitted on the object's force-torque data, ours integrates a uniform
    # pressure: on this ellipse they agree to a fraction of a millimetre (docs/real-data.md).
    assert d.mean() < 1e-3 and np.degrees(a.mean()) < 1.0
