"""The "heading" representation: the shape's symmetries, one description of states that differ
by one of them, a global frame whose z axis is world up, the same numbers in NumPy and in the
core, and models that keep their symmetries on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import pushrs
from pushrs import _core, features, se3, shapes
from pushrs.errors import ModelFormatError
from pushrs.predictor import PushPredictor, common_symmetries


def _pose(pos, rotvec):
    q = Rotation.from_rotvec(rotvec).as_quat()  # x, y, z, w
    return np.array([*pos, q[3], q[0], q[1], q[2]])


def _rot(pose):
    q = pose[3:]
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


def _with_rot(pose, r):
    q = Rotation.from_matrix(r).as_quat()
    return np.array([*pose[:3], q[3], q[0], q[1], q[2]])


@pytest.mark.parametrize("name, count", [("box", 4), ("box-enlarged-30", 4), ("polyflap", 2),
                                         ("polyflap-skewed-30", 2)])
def test_symmetries_of_the_presets(name, count):
    shape = shapes.preset(name)
    g = shape.symmetries()
    assert g.shape == (count, 3, 3)
    np.testing.assert_array_equal(g[0], np.eye(3))
    pts = shape.hull_points
    for r in g:
        np.testing.assert_allclose(np.linalg.det(r), 1.0)
        # Every hull point lands on a hull point.
        assert np.linalg.norm((pts @ r.T)[:, None] - pts[None], axis=2).min(axis=1).max() < 1e-9


def test_symmetries_of_a_cube_an_off_centre_mesh_and_a_cylinder():
    assert len(shapes.box(0.1, 0.1, 0.1).symmetries()) == 24
    assert len(shapes.box(0.1, 0.1, 0.2).symmetries()) == 8
    rng = np.random.default_rng(3)
    lumpy = shapes._mesh_from_vertices(rng.normal(size=(12, 3)) * 0.05, "lumpy")
    np.testing.assert_array_equal(lumpy.symmetries(), np.eye(3)[None])
    # The half turn about the polyflap's vertical swaps its flaps; no half turn about x does.
    flap = shapes.preset("polyflap").symmetries()
    np.testing.assert_allclose(flap[1], np.diag([-1.0, -1.0, 1.0]))


def test_common_symmetries_are_those_of_every_shape():
    g = common_symmetries([shapes.preset("box"), shapes.preset("polyflap")])
    np.testing.assert_allclose(g, shapes.preset("polyflap").symmetries())
    assert len(common_symmetries([shapes.preset("box")])) == 4


def _scene(rng, n=40):
    """Random object poses, fingers near them and finger motions."""
    b = np.array([_pose([*rng.normal(size=2) * 0.1, 0.05 + 0.02 * rng.random()],
                        rng.normal(size=3)) for _ in range(n)])
    a = np.array([_pose(x[:3] + rng.normal(size=3) * 0.08, [0, 0, 0]) for x in b])
    a1 = a.copy()
    a1[:, :3] += rng.normal(size=(n, 3)) * 0.01
    return a, a1, b


@pytest.mark.parametrize("name", ["box", "polyflap"])
def test_states_that_differ_by_a_symmetry_get_one_description(name):
    """The object at B and at B Σ fills the same space: the same features, the same global frame
    in the world, and the same object motion seen in it."""
    sym = shapes.preset(name).symmetries()
    rng = np.random.default_rng(11)
    a, a1, b = _scene(rng)
    motion = rng.normal(size=(len(b), 6)) * 0.02
    y = features.global_condition(a, a1, b, "heading", None, sym)
    frame = se3.compose(b, features.heading_offset(b, a, sym))
    seen = se3.log(se3.express(se3.exp(motion), features.heading_offset(b, a, sym)))
    for s in sym[1:]:
        b2 = np.array([_with_rot(x, _rot(x) @ s) for x in b])
        # The same world motion B_{t+1} B_t^-1 seen from B Σ: Σ^T x Σ.
        m2 = se3.log(se3.express(se3.exp(motion), np.array([_with_rot(np.zeros(7), s)] * len(b))))
        np.testing.assert_allclose(features.global_condition(a, a1, b2, "heading", None, sym), y,
                                   atol=1e-12)
        off2 = features.heading_offset(b2, a, sym)
        np.testing.assert_allclose(se3.log(se3.relative(frame, se3.compose(b2, off2))), 0.0,
                                   atol=1e-12)
        np.testing.assert_allclose(se3.log(se3.express(se3.exp(m2), off2)), seen, atol=1e-12)


def test_without_symmetries_the_states_are_told_apart():
    rng = np.random.default_rng(12)
    a, a1, b = _scene(rng)
    half = np.diag([1.0, -1.0, -1.0])
    b2 = np.array([_with_rot(x, _rot(x) @ half) for x in b])
    y1 = features.global_condition(a, a1, b, "heading")
    assert not np.allclose(features.global_condition(a, a1, b2, "heading"), y1)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-np.pi, np.pi))
def test_the_frame_is_upright_and_turns_with_the_object(seed, yaw):
    """G's z axis is world up; turning the whole scene about the vertical changes no number."""
    rng = np.random.default_rng(seed)
    a, a1, b = _scene(rng, 5)
    sym = shapes.preset("box").symmetries()
    frame = se3.compose(b, features.heading_offset(b, a, sym))
    for f in frame:
        np.testing.assert_allclose(_rot(f)[:, 2], [0, 0, 1], atol=1e-12)
    turn = _pose([0, 0, 0], [0, 0, yaw])
    y = features.global_condition(a, a1, b, "heading", None, sym)
    turned = [se3.compose(np.tile(turn, (len(b), 1)), x) for x in (a, a1, b)]
    np.testing.assert_allclose(features.global_condition(*turned, "heading", None, sym), y,
                               atol=1e-11)


def test_heading_features_name_bad_symmetries():
    rng = np.random.default_rng(1)
    a, a1, b = _scene(rng, 2)
    pts = np.zeros((2, 3))
    nrm = np.tile([1.0, 0, 0], (2, 1))
    with pytest.raises(ValueError, match="symmetries: expected shape"):
        _core.step_features(a, a1, b, pts, pts, nrm, "heading", [], np.eye(3))
    with pytest.raises(ValueError, match=r"symmetries\[1\]: expected a rotation"):
        _core.step_features(a, a1, b, pts, pts, nrm, "heading", [],
                            np.array([np.eye(3), np.diag([1.0, 1.0, -1.0])]))


@pytest.fixture(scope="module")
def box_data():
    learn = pushrs.sim.collect("box", 6, seed=21, workers=1, progress=False)
    test = pushrs.sim.collect("box", 2, seed=22, workers=1, progress=False)
    return learn, test


@pytest.fixture(scope="module")
def heading_model(box_data):
    return PushPredictor(representation="heading").fit(box_data[0])


def test_a_heading_model_pools_the_box_faces(heading_model, box_data):
    np.testing.assert_allclose(heading_model.symmetries, shapes.preset("box").symmetries())
    g = np.asarray(heading_model._global.samples)
    assert g.shape[1] == features.HEADING_DIM + features.MOTION_DIM
    # CANON_UP picks one face of each pair: world up never reads along -y.
    assert (g[:, 5] > -0.5).all()


def test_a_heading_model_round_trips_with_its_symmetries(heading_model, box_data, tmp_path):
    _, test = box_data
    path = tmp_path / "heading.npz"
    heading_model.save(path)
    loaded = PushPredictor.load(path)
    np.testing.assert_array_equal(loaded.symmetries, heading_model.symmetries)
    t = test[0]
    np.testing.assert_array_equal(
        loaded.predict_trajectory(test.shape, t.object_pose[0], t.finger_pose, seed=3),
        heading_model.predict_trajectory(test.shape, t.object_pose[0], t.finger_pose, seed=3))
    with np.load(path) as f:
        meta = json.loads(bytes(f["meta"]).decode())
        arrays = {k: f[k] for k in f.files}
    assert meta["format_version"] == 6  # the one version written
    for bad in ([[1, 0, 0]], [np.diag([1.0, 1.0, -1.0]).tolist()], "x", None):
        meta2 = {**meta, "symmetries": bad}
        arrays["meta"] = np.frombuffer(json.dumps(meta2).encode(), dtype=np.uint8)
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(ModelFormatError, match="symmetries"):
            PushPredictor.load(tmp_path / "bad.npz")


def test_heading_rollouts_in_the_core_equal_the_python_loop(heading_model, box_data,
                                                            monkeypatch):
    _, test = box_data
    init = np.array([t.object_pose[0] for t in test])
    fingers = np.array([t.finger_pose for t in test])
    core = heading_model.predict_trajectories(test.shape, init, fingers, seed=2)
    loop = heading_model.predict_trajectories(test.shape, init, fingers, seed=2,
                                              backend="python")
    np.testing.assert_allclose(core, loop, rtol=0, atol=1e-8)


def test_the_representation_of_a_fitted_model_cannot_change(heading_model):
    with pytest.raises(ValueError, match="representation"):
        heading_model.with_config(representation="gravity")


def test_regression_maps_the_mean_motion_back_to_the_object_frame(heading_model, box_data):
    """The neighbours' mean is a motion in the heading frame G; the step is L m L^-1."""
    learn, _ = box_data
    t = learn[2]
    k = int(np.argmax(np.linalg.norm(np.diff(t.object_pose[:, :3], axis=0), axis=1)))
    b, a, a1 = t.object_pose[k], t.finger_pose[k], t.finger_pose[k + 1]
    step = heading_model.with_config(method="regression").predict_step(learn.shape, b, a, a1)
    kg = heading_model._global.dim - features.MOTION_DIM
    y = features.global_condition(a, a1, b, "heading", None, heading_model.symmetries)[0]
    cond = heading_model._global.conditional(y, list(range(kg)),
                                             d_max=heading_model.config.d_max * kg,
                                             fallback="nearest",
                                             k_nearest=heading_model.config.k_nearest)
    off = features.heading_offset(b, a, heading_model.symmetries)[0]
    np.testing.assert_allclose(se3.log(se3.express(se3.exp(step.motion), off)), cond.mean(),
                               atol=1e-9)
    assert np.linalg.norm(cond.mean()) > 1e-4  # a step that moves
