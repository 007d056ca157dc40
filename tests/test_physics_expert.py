"""PushPredictor(physics=engine): the engine's one-step predictions in the product, both modes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pushrs import PushPredictor, Trial, pushers, shapes
from pushrs.baselines.limit_surface import LimitSurfacePredictor, planar_error
from pushrs.model.rollout import trial_seeds

R = 0.00475
H = 0.013
RECT = shapes.prism([[0.05, 0.03], [-0.05, 0.03], [-0.05, -0.03], [0.05, -0.03]], H, name="r")


def _pose(x, y, theta):
    return np.array([x, y, H / 2, math.cos(theta / 2), 0, 0, math.sin(theta / 2)])


def _paths(n, steps, seed):
    """``n`` starts and pusher paths of ``steps`` steps of 5 mm each against the rectangle's
    -x face (in its own frame), at random offsets and directions."""
    rng = np.random.default_rng(seed)
    starts, paths = [], []
    for _ in range(n):
        th, off = rng.uniform(-math.pi, math.pi), rng.uniform(-0.025, 0.025)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        b0 = _pose(*rng.uniform(-0.1, 0.1, 2), th)
        turn = rng.uniform(-0.3, 0.3)
        d = np.array([math.cos(turn), math.sin(turn)])
        local = np.array([[-0.05 - R, off]]) + 0.005 * np.arange(steps + 1)[:, None] * d
        f = np.zeros((steps + 1, 7))
        f[:, :2] = b0[:2] + local @ rot.T
        f[:, 2] = H / 2
        f[:, 3] = 1.0
        starts.append(b0)
        paths.append(f)
    return np.array(starts), np.array(paths)


def _trials(truth, n, steps, seed):
    b0, f = _paths(n, steps, seed)
    poses = truth.predict_trajectories(RECT, b0, f)
    return [Trial(RECT, f[i], poses[i], 1.0, pusher=pushers.sphere(R)) for i in range(n)]


def _ls(mu):
    """A limit surface of friction ``mu`` (given, so `fit` only takes the pusher)."""
    b0, f = _paths(1, 1, 0)
    return LimitSurfacePredictor(mu=mu).fit(
        [Trial(RECT, f[0], np.stack([b0[0], b0[0]]), 1.0, pusher=pushers.sphere(R))])


@pytest.fixture(scope="module")
def truth():
    return _ls(0.5)


def _batch(trials):
    return (np.stack([t.object_pose[0] for t in trials]),
            np.stack([t.finger_pose for t in trials]))


@pytest.mark.parametrize("mode", ["residual", "expert"])
def test_fit_and_predict_shapes(truth, mode):
    learn = _trials(truth, 20, 4, 1)
    model = PushPredictor(physics=_ls(0.2), physics_mode=mode).fit(learn)
    assert model.physics_mode == mode and model.physics.mu == 0.2  # a given mu stays
    assert model.n_samples == 20 * 4
    test = _trials(truth, 3, 4, 2)
    b, f = _batch(test)
    out = model.predict_trajectories(RECT, b, f)
    assert out.shape == (3, 5, 7)
    np.testing.assert_array_equal(out[:, 0], b)
    one = model.predict_trajectory(RECT, b[1], f[1], seed=trial_seeds(0, 3)[1])
    np.testing.assert_allclose(one, out[1], atol=1e-12)
    poses, steps = model.predict_trajectory(RECT, b[1], f[1], seed=trial_seeds(0, 3)[1],
                                            return_steps=True)
    assert len(steps) == 4 and steps[0].object_pose.shape == (7,)
    np.testing.assert_allclose(poses, one, atol=1e-12)
    st = model.predict_step(RECT, b[1], f[1, 0], f[1, 1], at_rest=True)
    np.testing.assert_allclose(st.object_pose, one[1], atol=1e-5)  # another seed


def test_the_engine_is_fitted_on_the_learning_trials(truth):
    learn = _trials(truth, 20, 1, 3)
    engine = LimitSurfacePredictor()
    PushPredictor(physics=engine).fit(learn)
    assert engine.mu == pytest.approx(0.5, abs=0.02)
    kept = LimitSurfacePredictor(mu=0.1).fit(learn)
    kept.mu = 0.3  # fitted by the caller
    PushPredictor(physics=kept, fit_physics=False).fit(learn)
    assert kept.mu == 0.3


@pytest.mark.parametrize("mode", ["residual", "expert"])
def test_a_perfect_engine_gives_its_own_prediction(truth, mode):
    """Learning trials made by the engine itself: every residual is zero, so the product
    predicts the engine's poses (to the search's and the kernels' resolution)."""
    learn = _trials(truth, 30, 3, 4)
    model = PushPredictor(physics=truth, physics_mode=mode, fit_physics=False).fit(learn)
    test = _trials(truth, 5, 3, 5)
    b, f = _batch(test)
    out = model.predict_trajectories(RECT, b, f)
    engine = truth.predict_trajectories(RECT, b, f)
    d, a = planar_error(out[:, -1], engine[:, -1])
    assert d.max() < 5e-4 and a.max() < 5e-3  # of pushes of 15 mm


def test_residual_mode_corrects_a_biased_engine(truth):
    """The engine's friction is wrong (frictionless, the object turns away less than it
    should); the residual learnt on the learning pushes brings the prediction back to the
    truth, far below the engine's own error."""
    learn = _trials(truth, 80, 1, 6)
    biased = LimitSurfacePredictor(mu=0.0)
    model = PushPredictor(physics=biased).fit(learn)  # mu given: fit takes the pusher only
    test = _trials(truth, 20, 1, 7)
    b, f = _batch(test)
    true_end = np.stack([t.object_pose[-1] for t in test])
    d_eng, a_eng = planar_error(biased.predict_trajectories(RECT, b, f)[:, -1], true_end)
    d, a = planar_error(model.predict_trajectories(RECT, b, f)[:, -1], true_end)
    assert a_eng.mean() > np.radians(1)  # the bias is there
    assert a.mean() < 0.35 * a_eng.mean() and d.mean() < 0.5 * d_eng.mean()


def test_repeated_steps_come_from_the_cache(truth):
    calls = []

    class Counting(LimitSurfacePredictor):
        def predict_steps(self, shape, b, a, a1, **kw):
            calls.append(len(b))
            return super().predict_steps(shape, b, a, a1, **kw)

    engine = Counting(mu=0.5)
    learn = _trials(truth, 10, 2, 8)
    model = PushPredictor(physics=engine).fit(learn)
    b, f = _batch(_trials(truth, 2, 2, 9))
    first = model.predict_trajectories(RECT, b, f)
    n = len(calls)
    np.testing.assert_array_equal(model.predict_trajectories(RECT, b, f), first)
    assert len(calls) == n  # every step a cache hit


def test_bad_arguments_name_themselves(truth):
    with pytest.raises(ValueError, match="physics_mode"):
        PushPredictor(physics=truth, physics_mode="both")
    with pytest.raises(ValueError, match="physics_mode"):
        PushPredictor(physics_mode="both")
    with pytest.raises(ValueError, match="physics"):
        PushPredictor(physics=object())
    with pytest.raises(ValueError, match="contact_constraint"):
        PushPredictor(physics=truth, contact_constraint="rescore")
    with pytest.raises(ValueError, match="method"):
        PushPredictor(physics=truth, physics_mode="expert", method="static")
    with pytest.raises(ValueError, match="fit_physics"):
        PushPredictor(physics=truth, fit_physics="yes")
    for weight in (0, -1.0, float("nan"), True, "2"):
        with pytest.raises(ValueError, match="physics_weight"):
            PushPredictor(physics=truth, physics_mode="expert", physics_weight=weight)
    plain = PushPredictor().fit(_trials(truth, 5, 2, 10))
    b, f = _batch(_trials(truth, 1, 2, 11))
    with pytest.raises(ValueError, match="jumps"):
        plain.predict_trajectory(RECT, b[0], f[0], jumps=np.zeros(3, dtype=bool))
    model = PushPredictor(physics=truth).fit(_trials(truth, 5, 2, 10))
    with pytest.raises(ValueError, match="jumps"):
        model.predict_trajectory(RECT, b[0], f[0], jumps=np.zeros(2, dtype=bool))


def test_a_physics_model_refuses_to_be_saved(truth, tmp_path):
    model = PushPredictor(physics=truth).fit(_trials(truth, 5, 2, 12))
    path = tmp_path / "m.npz"
    with pytest.raises(ValueError, match="physics"):
        model.save(path)
    assert not path.exists()
    other = model.with_config(seed=3)
    assert other.physics is truth and other.physics_mode == "residual"


def test_a_physics_model_refuses_to_sample(truth):
    trials = _trials(truth, 5, 2, 12)
    model = PushPredictor(physics=truth).fit(trials)
    t = trials[0]
    with pytest.raises(ValueError, match="physics"):
        model.sample_trajectories(t.shape, t.object_pose[0], t.finger_pose, 4, seed=0)


def test_mujoco_one_step_from_an_arbitrary_pose():
    """`PhysicsPredictor.predict_steps` is the kinematic replay of the two finger poses from
    the given pose, the world reset for each."""
    import pushrs
    from pushrs.baselines import PhysicsPredictor

    trials = pushrs.sim.collect("box", 1, seed=3, progress=False)
    t = trials[0]
    engine = PhysicsPredictor(replay="kinematic").fit(trials)
    b = t.object_pose[[0, 5]]
    b[1, :2] += [0.01, -0.02]  # not a pose of the trial
    a, a1 = t.finger_pose[[0, 5]], t.finger_pose[[1, 6]]
    out = engine.predict_steps(t.shape, b, a, a1)
    for k in range(2):
        np.testing.assert_array_equal(
            out[k], engine.predict_trajectory(t.shape, b[k], np.stack([a[k], a1[k]]))[-1])


@pytest.mark.parametrize("mode", ["residual", "expert"])
def test_add_grows_the_residuals_as_one_fit(truth, mode):
    """``fit(a).add(b)`` learns what ``fit(a + b)`` does with an engine whose friction is given
    (``add`` does not refit the engine)."""
    a, b = _trials(truth, 10, 2, 13), _trials(truth, 10, 2, 14)
    grown = PushPredictor(physics=_ls(0.2), physics_mode=mode).fit(a).add(b)
    whole = PushPredictor(physics=_ls(0.2), physics_mode=mode).fit(a + b)
    assert grown.n_samples == whole.n_samples == 40
    s, f = _batch(_trials(truth, 2, 2, 15))
    np.testing.assert_allclose(grown.predict_trajectories(RECT, s, f),
                               whole.predict_trajectories(RECT, s, f), atol=1e-12)


def test_with_config_gives_the_copy_its_own_residuals(truth):
    """Growing a ``with_config`` copy leaves the original's learnt spread and predictions."""
    a, b = _trials(truth, 10, 2, 13), _trials(truth, 10, 2, 14)
    model = PushPredictor(physics=_ls(0.2), physics_mode="expert", fit_physics=False).fit(a)
    s, f = _batch(_trials(truth, 2, 2, 15))
    before = model.predict_trajectories(RECT, s, f)
    n_before = model._physics.n_residuals
    model.with_config(n_modes=2).add(b)
    assert model._physics.n_residuals == n_before
    np.testing.assert_array_equal(model.predict_trajectories(RECT, s, f), before)


@pytest.mark.parametrize("mode", ["residual", "expert"])
def test_path_steps_with_zero_residuals_give_the_engines_whole_path(truth, mode):
    """``physics_steps="path"``: learning trials that are the engine's own whole-path rollouts
    have zero residuals against it, and the product then reproduces the engine's whole-path
    prediction of the test trials (the increments of its rollout, chained from the start)."""
    b0, f = _paths(20, 6, 4)
    learn = [Trial(RECT, f[i], truth.predict_trajectory(RECT, b0[i], f[i]), 1.0,
                   pusher=pushers.sphere(R)) for i in range(20)]
    model = PushPredictor(physics=truth, physics_mode=mode, physics_steps="path",
                          fit_physics=False).fit(learn)
    b, f = _batch(_trials(truth, 5, 6, 5))
    out = model.predict_trajectories(RECT, b, f)
    engine = truth.predict_trajectories(RECT, b, f)
    tol = 1e-12 if mode == "residual" else 5e-4  # the expert: the learnt experts pull too
    np.testing.assert_allclose(out, engine, atol=tol)
    assert model.with_config(seed=2)._physics.steps == "path"


def test_path_steps_chain_to_the_whole_path(truth):
    """`path_steps` applied from the start reproduces the paths to rounding, and the residual
    trials of a biased engine are taken against each learning trial's own whole rollout."""
    from pushrs.model import physics

    b, f = _batch(_trials(truth, 4, 5, 16))
    e = physics.PhysicsExpert(_ls(0.2), steps="path", fit_engine=False)
    paths = e.paths(RECT, b, f)
    pose = b.copy()
    for t in range(f.shape[1] - 1):
        pose = physics.path_steps(pose, paths, t)
        np.testing.assert_allclose(pose, paths[:, t + 1], atol=1e-12)
    learn = _trials(truth, 3, 5, 17)
    for t, p in zip(learn, e.trial_steps(learn)):
        whole = e.engine.predict_trajectory(RECT, t.object_pose[0], t.finger_pose)
        np.testing.assert_allclose(p[0], whole[1], atol=1e-12)
        assert p.shape == (t.n_steps - 1, 7)


def test_bad_physics_steps_name_themselves(truth):
    for bad in ("whole", None, 1):
        with pytest.raises(ValueError, match="physics_steps"):
            PushPredictor(physics=truth, physics_steps=bad)
        with pytest.raises(ValueError, match="physics_steps"):
            PushPredictor(physics_steps=bad)

    class StepsOnly:
        def predict_steps(self, shape, b, a, a1):
            return b

    with pytest.raises(ValueError, match="physics_steps"):
        PushPredictor(physics=StepsOnly(), physics_steps="path")


def test_path_steps_refuse_jumps_the_engine_cannot_take(truth):
    """An engine whose whole rollout has no pusher jumps cannot give the path of a trial that
    repositions: a ValueError naming ``physics_steps``, not a rollout through the object."""

    class TrajectoryOnly:
        def predict_trajectory(self, shape, pose, fingers):
            return truth.predict_trajectory(shape, pose, fingers)

    learn = _trials(truth, 5, 2, 18)
    model = PushPredictor(physics=TrajectoryOnly(), physics_steps="path").fit(learn)
    b, f = _batch(_trials(truth, 1, 2, 19))
    np.testing.assert_allclose(model.predict_trajectory(RECT, b[0], f[0])[0], b[0])
    with pytest.raises(ValueError, match="physics_steps"):
        model.predict_trajectory(RECT, b[0], f[0], jumps=np.array([False, True, False]))
