"""Tests of pushrs.bench.reference against brute-force NumPy/SciPy computations and MuJoCo's math."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy import integrate, special, stats

from pushrs.bench import reference as ref

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.hstack([rng.normal(size=(n, 3)), q])


def random_motions(rng: np.random.Generator, n: int, max_angle: float = 3.0) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, max_angle, size=(n, 1))
    return np.hstack([rng.normal(size=(n, 3)), axis * angle])


def same_pose(a: np.ndarray, b: np.ndarray, atol: float = 1e-12) -> bool:
    """Poses equal up to the quaternion sign (q and -q are one rotation)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    sign = np.sign(np.sum(a[:, 3:] * b[:, 3:], axis=1, keepdims=True))
    return np.allclose(a[:, :3], b[:, :3], atol=atol) and np.allclose(
        a[:, 3:], sign * b[:, 3:], atol=atol
    )


def homogeneous(pose: np.ndarray) -> np.ndarray:
    """4x4 matrix of a pose, through MuJoCo's quaternion-to-matrix."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, pose[3:])
    out = np.eye(4)
    out[:3, :3] = mat.reshape(3, 3)
    out[:3, 3] = pose[:3]
    return out


# ----------------------------------------------------------------------------------- se3


def test_exp_rotation_matches_mujoco_and_rodrigues():
    rng = np.random.default_rng(1)
    for v in random_motions(rng, 20):
        p = ref.exp(v)
        assert p.shape == (7,) and p[3] >= 0
        r = v[3:]
        theta = np.linalg.norm(r)
        k = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]) / theta
        rodrigues = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k
        np.testing.assert_allclose(homogeneous(p)[:3, :3], rodrigues, atol=1e-12)
        np.testing.assert_allclose(p[:3], v[:3], atol=0)


def test_compose_inverse_transform_points_match_mujoco():
    rng = np.random.default_rng(2)
    a, b = random_poses(rng, 10), random_poses(rng, 10)
    ab = ref.compose(a, b)
    inv = ref.inverse(a)
    for i in range(10):
        pos, quat = np.zeros(3), np.zeros(4)
        mujoco.mju_mulPose(pos, quat, a[i, :3], a[i, 3:], b[i, :3], b[i, 3:])
        assert same_pose(ab[i], np.concatenate([pos, quat]))
        mujoco.mju_negPose(pos, quat, a[i, :3], a[i, 3:])
        assert same_pose(inv[i], np.concatenate([pos, quat]))
        pts = rng.normal(size=(4, 3))
        want = np.zeros((4, 3))
        for j in range(4):
            mujoco.mju_trnVecPose(want[j], a[i, :3], a[i, 3:], pts[j])
        np.testing.assert_allclose(ref.transform_points(a[i], pts), want, atol=1e-12)


def test_relative_and_express_match_matrices():
    rng = np.random.default_rng(3)
    a, b = random_poses(rng, 8), random_poses(rng, 8)
    rel = ref.relative(a, b)
    ex = ref.express(a, b)
    for i in range(8):
        ha, hb = homogeneous(a[i]), homogeneous(b[i])
        np.testing.assert_allclose(homogeneous(rel[i]), np.linalg.inv(ha) @ hb, atol=1e-12)
        np.testing.assert_allclose(homogeneous(ex[i]), np.linalg.inv(hb) @ ha @ hb, atol=1e-12)
    # One frame broadcast over many motions; single rows give single rows.
    np.testing.assert_allclose(ref.express(a, b[0]), ref.express(a, np.tile(b[0], (8, 1))))
    assert ref.express(a[0], b[0]).shape == (7,)
    assert ref.compose(a, b[0]).shape == (8, 7)
    assert same_pose(ref.compose(a, ref.inverse(a)), np.tile(IDENTITY, (8, 1)))


def test_exp_log_round_trips_and_wrap():
    rng = np.random.default_rng(4)
    v = random_motions(rng, 50, max_angle=math.pi - 1e-6)
    np.testing.assert_allclose(ref.log(ref.exp(v)), v, atol=1e-10)
    p = random_poses(rng, 50)
    assert same_pose(ref.exp(ref.log(p)), p)
    # q and -q: same motion; angles beyond pi wrap into the ball |r| <= pi.
    flipped = p.copy()
    flipped[:, 3:] *= -1
    np.testing.assert_allclose(ref.log(flipped), ref.log(p), atol=1e-12)
    axis = np.array([0.0, 0.6, 0.8])
    long = np.concatenate([[1.0, 2.0, 3.0], (math.pi + 0.5) * axis])
    short = ref.log(ref.exp(long))
    np.testing.assert_allclose(short[3:], -(math.pi - 0.5) * axis, atol=1e-12)
    assert np.all(np.linalg.norm(ref.log(p)[:, 3:], axis=1) <= math.pi + 1e-12)


def test_se3_rejects_bad_input():
    with pytest.raises(ValueError, match="v"):
        ref.exp(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="unit quaternion"):
        ref.log(np.array([0, 0, 0, 2.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="finite"):
        ref.exp(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="row counts"):
        ref.compose(np.tile(IDENTITY, (2, 1)), np.tile(IDENTITY, (3, 1)))


# ----------------------------------------------------------------------------- bandwidths


def test_bandwidth_rules_and_floor():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(500, 4)) * [1.0, 2.0, 0.5, 0.0]
    sigma = np.std(x, axis=0, ddof=1)
    silver = np.maximum(sigma * (4.0 / (6 * 500)) ** (1 / 8), ref.MIN_BANDWIDTH)
    scott = np.maximum(sigma * 500 ** (-1 / 8), ref.MIN_BANDWIDTH)
    np.testing.assert_allclose(ref.silverman_bandwidth(x), silver, rtol=1e-14)
    np.testing.assert_allclose(ref.scott_bandwidth(x), scott, rtol=1e-14)
    assert ref.silverman_bandwidth(x)[3] == ref.MIN_BANDWIDTH == 1e-6
    np.testing.assert_allclose(ref.ReferenceKDE(x).bandwidth, silver)
    np.testing.assert_allclose(ref.ReferenceKDE(x, "scott").bandwidth, scott)
    h = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(ref.ReferenceKDE(x, h).bandwidth, h)
    for bad in ("tophat", np.array([0.1, 0.2, 0.3]), np.array([0.1, 0.2, 0.3, 0.0])):
        with pytest.raises(ValueError, match="bandwidth"):
            ref.ReferenceKDE(x, bad)
    with pytest.raises(ValueError, match="2 samples"):
        ref.ReferenceKDE(x[:1])


def test_add_appends_and_recomputes_rule():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(300, 2))
    kde = ref.ReferenceKDE(x[:100])
    kde.add(x[100:])
    full = ref.ReferenceKDE(x)
    assert kde.n_samples == 300 and kde.dim == 2
    np.testing.assert_allclose(kde.bandwidth, full.bandwidth)
    np.testing.assert_allclose(kde.log_density(x[:5]), full.log_density(x[:5]), rtol=1e-12)


# ------------------------------------------------------------------------- joint density


def brute_log_density(samples, h, x):
    """(1/N) sum_i N(x; X_i, diag(h^2)) through scipy.stats.multivariate_normal, one by one."""
    cov = np.diag(h**2)
    dens = np.array(
        [np.mean([stats.multivariate_normal(mean=s, cov=cov).pdf(xi) for s in samples]) for xi in x]
    )
    return np.log(dens)


def test_log_density_matches_brute_force():
    rng = np.random.default_rng(7)
    samples = rng.normal(size=(40, 3)) * [1.0, 0.1, 3.0] + [5.0, -2.0, 100.0]
    kde = ref.ReferenceKDE(samples)
    x = samples[:6] + rng.normal(size=(6, 3)) * [0.5, 0.05, 1.0]
    np.testing.assert_allclose(
        kde.log_density(x), brute_log_density(samples, kde.bandwidth, x), rtol=1e-10
    )
    # Far from the data the density underflows in linear space but not in log space.
    far = np.array([[50.0, 0.0, 100.0]])
    d = ((far - samples) / kde.bandwidth) ** 2
    want = special.logsumexp(
        -0.5 * d.sum(1) - np.log(kde.bandwidth).sum() - 1.5 * math.log(2 * math.pi)
    ) - math.log(40)
    got = kde.log_density(far)
    assert np.isfinite(got[0]) and got[0] < -1000
    np.testing.assert_allclose(got, [want], rtol=1e-10)


def test_log_density_chunked_equals_unchunked(monkeypatch):
    rng = np.random.default_rng(8)
    samples = rng.normal(size=(1000, 5))
    x = rng.normal(size=(37, 5))
    kde = ref.ReferenceKDE(samples)
    full = kde.log_density(x)
    monkeypatch.setattr(ref, "_CHUNK_ELEMS", 3000)
    np.testing.assert_allclose(ref.ReferenceKDE(samples).log_density(x), full, rtol=1e-13)


def test_logsumexp_rows_matches_scipy():
    a = np.random.default_rng(9).normal(size=(7, 50)) * 300
    np.testing.assert_allclose(ref._logsumexp_rows(a.copy()), special.logsumexp(a, axis=1))


def test_kde_integrates_to_one_in_1d_and_2d():
    rng = np.random.default_rng(10)
    kde1 = ref.ReferenceKDE(rng.normal(size=(30, 1)) * 2.0)

    def p1(t):
        return math.exp(kde1.log_density(np.array([[t]]))[0])

    total, _ = integrate.quad(p1, -30, 30, limit=200, points=[0.0])
    assert abs(total - 1.0) < 1e-8

    kde2 = ref.ReferenceKDE(rng.normal(size=(25, 2)) * [1.0, 0.5], np.array([0.3, 0.2]))
    g = np.linspace(-6, 6, 601)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    dens = np.exp(kde2.log_density(np.column_stack([gx.ravel(), gy.ravel()]))).reshape(gx.shape)
    total2 = integrate.trapezoid(integrate.trapezoid(dens, g, axis=1), g)
    assert abs(total2 - 1.0) < 1e-6


def test_kde_rejects_bad_input():
    kde = ref.ReferenceKDE(np.random.default_rng(0).normal(size=(10, 3)))
    with pytest.raises(ValueError, match="x"):
        kde.log_density(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="x"):
        kde.log_density(np.zeros(3))
    with pytest.raises(ValueError, match="samples"):
        ref.ReferenceKDE(np.array([[0.0, np.inf]]))
    with pytest.raises(ValueError, match="d_max"):
        kde.conditional(np.zeros(1), [0], d_max=0.0)
    with pytest.raises(ValueError, match="dims"):
        kde.conditional(np.zeros(2), [0, 0])
    with pytest.raises(ValueError, match="dims"):
        kde.conditional(np.zeros(1), [3])
    with pytest.raises(ValueError, match="y"):
        kde.conditional(np.zeros(2), [0])
    with pytest.raises(ValueError, match="fallback"):
        kde.conditional(np.zeros(1), [0], fallback="mean")


# --------------------------------------------------------------------------- conditionals


def test_conditional_matches_brute_force():
    rng = np.random.default_rng(11)
    samples = rng.normal(size=(200, 4))
    h = np.array([0.4, 0.3, 0.5, 0.2])
    kde = ref.ReferenceKDE(samples, h)
    y, dims, d_max = np.array([0.3, -0.2]), [2, 0], 6.0
    cond = kde.conditional(y, dims, d_max=d_max)

    d = np.array([((y[0] - s[2]) / h[2]) ** 2 + ((y[1] - s[0]) / h[0]) ** 2 for s in samples])
    keep = np.flatnonzero(d <= d_max)
    w = np.exp(-d[keep] / 2)
    w /= w.sum()
    assert 0 < keep.size < 200 and not cond.empty and not cond.fallback_used
    np.testing.assert_array_equal(cond.indices, keep)
    np.testing.assert_array_equal(cond.dims, [1, 3])
    np.testing.assert_allclose(cond.weights, w, rtol=1e-12)
    assert abs(cond.weights.sum() - 1.0) < 1e-12
    np.testing.assert_allclose(cond.samples, samples[keep][:, [1, 3]])
    np.testing.assert_allclose(cond.bandwidth, h[[1, 3]])
    np.testing.assert_allclose(cond.mean(), w @ samples[keep][:, [1, 3]], rtol=1e-12)
    np.testing.assert_allclose(kde.sq_mahalanobis(y, dims), d, rtol=1e-12)

    z = rng.normal(size=(5, 2))
    want = [
        math.log(
            sum(
                wi * stats.norm.pdf(zq[0], s[1], h[1]) * stats.norm.pdf(zq[1], s[3], h[3])
                for wi, s in zip(w, samples[keep])
            )
        )
        for zq in z
    ]
    np.testing.assert_allclose(cond.log_density(z), want, rtol=1e-10)


def test_conditional_empty_and_nearest_fallback():
    rng = np.random.default_rng(12)
    samples = rng.normal(size=(100, 3))
    kde = ref.ReferenceKDE(samples, np.array([0.1, 1.0, 1.0]))
    y = np.array([40.0])
    empty = kde.conditional(y, [0], d_max=10.0)
    assert empty.empty and empty.n_samples == 0
    assert np.all(np.isneginf(empty.log_density(np.zeros((3, 2)))))
    with pytest.raises(ref.EmptyConditionalError):
        empty.sample(3, seed=0)
    with pytest.raises(ref.EmptyConditionalError):
        empty.mean()

    near = kde.conditional(y, [0], d_max=10.0, fallback="nearest", k_nearest=5)
    d = ((y[0] - samples[:, 0]) / 0.1) ** 2
    order = np.argsort(d)[:5]
    assert not near.empty and near.fallback_used
    np.testing.assert_array_equal(near.indices, order)
    w = np.exp(-(d[order] - d[order].min()) / 2)
    np.testing.assert_allclose(near.weights, w / w.sum(), rtol=1e-10)
    assert np.all(np.isfinite(near.log_density(np.zeros((2, 2)))))


def test_conditional_sampling_moments_and_determinism():
    rng = np.random.default_rng(13)
    samples = rng.normal(size=(300, 3))
    kde = ref.ReferenceKDE(samples, np.array([0.5, 0.2, 0.3]))
    cond = kde.conditional(np.array([0.4]), [0], d_max=20.0)
    draws = cond.sample(40_000, seed=5)
    mean = cond.mean()
    var = cond.weights @ (cond.samples - mean) ** 2 + cond.bandwidth**2
    np.testing.assert_allclose(draws.mean(0), mean, atol=4 * np.sqrt(var / 40_000).max())
    np.testing.assert_allclose(draws.var(0), var, rtol=0.03)
    np.testing.assert_array_equal(
        cond.sample(10, seed=5), cond.sample(10, np.random.default_rng(5))
    )
    assert not np.array_equal(cond.sample(10, seed=5), cond.sample(10, seed=6))


def test_conditional_approaches_gaussian_conditional():
    rng = np.random.default_rng(14)
    rho, n, y0 = 0.8, 100_000, 0.7
    x = rng.multivariate_normal([0.0, 0.0], [[1.0, rho], [rho, 1.0]], size=n)
    kde = ref.ReferenceKDE(x)
    hy, hz = kde.bandwidth
    cond = kde.conditional(np.array([y0]), [0], d_max=1e6)
    mean = cond.mean()[0]
    var = cond.weights @ (cond.samples[:, 0] - mean) ** 2 + hz**2
    # The KDE's conditional is the conditional of the kernel-smoothed joint, cov + diag(h^2) ...
    assert abs(mean - rho * y0 / (1 + hy**2)) < 0.015
    assert abs(var - (1 + hz**2 - rho**2 / (1 + hy**2))) < 0.015
    # ... which approaches the analytic conditional N(rho y0, 1 - rho^2) as h -> 0.
    assert abs(mean - rho * y0) < 0.03
    assert abs(var - (1 - rho**2)) < 0.06


# ------------------------------------------------------------------------ product of experts


def two_mode_problem():
    """Two experts, each bimodal in tx; only tx = 1 is feasible for both.

    Expert A (identity frame) has modes at tx = -1 and tx = +1; expert B lives in a frame rotated
    by +90 degrees about z and offset, where the common-frame modes tx = +1 and tx = +3 appear at
    ty = -1 and ty = -3. A's mean is tx = 0, B's is tx = 2: neither gives the product's mode.
    """
    rng = np.random.default_rng(15)
    n = 2000
    offset_b = np.concatenate(
        [[0.3, -0.2, 0.1], [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]]
    )
    y_a = rng.normal(size=(n, 1))
    z_a = 0.02 * rng.normal(size=(n, 6))
    z_a[:, 0] += np.where(rng.random(n) < 0.5, -1.0, 1.0)
    y_b = rng.normal(size=(n, 2))
    common = 0.02 * rng.normal(size=(n, 6))
    common[:, 0] += np.where(rng.random(n) < 0.5, 1.0, 3.0)
    z_b = ref.log(ref.express(ref.exp(common), offset_b))
    h = np.full(7, 0.1)
    kde_a = ref.ReferenceKDE(np.hstack([y_a, z_a]), h)
    kde_b = ref.ReferenceKDE(np.hstack([z_b[:, :3], y_b, z_b[:, 3:]]), np.full(8, 0.1))
    poe = ref.ReferenceProductOfExperts([kde_a, kde_b], [[0], [3, 4]])
    ys = [np.array([0.0]), np.array([0.0, 0.0])]
    return poe, ys, [IDENTITY, offset_b]


def test_product_finds_mode_neither_expert_mean_gives():
    poe, ys, offsets = two_mode_problem()
    conds = poe.conditionals(ys, d_max=50.0)
    mean_a = conds[0].mean()
    mean_b = ref.log(ref.express(ref.exp(conds[1].mean()), ref.inverse(offsets[1])))
    assert abs(mean_a[0]) < 0.2 and abs(mean_b[0] - 2.0) < 0.2

    res = poe.predict(ys, offsets, seed=3, popsize=60, max_generations=60, d_max=50.0, n_modes=2)
    assert abs(res.motion[0] - 1.0) < 0.05
    assert np.all(np.abs(res.motion[1:]) < 0.05)
    # The reported score is the sum of the experts' conditional log densities at the motion.
    z = [ref.log(ref.express(ref.exp(res.motion), off))[None, :] for off in offsets]
    want = sum(c.log_density(zi)[0] for c, zi in zip(conds, z))
    assert res.log_score == pytest.approx(want, rel=1e-10)
    assert res.log_score > poe.log_score(mean_a[None, :], ys, offsets, d_max=50.0)[0] + 10
    assert res.nfev == 60 * (res.nit + 1)
    assert res.modes.shape[1] == 6 and res.modes.shape[0] == res.mode_scores.shape[0] >= 1
    assert res.mode_scores[0] == res.log_score and np.all(np.diff(res.mode_scores) <= 0)
    np.testing.assert_array_equal(res.empty, [False, False])
    np.testing.assert_array_equal(res.n_selected, [c.n_samples for c in conds])
    # Seeds: half from each expert, mapped back to the common frame (B's at tx = 1 or 3, ty = 0).
    init = res.extra["init"]
    assert init.shape == (60, 6)
    assert np.all(np.minimum(np.abs(init[:30, 0] - 1), np.abs(init[:30, 0] + 1)) < 0.5)
    assert np.all(np.minimum(np.abs(init[30:, 0] - 1), np.abs(init[30:, 0] - 3)) < 0.5)
    assert np.all(np.abs(init[:, 1]) < 0.5)
    bounds = res.extra["bounds"]
    # Bounds: the seeds' range widened by 3 bandwidths (0.1 in every motion dimension here).
    np.testing.assert_allclose(bounds[:, 0], init.min(0) - ref.BOUNDS_MARGIN * 0.1)
    np.testing.assert_allclose(bounds[:, 1], init.max(0) + ref.BOUNDS_MARGIN * 0.1)
    for i in range(len(res.modes)):
        for j in range(i):
            assert np.linalg.norm(res.modes[i] - res.modes[j]) / 0.1 > ref.MODE_SEPARATION


def test_predict_is_deterministic_and_reports_fallback():
    poe, ys, offsets = two_mode_problem()
    kw = {"seed": 11, "popsize": 30, "max_generations": 15, "strategy": "best1bin"}
    first = poe.predict(ys, offsets, **kw)
    second = poe.predict(ys, offsets, **kw)
    np.testing.assert_array_equal(first.motion, second.motion)
    assert first.log_score == second.log_score
    far = [np.array([30.0]), np.array([0.0, 0.0])]
    res = poe.predict(far, offsets, **kw, d_max=5.0)
    np.testing.assert_array_equal(res.empty, [True, False])
    assert res.n_selected[0] == ref.DEFAULT_K_NEAREST
    with pytest.raises(ref.EmptyConditionalError):
        poe.predict(
            [np.array([30.0]), np.array([30.0, 0.0])], offsets, **kw, d_max=5.0, fallback="empty"
        )


def test_predict_rejects_bad_arguments():
    poe, ys, offsets = two_mode_problem()
    with pytest.raises(ValueError, match="popsize"):
        poe.predict(ys, offsets, seed=0, popsize=3)
    with pytest.raises(ValueError, match="strategy"):
        poe.predict(ys, offsets, seed=0, strategy="best2exp")
    with pytest.raises(ValueError, match="offsets"):
        poe.predict(ys, offsets[:1], seed=0)
    with pytest.raises(ValueError, match="cond_dims"):
        ref.ReferenceProductOfExperts(poe.experts, [[0], [3]])


def test_conditional_cap_and_per_expert_d_max():
    rng = np.random.default_rng(21)
    x = rng.normal(size=(3000, 3))
    kde = ref.ReferenceKDE(x)
    full = kde.conditional([0.2], [0], d_max=4.0)
    capped = kde.conditional([0.2], [0], d_max=4.0, max_samples=100)
    assert full.n_samples > 100 and capped.n_samples == 100
    assert np.all(np.diff(capped.indices) > 0)
    dropped = np.setdiff1d(full.indices, capped.indices)
    d = kde.sq_mahalanobis([0.2], [0])
    assert d[capped.indices].max() <= d[dropped].min()
    assert capped.weights.sum() == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="max_samples"):
        kde.conditional([0.2], [0], max_samples=0)
    poe, ys, _ = two_mode_problem()
    conds = poe.conditionals(ys, d_max=[2.0, 1.0], max_samples=None)
    want = [len(poe.experts[0].conditional(ys[0], [0], d_max=2.0).indices),
            len(poe.experts[1].conditional(ys[1], [3, 4], d_max=1.0).indices)]
    assert [c.n_samples for c in conds] == want
    with pytest.raises(ValueError, match="d_max"):
        poe.conditionals(ys, d_max=[1.0, 2.0, 3.0])
