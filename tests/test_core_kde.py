"""KernelDensity and Conditional against an independent NumPy computation."""

import numpy as np
import pytest

import pushrs
from pushrs import Conditional, KernelDensity, PushrsError

LN2PI = np.log(2 * np.pi)
RTOL = 1e-9


def lse(a, axis=-1):
    m = np.max(a, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True))).squeeze(axis)


def silverman(x):
    n, d = x.shape
    return x.std(axis=0, ddof=1) * (4 / ((d + 2) * n)) ** (1 / (d + 4))


def np_log_density(samples, h, x):
    u = (x[:, None, :] - samples[None, :, :]) / h
    q = np.sum(u * u, axis=2)
    n, d = samples.shape
    return lse(-0.5 * q) - np.log(n) - np.sum(np.log(h)) - 0.5 * d * LN2PI


def np_conditional(samples, h, y, dims, d_max):
    free = [j for j in range(samples.shape[1]) if j not in dims]
    d = np.sum(((samples[:, dims] - y) / h[dims]) ** 2, axis=1)
    sel = np.flatnonzero(d <= d_max)
    lw = -0.5 * d[sel]
    lw -= lse(lw)
    return sel, np.exp(lw), samples[np.ix_(sel, free)], h[free]


def np_mixture(z_samples, w, hz, z):
    u = (z[:, None, :] - z_samples[None, :, :]) / hz
    q = np.sum(u * u, axis=2)
    return lse(np.log(w)[None, :] - 0.5 * q) - np.sum(np.log(hz)) - 0.5 * len(hz) * LN2PI


@pytest.fixture(name="data")
def fixture_data():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(500, 4))
    a[:, 2] += 0.8 * a[:, 0]
    a[:, 3] = 0.5 * a[:, 1] - 0.3 * a[:, 2] + 0.2 * a[:, 3]
    return a


def test_bandwidth_rules(data):
    n, d = data.shape
    k = KernelDensity(data)
    assert k.n_samples == n and k.dim == d
    np.testing.assert_allclose(k.bandwidth, silverman(data), rtol=1e-12)
    ks = KernelDensity(data, bandwidth="scott")
    np.testing.assert_allclose(ks.bandwidth, data.std(axis=0, ddof=1) * n ** (-1 / (d + 4)),
                               rtol=1e-12)
    kf = KernelDensity(data, bandwidth=[0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(kf.bandwidth, [0.1, 0.2, 0.3, 0.4])
    const = data.copy()
    const[:, 1] = 2.5
    kc = KernelDensity(const)
    assert kc.bandwidth[1] == pushrs._core.MIN_BANDWIDTH
    np.testing.assert_array_equal(kc.samples, const)


def test_log_density_matches_numpy(data):
    k = KernelDensity(data)
    x = np.random.default_rng(1).normal(size=(30, 4)) * 1.5
    np.testing.assert_allclose(k.log_density(x), np_log_density(data, k.bandwidth, x), rtol=RTOL)
    # Far away points underflow in linear space but not in log space.
    far = np.full((1, 4), 40.0)
    got = k.log_density(far)
    assert np.isfinite(got[0])
    np.testing.assert_allclose(got, np_log_density(data, k.bandwidth, far), rtol=RTOL)


def test_add_equals_rebuild(data):
    k = KernelDensity(data[:300])
    k.add(data[300:])
    full = KernelDensity(data)
    assert k.n_samples == 500
    np.testing.assert_array_equal(k.bandwidth, full.bandwidth)
    x = data[:5] + 0.1
    np.testing.assert_array_equal(k.log_density(x), full.log_density(x))
    k.add(data[0])  # a single row
    assert k.n_samples == 501


@pytest.mark.parametrize("dims", [[0], [0, 1], [3, 1], [2, 0, 3]])
def test_conditional_matches_numpy(data, dims):
    k = KernelDensity(data)
    h = k.bandwidth
    y = data[7, dims] + 0.05
    c = k.conditional(y, dims, d_max=6.0)
    assert isinstance(c, Conditional)
    sel, w, zs, hz = np_conditional(data, h, y, dims, 6.0)
    assert not c.empty and len(c) == len(sel) > 0
    np.testing.assert_array_equal(c.indices, sel)
    np.testing.assert_allclose(c.weights, w, rtol=RTOL)
    assert abs(c.weights.sum() - 1) < 1e-12
    np.testing.assert_array_equal(c.samples, zs)
    np.testing.assert_array_equal(c.bandwidth, hz)
    assert c.dims == [j for j in range(4) if j not in dims]
    z = np.random.default_rng(2).normal(size=(20, 4 - len(dims)))
    np.testing.assert_allclose(c.log_density(z), np_mixture(zs, w, hz, z), rtol=RTOL)
    np.testing.assert_allclose(c.mean(), w @ zs, rtol=RTOL)


def test_conditional_sampling(data):
    k = KernelDensity(data)
    c = k.conditional([0.5], [0], d_max=4.0)
    s = c.sample(20000, seed=3)
    assert s.shape == (20000, 3)
    np.testing.assert_array_equal(s, c.sample(20000, seed=3))
    assert not np.array_equal(s, c.sample(20000, seed=4))
    # Mean of the draws is the weighted mean; variance adds the kernel variance.
    np.testing.assert_allclose(s.mean(axis=0), c.mean(), atol=0.03)
    w, zs = c.weights, c.samples
    var = w @ (zs - c.mean()) ** 2 + c.bandwidth**2
    np.testing.assert_allclose(s.var(axis=0), var, rtol=0.05)
    g = c.sample(5, seed=np.random.default_rng(0))
    assert g.shape == (5, 3)


def test_empty_and_nearest(data):
    k = KernelDensity(data)
    y = np.array([30.0, -30.0])
    c = k.conditional(y, [0, 1], d_max=5.0)
    assert c.empty and len(c) == 0 and c.weights.shape == (0,)
    assert c.samples.shape == (0, 2)
    assert np.all(c.log_density(np.zeros((3, 2))) == -np.inf)
    with pytest.raises(PushrsError, match="empty"):
        c.sample(3, seed=0)
    with pytest.raises(PushrsError, match="empty"):
        c.mean()
    c = k.conditional(y, [0, 1], d_max=5.0, fallback="nearest", k_nearest=7)
    assert c.empty and c.fallback_used and len(c) == 7
    h = k.bandwidth
    d = np.sum(((data[:, :2] - y) / h[:2]) ** 2, axis=1)
    nearest = np.argsort(d, kind="stable")[:7]
    np.testing.assert_array_equal(c.indices, nearest)
    lw = -0.5 * d[nearest]
    np.testing.assert_allclose(c.weights, np.exp(lw - lse(lw)), rtol=RTOL)
    z = np.zeros((2, 2))
    want = np_mixture(data[np.ix_(nearest, [2, 3])], np.exp(lw - lse(lw)), h[2:], z)
    np.testing.assert_allclose(c.log_density(z), want, rtol=RTOL)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda k: KernelDensity(np.zeros((0, 3))), "samples: expected at least one row"),
        (lambda k: KernelDensity(np.zeros(5)), "samples: expected a 2-D array"),
        (lambda k: KernelDensity([[0.0, np.inf]]), "samples: expected finite values"),
        (lambda k: KernelDensity([[0.0, 1.0]], bandwidth="silvermann"), "bandwidth"),
        (lambda k: KernelDensity([[0.0, 1.0]], bandwidth=[1.0]), "bandwidth: expected 2"),
        (lambda k: KernelDensity([[0.0, 1.0]], bandwidth=[1.0, 0.0]), "bandwidth: expected pos"),
        (lambda k: k.log_density(np.zeros((2, 3))), r"x: expected shape \(N, 4\)"),
        (lambda k: k.add(np.zeros((2, 5))), r"samples: expected shape \(N, 4\)"),
        (lambda k: k.add([[0.0, 0, 0, np.nan]]), "samples: expected finite"),
        (lambda k: k.conditional([0.0], [0], d_max=0.0), "d_max: expected a positive"),
        (lambda k: k.conditional([0.0], [0], d_max=-1.0), "d_max"),
        (lambda k: k.conditional([0.0, 1.0], [0]), r"y: expected shape \(1,\)"),
        (lambda k: k.conditional([0.0], [4]), "dims: expected indices in 0..4"),
        (lambda k: k.conditional([0.0], [-1]), "dims: expected indices >= 0"),
        (lambda k: k.conditional([0.0, 0.0], [1, 1]), "dims: expected distinct"),
        (lambda k: k.conditional([0.0] * 4, [0, 1, 2, 3]), "dims: expected fewer than 4"),
        (lambda k: k.conditional([0.0], [0], fallback="x"), "fallback"),
        (lambda k: k.conditional([0.0], [0], fallback="nearest", k_nearest=0), "k_nearest"),
        (lambda k: k.conditional([np.nan], [0]), "y: expected finite"),
        (lambda k: k.conditional([0.0], [0]).log_density(np.zeros((1, 2))), "z: expected shape"),
        (lambda k: k.conditional([0.0], [0]).sample(2, seed=-1), "seed"),
        (lambda k: k.build_index([1, 1]), "dims: expected distinct"),
        (lambda k: k.build_index([9]), "dims: expected indices in 0..4"),
        (lambda k: k.conditional([0.0], [0], d_max=0.0, use_index=True), "d_max"),
    ],
)
def test_bad_inputs(data, call, match):
    k = KernelDensity(data)
    with pytest.raises(ValueError, match=match):
        call(k)


def test_index_selects_what_the_scan_selects():
    """Above the size where the k-d index is used, it picks the same samples and weights."""
    rng = np.random.default_rng(5)
    u = rng.uniform(-1, 1, (20_000, 3))
    data = np.column_stack([np.tanh(u @ rng.normal(size=(3, 8))), u[:, :2] + 0.01 * rng.normal(size=(20_000, 2))])
    k = KernelDensity(data)
    dims = list(range(8))
    assert k.build_index(dims) > 8 * 8 * len(data)  # a copy of the columns, at least
    pruned = 0
    for i in range(10):
        y = data[i * 997, :8] + 0.02 * rng.normal(size=8)
        for cap in (None, 200):
            a = k.conditional(y, dims, d_max=20.0, max_samples=cap)
            b = k.conditional(y, dims, d_max=20.0, max_samples=cap, use_index=True)
            np.testing.assert_array_equal(a.indices, b.indices)
            np.testing.assert_array_equal(a.weights, b.weights)
            assert a.stats_exact
            if b.stats_exact:
                assert a.n_within == b.n_within
            else:
                pruned += 1
                assert len(b) <= b.n_within <= a.n_within
                assert b.dropped_mass <= a.dropped_mass + 1e-12
    assert pruned > 0

