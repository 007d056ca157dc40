"""The push world's physics: resting objects stay put, pushes move them, the finger tracks its line."""

import numpy as np
import pytest

import pushrs
from pushrs.geometry import quat_angle
from pushrs.outcomes import classify, outcome_counts
from pushrs.sim import FingerPath, PhysicsParams, TrialConfig, World, settle_object, simulate_push
from pushrs.sim.trials import _random_quat

#: Commanded-line tolerance of the issue ("within a few mm").
LINE_TOLERANCE = 0.003
#: Largest drift of an untouched object over a 10 s trial (issue 3: < 1 mm).
MAX_DRIFT = 0.001


def _settled(name, seed):
    """A settled pose of preset `name` dropped at (0.35, 0) from a seeded random orientation."""
    world = World(pushrs.shapes.preset(name))
    pose, info = settle_object(world, (0.35, 0.0), _random_quat(np.random.default_rng(seed)),
                               TrialConfig())
    assert info["settled"]
    return world, pose


def _segment_distance(points, a, b):
    a, b = np.asarray(a), np.asarray(b)
    ab = b - a
    s = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


@pytest.mark.parametrize("name,seed", [("polyflap", 0), ("polyflap", 3), ("box", 0),
                                       ("box", 1), ("polyflap-skewed-40", 2)])
def test_untouched_object_drifts_less_than_1mm_in_10s(name, seed):
    world, pose = _settled(name, seed)
    # The finger holds still far to the side of the object for the whole 10 s trial.
    park = (0.2, -0.25, 0.1)
    trial = simulate_push(name, pose, FingerPath(park, park), world=world)
    op = trial.object_pose
    assert trial.n_steps == 101 and trial.time[-1] == pytest.approx(10.0)
    assert not trial.meta["contact"]
    drift = np.linalg.norm(op[:, :3] - op[0, :3], axis=1).max()
    turn = np.degrees(quat_angle(op[:, 3:], op[0, 3:])).max()
    assert drift < MAX_DRIFT, f"{name}: drifted {drift * 1000:.3f} mm"
    assert turn < 0.1
    assert classify(op) == "none"


@pytest.mark.parametrize("name", ["polyflap", "box"])
def test_push_crossing_the_object_moves_it(name):
    world, pose = _settled(name, 1)
    z = 0.03
    a, b = (0.12, pose[1], z), (0.45, pose[1], z)  # straight through the object's centre
    trial = simulate_push(name, pose, FingerPath(a, b, t_start=0.5, duration=3.0), world=world)
    op = trial.object_pose
    moved = np.linalg.norm(op[-1, :3] - op[0, :3])
    assert trial.meta["contact"]
    assert trial.meta["max_contact_force"] > 0.01
    assert moved > 0.05, f"{name}: moved only {moved * 1000:.1f} mm"
    assert op[-1, 0] > op[0, 0] + 0.05  # pushed away from the arm, along +x
    assert classify(op) != "none"
    # The finger's closest distance computed from geometry alone agrees: it reached the object.
    assert trial.proximity.distance.min() < 0.002
    # And it still tracked its line under load.
    assert trial.meta["line_error_max"] < LINE_TOLERANCE
    assert _segment_distance(trial.finger_pose[:, :3], a, b).max() < LINE_TOLERANCE


@pytest.mark.parametrize("name", ["polyflap", "box"])
def test_push_missing_the_object_leaves_it_still(name):
    world, pose = _settled(name, 1)
    half = np.linalg.norm(world.shape.extent) / 2
    y = pose[1] + half + 0.05  # a parallel line beside the object
    a, b = (0.12, y, 0.03), (0.45, y, 0.03)
    trial = simulate_push(name, pose, FingerPath(a, b, t_start=0.5, duration=3.0), world=world)
    op = trial.object_pose
    assert not trial.meta["contact"]
    assert trial.proximity.distance.min() > 0.02
    assert np.linalg.norm(op[:, :3] - op[0, :3], axis=1).max() < MAX_DRIFT
    assert classify(op) == "none"
    assert np.linalg.norm(trial.finger_pose[-1, :3] - b) < LINE_TOLERANCE  # it did move


@pytest.fixture(scope="module")
def polyflap_data():
    """40 random polyflap trials with a fixed seed (about 5 s on one core)."""
    return pushrs.sim.collect("polyflap", 40, seed=1, workers=1, progress=False)


def test_random_trials_track_the_commanded_line(polyflap_data):
    box_trials = [pushrs.sim.run_trial("box", seed) for seed in (5, 6, 7)]
    for trial in box_trials + list(polyflap_data):
        path = trial.meta["path"]
        # meta: over every physics step; recomputed here from the recorded 0.1 s samples.
        assert trial.meta["tracking_error_max"] < LINE_TOLERANCE
        assert trial.meta["line_error_max"] <= trial.meta["tracking_error_max"] + 1e-12
        dist = _segment_distance(trial.finger_pose[:, :3], path["start"], path["end"])
        assert dist.max() < LINE_TOLERANCE
        assert np.linalg.norm(trial.finger_pose[-1, :3] - path["end"]) < LINE_TOLERANCE


def test_random_trial_follows_the_protocol(polyflap_data):
    config = TrialConfig()
    seeds = pushrs.sim.trial_seeds(1, 40)
    for seed, trial in zip(seeds, polyflap_data):
        m, path = trial.meta, trial.meta["path"]
        assert trial.n_steps == 101 and trial.dt == 0.1
        assert m["seed"] == seed and m["settled"]
        assert config.push_duration[0] <= path["duration"] <= config.push_duration[1]
        length = np.linalg.norm(np.subtract(path["end"], path["start"]))
        assert config.push_length[0] - 1e-9 <= length <= config.push_length[1] + 1e-9
        assert path["start"][2] == pytest.approx(path["end"][2])  # a horizontal push
        gap0 = trial.proximity.distance[0]
        assert config.start_distance[0] <= gap0 <= config.start_distance[1] + 0.01
        top = (trial.object_pose[0, 2] + np.abs(trial.shape.hull_points).max())
        assert 0.015 < path["start"][2] < top
        # The object was at rest in a stable pose when the push began.
        np.testing.assert_allclose(trial.object_pose[0], m["initial_object_pose"], atol=1e-12)


def test_polyflap_pushes_slide_and_sometimes_tilt_or_topple(polyflap_data):
    data = polyflap_data
    counts = outcome_counts(data)
    assert sum(counts.values()) == 40 and not data.failures
    assert counts["slide"] >= 10, counts
    assert counts["tilt"] + counts["topple"] >= 1, counts
    # Most pushes touch the object; a few aimed "near" it miss.
    contact = np.mean([t.meta["contact"] for t in data])
    assert 0.6 <= contact <= 1.0


def test_physics_parameters_reach_the_model():
    p = PhysicsParams(timestep=0.001, table_friction=0.7, finger_radius=0.02, object_mass=0.3,
                      solver="CG", iterations=30)
    world = World(pushrs.shapes.preset("box"), p)
    m = world.model
    assert m.opt.timestep == 0.001 and m.opt.iterations == 30
    assert m.opt.solver == 1  # mjSOL_CG
    assert m.body_mass[world.object_body] == pytest.approx(0.3)
    assert m.geom_size[world.fingertip_geom][0] == pytest.approx(0.02)
    obj_geoms = np.nonzero(m.geom_bodyid == world.object_body)[0]
    assert np.allclose(m.geom_friction[obj_geoms, 0], 0.7)
    # Density-based mass: 400 kg/m^3 x 16 x 5 x 12 cm.
    w2 = World(pushrs.shapes.preset("box"))
    assert w2.model.body_mass[w2.object_body] == pytest.approx(400 * 0.16 * 0.05 * 0.12)
    assert PhysicsParams.from_dict(p.to_dict()) == p


def test_only_the_fingertip_touches_the_object_and_nothing_touches_the_table_but_the_object():
    world = World(pushrs.shapes.preset("box"))
    m = world.model
    table = 0
    for g in range(m.ngeom):
        body = m.geom_bodyid[g]
        can_hit_object = any(
            (m.geom_contype[g] & m.geom_conaffinity[o]) or (m.geom_contype[o] & m.geom_conaffinity[g])
            for o in np.nonzero(m.geom_bodyid == world.object_body)[0])
        can_hit_table = bool((m.geom_contype[g] & m.geom_conaffinity[table])
                             or (m.geom_contype[table] & m.geom_conaffinity[g]))
        if body == world.object_body:
            assert can_hit_table
        elif g == world.fingertip_geom:
            assert can_hit_object and not can_hit_table
        elif g != table:
            assert not can_hit_object and not can_hit_table, m.geom(g).name


def test_ik_reaches_and_refuses():
    world = World(pushrs.shapes.preset("box"))
    target = np.array([0.3, 0.1, 0.05])
    q, res = world.solve_ik(target)
    assert res < 1e-4
    world.set_arm(q)
    np.testing.assert_allclose(world.fingertip_pose()[:3], target, atol=1e-4)
    with pytest.raises(ValueError, match="out of the arm's reach"):
        world.solve_path(np.array([[0.3, 0.0, 0.05], [1.2, 0.0, 0.05]]))
