"""The fixed-spread baseline (pushrs.baselines.homoscedastic) and the scores experiment on a
tiny run (pushrs.uncertainty)."""

import json

import numpy as np
import pytest
from scipy import stats

from pushrs import cli, se3
from pushrs.baselines.homoscedastic import (
    MIN_STD,
    HomoscedasticGaussian,
    cross_fitted,
    final_residuals,
)


def test_step_density_is_the_gaussian_of_the_residuals():
    rng = np.random.default_rng(0)
    res = rng.normal(0, [0.01, 0.02, 0.001, 0.05, 0.01, 0.02], (500, 6))
    g = HomoscedasticGaussian.from_residuals(res, res)
    want_cov = res.T @ res / len(res) + np.diag(MIN_STD**2)
    assert np.allclose(g.step_cov, want_cov)
    pred, true = rng.normal(size=(3, 6)) * 0.01, rng.normal(size=(3, 6)) * 0.01
    want = stats.multivariate_normal(np.zeros(6), want_cov).logpdf(true - pred)
    assert np.allclose(g.step_log_density(pred, true), want)


def test_final_draws_spread_like_the_residuals():
    rng = np.random.default_rng(1)
    res = rng.normal(0, [0.02, 0.01, 0.0, 0.0, 0.0, 0.1], (2000, 6))
    g = HomoscedasticGaussian.from_residuals(None, res)
    p = np.array([0.3, 0.1, 0.05, 1.0, 0.0, 0.0, 0.0])
    finals = g.sample_finals(p, 4000, rng)
    r = final_residuals(np.repeat(p[None], len(finals), 0), finals)
    assert np.allclose(r.std(axis=0), np.sqrt(np.diag(g.final_cov)), rtol=0.06)
    with pytest.raises(ValueError, match="step_cov"):
        g.step_log_density(np.zeros((1, 6)), np.zeros((1, 6)))
    assert np.allclose(se3.log(se3.relative(p, finals[0])), r[0])


def test_cross_fitting_never_scores_a_trial_with_a_model_that_learnt_it():
    seen = []

    def fit(trials):
        return set(trials)

    def residuals(model, held):
        assert not model & set(held)
        seen.extend(held)
        return np.zeros((len(held), 6))

    out = cross_fitted(list(range(7)), fit, residuals, folds=2)
    assert sorted(seen) == list(range(7)) and out.shape == (7, 6)
    with pytest.raises(ValueError, match="learn"):
        cross_fitted([1], fit, residuals, folds=2)


def test_scores_experiment_tiny(tmp_path, capsys):
    assert cli.main(["experiment", "scores", "--tables", "table3", "--scale", "tiny",
                     "--draws", "4", "--no-physics", "--no-progress", "--seed", "1001",
                     "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "scores.json").read_text())
    assert [(r["learned"], r["predicted"]) for r in doc["rows"]] == [("box", "polyflap"),
                                                                   ("polyflap", "box")]
    for r in doc["rows"]:
        poe = r["scores"]["poe"]
        assert {"0.5", "0.9"} <= set(poe["coverage_position"])
        assert poe["energy_cm"] > 0 and 0 <= poe["brier"] <= 2
        assert r["scores"]["poe+fixed"]["nlpd"] is not None
    assert "poe+fixed" in capsys.readouterr().out
    assert (tmp_path / "scores_reliability.png").stat().st_size > 0
    assert len(doc["rows"][0]["scores"]["poe"]["coverage_yaw"]) == 9
    with pytest.raises(SystemExit):
        cli.main(["experiment", "scores", "--draws", "1"])
