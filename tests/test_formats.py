"""Files saved by earlier pushrs versions keep loading, with identical content.

tests/fixtures/*-v1.npz were written by pushrs before the loader of issue 15 (format version 1),
by tests/fixtures/make_fixtures.py; expected.json holds what that version's loader read from them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import numpy as np
import pytest

import pushrs
from pushrs.errors import ModelFormatError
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
    got, want = model_digest(model), dict(EXPECTED[name])
    # The file's config in today's settings: its non-penetration rule (on, with the "least"
    # fallback of format 1) is the "least" contact rule, settings added since take the values
    # the file predicted with (LEGACY_CONFIG: search "de"), the others their defaults.
    old = dict(want.pop("config"))
    assert old.pop("non_penetration") is True
    assert got.pop("config") == {**dataclasses.asdict(PredictorConfig()), **LEGACY_CONFIG,
                                 **old, "contact_constraint": "least"}
    assert got == want


@pytest.fixture(scope="module")
def small_model():
    data = pushrs.Dataset.load(os.path.join(FIXTURES, "dataset-v1.npz"))
    return data, pushrs.PushPredictor(popsize=12, max_generations=5).fit(data)


def _as_version(model, path, version: int, **config):
    """``model`` saved, then rewritten as a file of an older format ``version`` whose config
    also holds ``config`` (settings of that format)."""
    model.save(path)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta["format_version"] = version
    meta["config"].update(config)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(path, **arrays)


@pytest.mark.parametrize("config, what", [
    ({"memory": "expert"}, "the retired 'memory' expert"),
    ({"memory": "global"}, "the retired 'memory' expert"),
    ({"table_expert": True}, "the retired table-contact expert"),
    ({"balloon": 3.0}, "the retired balloon bandwidths"),
    ({"warm_start": "few", "search": "newton"}, "the retired Newton warm start"),
    ({"bandwidth": "silverman-moving"}, "the retired 'silverman-moving' bandwidth rule"),
    ({"contact_constraint": "correct"}, "the retired 'correct' contact constraint"),
    ({"contact_constraint": "off", "non_penetration": True, "penetration_fallback": "push-out"},
     "the retired 'push-out' non-penetration fallback"),
])
def test_old_model_of_a_retired_setting_is_refused_in_one_line(small_model, tmp_path, config,
                                                               what):
    _, model = small_model
    path = tmp_path / "old.npz"
    _as_version(model, path, 5, **config)
    with pytest.raises(ModelFormatError) as info:
        pushrs.PushPredictor.load(path)
    assert str(info.value) == f"{str(path)!r} was written with {what}; refit"
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("version", [2, 3, 4, 5])
@pytest.mark.parametrize("config, rule", [
    ({"contact_constraint": "rescore", "non_penetration": True,
      "penetration_fallback": "push-out", "memory": None, "table_expert": False,
      "warm_start": "off", "balloon": None}, "rescore"),
    ({"contact_constraint": "off", "non_penetration": False, "penetration_fallback": "least"},
     "off"),
    ({"contact_constraint": "off", "non_penetration": True}, "least"),
    ({"contact_constraint": "off", "warm_start": "seed", "search": "de"}, "least"),
])
def test_old_model_loads_with_its_rule_and_predicts_as_today(small_model, tmp_path, version,
                                                             config, rule):
    data, model = small_model
    path = tmp_path / "old.npz"
    _as_version(model.with_config(contact_constraint=rule), path, version, **config)
    old = pushrs.PushPredictor.load(path)
    today = model.with_config(contact_constraint=rule, search=config.get("search", "newton"))
    assert old.config == today.config
    t = data[1]
    np.testing.assert_array_equal(
        old.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose, seed=3),
        today.predict_trajectory(data.shape, t.object_pose[0], t.finger_pose, seed=3))
