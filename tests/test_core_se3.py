"""pushrs.se3 against MuJoCo's quaternion functions and an independent NumPy computation."""

import mujoco
import numpy as np
import pytest

from pushrs import se3


def rodrigues(r):
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def quat2mat(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def random_poses(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.hstack([rng.normal(size=(n, 3)), q])


def random_motions(rng, n, max_angle=np.pi - 1e-3):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0, max_angle, size=(n, 1))
    return np.hstack([rng.normal(size=(n, 3)), axis * ang])


def to_mat(p):
    m = np.eye(4)
    m[:3, :3] = quat2mat(p[3:])
    m[:3, 3] = p[:3]
    return m


def same_rotation(qa, qb):
    return min(np.abs(qa - qb).max(), np.abs(qa + qb).max())


def test_exp_matches_rodrigues_and_mujoco():
    rng = np.random.default_rng(0)
    v = random_motions(rng, 50)
    p = se3.exp(v)
    assert p.shape == (50, 7)
    for vi, pi in zip(v, p):
        assert np.allclose(quat2mat(pi[3:]), rodrigues(vi[3:]), atol=1e-12)
        assert np.allclose(pi[:3], vi[:3], atol=0)
        assert pi[3] >= 0


def test_log_inverts_exp_and_handles_sign():
    rng = np.random.default_rng(1)
    v = random_motions(rng, 50)
    assert np.allclose(se3.log(se3.exp(v)), v, atol=1e-10)
    p = se3.exp(v)
    flipped = p.copy()
    flipped[:, 3:] *= -1
    assert np.allclose(se3.log(flipped), v, atol=1e-10)
    poses = random_poses(rng, 100)
    m = se3.log(poses)
    assert np.all(np.linalg.norm(m[:, 3:], axis=1) <= np.pi + 1e-12)
    for pi, mi in zip(poses, m):
        assert np.allclose(quat2mat(pi[3:]), rodrigues(mi[3:]), atol=1e-10)


def test_compose_inverse_relative_match_mujoco():
    rng = np.random.default_rng(2)
    a = random_poses(rng, 20)
    b = random_poses(rng, 20)
    c = se3.compose(a, b)
    inv = se3.inverse(a)
    rel = se3.relative(a, b)
    for i in range(20):
        pos, quat = np.zeros(3), np.zeros(4)
        mujoco.mju_mulPose(pos, quat, a[i, :3], a[i, 3:], b[i, :3], b[i, 3:])
        assert np.allclose(c[i, :3], pos, atol=1e-12)
        assert same_rotation(c[i, 3:], quat) < 1e-12
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, a[i, 3:], b[i, 3:])
        assert same_rotation(c[i, 3:], q) < 1e-12
        mujoco.mju_negPose(pos, quat, a[i, :3], a[i, 3:])
        assert np.allclose(inv[i, :3], pos, atol=1e-12)
        assert same_rotation(inv[i, 3:], quat) < 1e-12
        want = np.linalg.inv(to_mat(a[i])) @ to_mat(b[i])
        assert np.allclose(to_mat(rel[i]), want, atol=1e-10)
    ident = se3.compose(a, inv)
    assert np.allclose(ident[:, :3], 0, atol=1e-12)
    assert np.allclose(np.abs(ident[:, 3]), 1, atol=1e-12)


def test_express_and_transform_points():
    rng = np.random.default_rng(3)
    m = random_poses(rng, 10)
    lf = random_poses(rng, 10)
    e = se3.express(m, lf)
    for i in range(10):
        want = np.linalg.inv(to_mat(lf[i])) @ to_mat(m[i]) @ to_mat(lf[i])
        assert np.allclose(to_mat(e[i]), want, atol=1e-10)
    pts = rng.normal(size=(5, 3))
    out = se3.transform_points(m[0], pts)
    assert np.allclose(out, pts @ quat2mat(m[0, 3:]).T + m[0, :3], atol=1e-12)


def test_rank_and_broadcast():
    rng = np.random.default_rng(4)
    a = random_poses(rng, 4)
    assert se3.exp(np.zeros(6)).shape == (7,)
    assert se3.log(a[0]).shape == (6,)
    assert se3.compose(a[0], a[1]).shape == (7,)
    c = se3.compose(a[0], a)
    assert c.shape == (4, 7)
    assert np.allclose(c[2], se3.compose(a[0], a[2]))
    assert se3.exp([[0.0, 0, 0, 0, 0, 0]]).shape == (1, 7)


def test_small_quaternion_deviation_is_normalised():
    p = np.array([0, 0, 0, 1 + 1e-5, 0, 0, 0])
    assert np.allclose(se3.inverse(p), [0, 0, 0, 1, 0, 0, 0], atol=1e-15)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: se3.exp(np.zeros((3, 5))), r"v: expected shape \(N, 6\)"),
        (lambda: se3.log(np.zeros((2, 7))), r"p\[0\]: expected a unit quaternion"),
        (lambda: se3.inverse([0, 0, 0, 2.0, 0, 0, 0]), "a: expected a unit quaternion"),
        (lambda: se3.exp([np.nan, 0, 0, 0, 0, 0]), "v: expected finite values"),
        (lambda: se3.log(np.zeros((2, 2, 7))), r"p: expected shape \(N, 7\)"),
        (
            lambda: se3.compose(np.tile([0, 0, 0, 1.0, 0, 0, 0], (2, 1)),
                                np.tile([0, 0, 0, 1.0, 0, 0, 0], (3, 1))),
            "same number of rows",
        ),
        (lambda: se3.transform_points(np.zeros(6), np.zeros((2, 3))), r"pose: expected shape \(7,\)"),
        (lambda: se3.transform_points([0, 0, 0, 1.0, 0, 0, 0], np.zeros((2, 2))), "pts"),
    ],
)
def test_bad_inputs(call, match):
    with pytest.raises(ValueError, match=match):
        call()
