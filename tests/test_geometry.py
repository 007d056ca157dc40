"""Quaternion helpers against MuJoCo's math; closest points and the local-frame convention."""

import mujoco
import numpy as np
import pytest

from pushrs import pushers, shapes
from pushrs.geometry import (
    Proximity,
    ProximityQuery,
    local_frames,
    mat_to_quat,
    quat_angle,
    quat_conj,
    quat_mul,
    quat_to_mat,
    transform_points,
)

RNG = np.random.default_rng(7)


def _unit(n):
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_helpers_match_mujoco():
    a, b = _unit(20), _unit(20)
    for qa, qb in zip(a, b):
        m = np.empty(9)
        mujoco.mju_quat2Mat(m, qa)
        np.testing.assert_allclose(quat_to_mat(qa), m.reshape(3, 3), atol=1e-12)
        ab = np.empty(4)
        mujoco.mju_mulQuat(ab, qa, qb)
        np.testing.assert_allclose(quat_mul(qa, qb), ab, atol=1e-12)
        neg = np.empty(4)
        mujoco.mju_negQuat(neg, qa)
        np.testing.assert_allclose(quat_conj(qa), neg, atol=1e-15)
    back = mat_to_quat(quat_to_mat(a))
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(back * a, axis=1)), 1.0, atol=1e-12)  # q or -q
    np.testing.assert_allclose(quat_angle(a, -a), 0.0, atol=1e-6)
    half_turn = np.array([0.0, 0.0, 0.0, 1.0])  # 180 degrees about z
    assert quat_angle(np.array([1.0, 0, 0, 0]), half_turn) == pytest.approx(np.pi)
    pose = np.r_[0.1, 0.2, 0.3, a[0]]
    pts = RNG.normal(size=(5, 3))
    out = np.empty(3)
    mujoco.mju_trnVecPose(out, pose[:3], pose[3:], pts[0])
    np.testing.assert_allclose(transform_points(pose, pts)[0], out, atol=1e-12)


def test_proximity_to_a_box_is_exact():
    q = ProximityQuery(shapes.box(0.2, 0.1, 0.1), 0.015)
    obj = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    # In front of the +x face, beyond the +x/+z edge, and pressed 2 mm into the face.
    centres = np.array([[0.2, 0.01, 0.05], [0.13, 0.0, 0.13], [0.113, 0.0, 0.05]])
    fp = np.c_[centres, np.tile([1.0, 0, 0, 0], (3, 1))]
    prox = q.query(fp, np.tile(obj, (3, 1)))
    edge = np.hypot(0.03, 0.03)
    np.testing.assert_allclose(prox.distance, [0.2 - 0.1 - 0.015, edge - 0.015, -0.002], atol=1e-6)
    np.testing.assert_allclose(prox.object_point, [[0.1, 0.01, 0.05], [0.1, 0, 0.1],
                                                   [0.1, 0, 0.05]], atol=1e-6)
    n_edge = np.array([1.0, 0, 1.0]) / np.sqrt(2)
    np.testing.assert_allclose(prox.normal, [[1, 0, 0], n_edge, [1, 0, 0]], atol=1e-6)
    # The finger's closest point is on its sphere, along -normal from the centre.
    np.testing.assert_allclose(prox.finger_point, centres - 0.015 * prox.normal, atol=1e-12)
    assert len(prox) == 3


def test_proximity_follows_the_object_pose():
    s = shapes.preset("polyflap")
    q = ProximityQuery(s, 0.015)
    rot = mat_to_quat(quat_to_mat(_unit(1)[0]))
    obj = np.r_[0.3, -0.1, 0.2, rot]
    finger_local = np.array([[0.3, 0.05, 0.1]])  # in the object frame
    finger_world = transform_points(obj, finger_local)
    d_world = q.query(np.r_[finger_world[0], 1, 0, 0, 0], obj).distance
    d_local = q.query(np.r_[finger_local[0], 1, 0, 0, 0], np.r_[0, 0, 0, 1, 0, 0, 0]).distance
    np.testing.assert_allclose(d_world, d_local, atol=1e-9)


def test_proximity_rejects_bad_inputs():
    q = ProximityQuery(shapes.preset("box"), 0.015)
    with pytest.raises(ValueError, match=r"finger_pose: expected shape \(T, 7\)"):
        q.query(np.zeros((2, 6)), np.zeros((2, 7)))
    with pytest.raises(ValueError, match="object_pose: expected 2 rows"):
        q.query(np.tile([0, 0, 0, 1, 0, 0, 0.0], (2, 1)), np.tile([0, 0, 0, 1, 0, 0, 0.0], (3, 1)))
    with pytest.raises(ValueError, match="finger_radius"):
        ProximityQuery(shapes.preset("box"), 0.0)


@pytest.mark.parametrize("pusher", [pushers.sphere(0.015), pushers.rod(0.01, 0.08),
                                    pushers.plate(0.06, 0.01)])
@pytest.mark.parametrize("shape", ["polyflap", "box"])
def test_one_row_queries_equal_the_array_code_bit_for_bit(pusher, shape):
    """A single row goes through a scalar fast path (sphere and rod): the same numbers as the
    same row queried among others, touching, apart and interpenetrating, and the same errors."""
    q = ProximityQuery(shapes.preset(shape), pusher)
    n = 300
    obj = np.hstack([RNG.normal(scale=0.02, size=(n, 3)), _unit(n)])
    fing = np.hstack([RNG.normal(scale=0.06, size=(n, 3)), _unit(n)])
    fing[::7, :3] = obj[::7, :3]  # the finger's centre at the object's origin (deep inside)
    batch = q.query(fing, obj)
    assert np.min(batch.distance) < 0 < np.max(batch.distance)
    assert (q._query_one(fing[0], obj[0]) is None) == (pusher.kind == "plate")
    for i in range(n):
        for a, b in ((fing[i], obj[i]), (fing[i:i + 1], obj[i:i + 1])):
            one = q.query(a, b)
            for name in ("distance", "finger_point", "object_point", "normal"):
                got, want = getattr(one, name), getattr(batch, name)[i:i + 1]
                assert got.shape == want.shape and np.array_equal(got, want), (name, i)
    bad = fing[0].copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="finger_pose: contains NaN"):
        q.query(bad, obj[0])
    with pytest.raises(ValueError, match=r"object_pose: expected shape \(T, 7\)"):
        q.query(fing[0], obj[0, :6])


def _prox(normals, fpts=None, opts=None):
    n = np.asarray(normals, float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    t = len(n)
    return Proximity(np.zeros(t), np.zeros((t, 3)) if fpts is None else fpts,
                     np.ones((t, 3)) if opts is None else opts, n)


def test_local_frames_follow_the_documented_convention():
    normals = RNG.normal(size=(50, 3))
    prox = _prox(normals, RNG.normal(size=(50, 3)), RNG.normal(size=(50, 3)))
    a_p, b_p = local_frames(prox, RNG.normal(size=(50, 3)))
    np.testing.assert_array_equal(a_p[:, :3], prox.finger_point)
    np.testing.assert_array_equal(b_p[:, :3], prox.object_point)
    np.testing.assert_array_equal(a_p[:, 3:], b_p[:, 3:])  # one rotation for both frames
    r = quat_to_mat(a_p[:, 3:])
    x, y, z = r[:, :, 0], r[:, :, 1], r[:, :, 2]
    np.testing.assert_allclose(z, prox.normal, atol=1e-12)  # z: the contact normal
    up = np.array([0.0, 0.0, 1.0])
    proj = up - (prox.normal @ up)[:, None] * prox.normal
    np.testing.assert_allclose(x, proj / np.linalg.norm(proj, axis=1, keepdims=True), atol=1e-9)
    np.testing.assert_allclose(np.cross(z, x), y, atol=1e-12)  # right-handed
    assert np.all(a_p[:, 3] >= 0)


def test_local_frames_fall_back_on_the_motion_direction_when_the_normal_is_vertical():
    prox = _prox([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, 1.0]])
    motion = np.array([[0, 1.0, 0.5], [1.0, 1.0, 0], [0, 0, 1.0], [0, 0, 0]])
    a_p, _ = local_frames(prox, motion)
    x = quat_to_mat(a_p[:, 3:])[:, :, 0]
    np.testing.assert_allclose(x[0], [0, 1, 0], atol=1e-12)  # motion projected off the normal
    np.testing.assert_allclose(x[1], [1 / np.sqrt(2), 1 / np.sqrt(2), 0], atol=1e-12)
    np.testing.assert_allclose(x[2], [1, 0, 0], atol=1e-12)  # motion along n: world x
    np.testing.assert_allclose(x[3], [1, 0, 0], atol=1e-12)  # no motion: world x
    with pytest.raises(ValueError, match=r"finger_motion_dir: expected shape \(4, 3\)"):
        local_frames(prox, np.zeros((3, 3)))


def test_proximity_rows_and_concatenation_round_trip():
    q = ProximityQuery(shapes.preset("box"), 0.01)
    fingers = np.array([[0.12, 0.0, 0.05, 1, 0, 0, 0], [0.0, 0.1, 0.06, 1, 0, 0, 0],
                        [0.05, 0.05, 0.2, 1, 0, 0, 0]], dtype=float)
    obj = np.tile([0.0, 0.0, 0.06, 1, 0, 0, 0], (3, 1))
    prox = q.query(fingers, obj)
    rows = [prox.row(i) for i in range(3)]
    assert all(len(r) == 1 for r in rows)
    np.testing.assert_array_equal(rows[1].normal, prox.normal[1:2])
    back = Proximity.concat(rows)
    for name in ("distance", "finger_point", "object_point", "normal"):
        np.testing.assert_array_equal(getattr(back, name), getattr(prox, name))


def test_push_out_is_parametrised_by_tolerance_and_threshold():
    from pushrs.model.contact import push_out

    q = ProximityQuery(shapes.preset("box"), 0.01)
    finger = np.array([0.075, 0.0, 0.06, 1, 0, 0, 0])  # the 1 cm sphere 1.5 cm into the box
    obj = np.array([[0.0, 0.0, 0.06, 1, 0, 0, 0]])
    assert abs(q.query(finger, obj[0]).distance[0] + 0.015) < 1e-9
    fixed, moved = push_out(q, finger, obj)
    assert moved[0] and abs(q.query(finger, fixed[0]).distance[0]) < 1e-6
    np.testing.assert_array_equal(fixed[0, 2:], obj[0, 2:])  # height and orientation kept
    # Allowed 2 cm: nothing to do; a threshold above any horizontal normal: never moved.
    assert not push_out(q, finger, obj, 0.02)[1][0]
    assert not push_out(q, finger, obj, min_horizontal=1.01)[1][0]
    loose, _ = push_out(q, finger, obj, tolerance=1e-3)
    assert q.query(finger, loose[0]).distance[0] >= -1e-3 - 1e-9
