"""Baselines: follow the finger, the kinematic replay with true and wrong physics, identification."""

import numpy as np
import pytest

from pushrs import baselines, metrics, pushers, sim
from pushrs.baselines import FollowPredictor, PhysicsPredictor, identify_friction
from pushrs.baselines.identify import _replay_error as replay_error
from pushrs.data import Trial
from pushrs.shapes import box, preset
from pushrs.sim import PhysicsParams
from pushrs.sim.replay import ReplayWorld, arm_can_follow, arm_replay, replay

R = 0.015


def _straight_push(shape, start_x, end_x, n=21, z=0.03, y=0.0):
    f = np.zeros((n, 7))
    f[:, 0] = np.linspace(start_x, end_x, n)
    f[:, 1] = y
    f[:, 2] = z
    f[:, 3] = 1.0
    return f


def _fitted_follow():
    shape = box(0.1, 0.1, 0.1)
    rest = np.tile([0.3, 0, 0.05, 1, 0, 0, 0], (2, 1))
    fingers = np.tile([0.1, 0, 0.05, 1, 0, 0, 0], (2, 1))
    return shape, FollowPredictor().fit([Trial(shape, fingers, rest, 0.1, finger_radius=R)])


def test_follow_pushes_the_box_ahead_of_the_finger_without_turning_it():
    shape, model = _fitted_follow()
    b = np.array([0.3, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])  # faces at x = 0.25 and 0.35
    fingers = _straight_push(shape, 0.15, 0.35, n=21)  # 1 cm per step; touches at x = 0.235
    poses = model.predict_trajectory(shape, b, fingers)
    assert poses.shape == (21, 7)
    # Before contact the box stays; after it, its near face rides on the sphere: x = finger + R + 5.
    expected_x = np.maximum(0.3, fingers[:, 0] + R + 0.05)
    np.testing.assert_allclose(poses[:, 0], expected_x, atol=1e-5)
    np.testing.assert_allclose(poses[:, 1:3], np.tile(b[1:3], (21, 1)), atol=1e-9)
    np.testing.assert_allclose(poses[:, 3:], np.tile(b[3:], (21, 1)), atol=0)
    d = sim_distance(shape, fingers, poses)
    assert d.min() > -1e-5


def sim_distance(shape, fingers, poses):
    from pushrs.geometry import proximity_query

    return proximity_query(shape, R).query(fingers, poses).distance


def test_follow_leaves_the_box_when_the_finger_retreats_or_passes_by():
    shape, model = _fitted_follow()
    b = np.array([0.3, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    back = _straight_push(shape, 0.24, 0.1)  # starting 5 mm into the box, then away
    poses = model.predict_trajectory(shape, b, back)
    assert poses[1, 0] == pytest.approx(0.3, abs=1e-9)  # next pose is already clear
    np.testing.assert_allclose(poses, np.tile(b, (len(back), 1)))
    past = _straight_push(shape, 0.15, 0.45, y=0.1)  # 3.5 cm beside the box
    np.testing.assert_allclose(model.predict_trajectory(shape, b, past), np.tile(b, (21, 1)))


def test_follow_moves_horizontally_only_over_an_edge_and_not_under_a_press_from_above():
    # A sphere 5 mm above the top face (z = 0.1) catches the top edge: the contact normal leans
    # up, yet the box only slides along +x (the table holds it), and the finger never sinks in.
    shape, model = _fitted_follow()
    b = np.array([0.3, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    fingers = _straight_push(shape, 0.2, 0.3, n=11, z=0.105)
    poses = model.predict_trajectory(shape, b, fingers)
    np.testing.assert_allclose(poses[:, 1:], np.tile(b[1:], (11, 1)), atol=1e-12)
    assert poses[-1, 0] > 0.3 + 0.04
    assert sim_distance(shape, fingers, poses).min() > -1e-5
    press = np.tile([0.3, 0.0, 0.13, 1.0, 0.0, 0.0, 0.0], (4, 1))
    press[:, 2] = [0.13, 0.12, 0.11, 0.105]  # down onto the top face: 1 cm into it at the end
    np.testing.assert_allclose(model.predict_trajectory(shape, b, press), np.tile(b, (4, 1)))


def test_follow_with_a_thin_rod_pushes_the_box_ahead_even_when_it_moves_past_its_radius():
    # A 5 mm rod moving 1.2 cm per sample: in one step its axis would end inside the box, where
    # the proximity query's normal (closest object point -> axis) turns over. Swept in sub-steps
    # of half its radius, the box rides ahead of it; the one-step rule pulled the box through
    # the rod and left it behind (the rod table's follow at 8.99 cm, worse than static).
    rod = pushers.rod(0.005, 0.1)
    shape = box(0.1, 0.1, 0.05)
    b = np.array([0.3, 0.0, 0.025, 1.0, 0.0, 0.0, 0.0])  # near face at x = 0.25
    fingers = _straight_push(shape, 0.15, 0.366, n=19, z=0.01)  # 1.2 cm per step
    fingers[:, 3:] = [0.0, 1.0, 0.0, 0.0]  # the rod frame: z down, the rod up from z = 0.01
    learn = [Trial(shape, fingers[:2], np.tile(b, (2, 1)), 0.1, pusher=rod)]
    poses = FollowPredictor().fit(learn).predict_trajectory(shape, b, fingers)
    np.testing.assert_allclose(poses[:, 0], np.maximum(0.3, fingers[:, 0] + 0.005 + 0.05),
                               atol=1e-5)
    np.testing.assert_allclose(poses[:, 1:], np.tile(b[1:], (19, 1)), atol=1e-9)
    from pushrs.geometry import proximity_query

    assert proximity_query(shape, rod).query(fingers, poses).distance.min() > -1e-5
    one_step = FollowPredictor(sweep=False).fit(learn).predict_trajectory(shape, b, fingers)
    assert one_step[-1, 0] < fingers[-1, 0]  # the old rule: the box ends behind the rod
    with pytest.raises(TypeError, match="sweep"):
        FollowPredictor(sweep=1)
    assert baselines.follow_half_width(pushers.plate(0.06, 0.01)) == pytest.approx(0.005)


def test_baselines_refuse_bad_input():
    shape, model = _fitted_follow()
    with pytest.raises(RuntimeError, match="fit"):
        FollowPredictor().predict_trajectory(shape, np.r_[0, 0, 0, 1, 0, 0, 0], np.zeros((3, 7)))
    with pytest.raises(ValueError, match="initial_object_pose"):
        model.predict_trajectory(shape, np.zeros(6), _straight_push(shape, 0, 1))
    with pytest.raises(ValueError, match="finger_pose"):
        model.predict_trajectory(shape, np.r_[0, 0, 0, 1, 0, 0, 0], np.zeros((3, 6)))
    with pytest.raises(ValueError, match="dataset"):
        FollowPredictor().fit([])
    with pytest.raises(ValueError, match="physics"):
        PhysicsPredictor(physics={"table_friction": 1.0})
    with pytest.raises(RuntimeError, match="fit"):
        PhysicsPredictor().predict_trajectory(shape, np.r_[0, 0, 0, 1, 0, 0, 0], np.zeros((3, 7)))
    with pytest.raises(ValueError, match="method"):
        baselines.physics_baseline("physics-gravity-x2", [])
    with pytest.raises(ValueError, match="object_com_offset"):
        PhysicsParams(object_com_offset=(0.0, 0.01))
    with pytest.raises(ValueError, match="dt"):
        replay(shape, np.r_[0.3, 0, 0.05, 1, 0, 0, 0], _straight_push(shape, 0, 1), 0.003)


@pytest.fixture(scope="module")
def family_trials():
    """10 random trials of each preset family (polyflap, box) in the true world."""
    return {fam: sim.collect(fam, 10, seed=11, workers=1, progress=False)
            for fam in ("polyflap", "box")}


@pytest.mark.slow
def test_replay_with_the_true_parameters_reproduces_the_trials(family_trials):
    # The ground-truth replay: the arm driven along the recorded path (the default), true physics,
    # against 10 trials of each family. Measured on these trials (mm, MuJoCo 4.1): polyflap mean
    # 0.56, median 0.44, max 2.5; box mean 0.74, median 0.31, max 2.8. The kinematic pusher gave
    # polyflap 1.32 (one fast impact at 7 mm) and box 0.70 on the same trials.
    for fam, data in family_trials.items():
        model = PhysicsPredictor().fit(data)
        assert model.replay == "arm"
        errors = [metrics.trajectory_error(t.shape, t.object_pose, model.predict_trajectory(
            t.shape, t.object_pose[0], t.finger_pose)) for t in data]
        assert model.kinematic_fallbacks == 0, fam
        assert np.mean(errors) < 1e-3, (fam, np.round(np.array(errors) * 1000, 3))
        assert np.median(errors) < 0.8e-3, (fam, np.round(np.array(errors) * 1000, 3))
        # Doubled friction is a different world: it must be further off on the same trials.
        wrong = baselines.physics_baseline("physics-friction-x2", data)
        wrong_errors = [metrics.trajectory_error(t.shape, t.object_pose, wrong.predict_trajectory(
            t.shape, t.object_pose[0], t.finger_pose)) for t in data]
        assert np.mean(wrong_errors) > 2 * np.mean(errors), fam


def test_arm_replay_is_deterministic_and_yields_at_impact(family_trials):
    # Trial 2 of the polyflap set is the fast impact the kinematic pusher replays worst (7 mm):
    # the arm's fingertip gives way there as the recorded one did.
    t = family_trials["polyflap"][2]
    arm = PhysicsPredictor().fit(family_trials["polyflap"])
    kin = PhysicsPredictor(replay="kinematic").fit(family_trials["polyflap"])
    a = arm.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose)
    np.testing.assert_array_equal(a, arm.predict_trajectory(t.shape, t.object_pose[0],
                                                            t.finger_pose))
    np.testing.assert_array_equal(a, arm_replay(t.shape, t.object_pose[0],
                                                           t.finger_pose, t.dt))
    k = kin.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose)
    e_arm = metrics.trajectory_error(t.shape, t.object_pose, a)
    e_kin = metrics.trajectory_error(t.shape, t.object_pose, k)
    assert e_arm < 0.5 * e_kin, (e_arm, e_kin)
    assert arm.kinematic_fallbacks == 0 and "arm" in repr(arm)


def test_paths_the_arm_cannot_follow_are_replayed_kinematically():
    shape = preset("box")
    learn = [Trial(shape, np.tile([0.1, 0, 0.05, 1, 0, 0, 0], (2, 1)),
                   np.tile([0.35, 0, 0.06, 1, 0, 0, 0], (2, 1)), 0.1, finger_radius=R)]
    b = np.r_[0.35, 0.0, 0.0501, 1.0, 0.0, 0.0, 0.0]
    far = _straight_push(shape, 0.2, 0.9, n=11)  # past the arm's reach (~0.6 m)
    model = PhysicsPredictor().fit(learn)
    np.testing.assert_array_equal(
        model.predict_trajectory(shape, b, far),
        PhysicsPredictor(replay="kinematic").fit(learn).predict_trajectory(shape, b, far))
    assert model.kinematic_fallbacks == 1
    world = model.arm_world(shape)
    assert not arm_can_follow(world, far)
    assert arm_can_follow(world, far[:3])
    with pytest.raises(ValueError, match="finger_pose"):
        arm_replay(shape, b, far, 0.1, world=world)
    # A rod must hang as the arm holds it: a tilted one is not the arm's.
    rod = pushers.rod(0.005, 0.1)
    rod_world = sim.World(shape, pusher=rod)
    path = _straight_push(shape, 0.2, 0.3, n=5)
    path[:, 3:] = rod_world.pusher_quat_for(path[:, :3])
    assert arm_can_follow(rod_world, path)
    tilted = path.copy()
    tilted[:, 3:] = [1.0, 0.0, 0.0, 0.0]
    assert not arm_can_follow(rod_world, tilted)
    assert arm_can_follow(sim.World(shape), tilted)  # a sphere's turn is nothing
    with pytest.raises(ValueError, match="replay"):
        PhysicsPredictor(replay="mocap")
    with pytest.raises(ValueError, match="passes"):
        PhysicsPredictor(passes=3)
    with pytest.raises(ValueError, match="passes"):
        arm_replay(shape, b, far[:3], 0.1, passes=0)
    with pytest.raises(ValueError, match="replay"):
        baselines.physics_baseline("physics-mass-x2", learn, replay="arm2")


def test_replays_in_worker_processes_are_the_serial_replays_bit_for_bit(family_trials):
    # PhysicsPredictor.predict_trajectories replays trials in a process pool (the experiments'
    # physics rows): each trial exactly as predict_trajectory, the kinematic fallbacks of the
    # workers counted in the caller's predictor.
    data = family_trials["box"][:3]
    t0 = data[0]
    init = np.array([t.object_pose[0] for t in data])
    fingers = np.array([t.finger_pose for t in data])
    # One path past the arm's reach: a worker replays it kinematically.
    fingers[2] = _straight_push(t0.shape, 0.2, 0.9, n=len(t0.finger_pose))
    serial = baselines.physics_baseline("physics-friction-x2", data)
    want = np.stack([serial.predict_trajectory(t0.shape, init[k], fingers[k]) for k in range(3)])
    assert serial.kinematic_fallbacks == 1
    model = baselines.physics_baseline("physics-friction-x2", data)
    np.testing.assert_array_equal(model.predict_trajectories(t0.shape, init, fingers), want)
    np.testing.assert_array_equal(
        model.predict_trajectories(t0.shape, init, fingers, workers=2), want)
    with baselines.replay_pool(2) as pool:
        for _ in range(2):  # the second call reuses the workers' worlds
            np.testing.assert_array_equal(
                model.predict_trajectories(t0.shape, init, fingers, executor=pool), want)
    assert model.kinematic_fallbacks == 4
    assert model.predict_trajectories(t0.shape, init[:0], fingers[:0]).shape == (
        0, fingers.shape[1], 7)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="workers"):
            model.predict_trajectories(t0.shape, init, fingers, workers=bad)
    with pytest.raises(ValueError, match="initial_object_poses"):
        model.predict_trajectories(t0.shape, init[0], fingers)
    with pytest.raises(ValueError, match="finger_poses"):
        model.predict_trajectories(t0.shape, init, fingers[:2])
    with pytest.raises(ValueError, match="seeds"):
        model.predict_trajectories(t0.shape, init, fingers, seeds=[1])
    bad_pose = init.copy()
    bad_pose[1, 0] = np.nan
    with pytest.raises(ValueError, match="initial_object_pose"):
        model.predict_trajectories(t0.shape, bad_pose, fingers, workers=2)
    with pytest.raises(RuntimeError, match="not fitted"):
        PhysicsPredictor().predict_trajectories(t0.shape, init, fingers)


def test_mis_specified_engines_change_the_model_as_named():
    shape = preset("box")
    learn = [Trial(shape, np.tile([0.1, 0, 0.05, 1, 0, 0, 0], (2, 1)),
                   np.tile([0.35, 0, 0.06, 1, 0, 0, 0], (2, 1)), 0.1, finger_radius=R)]
    true = ReplayWorld(shape).model
    body = true.body("object").id
    com = baselines.physics_baseline("physics-com-1cm", learn).world(shape).model
    np.testing.assert_allclose(com.body_ipos[body] - true.body_ipos[body], [0.01, 0, 0])
    assert com.body_mass[body] == pytest.approx(true.body_mass[body])
    heavy = baselines.physics_baseline("physics-mass-x2", learn).world(shape).model
    assert heavy.body_mass[body] == pytest.approx(2 * true.body_mass[body])
    slip = baselines.physics_baseline("physics-friction-x0.5", learn).world(shape).model
    geoms = [g for g in range(true.ngeom) if true.geom_bodyid[g] == body]
    np.testing.assert_allclose(slip.geom_friction[geoms, 0], 0.5 * true.geom_friction[geoms, 0])
    pusher = slip.body("pusher").id
    pusher_geoms = [g for g in range(slip.ngeom) if slip.geom_bodyid[g] == pusher]
    assert len(pusher_geoms) == 1
    assert slip.geom_size[pusher_geoms[0], 0] == pytest.approx(R)
    np.testing.assert_allclose(slip.geom_pos[pusher_geoms[0]], 0, atol=1e-12)
    assert slip.geom_friction[pusher_geoms[0], 0] == pytest.approx(0.15)
    # The arm world moves the centre of mass the same way (default: unchanged).
    arm = sim.World(shape, PhysicsParams(object_com_offset=(0.0, 0.01, 0.0))).model
    arm_true = sim.World(shape).model
    np.testing.assert_allclose(arm.body_ipos[arm.body("object").id]
                               - arm_true.body_ipos[arm_true.body("object").id], [0, 0.01, 0])


def test_identified_friction_fits_better_than_its_grid_and_a_wrong_guess(family_trials):
    data = family_trials["box"]
    fitted, record = identify_friction(data, max_trials=2, grid=(0.1, 1.6), maxfev=8,
                                       return_record=True)
    assert isinstance(fitted, PhysicsParams)
    assert (fitted.table_friction, fitted.finger_friction) == (
        record["table_friction"], record["finger_friction"])
    assert record["trials"] == 2 and record["evaluations"] <= 1 + 4 + 8
    wrong = [metrics.trajectory_error(t.shape, t.object_pose, replay(
        t.shape, t.object_pose[0], t.finger_pose, t.dt,
        physics=PhysicsParams(table_friction=1.6, finger_friction=1.6)), seed=k)
        for k, t in enumerate(data[:2])]
    assert record["error_m"] < np.mean(wrong)
    with pytest.raises(ValueError, match="max_trials"):
        identify_friction(data, max_trials=0)
    with pytest.raises(ValueError, match="grid"):
        identify_friction(data, grid=(5.0,))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            identify_friction(data, workers=bad)
    # Replayed by two worker processes: the same replays, the same fit.
    assert identify_friction(data, max_trials=2, grid=(0.1, 1.6), maxfev=8,
                             return_record=True, workers=2) == (fitted, record)


def test_frictions_changed_in_place_replay_as_a_world_built_with_them(family_trials):
    # identify_friction's workers change a world's frictions in place instead of compiling a
    # new one for every (table, finger): the model's numbers and every replay must be the same.
    for fam, data in family_trials.items():
        t = data[2]
        model = baselines.physics_baseline("physics-friction-x2", data)
        model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose)  # builds its world
        for table, finger in ((0.2828, 0.8), (0.5, 0.3)):
            model.set_friction(table, finger)
            fresh = PhysicsPredictor(model.physics).fit(data)
            np.testing.assert_array_equal(
                model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose),
                fresh.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose))
            np.testing.assert_array_equal(model.arm_world(t.shape).model.geom_friction,
                                          fresh.arm_world(t.shape).model.geom_friction)
            assert (model.physics.table_friction, model.physics.finger_friction) == (
                table, finger), fam
    with pytest.raises(ValueError, match="friction"):
        model.set_friction(-1.0, 0.3)


def test_the_friction_race_finds_the_full_grids_best_cell_with_fewer_replays(family_trials):
    # The grid is raced: cells whose partial E already exceeds the best complete cell's mean
    # stop early. Its best cell must be the full grid's, found by brute force here.
    data = family_trials["box"]
    grid = (0.1, 0.4, 1.6)
    base = PhysicsParams()
    full = {(a, b): np.mean([replay_error(data[:5], base, "arm", a, b, k)
                             for k in range(5)]) for a in grid for b in grid}
    want = min((e, a, b) for (a, b), e in full.items())
    records = [identify_friction(data, max_trials=5, grid=grid, maxfev=2, return_record=True,
                                 workers=workers)[1] for workers in (1, 2)]
    assert records[0] == records[1]
    record = records[0]
    assert record["grid_best"] == [want[1], want[2]], (record, want)
    assert record["evaluations"] <= 1 + 9 + 2
    # Not every cell was replayed on all five trials (the given values' five, two Nelder-Mead
    # evaluations' ten, at most 45 of the grid's: 47 in all when this was written).
    assert record["replays"] < 5 + 10 + 45, record


@pytest.mark.parametrize("cls, method", [("RegressionPredictor", "regression"),
                                         ("StaticPredictor", "static")])
def test_regression_and_static_classes_predict_as_the_method(cls, method):
    from pushrs import Dataset, PushPredictor

    data = Dataset.load(str(__import__("pathlib").Path(__file__).parent / "fixtures"
                            / "dataset-v1.npz"))
    model = getattr(baselines, cls)(popsize=12, max_generations=5).fit(data)
    same = PushPredictor(method=method, popsize=12, max_generations=5).fit(data)
    t = data[1]
    np.testing.assert_array_equal(
        model.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose, seed=3),
        same.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose, seed=3))
    shared = getattr(baselines, cls).sharing(same)
    assert shared.n_samples == same.n_samples and shared.model.config.method == method
