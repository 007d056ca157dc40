"""pushrs.validation: the paired difference on known inputs, the sets' cache, and compare()."""

import math

import numpy as np
import pytest

import pushrs
from pushrs import experiments, validation


def test_protocol_seeds_are_the_documented_ones():
    assert validation.LEARN_SEED == 1001
    assert validation.VALIDATION_SEEDS == (1002, 1003)
    assert validation.VALIDATION_TRIALS == (30, 50)
    assert validation.EVAL_SEED == 5


def test_paired_on_known_inputs():
    # d = b - a = [0.5, 0, -1.0, 0.0005]: mean -0.124875, sample sd / sqrt(4).
    a = [1.0, 2.0, 3.0, 4.0]
    b = [1.5, 2.0, 2.0, 4.0005]
    p = validation.paired(a, b)
    d = np.array([0.5, 0.0, -1.0, 0.0005])
    assert p.n == 4
    assert p.mean == pytest.approx(-0.124875)
    assert p.sem == pytest.approx(np.std(d, ddof=1) / 2)
    assert p.sem == pytest.approx(0.3145930, rel=1e-6)
    assert (p.better, p.worse) == (1, 1)      # the +0.0005 is below the 1e-3 threshold
    assert validation.paired(a, b, threshold=1e-4).worse == 2
    assert validation.paired(b, a).mean == pytest.approx(0.124875)
    assert str(p).startswith("-0.125 ± 0.315 (1 better / 1 worse of 4)")


def test_paired_of_equal_runs_is_zero_and_one_trial_has_no_sem():
    p = validation.paired([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert (p.mean, p.sem, p.better, p.worse) == (0.0, 0.0, 0, 0)
    one = validation.paired([1.0], [3.0])
    assert one.mean == 2.0 and math.isnan(one.sem)


@pytest.mark.parametrize("a, b, match", [
    ([1.0, 2.0], [1.0], "same trials"),
    ([], [], "at least one"),
    ([[1.0]], [[1.0]], "1-D"),
    ([1.0, float("nan")], [1.0, 2.0], "finite"),
])
def test_paired_rejects_bad_input(a, b, match):
    with pytest.raises(ValueError, match=match):
        validation.paired(a, b)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="validation_trials"):
        validation.validation_sets("", validation_trials=[1, 1, 1])
    with pytest.raises(ValueError, match="pairs"):
        validation.validation_sets("", shapes=["box"], pairs=[("box", "polyflap")])
    sets = validation.ValidationSets(learn={}, validation={}, seeds=(1002,), pairs=())
    with pytest.raises(ValueError, match="'memory' is not a setting"):
        validation.compare([{"memory": "global"}], sets)
    with pytest.raises(ValueError, match="twice"):
        validation.compare([{}, {}], sets)


def test_default_cache_is_per_user(monkeypatch, tmp_path):
    monkeypatch.delenv("PUSHRS_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert validation.default_cache() == tmp_path / "pushrs" / "validation"
    monkeypatch.setenv("PUSHRS_CACHE", str(tmp_path / "c"))
    assert validation.default_cache() == tmp_path / "c" / "validation"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cache = tmp_path_factory.mktemp("val")
    sets = validation.validation_sets(cache, shapes=["polyflap"], learn_trials=6,
                                      validation_trials=[2, 3])
    return cache, sets


def test_validation_sets_use_the_protocol_seeds_and_cache(tiny):
    cache, sets = tiny
    assert sets.pairs == (("polyflap", "polyflap"),)
    assert sets.seeds == (1002, 1003)
    assert sorted(p.name for p in cache.iterdir()) == [
        "polyflap-learn6-s1001.npz", "polyflap-val2-s1002.npz", "polyflap-val3-s1003.npz"]
    again = validation.validation_sets(cache, shapes=["polyflap"], learn_trials=6,
                                       validation_trials=[2, 3])
    fresh = pushrs.sim.collect("polyflap", 2, seed=1002, workers=1, progress=False)
    for x, y in zip(again.validation["polyflap"][0], fresh):
        np.testing.assert_array_equal(x.object_pose, y.object_pose)


def test_compare_scores_like_a_fresh_fit(tiny):
    _, sets = tiny
    cmp = validation.compare([{}, {"max_samples": 16}, {"max_samples": None}], sets)
    pair = ("polyflap", "polyflap")
    assert cmp.names == ["default", "max_samples=16", "max_samples=None", "follow"]
    model = pushrs.PushPredictor().fit(sets.learn["polyflap"])
    want = np.concatenate([
        experiments.evaluate({"poe": model}, v, seed=validation.EVAL_SEED,
                             progress=False)["poe"].per_trial_cm
        for v in sets.validation["polyflap"]])
    np.testing.assert_allclose(cmp.per_trial(pair, "default"), want, rtol=0, atol=1e-12)
    assert len(want) == 5
    e, sem = cmp.error(pair, "default")
    assert e == pytest.approx(want.mean())
    assert sem == pytest.approx(want.std(ddof=1) / math.sqrt(5))
    d = cmp.paired(pair, "follow")
    assert d.mean == pytest.approx((cmp.per_trial(pair, "follow") - want).mean())
    assert cmp.paired(pair, "default").mean == 0.0
    by = cmp.by_outcome(pair, "default")
    assert list(by) == ["none", "slide", "tilt", "topple"]
    assert 0.0 <= cmp.agreement(pair, "default") <= 1.0


def test_won_lost_counts_tasks_each_way():
    c = validation.PlanComparison(names=["a", "b"], success={
        ("s", "a"): [True, True, False, False, True],
        ("s", "b"): [True, False, True, True, True]})
    assert c.won_lost("s", "b") == (2, 1)
    assert c.won_lost("s", "a", base="b") == (1, 2)


def test_plan_compare_runs_the_suite_as_run_suite_does(tmp_path):
    from pushrs.plan.suites import run_suite

    with pytest.raises(ValueError, match="seed 0"):
        validation.plan_compare([{}], {"box": None}, seeds=(0,))
    with pytest.raises(ValueError, match="no learning set"):
        validation.plan_compare([{}], {}, suites=[("box-planar", "box")])
    learn = validation.plan_learning_sets(tmp_path, shapes=["box"], learn_trials=6)
    assert (tmp_path / "box-mixed6-s1001.npz").exists()
    cmp = validation.plan_compare([{}], learn, suites=[("box-planar", "box")], tasks=1,
                                  seeds=(101,))
    model = pushrs.PushPredictor().fit(learn["box"])
    want = [bool(r["success"]) for r in run_suite("box-planar", model, model_name="x", n=1,
                                                   seed=101)]
    assert cmp.success[("box-planar", "default")] == want
