"""Issue 12's switches: memory of motion (``memory``) and the table-contact expert
(``table_expert``), on small synthetic trials whose answers are known."""

import numpy as np
import pytest

import pushrs
from pushrs import features, se3
from pushrs.predictor import PushPredictor

BOX = pushrs.shapes.preset("box")
HALF = np.asarray(pushrs.shapes.BOX_SIZE) / 2
STEPS = 20
SLIDE = 0.01  # metres per step along +y after the kick
FAST = {"popsize": 30, "max_generations": 30}


def _object(y0, moving: bool) -> np.ndarray:
    poses = np.zeros((STEPS, 7))
    poses[:, 0], poses[:, 2], poses[:, 3] = 0.5, HALF[2], 1.0
    poses[:, 1] = y0 + (SLIDE * np.arange(STEPS) if moving else 0.0)
    return poses


def _finger(y0, kick: bool) -> np.ndarray:
    """A finger against the box's -y face that (``kick``) pushes 1 cm and is then a metre away,
    or that stays a metre away throughout."""
    poses = np.zeros((STEPS, 7))
    poses[:, 3] = 1.0
    poses[:, 0], poses[:, 1], poses[:, 2] = 1.5, y0, HALF[2]
    if kick:
        poses[0, :3] = [0.5, y0 - HALF[1] - pushrs.data.DEFAULT_FINGER_RADIUS - 0.001, HALF[2]]
    return poses


def _trials():
    """Kicked boxes that slide on at 1 cm a step after the finger has gone (a world without
    friction), and boxes that stay put with the finger far away."""
    out = []
    for k in range(6):
        y0 = 0.02 * k
        out.append(pushrs.Trial(BOX, _finger(y0, True), _object(y0, True), 0.1))
        out.append(pushrs.Trial(BOX, _finger(y0, False), _object(y0, False), 0.1))
    return out


@pytest.fixture(scope="module")
def trials():
    return _trials()


@pytest.fixture(scope="module")
def memory_model(trials):
    return PushPredictor(memory="global", **FAST).fit(trials)


def test_previous_motion_is_the_recorded_step_and_zero_first():
    b = _object(0.0, True)
    prev = features.previous_motion(b)
    np.testing.assert_allclose(prev[0], 0.0)
    np.testing.assert_allclose(prev[1:, 1], SLIDE, atol=1e-12)
    np.testing.assert_allclose(prev[1:, [0, 2, 3, 4, 5]], 0.0, atol=1e-12)


def test_memory_keeps_a_moving_object_moving_after_the_finger_left(memory_model, trials):
    # The rest shortcut must not stop it: at step 1 the finger is a metre away, far beyond the
    # learnt rest distance, but the object moved in step 0.
    kicked = trials[0]
    poses, steps = memory_model.predict_trajectory(BOX, kicked.object_pose[0],
                                                   kicked.finger_pose, seed=1,
                                                   return_steps=True)
    assert steps[1].distance > memory_model.rest_distance + 0.5
    assert not any(s.skipped for s in steps)
    travelled = poses[-1, 1] - poses[0, 1]
    assert travelled > 0.5 * SLIDE * (STEPS - 1), travelled


def test_rest_shortcut_still_skips_a_resting_object(memory_model, trials):
    still = trials[1]
    poses, steps = memory_model.predict_trajectory(BOX, still.object_pose[0], still.finger_pose,
                                                   seed=1, return_steps=True)
    assert all(s.skipped for s in steps)
    np.testing.assert_allclose(poses, still.object_pose, atol=1e-12)


def test_predict_step_takes_the_previous_motion(memory_model, trials):
    b, a = trials[1].object_pose[0], trials[1].finger_pose[0]
    moving = np.array([0.0, SLIDE, 0.0, 0.0, 0.0, 0.0])
    step = memory_model.predict_step(BOX, b, a, a, seed=0, previous_motion=moving)
    assert not step.skipped
    assert step.motion[1] == pytest.approx(SLIDE, abs=0.3 * SLIDE)
    rest = memory_model.predict_step(BOX, b, a, a, seed=0)
    assert abs(rest.motion[1]) < 0.3 * SLIDE
    with pytest.raises(ValueError, match="previous_motion"):
        memory_model.predict_step(BOX, b, a, a, previous_motion=np.zeros(5))


def test_batched_rollouts_equal_one_at_a_time_with_both_switches(trials):
    model = PushPredictor(memory="expert", table_expert=True, **FAST).fit(trials)
    init = np.array([t.object_pose[0] for t in trials[:3]])
    fing = np.array([t.finger_pose for t in trials[:3]])
    batch = model.predict_trajectories(BOX, init, fing, seeds=[4, 5, 6])
    for k in range(3):
        one = model.predict_trajectory(BOX, init[k], fing[k], seed=[4, 5, 6][k])
        np.testing.assert_array_equal(batch[k], one)


@pytest.mark.parametrize("config", [{"memory": "global"}, {"memory": "expert"},
                                    {"table_expert": True},
                                    {"memory": "global", "table_expert": True}])
def test_save_load_keeps_the_switches(trials, tmp_path, config):
    model = PushPredictor(**config, **FAST).fit(trials)
    path = tmp_path / "model.npz"
    model.save(path)
    loaded = PushPredictor.load(path)
    assert loaded.config == model.config
    with np.load(path) as npz:
        assert ("memory_samples" in npz.files) == (config.get("memory") == "expert")
        assert ("table_samples" in npz.files) == bool(config.get("table_expert"))
    kicked = trials[0]
    a = model.predict_trajectory(BOX, kicked.object_pose[0], kicked.finger_pose, seed=2)
    b = loaded.predict_trajectory(BOX, kicked.object_pose[0], kicked.finger_pose, seed=2)
    np.testing.assert_array_equal(a, b)


def test_a_model_without_the_switches_is_still_a_version_2_file(trials, tmp_path):
    """... in a representation a version-2 reader knows; a "heading" model is version 4, and
    version 5 with the local linear conditional (the default)."""
    import json

    path = tmp_path / "model.npz"
    config = {**FAST, "representation": "gravity", "local_linear": None}
    PushPredictor(**config).fit(trials).save(path)
    with np.load(path) as npz:
        meta = json.loads(bytes(npz["meta"]).decode())
        assert sorted(npz.files) == ["global_samples", "local_samples", "meta"]
    assert meta["format_version"] == 2
    assert "memory" not in meta["config"] and "table_expert" not in meta["config"]
    assert PushPredictor.load(path).config == PushPredictor(**config).config
    PushPredictor(**{**FAST, "local_linear": None}).fit(trials).save(path)
    with np.load(path) as npz:
        meta = json.loads(bytes(npz["meta"]).decode())
    assert meta["format_version"] == 4 and meta["config"]["representation"] == "heading"
    assert "local_linear" not in meta["config"]
    assert len(meta["symmetries"]) == len(trials[0].shape.symmetries())
    assert PushPredictor.load(path).config.local_linear is None
    PushPredictor(**FAST).fit(trials).save(path)
    with np.load(path) as npz:
        meta = json.loads(bytes(npz["meta"]).decode())
    assert meta["format_version"] == 5 and meta["config"]["local_linear"] == 1.0
    assert PushPredictor.load(path).config == PushPredictor(**FAST).config


def test_switches_are_checked_and_fixed_by_the_samples(memory_model):
    with pytest.raises(ValueError, match="memory"):
        PushPredictor(memory="velocity")
    with pytest.raises(ValueError, match="table_expert"):
        PushPredictor(table_expert="yes")
    with pytest.raises(ValueError, match="memory"):
        memory_model.with_config(memory=None)
    assert memory_model.with_config(method="global").config.memory == "global"


def _yawed(pose, yaw, shift):
    turn = np.array([shift[0], shift[1], 0.0, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return se3.compose(np.repeat(turn[None], len(pose), axis=0), pose)


def test_table_frame_of_a_box_standing_and_on_its_edge():
    b = _object(0.0, False)[:1]
    a = _finger(0.0, True)[:1]
    a1 = a.copy()
    a1[0, 1] += 0.01  # pushing along +y
    frames, cond = features.table_condition(BOX, b, a, a1)
    np.testing.assert_allclose(frames[0, :3], [0.5, 0.0, 0.0], atol=1e-9)
    # x along the push (+y world), so the box's depth lies along x and its width along y.
    np.testing.assert_allclose(cond[0, :3], [0.0, 0.0, HALF[2]], atol=2e-3)
    np.testing.assert_allclose(cond[0, 3:7], [HALF[1], -HALF[1], HALF[0], -HALF[0]], atol=1e-9)
    np.testing.assert_allclose(cond[0, 10:13], [0.01, 0.0, 0.0], atol=1e-12)
    # Tipped forward about the world x axis onto its +y bottom edge: the support is a line, and
    # the centre of mass lies behind that edge below the tipping angle atan(25 / 60) = 22.6
    # degrees and beyond it above.
    edge = np.array([0.5, HALF[1], 0.0])
    for deg, side in ((15, -1), (30, 1)):
        rot = se3.exp(np.array([[0.0, 0.0, 0.0, -np.deg2rad(deg), 0.0, 0.0]]))
        centre = edge + se3.transform_points(rot[0], np.array([[0.0, -HALF[1], HALF[2]]]))[0]
        tipped = np.hstack([centre, rot[0, 3:]])[None]
        frames, cond = features.table_condition(BOX, tipped, a, a1)
        np.testing.assert_allclose(frames[0, :3], edge, atol=1e-9)
        assert cond[0, 3] - cond[0, 4] < 1e-9  # no extent along the push: an edge
        assert np.sign(cond[0, 0]) == side, (deg, cond[0, 0])


def test_table_condition_ignores_where_on_the_table_and_which_way():
    b, a = _object(0.0, False)[:1], _finger(0.0, True)[:1]
    a1 = a.copy()
    a1[0, :2] += [0.004, 0.01]
    _, cond = features.table_condition(BOX, b, a, a1)
    yaw, shift = 2.1, (0.3, -0.7)
    _, moved = features.table_condition(BOX, _yawed(b, yaw, shift), _yawed(a, yaw, shift),
                                        _yawed(a1, yaw, shift))
    np.testing.assert_allclose(moved, cond, atol=1e-9)


def test_table_features_are_the_motion_in_the_table_frame(trials):
    kicked = trials[0]
    joint = features.table_features(kicked)
    assert joint.shape == (STEPS - 1, features.TABLE_COND_DIM + features.MOTION_DIM)
    frames, _ = features.table_condition(BOX, kicked.object_pose[:-1], kicked.finger_pose[:-1],
                                         kicked.finger_pose[1:])
    world = se3.compose(kicked.object_pose[1:], se3.inverse(kicked.object_pose[:-1]))
    np.testing.assert_allclose(joint[:, -6:], se3.log(se3.express(world, frames)), atol=1e-9)
