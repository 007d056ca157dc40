"""The experts' joint vectors: frames and consistency between learning and prediction."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pushrs import features, shapes


def _pose(xyz, rotvec):
    q = Rotation.from_rotvec(rotvec).as_quat()  # scalar last
    return np.array([*xyz, q[3], q[0], q[1], q[2]])


def _matrix(pose):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat([pose[4], pose[5], pose[6], pose[3]]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


def _log(m):
    return np.concatenate([m[:3, 3], Rotation.from_matrix(m[:3, :3]).as_rotvec()])


RNG = np.random.default_rng(3)
A0 = _pose([0.3, -0.1, 0.05], RNG.normal(size=3) * 0.5)
A1 = _pose([0.31, -0.09, 0.05], RNG.normal(size=3) * 0.5)
B0 = _pose([0.4, 0.0, 0.03], [0.1, -0.2, 1.0])
B1 = _pose([0.405, 0.002, 0.031], [0.12, -0.2, 1.05])
AP = _pose([0.37, -0.02, 0.05], [0.0, 1.2, 0.3])
BP = _pose([0.38, -0.02, 0.05], [0.0, 1.2, 0.3])


def test_global_condition_matches_matrix_algebra():
    y = features.global_condition(A0, A1, B0)[0]
    ma, ma1, mb = _matrix(A0), _matrix(A1), _matrix(B0)
    finger_in_object = _log(np.linalg.inv(mb) @ ma)
    finger_motion = _log(np.linalg.inv(mb) @ (ma1 @ np.linalg.inv(ma)) @ mb)
    np.testing.assert_allclose(y[:6], finger_in_object, atol=1e-12)
    np.testing.assert_allclose(y[6:12], _log(mb), atol=1e-12)
    np.testing.assert_allclose(y[12:], finger_motion, atol=1e-12)


def test_local_condition_matches_matrix_algebra():
    y = features.local_condition(A0, A1, AP, BP)[0]
    ma, ma1, map_, mbp = _matrix(A0), _matrix(A1), _matrix(AP), _matrix(BP)
    np.testing.assert_allclose(y[:6], _log(np.linalg.inv(map_) @ mbp), atol=1e-12)
    motion = np.linalg.inv(mbp) @ (ma1 @ np.linalg.inv(ma)) @ mbp
    np.testing.assert_allclose(y[6:], _log(motion), atol=1e-12)


def test_local_offset_maps_object_motion_into_the_contact_frame():
    x = features.object_motion(B0, B1)[0]
    mb, mb1, mbp = _matrix(B0), _matrix(B1), _matrix(BP)
    np.testing.assert_allclose(x, _log(np.linalg.inv(mb) @ mb1), atol=1e-12)
    offset = features.local_offset(B0, BP)[0]
    from pushrs import se3

    z = se3.log(se3.express(se3.exp(x), offset))
    world_motion = mb1 @ np.linalg.inv(mb)
    np.testing.assert_allclose(z, _log(np.linalg.inv(mbp) @ world_motion @ mbp), atol=1e-12)


def test_gravity_representation_has_height_and_up_vector():
    y = features.global_condition(A0, A1, B0, "gravity")[0]
    assert y.shape == (features.global_cond_dim("gravity"),)
    mb = _matrix(B0)
    np.testing.assert_allclose(y[3], B0[2])
    np.testing.assert_allclose(y[4:7], mb[:3, :3].T @ [0, 0, 1], atol=1e-12)


def test_unknown_representation():
    with pytest.raises(ValueError, match="representation"):
        features.global_condition(A0, A1, B0, "nope")


def _random_proximity(n, rng):
    from pushrs.geometry import Proximity

    normal = rng.normal(size=(n, 3))
    normal[0] = [0.0, 0.0, 1.0]  # world up along the normal: the degenerate branch
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    opt = rng.normal(size=(n, 3)) * 0.05 + [0.4, 0.0, 0.03]
    return Proximity(distance=rng.normal(size=n) * 0.01, finger_point=opt + 0.01 * normal,
                     object_point=opt, normal=normal)


@pytest.mark.parametrize("representation", ["gravity", "paper", "heading"])
@pytest.mark.parametrize("pusher", ["sphere", "rod", "plate"])
def test_step_inputs_batch_equals_the_numpy_functions(representation, pusher):
    from pushrs import pushers
    from pushrs.geometry import local_frames

    p = {"sphere": pushers.sphere(0.01), "rod": pushers.rod(0.008, 0.05),
         "plate": pushers.plate(0.04, 0.01)}[pusher]
    rng = np.random.default_rng(5)
    n = 12
    a = np.array([_pose(rng.normal(size=3) * 0.1, rng.normal(size=3)) for _ in range(n)])
    a1 = np.array([_pose(x[:3] + rng.normal(size=3) * 0.01, rng.normal(size=3)) for x in a])
    a1[1] = a[1]  # a finger at rest: the motion direction is zero
    b = np.array([_pose(rng.normal(size=3) * 0.1, rng.normal(size=3)) for _ in range(n)])
    prox = _random_proximity(n, rng)
    ap, bp = local_frames(prox, a1[:, :3] - a[:, :3])
    sym = shapes.preset("box").symmetries() if representation == "heading" else None
    got = features.step_inputs_batch(a, a1, b, prox, representation, p, sym)
    gy = features.global_condition(a, a1, b, representation, p, sym)
    go = features.global_offset(b, representation, a, sym)
    ly = features.local_condition(a, a1, ap, bp)
    lo = features.local_offset(b, bp)
    assert gy.shape == (n, features.global_cond_dim(representation, p))
    for i, inp in enumerate(got):
        np.testing.assert_allclose(inp.global_y, gy[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(inp.local_y, ly[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(inp.local_offset, lo[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(inp.global_offset, go[i], rtol=0, atol=1e-12)
    if representation != "heading":
        np.testing.assert_array_equal(go, np.tile([0, 0, 0, 1, 0, 0, 0], (n, 1)))


def test_step_inputs_batch_names_bad_input():
    from pushrs import _core

    rng = np.random.default_rng(1)
    prox = _random_proximity(2, rng)
    a = np.array([A0, A0])
    with pytest.raises(ValueError, match="representation"):
        features.step_inputs_batch(a, a, a, prox, "euler")
    with pytest.raises(ValueError, match="b: expected 2 rows"):
        features.step_inputs_batch(a, a, a[:1], prox)
    bad = a.copy()
    bad[1, 3:] = [2.0, 0, 0, 0]
    with pytest.raises(ValueError, match="row 1"):
        features.step_inputs_batch(a, a, bad, prox)
    with pytest.raises(ValueError, match="axes"):
        _core.step_features(a, a, a, prox.finger_point, prox.object_point, prox.normal,
                            "gravity", [3])
