"""The model's predictive distributions: the Laplace Hessian, step mixtures and drawn
trajectories (pushrs.model.sample)."""

import numpy as np
import pytest

import pushrs
from pushrs.geometry import proximity_query
from pushrs.model import sample
from pushrs.model import step as step_mod


@pytest.fixture(scope="module")
def learn():
    return pushrs.sim.collect("box", 12, seed=21, workers=1, progress=False)


@pytest.fixture(scope="module")
def model(learn):
    return pushrs.PushPredictor().fit(learn)


@pytest.fixture(scope="module")
def trial():
    return pushrs.sim.collect("box", 1, seed=22, workers=1, progress=False)[0]


def _moving_step(model, trial):
    """A step of ``trial`` that the product decides (not the rest shortcut), its distribution."""
    for t in range(5, len(trial.finger_pose) - 1):
        dist, _ = sample.step_distribution(model, "box", trial.object_pose[t],
                                            trial.finger_pose[t], trial.finger_pose[t + 1])
        if not dist.deterministic:
            return t, dist
    pytest.skip("no step of the trial reaches the product")


def test_hessian_matches_finite_differences_of_the_log_score(model, trial):
    t, _ = _moving_step(model, trial)
    cfg, state = model.config, model.state
    query = proximity_query(pushrs.shapes.as_shape("box"), state.pusher)
    b, a, a1 = trial.object_pose[t], trial.finger_pose[t], trial.finger_pose[t + 1]
    pending = step_mod.plan(cfg, state, b, a, a1, False, query.query(a[None], b[None]), 0)
    cond = model._method_product().condition(pending.ys, pending.offsets,
                                             step_mod.cond_options(cfg, pending.d_max))
    x = np.asarray(cond.search(seed=0).motion)
    h = np.asarray(cond.hessian(x))[0]
    assert h.shape == (6, 6) and np.allclose(h, h.T, atol=1e-8 * np.abs(h).max())
    eps = np.array([1e-5] * 3 + [1e-4] * 3)
    fd = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            pts = []
            for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                y = x.copy()
                y[i] += si * eps[i]
                y[j] += sj * eps[j]
                pts.append(y)
            f = np.asarray(cond.log_score(np.array(pts)))
            fd[i, j] = (f[0] - f[1] - f[2] + f[3]) / (4 * eps[i] * eps[j])
    # The frame map's second derivative is left out: close, not equal.
    assert np.linalg.norm(fd - h) / np.linalg.norm(fd) < 0.05
    with pytest.raises(ValueError, match="motions"):
        cond.hessian(np.zeros((2, 5)))


def test_laplace_mixture_weights_and_density():
    means = np.array([[0.005] * 6, [0.015] * 6])  # both moving (not at rest)
    prec = np.diag(1.0 / np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]) ** 2)
    covs, w = sample.laplace(means, np.array([0.0, 0.0]), np.array([-prec, -4 * prec]))
    assert np.allclose(covs[0], np.linalg.inv(prec)) and np.allclose(covs[1],
                                                                     np.linalg.inv(4 * prec))
    # Equal peaks: the wider one carries 2^6 / (1 + 2^6) of the mass (|S|^(1/2) ratio 2^6).
    assert w[0] == pytest.approx(64 / 65)
    dist = sample.StepDistribution(means, covs, w)
    rng = np.random.default_rng(0)
    draws = dist.sample(rng, 4000)
    # The translations (1 mm and 0.5 mm spread, 17 mm apart) tell the components apart.
    near1 = (np.linalg.norm(draws[:, :3] - means[1, :3], axis=1)
             < np.linalg.norm(draws[:, :3] - means[0, :3], axis=1))
    assert np.mean(near1) == pytest.approx(1 / 65, abs=0.008)
    one = sample.gaussian_mixture_logpdf(means[:1], means[:1], covs[:1], np.ones(1))
    assert one[0] == pytest.approx(-0.5 * np.linalg.slogdet(2 * np.pi * covs[0])[1])


def test_sampled_trajectories_are_reproducible_whatever_the_threads(model, trial):
    a = model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose[:40], 6, seed=5)
    b = model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose[:40], 6, seed=5,
                                  threads=1)
    c = model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose[:40], 6, seed=6)
    assert a.shape == (6, 40, 7)
    assert np.array_equal(a, b)
    assert np.all(a[:, 0] == trial.object_pose[0])
    assert not np.array_equal(a, c)
    # The draws differ from each other where the object moves.
    assert np.ptp(a[:, -1, 0]) > 0 or np.ptp(trial.object_pose[:40, 0]) < 1e-3


def test_sample_trajectories_rejects_bad_arguments(model, trial):
    with pytest.raises(ValueError, match="n:"):
        model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose, -1, seed=0)
    with pytest.raises(ValueError, match="inflation"):
        model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose, 2, seed=0,
                                  inflation=0.0)
    with pytest.raises(ValueError, match="method"):
        model.with_config(method="static").sample_trajectories(
            "box", trial.object_pose[0], trial.finger_pose, 2, seed=0)
    with pytest.raises(ValueError, match="finger_pose"):
        model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose[:, :6], 2,
                                  seed=0)


def test_render_draws_sampled_trajectories_as_ghosts(model, trial):
    from pushrs import render

    pred = model.predict_trajectory("box", trial.object_pose[0], trial.finger_pose)
    draws = model.sample_trajectories("box", trial.object_pose[0], trial.finger_pose, 3, seed=1,
                                      inflation=4.0)
    plain = render.trial(trial, pred, step=-1, width=160, height=120, caption=False)
    ghosts = render.trial(trial, pred, step=-1, width=160, height=120, caption=False,
                          samples=draws)
    assert ghosts.shape == plain.shape
    assert np.any(np.all(ghosts == render.SAMPLE_RGB, axis=-1))
    assert not np.any(np.all(plain == render.SAMPLE_RGB, axis=-1))
    with pytest.raises(ValueError, match="samples"):
        render.trial(trial, None, step=-1, samples=draws)
    with pytest.raises(ValueError, match="samples"):
        render.trial(trial, pred, step=-1, samples=draws[:, :5])


def test_inflation_per_coordinate_scales_the_laplace_spread():
    prec = np.diag(1.0 / np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]) ** 2)
    c = np.array([1.0, 2.0, 1.0, 1.0, 1.0, 3.0])
    base, w0 = sample.laplace(np.full((1, 6), 0.01), np.zeros(1), -prec[None])
    wide, w1 = sample.laplace(np.full((1, 6), 0.01), np.zeros(1), -prec[None], c)
    assert np.allclose(wide[0], base[0] * np.outer(c, c)) and np.array_equal(w0, w1)
    assert np.array_equal(sample.check_inflation(2.0), np.full(6, 2.0))
    for bad in (0.0, -1.0, [1.0, 2.0], np.inf, [1.0] * 5 + [np.nan]):
        with pytest.raises(ValueError, match="inflation"):
            sample.check_inflation(bad)


def test_fit_inflation_and_calibration_error():
    from pushrs import uncertainty

    rng = np.random.default_rng(3)
    z = rng.standard_normal((20000, 6)) * np.array([1, 2, 1, 1, 1, 3])
    assert np.allclose(uncertainty.fit_inflation(z), [1, 2, 1, 1, 1, 3], rtol=0.03)
    perfect = {"coverage_position": {"0.5": 0.5, "0.9": 0.9},
               "coverage_yaw": {"0.5": 0.5, "0.9": 0.9}}
    assert uncertainty.calibration_error(perfect) == 0.0
    off = {"coverage_position": {"0.5": 0.3, "0.9": 0.9},
           "coverage_yaw": {"0.5": 0.5, "0.9": 0.5}}
    assert uncertainty.calibration_error(off) == pytest.approx((0.2 + 0.4) / 4)


def test_a_still_mode_is_one_narrow_gaussian_in_the_draws_and_the_density():
    prec = np.diag(1.0 / np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]) ** 2)
    means = np.array([[0.0] * 6, [0.01] * 6])
    covs, w = sample.laplace(means, np.zeros(2), np.array([-prec, -prec]))
    assert np.allclose(covs[0], np.diag(sample.STILL_STD**2))
    assert np.allclose(covs[1], np.linalg.inv(prec)) and w[0] == pytest.approx(0.5)
    dist = sample.StepDistribution(means, covs, w)
    draws = dist.sample(np.random.default_rng(1), 4000)
    still = np.array([step_mod.motion_at_rest(m) for m in draws])
    # The still mode's draws spread (not a point) and stay at rest.
    assert np.mean(still) == pytest.approx(0.5, abs=0.03)
    assert np.std(draws[still, 0]) == pytest.approx(sample.STILL_STD[0], rel=0.1)
    # The density is the one the draws come from: its mean log density at the draws matches
    # minus the mixture's entropy estimated from them (both ~ -log of a narrow Gaussian).
    lp = dist.log_density(draws)
    assert np.all(np.isfinite(lp))
    near = sample.gaussian_mixture_logpdf(draws[still], means[:1], covs[:1], np.ones(1))
    assert np.allclose(lp[still], near + np.log(0.5), atol=1e-6)


def test_the_laplace_spread_is_floored_at_min_std():
    prec = np.diag(1.0 / np.array([1e-6, 1e-3, 1e-3, 1e-5, 1e-2, 1e-2]) ** 2)
    covs, _ = sample.laplace(np.full((1, 6), 0.01), np.zeros(1), -prec[None])
    sd = np.sqrt(np.diag(covs[0]))
    assert np.allclose(sd[[0, 3]], sample.MIN_STD[[0, 3]])
    assert np.allclose(sd[[1, 2, 4, 5]], [1e-3, 1e-3, 1e-2, 1e-2])
    wide, _ = sample.laplace(np.full((1, 6), 0.01), np.zeros(1), -prec[None], 2.0)
    assert np.allclose(wide[0], 4 * covs[0])


def test_defensive_mixture_bounds_the_density_far_from_the_modes():
    prec = np.diag(1.0 / np.array([1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]) ** 2)
    means = np.full((1, 6), 0.01)
    covs, w = sample.laplace(means, np.zeros(1), -prec[None])
    base = sample.StepDistribution(means, covs, w)
    wide = np.diag([1e-2, 1e-2, 1e-2, 1e-1, 1e-1, 1e-1]) ** 2
    dist = sample.with_defensive(base, np.zeros(6), (0.1, wide))
    assert dist.weights == pytest.approx([0.9, 0.1]) and np.allclose(dist.covariances[1], wide)
    far = np.array([[0.05, 0.0, 0.0, 0.0, 0.0, 0.3]])
    floor = np.log(0.1) + sample.gaussian_mixture_logpdf(far, np.zeros((1, 6)), wide[None],
                                                         np.ones(1))[0]
    assert dist.log_density(far)[0] == pytest.approx(floor, abs=1e-9)
    assert base.log_density(far)[0] < floor - 100
    # Its draws come from the same mixture: a tenth from the wide component.
    draws = dist.sample(np.random.default_rng(2), 4000)
    assert np.mean(np.abs(draws[:, 5] - 0.01) > 0.05) == pytest.approx(0.1 * 0.62, abs=0.02)
    assert sample.with_defensive(base, np.zeros(6), None) is base
    assert sample.with_defensive(base, np.zeros(6), (0.0, wide)) is base
    for bad in ((1.0, wide), (-0.1, wide), (0.1, np.eye(5)), (0.1, -np.eye(6)), 0.1):
        with pytest.raises(ValueError, match="defensive"):
            sample.check_defensive(bad)


def test_sample_trajectories_with_a_defensive_spread(model, trial):
    fingers = trial.finger_pose[:30]
    a = model.sample_trajectories("box", trial.object_pose[0], fingers, 4, seed=3)
    b = model.sample_trajectories("box", trial.object_pose[0], fingers, 4, seed=3,
                                  defensive=(0.0, np.eye(6)))
    assert np.array_equal(a, b)
    c = model.sample_trajectories("box", trial.object_pose[0], fingers, 4, seed=3,
                                  defensive=(0.5, np.diag([1e-4] * 3 + [1e-2] * 3) ** 2))
    assert c.shape == a.shape and np.array_equal(c[:, 0], a[:, 0]) and not np.array_equal(a, c)
    with pytest.raises(ValueError, match="defensive"):
        model.sample_trajectories("box", trial.object_pose[0], fingers, 4, seed=3,
                                  defensive=(1.5, np.eye(6)))


def test_step_scores_defensive_bound_and_planar_marginal(model):
    from pushrs import uncertainty
    from pushrs.baselines.homoscedastic import HomoscedasticGaussian

    short = pushrs.sim.collect("box", 1, seed=22, workers=1, progress=False)
    fixed = HomoscedasticGaussian(np.diag([2e-3] * 3 + [2e-2] * 3) ** 2)
    for coords in (None, uncertainty.PLANAR):
        mine, theirs = uncertainty.step_scores(model, "box", short, seed=0, inflation=1.0,
                                               fixed=fixed, defensive=0.03, coordinates=coords)
        assert len(mine) == len(theirs) > 0 and np.all(np.isfinite(mine))
        # The fixed spread's share bounds the density from below: at most -log(w) nats worse.
        assert np.all(mine >= np.log(0.03) + theirs - 1e-9)
    with pytest.raises(ValueError, match="fixed"):
        uncertainty.step_scores(model, "box", short, seed=0, inflation=1.0, defensive=0.03)
