"""Local linear conditionals (``ProductOfExperts(local_linear=...)``,
``PredictorConfig.local_linear``): the bias they remove, what they leave alone, and their
checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pushrs
from pushrs import _core
from pushrs.predictor import LOCAL_LINEAR_PRIOR, PushPredictor

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def _motion(y: np.ndarray) -> np.ndarray:
    """A motion that is linear in the two conditioning numbers: the object slides 1-3 cm along
    x and turns by up to 6 degrees, the turn's sign set by y1."""
    y = np.atleast_2d(y)
    z = np.zeros((len(y), 6))
    z[:, 0] = 0.02 + 0.01 * y[:, 0]
    z[:, 1] = 0.004 * y[:, 1]
    z[:, 5] = 0.05 * y[:, 1] + 0.02 * y[:, 0]
    return z


def _expert(n: int = 4000, seed: int = 0, rest: bool = False) -> _core.KernelDensity:
    """Joint samples ``[y0, y1, motion]`` with ``y`` uniform in [-1, 1]^2 and a little noise; with
    ``rest``, the object does not move where ``y0 < 0`` (a finger short of it)."""
    rng = np.random.default_rng(seed)
    y = rng.uniform(-1, 1, (n, 2))
    z = _motion(y) + rng.normal(0, [2e-4, 2e-4, 1e-5, 1e-4, 1e-4, 1e-3], (n, 6))
    if rest:
        z[y[:, 0] < 0] = 0.0
    bw = [0.25, 0.25, 1e-3, 1e-3, 1e-4, 3e-3, 3e-3, 3e-3]
    return _core.KernelDensity(np.hstack([y, z]), bandwidth=bw)


def _predict(poe, y):
    step = poe.condition([np.asarray(y, float)], IDENTITY, _core.CondOptions(d_max=30.0))
    return np.asarray(step.search(seed=1).motion)


def test_the_local_linear_conditional_removes_the_local_constant_bias():
    kde = _expert()
    constant = _core.ProductOfExperts([kde], [[0, 1]])
    linear = _core.ProductOfExperts([kde], [[0, 1]], local_linear=0.01)
    assert constant.local_linear == [None] and linear.local_linear == [0.01]
    errs = {"constant": [], "linear": []}
    # Near the edges the neighbourhood is one-sided, and the local constant mean is biased.
    for y in ([0.9, 0.9], [-0.9, 0.85], [0.85, -0.9], [0.0, 0.95]):
        truth = _motion(np.array(y))[0]
        for name, poe in (("constant", constant), ("linear", linear)):
            m = _predict(poe, y)
            errs[name].append((abs(m[0] - truth[0]), abs(m[5] - truth[5])))
    c, lin = np.array(errs["constant"]), np.array(errs["linear"])
    assert np.all(lin[:, 1] < 0.5 * c[:, 1]), (lin, c)
    assert lin[:, 0].mean() < 0.5 * c[:, 0].mean(), (lin, c)
    assert np.degrees(lin[:, 1]).max() < 0.5


def test_a_resting_object_stays_at_rest():
    """Only the samples of a moving object follow the trend: the point mass of rest is kept, so
    a finger short of the object leaves it still, however close the moving samples are."""
    kde = _expert(rest=True)
    linear = _core.ProductOfExperts([kde], [[0, 1]], local_linear=0.01)
    for y in ([-0.3, 0.5], [-0.2, -0.6]):
        assert np.abs(_predict(linear, y)).max() < 1e-3
    moving = _predict(linear, [0.6, 0.7])
    assert np.abs(moving - _motion(np.array([0.6, 0.7]))[0])[[0, 5]].max() < 0.01


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), True, "x", [0.1, 0.1],
                                 [], [-1.0]])
def test_bad_ridges_are_refused(bad):
    kde = _expert(n=200)
    with pytest.raises(ValueError, match="local_linear"):
        _core.ProductOfExperts([kde], [[0, 1]], local_linear=bad)
    with pytest.raises(ValueError, match="local_linear"):
        PushPredictor(local_linear=bad)


def test_per_expert_ridges():
    kde = _expert(n=200)
    poe = _core.ProductOfExperts([kde, kde], [[0, 1], [0, 1]], local_linear=[None, 0.2])
    assert poe.local_linear == [None, 0.2]
    assert _core.ProductOfExperts([kde, kde], [[0, 1], [0, 1]], local_linear=0.3).local_linear \
        == [0.3, 0.3]


def test_the_predictor_uses_it_for_the_global_expert_only(tmp_path):
    data = pushrs.sim.collect("box", 6, seed=11, progress=False, workers=1)
    learn, test = data[:5], data[5]
    model = PushPredictor(popsize=30, max_generations=30).fit(learn)
    assert model.config.local_linear == LOCAL_LINEAR_PRIOR
    assert model._product("poe").local_linear == [LOCAL_LINEAR_PRIOR, None]
    assert model._product("global").local_linear == [LOCAL_LINEAR_PRIOR]
    assert model._product("local").local_linear == [None]
    off = model.with_config(local_linear=None)
    assert off._product("poe").local_linear == [None, None]
    a = model.predict_trajectory("box", test.object_pose[0], test.finger_pose, seed=2)
    b = off.predict_trajectory("box", test.object_pose[0], test.finger_pose, seed=2)
    assert a.shape == b.shape and not np.array_equal(a, b)
    # The file records the ridge and predicts the same after loading.
    model.save(tmp_path / "m.npz")
    back = PushPredictor.load(tmp_path / "m.npz")
    assert back.config.local_linear == LOCAL_LINEAR_PRIOR
    assert np.array_equal(back.predict_trajectory("box", test.object_pose[0], test.finger_pose,
                                                  seed=2), a)


@settings(max_examples=25, deadline=None)
@given(slopes=st.lists(st.floats(-0.05, 0.05), min_size=12, max_size=12),
       y=st.tuples(st.floats(-0.9, 0.9), st.floats(-0.9, 0.9)))
def test_a_motion_linear_in_the_conditioning_is_recovered_anywhere(slopes, y):
    """On noise-free samples whose motion is linear in the two conditioning numbers, the local
    linear conditional collapses every sample onto the motion at the query, so the product's
    maximum is that motion (to the prior's shrinkage), wherever the query is. (The local
    constant conditional misses it by up to 3.6 mm near the edges, where the neighbourhood is
    one-sided.)"""
    b = np.asarray(slopes).reshape(2, 6)
    g = np.linspace(-1.0, 1.0, 41)
    yy = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    z = 0.01 + yy @ b
    kde = _core.KernelDensity(np.hstack([yy, z]), bandwidth=[0.2, 0.2] + [0.01] * 6)
    poe = _core.ProductOfExperts([kde], [[0, 1]], local_linear=1e-3)
    got = _predict(poe, y)
    want = 0.01 + np.asarray(y) @ b
    assert np.abs(got - want).max() < 1e-4, (got, want)


def test_a_damaged_prior_in_a_model_file_is_one_clear_error(tmp_path):
    import json

    from pushrs.errors import ModelFormatError

    data = pushrs.sim.collect("box", 3, seed=12, progress=False, workers=1)
    path = tmp_path / "m.npz"
    PushPredictor(popsize=30, max_generations=30).fit(data).save(path)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    for bad in (-1.0, 0, "x", True, [1.0]):
        meta["config"]["local_linear"] = bad
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(ModelFormatError, match="local_linear"):
            PushPredictor.load(tmp_path / "bad.npz")
