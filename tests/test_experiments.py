"""Experiment tables: the rows written to disk read back into the same figures."""

import csv
import json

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


def test_unknown_experiment_names_are_errors():
    with pytest.raises(ValueError, match="name"):
        experiments.run_table("table9")
    with pytest.raises(ValueError, match="scale"):
        experiments.run_table("table1", scale="huge")
    with pytest.raises(ValueError, match="methods"):
        experiments.predictors([], methods=["oracle"])
