"""Files saved by earlier pushrs versions keep loading, with identical content.

tests/fixtures/*-v1.npz were written by pushrs before the loader of issue 15 (format version 1),
by tests/fixtures/make_fixtures.py; expected.json holds what that version's loader read from them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import pytest

import pushrs
from pushrs.predictor import LEGACY_CONFIG, PredictorConfig

HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURES = os.path.join(HERE, "fixtures")
sys.path.insert(0, FIXTURES)
from make_fixtures import dataset_digest, model_digest

with open(os.path.join(FIXTURES, "expected.json")) as _f:
    EXPECTED = json.load(_f)


@pytest.mark.parametrize("name", ["dataset-v1.npz"])
def test_old_dataset_loads_identically(name):
    data = pushrs.Dataset.load(os.path.join(FIXTURES, name))
    assert dataset_digest(data) == EXPECTED[name]


@pytest.mark.parametrize("name", ["model-v1.npz"])
def test_old_model_loads_identically(name):
    model = pushrs.PushPredictor.load(os.path.join(FIXTURES, name))
    got, want = model_digest(model), EXPECTED[name]
    # Settings added to PredictorConfig since load at the values the file predicted with
    # (LEGACY_CONFIG: search "de", the "least" non-penetration rule), the others at their
    # defaults (switches that are off).
    defaults = {**dataclasses.asdict(PredictorConfig()), **LEGACY_CONFIG}
    added = set(got["config"]) - set(want["config"])
    assert {k: got["config"][k] for k in added} == {k: defaults[k] for k in added}
    got["config"] = {k: v for k, v in got["config"].items() if k not in added}
    assert got == want
