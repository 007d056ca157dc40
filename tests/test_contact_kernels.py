"""The hard contact constraint (push_out, contact_constraint) and cross-validated bandwidths."""

import numpy as np
import pytest

import pushrs
from pushrs import experiments, shapes
from pushrs.geometry import proximity_query
from pushrs.predictor import CONTACT_TOLERANCE, PAPER_CONFIG, PushPredictor, cv_bandwidth, push_out

IDENT = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def box_query():
    return proximity_query(shapes.as_shape("box"), 0.015)


def _depth(query, finger, poses):
    return -query.query(np.repeat(finger[None], len(poses), axis=0), poses).distance


def test_push_out_moves_a_penetrated_object_horizontally_to_the_allowed_depth(box_query):
    pose = IDENT.copy()
    pose[2] = 0.05
    # A finger sphere whose centre sits just inside the object's side at mid-height, and one
    # well clear of it.
    probe = np.array([[x, 0.0, 0.05, 1, 0, 0, 0] for x in np.linspace(0.0, 0.3, 301)])
    d = box_query.query(probe, np.repeat(pose[None], len(probe), axis=0)).distance
    x_touch = probe[np.argmin(np.abs(d)), 0]
    finger = np.array([x_touch - 0.006, 0.0, 0.05, 1, 0, 0, 0])
    clear = np.array([x_touch + 0.05, 0.0, 0.05, 1, 0, 0, 0])
    poses = np.repeat(pose[None], 2, axis=0)
    assert _depth(box_query, finger, poses[:1])[0] > 0.005
    for allowed in (0.0, 0.0015):
        fixed, moved = push_out(box_query, finger, poses, allowed)
        assert moved.tolist() == [True, True]
        assert np.all(_depth(box_query, finger, fixed) <= allowed + CONTACT_TOLERANCE + 1e-9)
        # Only the horizontal position changed, away from the finger, by about the excess.
        np.testing.assert_array_equal(fixed[:, 2:], poses[:, 2:])
        assert np.all(fixed[:, 0] < pose[0])
        excess = _depth(box_query, finger, poses[:1])[0] - allowed
        np.testing.assert_allclose(pose[0] - fixed[:, 0], excess, rtol=0.05)
    fixed, moved = push_out(box_query, clear, poses, 0.0)
    assert not moved.any()
    np.testing.assert_array_equal(fixed, poses)


def test_push_out_of_one_pose_equals_its_row_of_a_batch(box_query):
    # One pose takes push-out's scalar path, several the array code: the same numbers.
    rng = np.random.default_rng(3)
    finger = np.array([0.02, 0.0, 0.05, 1, 0, 0, 0])
    poses = np.repeat(IDENT[None], 12, axis=0)
    poses[:, :2] = rng.normal(scale=0.03, size=(12, 2))
    poses[:, 2] = 0.05
    angle = rng.uniform(-np.pi, np.pi, 12)
    poses[:, 3], poses[:, 6] = np.cos(angle / 2), np.sin(angle / 2)
    for allowed in (0.0, 0.0015):
        fixed, moved = push_out(box_query, finger, poses, allowed)
        assert 0 < moved.sum() < len(poses)
        for k in range(len(poses)):
            one, m = push_out(box_query, finger, poses[k:k + 1], allowed)
            np.testing.assert_array_equal(one[0], fixed[k])
            assert m[0] == moved[k]


def test_push_out_leaves_an_object_pressed_straight_down(box_query):
    pose = IDENT.copy()
    top = np.array([[0.0, 0.0, z, 1, 0, 0, 0] for z in np.linspace(0.0, 0.4, 401)])
    d = box_query.query(top, np.repeat(pose[None], len(top), axis=0)).distance
    z_touch = top[np.argmin(np.abs(d)), 2]
    finger = np.array([0.0, 0.0, z_touch - 0.005, 1, 0, 0, 0])
    fixed, moved = push_out(box_query, finger, pose[None], 0.0)
    assert not moved[0]
    np.testing.assert_array_equal(fixed[0], pose)


@pytest.fixture(scope="module")
def learn():
    return pushrs.sim.collect("polyflap", 5, seed=21, workers=1, progress=False)


def test_contact_constraint_keeps_the_finger_within_the_learned_depth(learn):
    base = PushPredictor(popsize=20, max_generations=15).fit(learn)
    trials = list(learn)[:3]
    worst = {}
    for cc in ("off", "rescore"):
        model = base.with_config(contact_constraint=cc)
        depths = [experiments.penetration_depth(learn.shape, t, model.predict_trajectory(
            learn.shape, t.object_pose[0], t.finger_pose, seed=k)) for k, t in enumerate(trials)]
        worst[cc] = max(depths)
    limit = base.contact_depth + 1e-4
    assert worst["rescore"] <= limit
    assert worst["off"] > limit  # without it the finger sinks into the predicted object


def test_contact_constraint_is_checked_and_defaults_to_rescore():
    assert PushPredictor().config.contact_constraint == "rescore"
    assert PushPredictor().config.bandwidth == "lcv"
    assert PushPredictor(**PAPER_CONFIG).config.contact_constraint == "off"
    assert PushPredictor(**PAPER_CONFIG).config.bandwidth == "silverman"
    with pytest.raises(ValueError, match="contact_constraint"):
        PushPredictor(contact_constraint="hard")


def test_cv_bandwidth_smooths_out_an_irrelevant_conditioning_dimension():
    rng = np.random.default_rng(3)
    n = 1500
    y_rel, y_irr = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    z = np.sin(3 * y_rel)[:, None] + 0.05 * rng.standard_normal((n, 6))
    samples = np.column_stack([y_rel, y_irr, z])
    silverman = np.asarray(pushrs.KernelDensity(samples, bandwidth="silverman").bandwidth)
    h = cv_bandwidth(samples, 2, held_out=200, block=0, neighbours=400)
    assert h.shape == (8,)
    ratio = h / silverman
    assert ratio[1] > 3 * ratio[0]  # z does not depend on y_irr: its kernel widens
    assert np.all(ratio[2:] < 1.0)  # the conditional is much narrower than z's marginal


def test_lcv_model_saves_and_loads(learn, tmp_path):
    data = learn
    model = PushPredictor(bandwidth="lcv", popsize=10, max_generations=5).fit(data)
    silverman = PushPredictor(bandwidth="silverman", popsize=10, max_generations=5).fit(data)
    assert not np.allclose(model._global.bandwidth, silverman._global.bandwidth)
    model.save(tmp_path / "m.npz")
    back = PushPredictor.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back._global.bandwidth, model._global.bandwidth)
    t = data[0]
    np.testing.assert_array_equal(
        back.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose[:8], seed=1),
        model.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose[:8], seed=1))
