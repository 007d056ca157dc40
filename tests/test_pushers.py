"""Pushers: specs and bad input, the arm carrying each, proximity and frames, the representation,
datasets and models recording them, and files of the format before pushers (tests/data)."""

import ast
import json
import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import pushrs
from pushrs import features, pushers, se3, shapes, sim
from pushrs.geometry import ProximityQuery, local_frames, quat_angle, quat_to_mat
from pushrs.sim.world import World

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "data")
ROD = pushers.rod(0.005, 0.1)
PLATE = pushers.plate(0.06, 0.01)
ALL = [pushers.sphere(0.015), ROD, PLATE]


def _yaw(deg):
    """[w, x, y, z] turns about world z by `deg` degrees: (...) -> (..., 4)."""
    a = np.radians(np.asarray(deg, dtype=np.float64))
    z = np.zeros_like(a)
    return np.stack([np.cos(a / 2), z, z, np.sin(a / 2)], axis=-1)


# ---------------------------------------------------------------------------- the value type


@pytest.mark.parametrize("pusher", ALL, ids=lambda p: p.kind)
def test_specs_and_dicts_round_trip(pusher):
    assert pushers.parse(pusher.spec) == pusher
    assert pushers.from_dict(json.loads(json.dumps(pusher.to_dict()))) == pusher
    assert hash(pushers.parse(pusher.spec)) == hash(pusher)


def test_named_sizes():
    assert ROD.params == {"radius": 0.005, "length": 0.1} and ROD.radius == 0.005
    assert PLATE.params == {"width": 0.06, "thickness": 0.01} and PLATE.radius is None
    assert pushers.parse(" Rod : 0.005 , 0.1 ") == ROD
    assert pushers.DEFAULT == pushers.sphere(0.015)
    assert (ROD.below, ROD.above) == (0.005, pytest.approx(0.105))
    assert (PLATE.below, PLATE.above) == (0.03, 0.03)


@pytest.mark.parametrize("spec, match", [
    ("cone:0.1", r"^pusher 'cone:0.1': unknown kind 'cone'"),
    ("rod:0.005", r"^pusher 'rod:0.005': a rod takes 2 sizes"),
    ("sphere:0.01,0.02", r"^pusher .*: a sphere takes 1 sizes"),
    ("sphere", r"^pusher 'sphere': a sphere takes 1 sizes"),
    ("rod:0,0.1", r"^pusher 'rod:0,0.1': rod radius must be a positive"),
    ("rod:0.005,-0.1", r"rod length must be a positive finite number in metres, got -0.1"),
    ("plate:nan,0.01", r"plate width must be a positive finite .* got nan"),
    ("plate:0.06,inf", r"plate thickness must be a positive finite .* got inf"),
    ("sphere:abc", r"sphere radius must be a number"),
])
def test_bad_specs_are_one_line_errors_naming_the_pusher(spec, match):
    with pytest.raises(ValueError, match=match) as info:
        pushers.parse(spec)
    assert "\n" not in str(info.value)


def test_bad_sizes_name_the_argument():
    with pytest.raises(ValueError, match=r"^radius: sphere radius must be a positive"):
        pushers.sphere(0.0)
    with pytest.raises(ValueError, match=r"^length: rod length"):
        pushers.rod(0.005, -1)
    with pytest.raises(ValueError, match=r"^thickness: plate thickness"):
        pushers.plate(0.06, float("nan"))
    with pytest.raises(ValueError, match=r"^kind: unknown pusher kind 'cone'"):
        pushers.Pusher("cone", (1.0,))
    with pytest.raises(ValueError, match=r"^pusher: a rod has sizes radius, length"):
        pushers.from_dict({"kind": "rod", "radius": 0.005})
    with pytest.raises(ValueError, match=r"^pusher: unknown kind"):
        pushers.from_dict({"kind": "cone"})


def test_no_import_circle_between_geometry_and_shapes():
    def imported(name):
        with open(os.path.join(HERE, "..", "python", "pushrs", f"{name}.py")) as f:
            tree = ast.parse(f.read())
        out = set()
        for node in tree.body:  # module level: what runs on import (not TYPE_CHECKING blocks)
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        return out

    assert "pushrs.geometry" not in imported("shapes")
    assert "pushrs.shapes" not in imported("geometry")
    assert not {"pushrs.geometry", "pushrs.shapes"} & imported("rotations")
    assert not {"pushrs.geometry", "pushrs.shapes"} & imported("pushers")


# ---------------------------------------------------------------------------- files of format 1


@pytest.fixture(name="v1", scope="module")
def fixture_v1():
    return pushrs.Dataset.load(os.path.join(DATA, "dataset-v1.npz"))


def test_format_1_dataset_loads_as_a_15mm_sphere(v1):
    assert len(v1) == 2 and v1.shape == shapes.preset("box")
    assert v1.pusher == pushers.sphere(0.015)
    assert all(t.finger_radius == 0.015 for t in v1)


def test_format_1_model_loads_as_a_15mm_sphere():
    model = pushrs.PushPredictor.load(os.path.join(DATA, "model-v1.npz"))
    assert model.pusher == pushers.sphere(0.015) and model.finger_radius == 0.015
    assert model.n_samples == 200


def test_sphere_trials_features_frames_and_predictions_are_bit_identical_to_format_1(v1):
    old = np.load(os.path.join(DATA, "features-v1.npz"))
    # The same collection re-simulated: the sphere world did not change. The fixture was
    # simulated by MuJoCo 3; MuJoCo 4 changed the engine's arithmetic (and dropped geom_solmix),
    # so there a re-simulation can only match to within the engine's own change.
    again = sim.collect("box", 2, seed=11, workers=1, progress=False)
    if int(mujoco.__version__.split(".")[0]) < 4:
        assert all(a.equal(b) for a, b in zip(again, v1))
    else:
        for a, b in zip(again, v1):
            assert a.finger_pose.shape == b.finger_pose.shape
            assert np.abs(a.finger_pose[:, :3] - b.finger_pose[:, :3]).max() < 2e-3
    # Fields added to PhysicsParams since format 1 take their defaults: the same world.
    assert (sim.PhysicsParams.from_dict(again.physics)
            == sim.PhysicsParams.from_dict(v1.physics))
    g, lo = features.dataset_features(v1, "gravity")
    gp, _ = features.dataset_features(v1, "paper")
    assert np.array_equal(g, old["gravity_global"]) and np.array_equal(lo, old["local"])
    assert np.array_equal(gp, old["paper_global"])
    t = v1[0]
    assert np.array_equal(t.proximity.distance, old["proximity_distance"])
    assert np.array_equal(t.finger_contact_frame, old["finger_contact"])
    assert np.array_equal(t.object_contact_frame, old["object_contact"])
    model = pushrs.PushPredictor.load(os.path.join(DATA, "model-v1.npz"))
    t = v1[1]
    pred = model.predict_trajectory(v1.shape, t.object_pose[0], t.finger_pose[:40], seed=3)
    assert np.array_equal(pred, old["predicted"])


def test_new_files_are_format_2_and_record_the_pusher(tmp_path, v1):
    trials = [pushrs.Trial(v1.shape, t.finger_pose, t.object_pose, t.dt, pusher=ROD) for t in v1]
    data = pushrs.Dataset(trials)
    data.save(tmp_path / "rod.npz")
    meta = json.loads(np.load(tmp_path / "rod.npz")["metadata"].tobytes())
    assert meta["format_version"] == 2 == pushrs.data.SINGLE_SHAPE_FORMAT_VERSION
    assert meta["trials"][0]["pusher"] == {"kind": "rod", "radius": 0.005, "length": 0.1}
    back = pushrs.Dataset.load(tmp_path / "rod.npz")
    assert back.pusher == ROD and all(a.equal(b) for a, b in zip(back, data))
    assert back[0].finger_radius is None
    assert not back[0].equal(v1[0])  # same arrays, another pusher


def test_trial_pusher_arguments_are_checked(v1):
    t = v1[0]
    with pytest.raises(ValueError, match="^finger_radius: give either"):
        pushrs.Trial("box", t.finger_pose, t.object_pose, 0.1, finger_radius=0.01, pusher=ROD)
    with pytest.raises(ValueError, match="^pusher: expected a pushrs.pushers.Pusher"):
        pushrs.Trial("box", t.finger_pose, t.object_pose, 0.1, pusher="rod:0.005,0.1")
    assert pushrs.Trial("box", t.finger_pose, t.object_pose, 0.1,
                        finger_radius=0.02).pusher == pushers.sphere(0.02)


# ---------------------------------------------------------------------------- proximity, frames


BOX = shapes.box(0.10, 0.10, 0.10)
AT_ORIGIN = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])  # the box's centre 5 cm up
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # a half turn about x: the pusher frame's z world down


def test_rod_distance_and_normal_match_the_geometry():
    q = ProximityQuery(BOX, ROD)
    # The rod's lower end 2 cm up, its axis 3 cm from the box's -x face: gap 3 cm - radius.
    fingers = np.array([[-0.05 - d, 0.01, 0.02, *DOWN] for d in (0.03, 0.01, 0.003)])
    prox = q.query(fingers, np.tile(AT_ORIGIN, (3, 1)))
    np.testing.assert_allclose(prox.distance, [0.025, 0.005, -0.002], atol=1e-9)
    np.testing.assert_allclose(prox.normal, np.tile([-1.0, 0, 0], (3, 1)), atol=1e-9)
    np.testing.assert_allclose(prox.finger_point[:, 0], -0.05 - np.array([0.025, 0.005, -0.002]),
                               atol=1e-9)
    # The finger point lies on the rod's surface, between its lower end and the box's top.
    assert np.all((prox.finger_point[:, 2] >= 0.02 - 1e-9) & (prox.finger_point[:, 2] <= 0.1))
    # Above the box the rod's lower cap is the nearest part: distance along z to the top face.
    prox = q.query(np.array([0.0, 0.0, 0.13, *DOWN]), AT_ORIGIN)
    np.testing.assert_allclose(prox.distance, [0.025], atol=1e-9)
    np.testing.assert_allclose(prox.normal, [[0.0, 0.0, 1.0]], atol=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 20.0])
def test_plate_distance_depends_on_its_yaw(yaw):
    q = ProximityQuery(BOX, PLATE)
    centre = np.array([-0.05 - 0.02, 0.0, 0.05])
    pose = np.r_[centre, pushrs.geometry.quat_mul(_yaw(yaw), DOWN)]
    prox = q.query(pose, AT_ORIGIN)
    # The plate's nearest corner: half its thickness along its normal, half its width across.
    a = math.radians(yaw)
    nearest = centre[0] + 0.005 * math.cos(a) + 0.03 * math.sin(a)
    np.testing.assert_allclose(prox.distance, [-0.05 - nearest], atol=1e-9)
    np.testing.assert_allclose(prox.normal, [[-1.0, 0.0, 0.0]], atol=1e-9)
    # Pressed 2 mm into the face, the normal still points from the object to the plate.
    inside = pose.copy()
    inside[0] += 0.02 - 0.005 * math.cos(a) - 0.03 * math.sin(a) + 0.002
    prox = q.query(inside, AT_ORIGIN)
    np.testing.assert_allclose(prox.distance, [-0.002], atol=1e-9)
    np.testing.assert_allclose(prox.normal, [[-1.0, 0.0, 0.0]], atol=1e-9)


@pytest.mark.parametrize("pusher", ALL, ids=lambda p: p.kind)
def test_contact_frames_sit_on_the_closest_points_along_the_normal(pusher):
    rng = np.random.default_rng(3)
    n = 12
    fingers = np.c_[rng.uniform(-0.12, -0.08, n), rng.uniform(-0.03, 0.03, n),
                    rng.uniform(0.03, 0.07, n),
                    pushrs.geometry.quat_mul(_yaw(rng.uniform(-30, 30, n)), DOWN)]
    prox = ProximityQuery(BOX, pusher).query(fingers, np.tile(AT_ORIGIN, (n, 1)))
    assert np.all(prox.distance > 0)
    np.testing.assert_allclose(np.linalg.norm(prox.finger_point - prox.object_point, axis=1),
                               prox.distance, atol=1e-9)
    ap, bp = local_frames(prox, np.tile([1.0, 0, 0], (n, 1)))
    np.testing.assert_allclose(quat_to_mat(ap[:, 3:])[:, :, 2], prox.normal, atol=1e-9)
    np.testing.assert_array_equal(ap[:, :3], prox.finger_point)
    np.testing.assert_array_equal(bp[:, :3], prox.object_point)


# ---------------------------------------------------------------------------- the arm


@pytest.mark.parametrize("pusher", ALL, ids=lambda p: p.kind)
def test_the_arm_carries_each_pusher(pusher):
    world = World(shapes.preset("box"), pusher=pusher)
    m = world.model
    g = world.fingertip_geom
    want = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "rod": mujoco.mjtGeom.mjGEOM_CAPSULE,
            "plate": mujoco.mjtGeom.mjGEOM_BOX}[pusher.kind]
    assert m.geom_type[g] == want
    assert (m.geom_contype[g], m.geom_conaffinity[g]) == (2, 2)  # docs/world.md: pusher 2
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert (m.geom_contype[table], m.geom_conaffinity[table]) == (1, 1)
    hand = world.hand_body
    others = [i for i in range(m.ngeom) if m.geom_bodyid[i] == hand and i != g]
    assert all(m.geom_contype[i] == 0 and m.geom_conaffinity[i] == 0 for i in others)
    for target in ([0.3, 0.05, 0.04], [0.45, -0.12, 0.1]):
        q, res = world.solve_ik(np.array(target))
        assert res < 1e-4
        world.set_arm(q)
        pose = world.fingertip_pose()
        np.testing.assert_allclose(pose[:3], target, atol=1e-4)  # IK at the working point
        assert np.degrees(quat_angle(pose[3:], world.pusher_quat_for(target)[0])) < 1.0
        rot = quat_to_mat(pose[3:])
        if pusher.kind != "sphere":  # z world down; x horizontal, along the azimuth
            assert np.degrees(np.arccos(-rot[2, 2])) < 1.0
            az = math.atan2(target[1], target[0])
            assert rot[:, 0] @ [math.cos(az), math.sin(az), 0] > math.cos(math.radians(1))
        # The pusher geom sits where the query's model puts it in the pusher frame.
        local = quat_to_mat(pose[3:]).T @ (world.data.geom_xpos[g] - pose[:3])
        np.testing.assert_allclose(local, [0, 0, -0.05 if pusher.kind == "rod" else 0],
                                   atol=1e-9)


@pytest.fixture(name="rod_trials", scope="module")
def fixture_rod_trials():
    return sim.collect("box", 3, seed=5, workers=1, progress=False, pusher=ROD)


def test_rod_trials_push_the_box_and_record_the_rod(rod_trials, tmp_path):
    assert rod_trials.pusher == ROD and len(rod_trials) == 3
    moved = [np.linalg.norm(t.object_pose[-1, :3] - t.object_pose[0, :3]) for t in rod_trials]
    assert max(moved) > 0.05
    for t in rod_trials:
        assert t.pusher == ROD
        assert t.meta["tracking_error_max"] < 1e-3
        up = quat_to_mat(t.finger_pose[:, 3:])[:, :, 2] @ [0, 0, -1.0]
        assert np.degrees(np.arccos(np.clip(up, -1, 1))).max() < 2.0  # the rod stays vertical
        # The lower end never goes below its radius above the table (plus the servo's lag).
        assert t.finger_pose[:, 2].min() > ROD.radius
        # A rigid rod against a rigid box: interpenetration of MuJoCo's soft contacts only.
        assert t.proximity.distance.min() > -0.003
    rod_trials.save(tmp_path / "rod.npz")
    back = pushrs.Dataset.load(tmp_path / "rod.npz")
    assert all(a.equal(b) for a, b in zip(back, rod_trials))
    # run_trial reproduces a trial of the collection from its seed.
    again = sim.run_trial("box", rod_trials[0].meta["seed"], pusher=ROD)
    assert again.equal(rod_trials[0])


def test_a_plate_trial_touches_with_its_face():
    t = sim.run_trial("box", 4, pusher=PLATE)
    assert t.pusher == PLATE and t.meta["contact"]
    assert t.finger_pose[:, 2].min() > PLATE.params["width"] / 2  # its lower edge off the table
    assert t.proximity.distance.min() > -0.003


# ---------------------------------------------------------------------------- representation


def test_plate_yaw_enters_the_gravity_representation_and_a_rod_adds_nothing():
    rng = np.random.default_rng(0)
    b = np.c_[rng.normal(size=(5, 3)) * 0.1, pushrs.geometry.quat_mul(_yaw(rng.uniform(
        -90, 90, 5)), np.tile([1.0, 0, 0, 0], (5, 1)))]
    a = np.c_[rng.normal(size=(5, 3)) * 0.1,
              pushrs.geometry.quat_mul(_yaw(rng.uniform(-90, 90, 5)), DOWN)]
    a1 = a.copy()
    a1[:, 0] += 0.01
    sphere = features.global_condition(a, a1, b, "gravity")
    rod = features.global_condition(a, a1, b, "gravity", ROD)
    plate = features.global_condition(a, a1, b, "gravity", PLATE)
    assert sphere.shape == rod.shape == (5, 10) and np.array_equal(rod, sphere)
    assert plate.shape == (5, 13) == (5, features.global_cond_dim("gravity", PLATE))
    assert np.array_equal(plate[:, :10], sphere)
    # The plate's face normal (its x axis) in the object frame: R_B^T R_A e_x.
    want = np.einsum("nji,nj->ni", quat_to_mat(b[:, 3:]), quat_to_mat(a[:, 3:])[:, :, 0])
    np.testing.assert_allclose(plate[:, 10:], want, atol=1e-12)
    turned = a.copy()
    turned[:, 3:] = pushrs.geometry.quat_mul(_yaw(15.0), a[:, 3:])
    assert not np.allclose(features.global_condition(turned, a1, b, "gravity", PLATE)[:, 10:],
                           plate[:, 10:], atol=1e-3)
    # Spinning a rod about its own (vertical) axis changes nothing in its vector.
    np.testing.assert_allclose(features.global_condition(turned, a1, b, "gravity", ROD)[:, :3],
                               se3.log(se3.relative(b, turned))[:, :3], atol=1e-12)
    assert features.global_cond_dim("paper", PLATE) == 18


# ---------------------------------------------------------------------------- the predictor


def test_predictor_records_the_pusher_and_refuses_other_pushers(rod_trials, v1, tmp_path):
    model = pushrs.PushPredictor(max_samples=64, popsize=12, max_generations=5)
    model.fit(rod_trials[:2])
    assert model.pusher == ROD and model.finger_radius is None
    with pytest.raises(ValueError, match=r"^dataset: pushed with sphere\(radius=0.015\), but the "
                                         r"model was learnt with rod") as info:
        model.add(v1)
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="^dataset: expected one pusher"):
        pushrs.PushPredictor().fit([rod_trials[0], v1[0]])
    t = rod_trials[2]
    with pytest.raises(ValueError, match=r"^pusher: sphere\(radius=0.015\) differs"):
        model.predict_trajectory("box", t.object_pose[0], t.finger_pose[:3],
                                 pusher=pushers.DEFAULT)
    pred = model.predict_trajectory("box", t.object_pose[0], t.finger_pose[:30], pusher=ROD)
    model.save(tmp_path / "rod-model.npz")
    with np.load(tmp_path / "rod-model.npz") as f:
        meta = json.loads(bytes(f["meta"]))
    # "heading" with the local linear conditional
    assert meta["format_version"] == 6 and meta["pusher"] == ROD.to_dict()
    back = pushrs.PushPredictor.load(tmp_path / "rod-model.npz")
    assert back.pusher == ROD and back.with_config(method="static").pusher == ROD
    assert np.array_equal(back.predict_trajectory("box", t.object_pose[0], t.finger_pose[:30]),
                          pred)
    sphere_model = pushrs.PushPredictor(max_samples=64).fit(v1)
    assert sphere_model.finger_radius == 0.015
    with pytest.raises(ValueError, match="^dataset: pushed with rod"):
        sphere_model.add(rod_trials)


# ---------------------------------------------------------------------------- command line


def _cli(*args, cwd):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    return subprocess.run([sys.executable, "-m", "pushrs", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.parametrize("spec, words", [
    ("cone:0.1", "unknown kind 'cone'"),
    ("rod:0,0.1", "rod radius must be a positive"),
    ("sphere:-0.01", "sphere radius must be a positive"),
    ("plate:0.06", "a plate takes 2 sizes"),
])
def test_cli_bad_pusher_is_a_one_line_error(tmp_path, spec, words):
    out = _cli("collect", "--shape", "box", "--trials", 1, "--out", "d.npz", "--pusher", spec,
               cwd=tmp_path)
    assert out.returncode == 2 and out.stdout == ""
    errors = [x for x in out.stderr.splitlines() if "error" in x]
    assert len(errors) == 1 and "argument --pusher" in errors[0] and words in errors[0]
    assert not (tmp_path / "d.npz").exists()


def test_cli_collects_with_a_rod(tmp_path):
    out = _cli("collect", "--shape", "box", "--trials", 1, "--workers", 1, "--seed", 2,
               "--pusher", "rod:0.005,0.1", "--no-progress", "--out", "d.npz", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "pusher: rod(radius=0.005, length=0.1)" in out.stdout
    data = pushrs.Dataset.load(tmp_path / "d.npz")
    assert data.pusher == ROD
    assert data[0].equal(sim.run_trial("box", sim.trial_seeds(2, 1)[0], pusher=ROD))


# ---------------------------------------------------------------------------- the rod experiment


@pytest.mark.slow
def test_rod_experiment_runs_end_to_end_with_the_rod(tmp_path):
    from pushrs import experiments

    out = experiments.run("rod", scale="tiny", seed=0, out_dir=tmp_path, workers=1,
                          progress=False, methods=("poe", "static"),
                          config={"popsize": 20, "max_generations": 20})
    rows = out["rows"]
    assert [(r.learned, r.predicted) for r in rows] == experiments.ROD_TABLE
    assert all(r.n_learning_samples == 600 and r.n_test_trials == 2 for r in rows)
    for r in rows:
        assert set(r.results) == {"poe", "static"}
        assert r.results["static"].error_cm > 0 and np.isfinite(r.results["poe"].error_cm)
    with open(out["files"]["json"]) as f:
        assert json.load(f)["meta"]["pusher"] == ROD.to_dict()
    # The test trials are those of a rod collection with the experiment's seed.
    test = sim.collect("box", 1, seed=experiments._seed_for(0, "test", "box", "rod"), workers=1,
                       progress=False, pusher=ROD)
    static = pushrs.metrics.trajectory_error(
        test.shape, test[0].object_pose, np.tile(test[0].object_pose[0], (test[0].n_steps, 1)),
        seed=experiments._seed_for(0, "points", "0"))
    assert rows[0].results["static"].per_trial_cm[0] == pytest.approx(100 * static)


def test_rod_experiment_carries_the_physics_rows_replayed_with_the_rod(tmp_path, monkeypatch):
    # The rod table has every method, the physics-engine rows included, and their replay pushes
    # with the learning trials' rod, through the arm (the rod hangs as the arm holds it).
    from pushrs import baselines, experiments

    assert set(experiments.ROD_METHODS) == set(experiments.METHODS)
    assert set(baselines.PHYSICS_BASELINES) <= set(experiments.ROD_METHODS)
    monkeypatch.setitem(experiments.SCALES, "tiny",
                        experiments.Scale(learn_trials=1, test_trials=1, fig6_trials=(1, 1)))
    seen = []
    orig = baselines.physics_baseline

    def spy(method, learn, **kw):
        model = orig(method, learn, **kw)
        seen.append(model)
        return model

    monkeypatch.setattr(baselines, "physics_baseline", spy)
    rows = experiments.run_rod(scale="tiny", seed=0, workers=1, progress=False,
                               methods=("static", "physics-friction-x2"))
    assert all(set(r.results) == {"static", "physics-friction-x2"} for r in rows)
    assert all(np.isfinite(r.results["physics-friction-x2"].error_cm) for r in rows)
    (model,) = seen
    assert model.pusher == ROD and model.replay == "arm" and model.kinematic_fallbacks == 0
    world = model.arm_world("box")
    tip = world.model.geom("fingertip")
    assert tip.type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE
    np.testing.assert_allclose(tip.size[:2], [0.005, 0.05])


@pytest.mark.slow
def test_the_true_engine_replays_rod_pushes_within_a_millimetre():
    # 6 box trials pushed by the rod, replayed by the true-parameter engine (mm, MuJoCo 4.1:
    # mean 0.27, max 0.51; on 30 box trials 0.46, on 30 polyflap trials 0.40).
    from pushrs.baselines import PhysicsPredictor

    data = sim.collect("box", 6, seed=11, workers=1, progress=False, pusher=ROD)
    model = PhysicsPredictor().fit(data)
    errors = [pushrs.metrics.trajectory_error(t.shape, t.object_pose, model.predict_trajectory(
        t.shape, t.object_pose[0], t.finger_pose)) for t in data]
    assert model.kinematic_fallbacks == 0
    assert np.mean(errors) < 1e-3, np.round(np.array(errors) * 1000, 3)
