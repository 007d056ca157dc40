"""Rollouts whole in the core (``_core.rollouts``, ``backend="core"``): the same
poses as the Python step loop to rounding, the same whatever the batch and thread count, the
closed-form proximity equal to MuJoCo's, the Python loop wherever the core does not apply, and
a clear error for bad arguments."""

from __future__ import annotations

import numpy as np
import pytest
from test_rollout_golden import STEPS, load_learning

import pushrs
from pushrs import _core, pushers, shapes
from pushrs.geometry import proximity_query

TOLERANCE = 1e-8
"""Largest difference of a pose value between the core's rollouts and the Python loop's: the
closest points differ at rounding level (1e-16 m), which the rollouts carry to at most ~1e-10
on the fixture (docs/benchmarks.md)."""


def random_poses(rng, n, spread):
    obj = np.zeros((n, 7))
    obj[:, :3] = rng.uniform(-0.05, 0.05, (n, 3))
    q = rng.normal(size=(n, 4))
    obj[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    finger = np.zeros((n, 7))
    finger[:, 3] = 1.0
    finger[:, :3] = obj[:, :3] + rng.uniform(-spread, spread, (n, 3))
    return finger, obj


@pytest.mark.parametrize("name", ["box", "polyflap", "box-narrowed-40", "polyflap-widened-40"])
def test_box_proximity_equals_mujoco(name):
    shape = shapes.preset(name)
    rng = np.random.default_rng(7)
    finger, obj = random_poses(rng, 2000, 0.15)
    ref = proximity_query(shape, 0.01).query(finger, obj)
    d, fp, op, nrm = _core.box_proximity(shape.box_pieces(), 0.01, finger, obj)
    assert (ref.distance < 0).sum() > 50, "some fingers should penetrate"
    np.testing.assert_allclose(d, ref.distance, rtol=0, atol=1e-14)
    np.testing.assert_allclose(op, ref.object_point, rtol=0, atol=1e-14)
    # The normal divides by the centre's distance from the surface: near contact its rounding
    # is that much larger.
    np.testing.assert_allclose(nrm, ref.normal, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fp, ref.finger_point, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def fitted():
    learn, tests = load_learning()
    return pushrs.PushPredictor().fit(learn), tests


def python_loop(monkeypatch, f):
    return f("python")


@pytest.mark.parametrize("config", [{}, {"representation": "paper"},
                                    {"search": "de", "popsize": 20, "max_generations": 15},
                                    {"max_samples": None}])
def test_core_rollouts_equal_the_python_loop(fitted, monkeypatch, config):
    model, tests = fitted
    # The representation is the learnt samples' own: a model learnt with it.
    model = (pushrs.PushPredictor(**config).fit(load_learning()[0])
             if "representation" in config else model.with_config(**config))
    shape = tests[0].shape
    assert model._core_pieces(shape) is not None
    start = np.array([t.object_pose[0] for t in tests])
    finger = np.array([t.finger_pose[:STEPS] for t in tests])
    core = model.predict_trajectories(shape, start, finger, seed=3)
    ref = python_loop(monkeypatch, lambda b: model.predict_trajectories(shape, start, finger,
                                                                        seed=3, backend=b))
    moved = np.linalg.norm(ref[:, -1, :3] - ref[:, 0, :3], axis=1)
    assert moved.max() > 0.01
    assert np.abs(core - ref).max() < TOLERANCE
    one = model.predict_trajectory(shape, start[1], finger[1], seed=5)
    ref_one = python_loop(monkeypatch, lambda b: model.predict_trajectory(
        shape, start[1], finger[1], seed=5, backend=b))
    assert np.abs(one - ref_one).max() < TOLERANCE


def test_core_batches_equal_single_rollouts_whatever_the_threads(fitted):
    model, tests = fitted
    shape = tests[0].shape
    start = np.array([t.object_pose[0] for t in tests] * 3)
    finger = np.array([t.finger_pose[:STEPS] for t in tests] * 3)
    seeds = [11, 12, 13, 14, 15, 16, 17, 18, 19]
    one = model.predict_trajectories(shape, start, finger, seeds=seeds, threads=1)
    two = model.predict_trajectories(shape, start, finger, seeds=seeds, threads=2)
    assert np.array_equal(one, two)
    for k in (0, 4, 8):
        assert np.array_equal(one[k], model.predict_trajectory(shape, start[k], finger[k],
                                                                seed=seeds[k]))


def test_steps_and_other_settings_take_the_python_loop(fitted):
    model, tests = fitted
    box_shape = shapes.preset("box")
    assert model._core_pieces(box_shape).shape == (1, 15)
    assert model._core_pieces(shapes.preset("polyflap-skewed-15")) is None  # convex pieces
    assert model._core_pieces(shapes.cylinder(0.03, 0.05)) is None
    for change in ({"contact_constraint": "off"}, {"contact_constraint": "least"},
                   {"method": "global"}):
        assert model.with_config(**change)._core_pieces(box_shape) is None, change
    rod = pushrs.PushPredictor().fit(load_learning()[0])
    rod.pusher = pushers.rod(0.01, 0.05)
    assert rod._core_pieces(box_shape) is None
    # return_steps needs the steps: the Python loop, the same poses to rounding.
    t = tests[0]
    poses, steps = model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose[:20],
                                            seed=0, return_steps=True)
    assert len(steps) == 19
    fast = model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose[:20], seed=0)
    assert np.abs(poses - fast).max() < TOLERANCE


def core_args(model, shape):
    pieces = shape.box_pieces()
    pose = np.array([[0.3, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0]])
    fingers = np.repeat(pose[:, None], 3, axis=1)
    fingers[0, :, 0] = [0.2, 0.21, 0.22]
    return pieces, pose, fingers


ROLLOUT_SETTINGS = {"d_max": [40.0, 48.0], "n_modes": 8, "popsize": 90, "max_generations": 100,
                    "tol": 1e-4, "k_nearest": 32, "max_samples": 512, "search": "newton",
                    "rest_shortcut": True, "rest_threshold": 0.02, "rest_translation": 5e-4,
                    "rest_rotation": 0.004, "contact_depth": 0.001, "contact_tolerance": 1e-6,
                    "contact_max_iterations": 8, "contact_min_horizontal": 0.1}


def rollout_config(representation, **change):
    kw = {**ROLLOUT_SETTINGS, **change}
    search = _core.DE(popsize=kw["popsize"], max_generations=kw["max_generations"],
                      tol=kw["tol"]) if kw["search"] == "de" else _core.Newton()
    cond = _core.CondOptions(d_max=kw["d_max"], k_nearest=kw["k_nearest"],
                             max_samples=kw["max_samples"])
    return _core.RolloutConfig(
        cond=cond, search=search, n_modes=kw["n_modes"], representation=representation,
        rest_shortcut=kw["rest_shortcut"], rest_threshold=kw["rest_threshold"],
        rest_translation=kw["rest_translation"], rest_rotation=kw["rest_rotation"],
        contact_depth=kw["contact_depth"], contact_tolerance=kw["contact_tolerance"],
        contact_max_iterations=kw["contact_max_iterations"],
        contact_min_horizontal=kw["contact_min_horizontal"])


@pytest.mark.parametrize("change, match", [
    ({"pieces": np.zeros((0, 15))}, "pieces"),
    ({"pieces": np.zeros((1, 14))}, "pieces"),
    ({"pieces": np.c_[np.full((1, 3), -1.0), np.zeros((1, 3)), np.eye(3).reshape(1, 9)]},
     "half sizes"),
    ({"pieces": np.c_[np.ones((1, 3)), np.zeros((1, 3)), 2 * np.eye(3).reshape(1, 9)]},
     "rotation"),
    ({"radius": float("nan")}, "radius"),
    ({"initial": np.array([[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]])}, "initial"),
    ({"fingers": np.zeros((1, 3, 6))}, "fingers"),
    ({"fingers": np.zeros((2, 3, 7))}, "fingers"),
    ({"seeds": [[1]]}, "seeds"),
    ({"seeds": []}, "seeds"),
    ({"threads": 0}, "threads"),
    ({"symmetries": np.eye(3)}, "symmetries"),
])
def test_core_rollouts_reject_bad_arguments(fitted, change, match):
    model, _ = fitted
    shape = shapes.preset("box")
    pieces, pose, fingers = core_args(model, shape)
    config = rollout_config(model.config.representation)
    args = {"pieces": pieces, "radius": 0.01, "initial": pose, "fingers": fingers,
            "seeds": [[1, 2, 3]]}
    kw = {"threads": None, "symmetries": model.symmetries}
    for key, value in change.items():
        (args if key in args else kw)[key] = value
    with pytest.raises(ValueError, match=match):
        _core.rollouts(model._product("poe"), args["pieces"], args["radius"], args["initial"],
                       args["fingers"], args["seeds"], config, **kw)
    good = _core.rollouts(model._product("poe"), pieces, 0.01, pose, fingers, [[1, 2, 3]],
                          config, threads=1, symmetries=model.symmetries)
    assert good.shape == (1, 3, 7)


@pytest.mark.parametrize("search", ["newton", "de"])
def test_a_rollout_config_rolls_out_the_same_whatever_the_threads(fitted, search):
    model, _ = fitted
    shape = shapes.preset("box")
    pieces, pose, fingers = core_args(model, shape)
    rep = model.config.representation
    config = rollout_config(rep, search=search, popsize=30, max_generations=20)
    init, fing = np.repeat(pose, 3, axis=0), np.repeat(fingers, 3, axis=0)
    runs = [_core.rollouts(model._product("poe"), pieces, 0.01, init, fing, [[1, 2, 3]] * 3,
                           config, symmetries=model.symmetries, threads=t) for t in (1, 2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0].shape == (3, 3, 7) and np.all(np.isfinite(runs[0]))
    assert config.n_modes == 8 and config.representation == rep
    assert search in repr(config)


@pytest.mark.parametrize("change, match", [
    ({"d_max": [1.0]}, "d_max"),
    ({"n_modes": 0}, "n_modes"),
    ({"representation": "polar"}, "representation"),
    ({"contact_depth": -1.0}, "contact_depth"),
    ({"contact_tolerance": float("nan")}, "contact_tolerance"),
    ({"contact_max_iterations": 0}, "contact_max_iterations"),
    ({"rest_rotation": -1.0}, "rest_rotation"),
])
def test_a_bad_rollout_config_is_a_value_error_naming_the_setting(change, match):
    change = dict(change)
    rep = change.pop("representation", "paper")
    with pytest.raises(ValueError, match=match):
        rollout_config(rep, **change)


def test_rollouts_take_a_config_object(fitted):
    model, _ = fitted
    shape = shapes.preset("box")
    pieces, pose, fingers = core_args(model, shape)
    with pytest.raises(TypeError):
        _core.rollouts(model._product("poe"), pieces, 0.01, pose, fingers, [[1, 2, 3]])
    with pytest.raises(TypeError):
        _core.rollouts(model._product("poe"), pieces, 0.01, pose, fingers, [[1, 2, 3]],
                       rollout_config("paper"), n_modes=2)
    with pytest.raises(TypeError):
        _core.rollouts(model._product("poe"), pieces, 0.01, pose, fingers, [[1, 2, 3]],
                       {"n_modes": 2})
    base = {"rest_threshold": 0.0, "contact_depth": 0.0, "contact_tolerance": 0.0,
            "contact_max_iterations": 1, "contact_min_horizontal": 0.0}
    with pytest.raises(ValueError, match="cond: expected CondOptions"):
        _core.RolloutConfig(cond={"d_max": 1.0}, **base)
    with pytest.raises(ValueError, match="search: expected Newton"):
        _core.RolloutConfig(cond=_core.CondOptions(), search="newton", **base)
