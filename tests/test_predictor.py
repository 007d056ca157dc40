"""The push predictor end to end on a small simulated dataset."""

import numpy as np
import pytest

import pushrs
from pushrs import metrics
from pushrs.predictor import PAPER_CONFIG, PushPredictor, moving_bandwidth, trial_seeds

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


def test_moving_bandwidth_widens_only_motion_columns():
    rng = np.random.default_rng(0)
    n = 2000
    samples = rng.normal(size=(n, 9))
    moving = np.zeros(n, dtype=bool)
    moving[:200] = True
    samples[~moving, 3:] = 0.0  # resting samples: a point mass at zero motion
    samples[moving, 3:] *= 0.01
    silverman = np.asarray(pushrs.KernelDensity(samples).bandwidth)
    bw = moving_bandwidth(samples, moving)
    np.testing.assert_array_equal(bw[:3], silverman[:3])
    factor = (4.0 / (11 * n)) ** (1.0 / 13)
    np.testing.assert_allclose(bw[3:], samples[moving, 3:].std(axis=0, ddof=1) * factor)
    assert np.all(bw[3:] > 2 * silverman[3:])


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
        ({"penetration_fallback": "up"}, "penetration_fallback"),
        ({"warm_start": "on"}, "warm_start"),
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
    with pytest.raises(ValueError, match="seeds"):
        predictor.predict_trajectories(learn.shape, init, fingers, seeds=[1])


def test_warm_start_rollouts_batch_as_one_at_a_time(model, learn):
    predictor = model.with_config(warm_start="few")
    assert model.config.warm_start == "off"
    trials = list(learn)[:2]
    t = min(len(tr.finger_pose) for tr in trials)
    init = np.array([tr.object_pose[0] for tr in trials])
    fingers = np.array([tr.finger_pose[:t] for tr in trials])
    batch = predictor.predict_trajectories(learn.shape, init, fingers, seed=9, threads=2)
    for k, s in enumerate(trial_seeds(9, 2)):
        one, steps = predictor.predict_trajectory(learn.shape, init[k], fingers[k], seed=s,
                                                  return_steps=True)
        np.testing.assert_array_equal(batch[k], one)
        # Fewer seeds than the cold search: fewer passes over the kernels on some step.
        _, cold = model.predict_trajectory(learn.shape, init[k], fingers[k], seed=s,
                                           return_steps=True)
        assert sum(st.nfev for st in steps) != sum(st.nfev for st in cold)


def test_paper_config_keeps_de():
    assert PAPER_CONFIG["search"] == "de"
    assert PushPredictor().config.search == "newton"
    assert PushPredictor().config.penetration_fallback == "push-out"


def _pushing_step(model, learn):
    """A learning step in which the object moves and staying put would let the finger sink
    into it: its plan, and the proximity query."""
    from pushrs.geometry import proximity_query
    from pushrs.predictor import _Pending

    query = proximity_query(learn.shape, model.pusher)
    for trial in learn:
        b, a = trial.object_pose, trial.finger_pose
        stay = query.query(a[1:], b[:-1]).distance
        for t in np.flatnonzero(stay < -(model.contact_depth + 0.004)):
            prox = query.query(a[t], b[t])
            plan = model._step_plan(b[t], a[t], a[t + 1], False, prox, 0)
            if isinstance(plan, _Pending):
                return plan, query
    raise AssertionError("no pushing step in the learning trials")


def test_push_out_lifts_a_penetrating_mode_out_of_the_finger(model, learn):
    from pushrs import se3
    from pushrs.predictor import PENETRATION_MARGIN

    plan, query = _pushing_step(model, learn)
    m = model.with_config(penetration_fallback="push-out")
    stay = np.zeros((1, 6))
    modes, scores, _ = m._push_out_modes(query, plan, stay, np.array([0.0]))
    pose = se3.compose(plan.b, se3.exp(modes[0]))
    depth = -query.query(plan.a1, pose).distance[0]
    assert depth <= model.contact_depth + PENETRATION_MARGIN
    assert np.linalg.norm(modes[0][:3]) > 1e-3  # it moved
    np.testing.assert_array_equal(modes[1], stay[0])  # the product's own mode follows
    assert np.isfinite(scores[0])
    # The previous rule keeps the only mode, penetrating.
    best, _ = model.with_config(penetration_fallback="least")._least_penetrating(
        query, plan.b, plan.a1, stay)
    assert best == 0


def test_penetration_fallback_is_checked():
    with pytest.raises(ValueError, match="penetration_fallback"):
        PushPredictor(penetration_fallback="sideways")
