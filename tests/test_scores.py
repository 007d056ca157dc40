"""Scores of predictive distributions (pushrs.metrics, docs/uncertainty.md): properties that hold
for the exact distributions, checked on synthetic cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pushrs import metrics, outcomes, shapes


@settings(max_examples=15, deadline=None)
@given(dim=st.integers(1, 3), seed=st.integers(0, 2**31 - 1),
       scale=st.floats(0.01, 10.0))
def test_coverage_of_exact_gaussian_draws_is_nominal(dim, seed, scale):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((dim, dim)) * scale
    cov = a @ a.T + 0.1 * scale**2 * np.eye(dim)
    chol = np.linalg.cholesky(cov)
    mean = rng.standard_normal(dim) * scale
    n_cases, n_draws = 600, 400
    hits = {lv: 0 for lv in metrics.COVERAGE_LEVELS}
    for _ in range(n_cases):
        draws = mean + rng.standard_normal((n_draws, dim)) @ chol.T
        truth = mean + chol @ rng.standard_normal(dim)
        got = metrics.region_coverage(draws if dim > 1 else draws[:, 0],
                                      truth if dim > 1 else float(truth[0]))
        for lv in hits:
            hits[lv] += got[lv]
    for lv, h in hits.items():
        sd = np.sqrt(lv * (1 - lv) / n_cases)
        assert abs(h / n_cases - lv) < 4.5 * sd + 0.01, (lv, h / n_cases)


@settings(max_examples=15, deadline=None)
@given(shift=st.floats(0.3, 2.0), stretch=st.sampled_from([0.5, 1.0, 2.0]),
       seed=st.integers(0, 2**31 - 1))
def test_energy_score_is_least_for_the_true_distribution(shift, stretch, seed):
    rng = np.random.default_rng(seed)
    truths = rng.standard_normal((300, 2))
    z = rng.standard_normal((300, 60, 2))
    right = np.mean([metrics.energy_score(z[i], truths[i]) for i in range(300)])
    wrong = np.mean([metrics.energy_score(stretch * z[i] + [shift, 0.0], truths[i])
                     for i in range(300)])
    assert right < wrong


def test_energy_score_of_one_point_mass_is_the_distance():
    x = np.array([[1.0, 2.0], [1.0, 2.0]])
    assert metrics.energy_score(x, np.array([4.0, 6.0])) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="truth"):
        metrics.energy_score(x, np.zeros(3))
    with pytest.raises(ValueError, match="samples"):
        metrics.energy_score(x[:1], np.zeros(2))


def test_pose_energy_score_is_in_metres_of_attached_points():
    box = shapes.as_shape("box")
    pose = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    moved = pose.copy()
    moved[0] += 0.03
    # Every draw 3 cm off in x: every attached point is 3 cm off.
    assert metrics.pose_energy_score(box, np.array([moved, moved]), pose) == pytest.approx(0.03)


@settings(max_examples=50, deadline=None)
@given(p=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
       q=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_brier_score_is_least_in_expectation_for_the_true_probabilities(p, q):
    p, q = np.array(p) + 1e-3, np.array(q) + 1e-3
    p, q = p / p.sum(), q / q.sum()
    exp = [sum(pc * metrics.brier_score(f, c) for pc, c in zip(p, outcomes.OUTCOMES))
           for f in (p, q)]
    assert exp[0] <= exp[1] + 1e-12


def test_brier_score_values_and_checks():
    assert metrics.brier_score({"slide": 1.0}, "slide") == 0.0
    assert metrics.brier_score({"slide": 1.0}, "topple") == 2.0
    assert metrics.brier_score([0.25] * 4, "none") == pytest.approx(0.75)
    with pytest.raises(ValueError, match="true_class"):
        metrics.brier_score([0.25] * 4, "fly")
    with pytest.raises(ValueError, match="probabilities"):
        metrics.brier_score([0.5] * 4, "none")
    with pytest.raises(ValueError, match="probabilities"):
        metrics.brier_score({"jump": 1.0}, "none")


def test_final_pose_coverage_and_yaw():
    rng = np.random.default_rng(0)
    n = 400
    finals = np.zeros((n, 7))
    finals[:, :2] = rng.normal(0.0, 0.01, (n, 2))
    yaws = np.pi + rng.normal(0.0, 0.1, n)  # across the wrap at +-pi
    finals[:, 3], finals[:, 6] = np.cos(yaws / 2), np.sin(yaws / 2)
    inside = np.array([0.0, 0.0, 0.0, np.cos(np.pi / 2), 0.0, 0.0, np.sin(np.pi / 2)])
    got = metrics.final_pose_coverage(finals, inside)
    assert got["position"][0.5] and got["yaw"][0.9] and got["yaw"][0.5]
    far = inside.copy()
    far[0] = 0.1
    half = np.array([1.0, 0.0, 0.0, 0.0])
    far[3:] = half
    got = metrics.final_pose_coverage(finals, far)
    assert not got["position"][0.9] and not got["yaw"][0.9]
    assert metrics.yaw(inside) == pytest.approx(np.pi)


def test_coverage_of_coinciding_draws_uses_the_tolerance():
    finals = np.tile([0.1, 0.2, 0.05, 1.0, 0.0, 0.0, 0.0], (8, 1))
    near, off = finals[0].copy(), finals[0].copy()
    near[0] += 0.5 * metrics.POSITION_TOLERANCE
    off[0] += 5 * metrics.POSITION_TOLERANCE
    assert metrics.final_pose_coverage(finals, near)["position"][0.9]
    assert not metrics.final_pose_coverage(finals, off)["position"][0.9]


def test_nlpd_and_class_probabilities():
    assert metrics.nlpd([-1.0, -3.0]) == 2.0
    with pytest.raises(ValueError, match="log_densities"):
        metrics.nlpd([])
    assert metrics.nlpd([-1.0, -np.inf]) == np.inf  # a density of zero
    for bad in ([np.nan], [np.inf, -np.inf]):
        with pytest.raises(ValueError, match="log_densities"):
            metrics.nlpd(bad)
    still = np.tile([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0], (3, 1))
    moved = still.copy()
    moved[1:, 0] = 0.05
    p = outcomes.class_probabilities([still, moved, moved, moved])
    assert p == {"none": 0.25, "slide": 0.75, "tilt": 0.0, "topple": 0.0}
