"""ProductOfExperts: scores against an independent NumPy computation, the two-mode step, errors."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pushrs import KernelDensity, ProductOfExperts, PushrsError, _core
from pushrs.bench import reference as ref

LN2PI = np.log(2 * np.pi)
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
# Common-frame motions [t, rotvec] of the synthetic step.
SLIDE = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.05])
TOPPLE = np.array([0.01, 0.0, 0.005, 0.0, 0.4, 0.0])
SPIN = np.array([0.0, 0.02, 0.0, 0.0, 0.0, -0.3])
NOISE = np.array([0.001, 0.001, 0.001, 0.01, 0.01, 0.01])
# The local expert's frame: offset and turned 90 degrees about z.
OFFSET_B = np.array([0.05, 0.0, 0.02, np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])


def lse(a, axis=-1):
    m = np.max(a, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True))).squeeze(axis)


def np_express(x, pose):
    """log(L^-1 exp(x) L) for motions x (S, 6), with SciPy rotations (independent of pushrs)."""
    rl = Rotation.from_quat(pose[[4, 5, 6, 3]])
    tl = pose[:3]
    r = Rotation.from_rotvec(x[:, 3:])
    t = rl.inv().apply(r.apply(tl) + x[:, :3] - tl)
    return np.hstack([t, (rl.inv() * r * rl).as_rotvec()])


def np_expert_log_density(samples, h, cond_dims, y, d_max, max_samples, z):
    """Eqs. 11-14 in NumPy: the conditional's log density at z (S, 6)."""
    free = [j for j in range(samples.shape[1]) if j not in cond_dims]
    d = np.sum(((samples[:, cond_dims] - y) / h[cond_dims]) ** 2, axis=1)
    sel = np.flatnonzero(d <= d_max)
    if max_samples is not None and sel.size > max_samples:
        sel = np.sort(sel[np.lexsort((sel, d[sel]))[:max_samples]])
    lw = -0.5 * d[sel]
    lw -= lse(lw)
    zs, hz = samples[np.ix_(sel, free)], h[free]
    u = (z[:, None, :] - zs[None, :, :]) / hz
    return lse(lw[None, :] - 0.5 * np.sum(u * u, axis=2)) - np.sum(np.log(hz)) - 3 * LN2PI


def draw(n, n_cond, modes, frame, rng):
    """Joint samples [y (n_cond), z (6)]: y carries no information, z is one of the modes."""
    y = rng.normal(size=(n, n_cond))
    probs = np.array([p for p, _ in modes])
    pick = rng.choice(len(modes), size=n, p=probs / probs.sum())
    x = np.array([m for _, m in modes])[pick] + NOISE * rng.normal(size=(n, 6))
    return np.hstack([y, np_express(x, frame)])


@pytest.fixture(name="step", scope="module")
def fixture_step():
    """Expert A (identity frame) sees slide or topple; expert B (another frame) topple or spin.

    Only topple is feasible for both, so the product must pick it, while A's weighted mean
    (kernel regression) lands between slide and topple.
    """
    rng = np.random.default_rng(1)
    a = draw(3000, 2, [(0.6, SLIDE), (0.4, TOPPLE)], IDENTITY, rng)
    b = draw(3000, 1, [(0.5, TOPPLE), (0.5, SPIN)], OFFSET_B, rng)
    ka, kb = KernelDensity(a), KernelDensity(b)
    poe = ProductOfExperts([ka, kb], [[0, 1], [0]])
    ys = [np.array([0.1, -0.2]), np.array([0.3])]
    offsets = np.array([IDENTITY, OFFSET_B])
    return poe, (a, b), (ka, kb), ys, offsets


def scaled(m):
    return np.linalg.norm((m - TOPPLE) / NOISE)


def cond(**kw):
    return _core.CondOptions(**kw)


SEARCH_PAIR = [pytest.param(_core.DE(), id="de"), pytest.param(_core.Newton(), id="newton")]


def is_de(search):
    return isinstance(search, _core.DE)


@pytest.mark.parametrize("search", SEARCH_PAIR)
def test_product_picks_the_feasible_mode_and_beats_the_mean(step, search):
    poe, _, (ka, _), ys, offsets = step
    s = poe.condition(ys, offsets)
    p = s.search(search, 7, n_modes=3)
    assert scaled(p.motion) < 2.0, p.motion
    np.testing.assert_array_equal(p.modes[0], p.motion)
    assert p.mode_scores[0] == p.log_score and np.all(np.diff(p.mode_scores) <= 0)
    mean = ka.conditional(ys[0], [0, 1], d_max=50.0).mean()
    assert scaled(mean) > 5 * scaled(p.motion)
    # The product's score at the answer beats its score at the regression answer by far.
    scores = s.log_score(np.array([p.motion, mean]))
    assert scores[0] == pytest.approx(p.log_score, rel=1e-12)
    assert scores[0] > scores[1] + 10
    np.testing.assert_array_equal(p.empty, [False, False])
    assert s.time_conditional >= 0 and p.time_conditional >= 0 and p.time_optimise > 0
    if is_de(search):
        assert p.nfev == 90 * (p.nit + 1)
    else:  # passes over the kernels, far fewer than DE's evaluations
        assert 0 < p.nfev < 1000 and p.bounds.shape == (0, 2)


@pytest.mark.parametrize("search", SEARCH_PAIR)
def test_prediction_arrays_are_made_once_with_their_shapes(step, search):
    """A Prediction's arrays are made on first read (most callers read one or two): each read
    gives the same array object, with the documented shape and dtype."""
    poe, _, _, ys, offsets = step
    p = poe.condition(ys, offsets).search(search, 3, n_modes=2)
    fields = {"motion": ((6,), np.float64), "modes": ((len(p.mode_scores), 6), np.float64),
              "mode_scores": ((len(p.mode_scores),), np.float64), "empty": ((2,), np.bool_),
              "n_selected": ((2,), np.int64), "n_within": ((2,), np.int64),
              "dropped_mass": ((2,), np.float64), "stats_exact": ((2,), np.bool_),
              "bounds": (((6 if is_de(search) else 0), 2), np.float64)}
    for name, (shape, dtype) in fields.items():
        a = getattr(p, name)
        assert a is getattr(p, name), name
        assert a.shape == shape and a.dtype == dtype, (name, a.shape, a.dtype)
    # An array changed in place stays changed (it is the field's object, not a copy).
    p.motion[0] = 123.0
    assert p.motion[0] == 123.0
    assert 1 <= len(p.mode_scores) <= 2 and p.n_selected.sum() > 0


def test_newton_scores_at_least_de(step):
    poe, _, _, ys, offsets = step
    for seed in range(4):
        s = poe.condition([ys[0] + 0.1 * seed, ys[1] - 0.1 * seed], offsets)
        n = s.search(_core.Newton(), seed)
        d = s.search(_core.DE(), seed)
        assert n.log_score >= d.log_score - 1e-6, (n.log_score, d.log_score)


@pytest.mark.parametrize("search", SEARCH_PAIR)
def test_batches_equal_one_at_a_time_whatever_the_threads(step, search):
    poe, _, _, ys, offsets = step
    k = 5
    ysb = [np.array([ys[0] + 0.05 * i for i in range(k)]),
           np.array([ys[1] - 0.05 * i for i in range(k)])]
    offb = np.repeat(offsets[None], k, axis=0)
    seeds = [3, 1, 4, 1, 5]
    for threads in (1, 2):
        steps = poe.condition_batch(ysb, offb, threads=threads)
        batch = poe.search_batch(steps, search, seeds=seeds, threads=threads, n_modes=2)
        assert len(batch) == k
        for i, p in enumerate(batch):
            q = poe.condition([ysb[0][i], ysb[1][i]], offsets).search(search, seeds[i],
                                                                      n_modes=2)
            np.testing.assert_array_equal(p.motion, q.motion)
            np.testing.assert_array_equal(p.modes, q.modes)
            assert p.log_score == q.log_score and p.nfev == q.nfev
    with pytest.raises(ValueError, match="offsets: expected shape"):
        poe.condition_batch(ysb, offb[:3])
    with pytest.raises(ValueError, match="seeds: expected 5"):
        poe.search_batch(steps, seeds=[1, 2])
    with pytest.raises(ValueError, match="ys\\[1\\]: expected 5 rows"):
        poe.condition_batch([ysb[0], ysb[1][:2]], offb)


@pytest.mark.parametrize("max_samples", [None, 200])
def test_log_score_matches_numpy(step, max_samples):
    poe, (a, b), (ka, kb), ys, offsets = step
    d_max = [3.0, 1.5]
    x = TOPPLE + np.random.default_rng(2).normal(size=(40, 6)) * NOISE * 3
    x[:5] = SLIDE  # far from B's samples: large negative scores, still finite
    got = poe.condition(ys, offsets, cond(d_max=d_max, max_samples=max_samples)).log_score(x)
    want = np_expert_log_density(a, ka.bandwidth, [0, 1], ys[0], 3.0, max_samples, x)
    want += np_expert_log_density(b, kb.bandwidth, [0], ys[1], 1.5, max_samples,
                                  np_express(x, OFFSET_B))
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # The NumPy/SciPy reference implementation agrees too.
    rpoe = ref.ReferenceProductOfExperts(
        [ref.ReferenceKDE(a, ka.bandwidth), ref.ReferenceKDE(b, kb.bandwidth)], [[0, 1], [0]]
    )
    rs = rpoe.log_score(x, ys, list(offsets), d_max=d_max, max_samples=max_samples)
    np.testing.assert_allclose(got, rs, rtol=1e-9)


def test_per_expert_d_max_cap_and_threads(step):
    poe, _, (ka, kb), ys, offsets = step

    def predict(seed, threads=None, n_modes=1, **kw):
        return poe.condition(ys, offsets, cond(**kw), threads=threads).search(
            None, seed, n_modes=n_modes, threads=threads)

    p = predict(4, d_max=[2.0, 1.0], max_samples=None)
    n_a = len(ka.conditional(ys[0], [0, 1], d_max=2.0))
    n_b = len(kb.conditional(ys[1], [0], d_max=1.0))
    np.testing.assert_array_equal(p.n_selected, [n_a, n_b])
    np.testing.assert_array_equal(p.n_within, [n_a, n_b])
    np.testing.assert_array_equal(p.dropped_mass, [0.0, 0.0])
    # A scalar d_max is the same as that value for every expert.
    s1 = predict(4, d_max=2.0, max_samples=None)
    s2 = predict(4, d_max=[2.0, 2.0], max_samples=None)
    np.testing.assert_array_equal(s1.motion, s2.motion)
    q = predict(4, d_max=[2.0, 1.0], max_samples=64)
    np.testing.assert_array_equal(q.n_selected, [64, 64])
    assert np.all((q.dropped_mass > 0) & (q.dropped_mass < 1))
    one = predict(5, threads=1, n_modes=2)
    two = predict(5, threads=2, n_modes=2)
    np.testing.assert_array_equal(one.motion, two.motion)
    np.testing.assert_array_equal(one.modes, two.modes)
    assert one.log_score == two.log_score and one.nfev == two.nfev
    other = predict(6)
    assert not np.array_equal(other.motion, one.motion)


@pytest.mark.parametrize("max_samples", [None, 200])
def test_f32_objective_matches_f64(step, max_samples):
    """The f32 DE objective (default) finds the f64 answer; reported scores are f64 either way."""
    poe, _, _, ys, offsets = step
    s = poe.condition(ys, offsets, cond(max_samples=max_samples))
    p32 = s.search(_core.DE(), 3, n_modes=2)
    p64 = s.search(_core.DE(precision="f64"), 3, n_modes=2)
    assert scaled(p32.motion) < 2.0 and scaled(p64.motion) < 2.0
    np.testing.assert_allclose(p32.motion, p64.motion, atol=0.1 * NOISE.min())
    for p in (p32, p64):
        np.testing.assert_allclose(s.log_score(p.modes), p.mode_scores, rtol=1e-12)
    np.testing.assert_array_equal(s.search(_core.DE(), 3, n_modes=2, threads=1).motion,
                                  s.search(_core.DE(), 3, n_modes=2, threads=2).motion)


def test_empty_policies(step):
    poe, _, _, _, offsets = step
    far = [np.array([40.0, 40.0]), np.array([40.0])]
    with pytest.raises(PushrsError, match="skip"):
        poe.condition(far, offsets, cond(fallback="skip")).search(seed=0)
    with pytest.raises(PushrsError, match="expert 0"):
        poe.condition(far, offsets, cond(fallback="error"))
    p = poe.condition(far, offsets, cond(k_nearest=10)).search(seed=0)
    np.testing.assert_array_equal(p.empty, [True, True])
    np.testing.assert_array_equal(p.n_selected, [10, 10])
    assert np.isfinite(p.log_score)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (lambda ys, off: ([ys[0]], off), "ys: expected 2"),
        (lambda ys, off: ([ys[0], np.zeros(2)], off), r"ys\[1\]: expected shape \(1,\)"),
        (lambda ys, off: ([ys[0], np.array([np.nan])], off), r"ys\[1\]: expected finite"),
        (lambda ys, off: (ys, off[:1]), "offsets: expected 2 poses"),
        (lambda ys, off: (ys, off[:, :6]), r"offsets: expected shape \(N, 7\)"),
        (lambda ys, off: (ys, off * np.array([1, 1, 1, 2, 2, 2, 2])), "offsets.*unit quaternion"),
    ],
)
def test_condition_bad_inputs(step, args, match):
    poe, _, _, ys, offsets = step
    ys2, off2 = args(ys, offsets)
    with pytest.raises(ValueError, match=match):
        poe.condition(ys2, off2)


def test_constructor_and_log_score_errors(step):
    poe, _, (ka, kb), ys, offsets = step
    with pytest.raises(ValueError, match="experts"):
        ProductOfExperts([], [])
    with pytest.raises(ValueError, match="cond_dims"):
        ProductOfExperts([ka, kb], [[0, 1]])
    with pytest.raises(ValueError, match=r"cond_dims\[1\]"):
        ProductOfExperts([ka, kb], [[0, 1], [0, 1]])
    s = poe.condition(ys, offsets)
    with pytest.raises(ValueError, match=r"motions: expected shape \(N, 6\)"):
        s.log_score(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="motions: expected finite"):
        s.log_score(np.full((1, 6), np.inf))
    with pytest.raises(ValueError, match="cond: d_max has 1 values"):
        poe.condition(ys, offsets, cond(d_max=[1.0]))


def test_index_gives_the_scan_prediction():
    """With enough samples for the k-d index, predictions are those of the full scan."""
    rng = np.random.default_rng(3)
    a = draw(9000, 2, [(0.6, SLIDE), (0.4, TOPPLE)], IDENTITY, rng)
    b = draw(9000, 1, [(0.5, TOPPLE), (0.5, SPIN)], OFFSET_B, rng)
    poe = ProductOfExperts([KernelDensity(a), KernelDensity(b)], [[0, 1], [0]])
    ys = [np.array([0.1, -0.2]), np.array([0.3])]
    offsets = np.array([IDENTITY, OFFSET_B])
    for cap in (None, 256):
        fast_step = poe.condition(ys, offsets, cond(d_max=[3.0, 1.5], max_samples=cap))
        scan_step = poe.condition(ys, offsets, cond(d_max=[3.0, 1.5], max_samples=cap,
                                                    use_index=False))
        fast, scan = fast_step.search(None, 2, n_modes=3), scan_step.search(None, 2, n_modes=3)
        np.testing.assert_array_equal(fast.modes, scan.modes)
        np.testing.assert_array_equal(fast.mode_scores, scan.mode_scores)
        np.testing.assert_array_equal(fast.n_selected, scan.n_selected)
        assert fast.stats_exact.shape == (2,) and scan.stats_exact.all()
        np.testing.assert_array_equal(fast_step.log_score(fast.modes),
                                      scan_step.log_score(fast.modes))


def test_a_step_keeps_its_conditionals_after_a_density_grew():
    """A Step scores with the conditionals it was made with, whatever happens to the experts
    since: the same numbers as conditioning again before they changed, not after."""
    rng = np.random.default_rng(7)
    a = draw(800, 2, [(0.6, SLIDE), (0.4, TOPPLE)], IDENTITY, rng)
    b = draw(800, 1, [(0.5, TOPPLE), (0.5, SPIN)], OFFSET_B, rng)
    ka, kb = KernelDensity(a), KernelDensity(b)
    poe = ProductOfExperts([ka, kb], [[0, 1], [0]])
    ys = [np.array([0.1, -0.2]), np.array([0.3])]
    offsets = np.array([IDENTITY, OFFSET_B])
    x = TOPPLE + rng.normal(size=(7, 6)) * NOISE * 3
    c = cond(d_max=[6.0, 3.0], max_samples=300)
    s = poe.condition(ys, offsets, c)
    p = s.search(None, 2, n_modes=3)
    np.testing.assert_array_equal(s.log_score(p.modes), p.mode_scores)
    before = s.log_score(x, threads=1)
    np.testing.assert_array_equal(before, poe.condition(ys, offsets, c).log_score(x))
    kb.add(draw(400, 1, [(1.0, SPIN)], OFFSET_B, rng))
    np.testing.assert_array_equal(s.log_score(x), before)
    after = poe.condition(ys, offsets, c).log_score(x)
    assert not np.array_equal(after, before)
    np.testing.assert_array_equal(
        after, ProductOfExperts([ka, kb], [[0, 1], [0]]).condition(ys, offsets, c).log_score(x))


def test_search_batch_start_gives_search_batch(step):
    """The batch started on a thread of its own gives search_batch's predictions, once."""
    poe, _, _, ys, offsets = step
    k = 4
    ysb = [np.array([ys[0] + 0.05 * i for i in range(k)]),
           np.array([ys[1] - 0.05 * i for i in range(k)])]
    offb = np.repeat(offsets[None], k, axis=0)
    steps = poe.condition_batch(ysb, offb, threads=2)
    want = poe.search_batch(steps, seeds=[5, 6, 7, 8], n_modes=2, threads=2)
    job = poe.search_batch_start(steps, seeds=[5, 6, 7, 8], n_modes=2, threads=2)
    got = job.wait()
    assert job.done
    for p, q in zip(got, want, strict=True):
        np.testing.assert_array_equal(p.modes, q.modes)
        np.testing.assert_array_equal(p.mode_scores, q.mode_scores)
        assert p.nfev == q.nfev
    with pytest.raises(PushrsError, match="already waited"):
        job.wait()
    with pytest.raises(PushrsError):
        poe.condition_batch([ysb[0] + 1e6, ysb[1]], offb, cond(fallback="error"))


# ---------------------------------------------------------------------------------------------
# Options as objects and the conditioned step (condition -> Step.search / Step.log_score).

def assert_same_prediction(p, q):
    for name in ("motion", "modes", "mode_scores", "empty", "n_selected", "n_within",
                 "dropped_mass", "stats_exact", "bounds"):
        np.testing.assert_array_equal(getattr(p, name), getattr(q, name), err_msg=name)
    assert (p.log_score, p.nfev, p.nit, p.converged) == (q.log_score, q.nfev, q.nit, q.converged)


SEARCHES = [_core.Newton(), _core.DE(),
            _core.DE(popsize=40, max_generations=30, tol=1e-3, strategy="best1bin",
                     mutation=0.6, recombination=0.9, precision="f64")]


@pytest.mark.parametrize("search", SEARCHES)
def test_a_conditioned_step_searches_and_scores_again_the_same(step, search):
    poe, _, _, ys, offsets = step
    c = _core.CondOptions(d_max=[40.0, 30.0], fallback="nearest", k_nearest=20, max_samples=200)
    s = poe.condition(ys, offsets, c)
    first = s.search(search, 5, n_modes=2)
    assert_same_prediction(s.search(search, 5, n_modes=2, threads=1), first)  # searched again
    assert_same_prediction(poe.condition(ys, offsets, c, threads=1).search(search, 5, n_modes=2),
                           first)
    x = np.array([first.motion, SLIDE, TOPPLE])
    np.testing.assert_array_equal(s.log_score(first.modes), first.mode_scores)
    np.testing.assert_array_equal(s.log_score(x), poe.condition(ys, offsets, c).log_score(x))
    np.testing.assert_array_equal(s.log_score(x[0]), s.log_score(x)[:1])
    np.testing.assert_array_equal(s.empty, first.empty)
    np.testing.assert_array_equal(s.n_selected, first.n_selected)
    assert s.time_conditional >= 0


def test_default_objects_are_the_defaults(step):
    poe, _, _, ys, offsets = step
    want = poe.condition(ys, offsets, _core.CondOptions()).search(_core.Newton(), 2)
    assert_same_prediction(poe.condition(ys, offsets).search(seed=2), want)
    assert_same_prediction(poe.condition(ys, offsets, None).search(None, 2), want)
    c = _core.CondOptions()
    assert (c.d_max, c.fallback, c.k_nearest, c.max_samples, c.use_index) == (
        50.0, "nearest", 32, 256, True)
    assert c == _core.CondOptions(d_max=50.0) and c != _core.CondOptions(use_index=False)
    d = _core.DE()
    assert (d.popsize, d.max_generations, d.tol, d.strategy, d.mutation, d.recombination,
            d.precision) == (90, 100, 0.01, "rand1bin", (0.5, 1.0), 0.7, "f32")
    assert _core.Newton() == _core.Newton() and repr(_core.Newton()) == "Newton()"
    assert "max_samples=256" in repr(c) and "popsize=90" in repr(d)
    with pytest.raises(AttributeError):
        c.d_max = 3.0  # frozen


def test_batches_of_conditioned_steps_equal_one_at_a_time(step):
    poe, _, _, ys, offsets = step
    k = 4
    ysb = [np.array([y + 0.05 * i for i in range(k)]) for y in ys]
    offb = np.repeat(offsets[None], k, axis=0)
    cond = _core.CondOptions(max_samples=150)
    steps = poe.condition_batch(ysb, offb, cond, threads=2)
    assert len(steps) == k
    for search in (_core.Newton(), _core.DE()):
        want = [poe.condition([y[i] for y in ysb], offb[i], cond).search(search, 5 + i, n_modes=2)
                for i in range(k)]
        got = poe.search_batch(steps, search, seeds=[5, 6, 7, 8], n_modes=2, threads=2)
        job = poe.search_batch_start(steps, search, seeds=[5, 6, 7, 8], n_modes=2)
        late = job.wait()
        assert job.done
        for i in range(k):
            assert_same_prediction(got[i], want[i])
            assert_same_prediction(late[i], want[i])
        with pytest.raises(PushrsError, match="already waited"):
            job.wait()
    assert [p.motion.shape for p in poe.search_batch(steps)] == [(6,)] * k  # seeds 0..K-1


@pytest.mark.parametrize(("make", "match"), [
    (lambda: _core.CondOptions(d_max=0.0), "d_max: expected a positive"),
    (lambda: _core.CondOptions(d_max=-1.0), "d_max"),
    (lambda: _core.CondOptions(d_max=[1.0, 0.0]), "d_max: expected a positive finite number for expert 1"),
    (lambda: _core.CondOptions(d_max=[1.0, float("nan")]), "d_max"),
    (lambda: _core.CondOptions(d_max=[]), "d_max"),
    (lambda: _core.CondOptions(d_max="x"), "d_max"),
    (lambda: _core.CondOptions(fallback="closest"), "fallback"),
    (lambda: _core.CondOptions(k_nearest=0), "k_nearest"),
    (lambda: _core.CondOptions(max_samples=0), "max_samples"),
    (lambda: _core.DE(popsize=0), "popsize"),
    (lambda: _core.DE(popsize=3, strategy="rand2bin"), "popsize"),
    (lambda: _core.DE(popsize=3), "popsize: strategy rand1bin needs at least 4"),
    (lambda: _core.DE(max_generations=10**9), "max_generations"),
    (lambda: _core.DE(tol=-1.0), "tol"),
    (lambda: _core.DE(tol=float("nan")), "tol"),
    (lambda: _core.DE(strategy="best9"), "strategy"),
    (lambda: _core.DE(mutation=3.0), "mutation"),
    (lambda: _core.DE(mutation=(1.0, 0.5)), "mutation"),
    (lambda: _core.DE(mutation="x"), "mutation"),
    (lambda: _core.DE(recombination=1.5), "recombination"),
    (lambda: _core.DE(precision="f16"), "precision"),
])
def test_bad_options_are_value_errors_naming_the_argument(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_step_arguments_are_value_errors_naming_them(step):
    poe, _, _, ys, offsets = step
    with pytest.raises(ValueError, match="cond: d_max has 3 values"):
        poe.condition(ys, offsets, _core.CondOptions(d_max=[1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="cond: expected CondOptions"):
        poe.condition(ys, offsets, {"d_max": 3.0})
    with pytest.raises(ValueError, match="ys"):
        poe.condition(ys[:1], offsets)
    with pytest.raises(ValueError, match="offsets"):
        poe.condition(ys, offsets[:1])
    with pytest.raises(ValueError, match="offsets: expected shape"):
        poe.condition_batch([y[None] for y in ys], offsets)
    with pytest.raises(ValueError, match="threads"):
        poe.condition(ys, offsets, threads=0)
    s = poe.condition(ys, offsets)
    with pytest.raises(ValueError, match="search: expected Newton"):
        s.search("newton")
    with pytest.raises(ValueError, match="search: expected Newton"):
        s.search(_core.CondOptions())
    with pytest.raises(ValueError, match="seed"):
        s.search(seed=-1)
    with pytest.raises(ValueError, match="n_modes"):
        s.search(n_modes=0)
    with pytest.raises(ValueError, match="threads"):
        s.search(threads=0)
    with pytest.raises(ValueError, match="motions"):
        s.log_score(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="motions"):
        s.log_score(np.full(6, np.nan))
    with pytest.raises(ValueError, match="seeds"):
        poe.search_batch([s, s], seeds=[1])
    with pytest.raises(ValueError, match="seed"):
        poe.search_batch_start([s], seeds=[-1])
    with pytest.raises(TypeError):
        poe.search_batch([s, "step"])
    empty = poe.condition([ys[0] + 1e6, ys[1]], offsets, _core.CondOptions(fallback="skip"))
    assert list(empty.empty) == [True, False]
    with pytest.raises(PushrsError):
        poe.condition([ys[0] + 1e6, ys[1]], offsets, _core.CondOptions(fallback="error"))
