"""Experiment tables: the rows written to disk read back into the same figures."""

import csv
import json
from dataclasses import asdict

import numpy as np
import pytest

from pushrs import experiments
from pushrs.experiments import MethodResult, Row


def _rows():
    res = {
        "poe": MethodResult("poe", 1.234, 0.1, 2.0, 0.75, 3.0, [1.0, 1.468]),
        "static": MethodResult("static", 4.5, 0.2, 6.0, 0.25, 0.0, [4.0, 5.0]),
    }
    return [Row("polyflap", "polyflap-skewed-15", 10000, 2, 1.16, res, {"slide": 2})]


def test_saved_rows_round_trip_to_tables(tmp_path):
    files = experiments.save_rows(_rows(), tmp_path, "table1", meta={"seed": 3})
    with open(files["json"]) as f:
        payload = json.load(f)
    assert payload["meta"] == {"seed": 3}
    assert payload["rows"][0]["results"]["poe"]["per_trial_cm"] == [1.0, 1.468]
    with open(files["csv"]) as f:
        lines = list(csv.DictReader(f))
    assert [r["method"] for r in lines] == ["poe", "static"]
    assert float(lines[0]["error_cm"]) == pytest.approx(1.234)
    md = experiments.markdown_table(files["json"]).splitlines()
    assert md[0].startswith("| learned | predicted | samples | paper | poe | static |")
    assert md[2] == ("| polyflap | polyflap-skewed-15 | 10000 | 1.16 | 1.23 ± 0.10 | 4.50 ± 0.20 "
                     "| 75% |")
    assert experiments.load_rows(files["json"]) == _rows()
    text = experiments.format_table(_rows(), ["poe", "static"])
    assert "1.23±0.10" in text and "4.50±0.20" in text


def test_paper_scale_keeps_the_paper_protocol_and_small_scale_is_cheaper():
    from pushrs.baselines import PHYSICS_BASELINES

    # The paper scale: the sizes it always had, every method (the rod experiment's too).
    assert experiments.SCALES["paper"] == experiments.Scale(
        learn_trials=100, test_trials=50, fig6_trials=(3, 10, 30, 100, 200), methods=None)
    assert experiments.scale_methods("paper") == experiments.METHODS
    assert experiments.scale_methods("paper", None, experiments.ROD_METHODS) == \
        experiments.ROD_METHODS
    # The small scale: poe beside follow and at least one engine, without the friction fit.
    small = experiments.scale_methods("small")
    assert small == experiments.SMALL_METHODS and set(small) <= set(experiments.METHODS)
    assert {"poe", "follow"} <= set(small) and "physics-identified" not in small
    assert any(m in PHYSICS_BASELINES for m in small)
    # Named methods win over the scale's.
    assert experiments.scale_methods("small", ["poe", "physics-identified"]) == \
        ("poe", "physics-identified")
    with pytest.raises(ValueError, match="scale"):
        experiments.scale_methods("huge")


def test_unknown_experiment_names_are_errors():
    with pytest.raises(ValueError, match="name"):
        experiments.run_table("table9")
    with pytest.raises(ValueError, match="scale"):
        experiments.run_table("table1", scale="huge")
    with pytest.raises(ValueError, match="methods"):
        experiments.predictors([], methods=["oracle"])


def test_baselines_are_methods_of_every_table_with_per_class_errors_and_fitted_values(
        tmp_path, monkeypatch):
    # Tiny: 2 learning and 2 test trials of the box, the follow and physics rows only (the
    # predictor's rows are tested elsewhere); identification on 2 trials with a 2 x 2 grid.
    from pushrs import baselines, metrics, sim

    assert {"follow", *baselines.PHYSICS_BASELINES} <= set(experiments.METHODS)
    learn = sim.collect("box", 2, seed=5, workers=1, progress=False)
    test = sim.collect("box", 2, seed=6, workers=1, progress=False)
    methods = ["follow", "physics-friction-x2", "physics-identified"]
    orig = baselines.identify_friction

    def quick(dataset, **kw):
        return orig(dataset, **{**kw, "grid": (0.2, 0.8), "maxfev": 4})

    monkeypatch.setattr(baselines, "identify_friction", quick)
    models = experiments.predictors(learn, methods)
    results = experiments.evaluate(models, test, seed=0, progress=False)
    assert list(results) == methods
    # The physics rows' replays in worker processes (one pool for the row): the same results.
    pooled = experiments.evaluate(models, test, seed=0, progress=False, workers=2)
    for m in methods:
        assert {**asdict(pooled[m]), "seconds": 0} == {**asdict(results[m]), "seconds": 0}, m
    # One pool shared by the rows of an experiment (its workers keep the replayers of the last
    # row): the same results again, on another test set too.
    other = sim.collect("box-narrowed-40", 2, seed=7, workers=1, progress=False)
    alone = experiments.evaluate(models, other, seed=0, progress=False)
    with experiments._replay_pool("local", methods, 2, len(test)) as pool:
        assert pool is not None
        for data, want in ((test, results), (other, alone), (test, results)):
            shared = experiments.evaluate(models, data, seed=0, progress=False, executor=pool)
            for m in methods:
                assert {**asdict(shared[m]), "seconds": 0} == {**asdict(want[m]), "seconds": 0}
    with experiments._replay_pool("local", ["poe", "follow"], 2, len(test)) as pool:
        assert pool is None  # no engine row: nothing to replay
    for bad in (0, 1.5, "2"):
        with pytest.raises(ValueError, match="workers"):
            experiments.evaluate(models, test, progress=False, workers=bad)
    follow = results["follow"]
    by_hand = [metrics.trajectory_error(test.shape, t.object_pose, models["follow"]
                                        .predict_trajectory(test.shape, t.object_pose[0],
                                                            t.finger_pose),
                                        seed=experiments.seed_for(0, "points", str(k))) * 100
               for k, t in enumerate(test)]
    assert follow.per_trial_cm == pytest.approx(by_hand)
    classes = [experiments.outcomes.classify(t.object_pose) for t in test]
    for c in set(classes):
        want = np.mean([e for e, k in zip(by_hand, classes) if k == c])
        assert follow.error_by_outcome_cm[c] == pytest.approx(want)
    assert all(follow.error_by_outcome_cm[c] is None
               for c in experiments.outcomes.OUTCOMES if c not in classes)
    ident = results["physics-identified"].params
    assert set(ident) >= {"table_friction", "finger_friction", "error_m"}
    assert results["follow"].params == {}
    row = Row("box", "box", models["follow"].n_samples, len(test), 1.68, results,
              experiments.outcomes.outcome_counts(test), dt=test[0].dt)
    files = experiments.save_rows([row], tmp_path, "table2", meta={})
    with open(files["csv"]) as f:
        lines = list(csv.DictReader(f))
    assert [r["method"] for r in lines] == methods
    assert json.loads(lines[2]["params"])["table_friction"] == pytest.approx(
        ident["table_friction"])
    assert experiments.load_rows(files["json"]) == [row]
    md = experiments.markdown_outcome_table(files["json"]).splitlines()
    assert md[0].startswith("| learned | predicted | test trials none/slide/tilt/topple | "
                            "follow none/slide/tilt/topple |")
    assert len(md) == 3
    fitted = experiments.fitted_params(files["json"])
    assert fitted == {"box -> box": {"physics-identified": ident}}
    text = experiments.format_table([row], methods)
    assert "per true outcome class" in text
