"""The push predictor end to end on a small simulated dataset."""

import numpy as np
import pytest

import pushrs
from pushrs import metrics
from pushrs.predictor import PAPER_CONFIG, PushPredictor, trial_seeds

LEARN_TRIALS = 30
TEST_TRIALS = 6


@pytest.fixture(scope="module")
def learn():
    return pushrs.sim.collect("polyflap", LEARN_TRIALS, seed=11, workers=2, progress=False)


@pytest.fixture(scope="module")
def test_set():
    return pushrs.sim.collect("polyflap", TEST_TRIALS, seed=12, workers=2, progress=False)


@pytest.fixture(scope="module")
def model(learn):
    return PushPredictor(popsize=40, max_generations=40).fit(learn)


def _mean_error(model, test_set, method):
    predictor = model.with_config(method=method)
    errors = []
    for k, trial in enumerate(test_set):
        pred = predictor.predict_trajectory(test_set.shape, trial.object_pose[0],
                                            trial.finger_pose, seed=k)
        errors.append(metrics.trajectory_error(test_set.shape, trial.object_pose, pred, seed=k))
    return float(np.mean(errors))


@pytest.mark.slow
def test_product_of_experts_beats_static_and_regression(model, test_set):
    poe = _mean_error(model, test_set, "poe")
    static = _mean_error(model, test_set, "static")
    regression = _mean_error(model, test_set, "regression")
    print(f"E poe {poe * 100:.2f} cm, static {static * 100:.2f} cm, "
          f"regression {regression * 100:.2f} cm")
    assert poe < static
    assert poe < regression


def test_finger_that_never_reaches_leaves_object_still(model, learn):
    trial = learn[0]
    far = trial.finger_pose.copy()
    far[:, 1] += 1.0  # a metre to the side of every recorded finger position
    pred = model.predict_trajectory(learn.shape, trial.object_pose[0], far, seed=0)
    np.testing.assert_allclose(pred, np.repeat(trial.object_pose[:1], len(far), axis=0),
                               atol=1e-9)


def test_same_seed_same_prediction(model, learn):
    trial = learn[1]
    a = model.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=5)
    b = model.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=5)
    np.testing.assert_array_equal(a, b)


def test_save_load_gives_identical_predictions(model, learn, tmp_path):
    path = tmp_path / "model.npz"
    model.save(path)
    loaded = PushPredictor.load(path)
    assert loaded.n_samples == model.n_samples
    trial = learn[2]
    a = model.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=3)
    b = loaded.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=3)
    np.testing.assert_array_equal(a, b)


def test_add_grows_memory(learn):
    trials = list(learn)
    model = PushPredictor().fit(trials[:4])
    n = model.n_samples
    model.add(trials[4:6])
    assert model.n_samples == n + sum(t.n_steps - 1 for t in trials[4:6])


def test_fit_all_equals_fit_then_add(learn):
    trials = list(learn)
    whole = PushPredictor(popsize=20, max_generations=15).fit(trials[:8])
    grown = PushPredictor(popsize=20, max_generations=15).fit(trials[:5]).add(trials[5:8])
    np.testing.assert_array_equal(whole._global.bandwidth, grown._global.bandwidth)
    trial = trials[9]
    a = whole.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=2)
    b = grown.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=2)
    np.testing.assert_array_equal(a, b)


def test_paper_config_predicts(learn):
    model = PushPredictor(**PAPER_CONFIG, popsize=20, max_generations=15).fit(list(learn)[:6])
    assert model._global.dim == 24 and model._local.dim == 18
    trial = learn[7]
    pred = model.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose, seed=1)
    assert pred.shape == trial.object_pose.shape and np.all(np.isfinite(pred))


def test_unknown_shape_is_named(model, learn):
    trial = learn[0]
    with pytest.raises(ValueError, match="shape"):
        model.predict_trajectory("no-such-shape", trial.object_pose[0], trial.finger_pose)


def test_predict_before_fit_is_an_error():
    with pytest.raises(pushrs.PushrsError, match="not fitted"):
        PushPredictor().predict_trajectory("box", np.array([0, 0, 0, 1, 0, 0, 0.0]),
                                           np.tile([0, 0, 0, 1, 0, 0, 0.0], (3, 1)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "magic"}, "method"),
        ({"d_max": 0}, "d_max"),
        ({"popsize": 0}, "popsize"),
        ({"bandwidth": "wide"}, "bandwidth"),
        ({"colour": 1}, "colour"),
        ({"search": "grid"}, "search"),
        ({"contact_constraint": "correct"}, "contact_constraint"),
        ({"bandwidth": "silverman-moving"}, "bandwidth"),
        ({"memory": "expert"}, "memory"),
        ({"warm_start": "few"}, "warm_start"),
    ],
)
def test_bad_config_is_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PushPredictor(**kwargs)


def test_bad_trajectory_arrays_are_named(model, learn):
    trial = learn[0]
    bad = trial.finger_pose.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="finger_pose"):
        model.predict_trajectory(learn.shape, trial.object_pose[0], bad)
    with pytest.raises(ValueError, match="initial_object_pose"):
        model.predict_trajectory(learn.shape, np.array([0, 0, 0, 2.0, 0, 0, 0]),
                                 trial.finger_pose)
    with pytest.raises(ValueError, match="finger_pose"):
        model.predict_trajectory(learn.shape, trial.object_pose[0], trial.finger_pose[:, :6])


def test_loading_a_foreign_file_is_an_error(tmp_path):
    path = tmp_path / "not-a-model.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a pushrs model"):
        PushPredictor.load(path)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="not a pushrs model"):
        PushPredictor.load(text)


@pytest.mark.parametrize("search", ["newton", "de"])
def test_predict_trajectories_equals_one_trial_at_a_time(model, learn, search):
    predictor = model.with_config(search=search)
    trials = list(learn)[:3]
    t = min(len(tr.finger_pose) for tr in trials)
    init = np.array([tr.object_pose[0] for tr in trials])
    fingers = np.array([tr.finger_pose[:t] for tr in trials])
    batch = predictor.predict_trajectories(learn.shape, init, fingers, seed=9)
    assert batch.shape == (3, t, 7)
    for k, s in enumerate(trial_seeds(9, 3)):
        one = predictor.predict_trajectory(learn.shape, init[k], fingers[k], seed=s)
        np.testing.assert_array_equal(batch[k], one)
    # Explicit per-trial seeds and a thread count give the same poses.
    again = predictor.predict_trajectories(learn.shape, init, fingers,
                                           seeds=trial_seeds(9, 3), threads=1)
    np.testing.assert_array_equal(again, batch)
    assert any(not np.allclose(batch[k, -1], init[k]) for k in range(3))  # pushed
    with pytest.raises(ValueError, match="finger_poses"):
        predictor.predict_trajectories(learn.shape, init, fingers[:2])
    with pytest.raises(ValueError, match="initial_poses"):
        predictor.predict_trajectories(learn.shape, init[:, :6], fingers)
    # No trials: no poses (and no error from the seeds of none).
    for backend in ("core", "python"):
        none = predictor.predict_trajectories(learn.shape, init[:0], fingers[:0], backend=backend)
        assert none.shape == (0, t, 7)
    with pytest.raises(ValueError, match="seeds"):
        predictor.predict_trajectories(learn.shape, init, fingers, seeds=[1])


def test_paper_config_keeps_de():
    assert PAPER_CONFIG["search"] == "de"
    assert PushPredictor().config.search == "newton"
