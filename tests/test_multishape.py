"""A `Dataset` of several shapes: built, saved and loaded (format version 3), and learnt from by
one predictor that is then asked about a shape it has not seen."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import pushrs
from pushrs import Dataset, PushPredictor, Trial, pushers, shapes
from pushrs.baselines import FollowPredictor
from pushrs.errors import DatasetFormatError

H = 0.013
PROBE = pushers.sphere(0.00475)
SQUARE = shapes.prism([[0.045, 0.045], [-0.045, 0.045], [-0.045, -0.045], [0.045, -0.045]], H,
                      name="square")
TRIANGLE = shapes.prism([[0.045, 0.045], [-0.08, 0.045], [0.045, -0.08]], H, name="triangle")
HEXAGON = shapes.prism(0.06 * np.c_[np.cos(np.arange(6) * math.pi / 3),
                                    np.sin(np.arange(6) * math.pi / 3)], H, name="hexagon")


def _pushes(shape, n, seed):
    """n two-pose pushes of ``shape``: the probe from 2 cm outside the object's centre straight
    through it for 4 cm, the object's end pose `follow`'s (translation along the push)."""
    rng = np.random.default_rng(seed)
    follow = FollowPredictor(sweep=True)
    out = []
    for _ in range(n):
        a = rng.uniform(-math.pi, math.pi)
        d = np.array([math.cos(a), math.sin(a)])
        b0 = np.array([0.3, 0.0, H / 2, 1, 0, 0, 0])
        reach = float(np.max(shape.hull_points[:, :2] @ -d))
        f = np.zeros((2, 7))
        f[:, 2], f[:, 3] = H / 2, 1.0
        f[0, :2] = b0[:2] - d * (reach + 0.006)
        f[1, :2] = f[0, :2] + 0.04 * d
        fine = np.linspace(f[0], f[1], 41)
        if not follow.pusher:
            follow.fit([Trial(shape, f, np.stack([b0, b0]), 1.0, pusher=PROBE)])
        end = follow.predict_trajectory(shape, b0, fine)[-1]
        out.append(Trial(shape, f, np.stack([b0, end]), 4.0, pusher=PROBE))
    return out


def test_several_shapes_build_save_and_load(tmp_path):
    trials = _pushes(SQUARE, 3, 0) + _pushes(TRIANGLE, 2, 1) + _pushes(SQUARE, 1, 2)
    data = Dataset(trials, seed=7)
    assert data.shape is None and data.shapes == (SQUARE, TRIANGLE)
    assert "square + triangle" in repr(data)
    data.save(tmp_path / "two.npz")
    meta = json.loads(np.load(tmp_path / "two.npz")["metadata"].tobytes())
    assert meta["format_version"] == 3 and meta["shape"] is None
    assert [s["name"] for s in meta["shapes"]] == ["square", "triangle"]
    assert [t["shape"] for t in meta["trials"]] == [0, 0, 0, 1, 1, 0]
    back = Dataset.load(tmp_path / "two.npz")
    assert back.shape is None and back.shapes == data.shapes and back.seed == 7
    assert all(a.equal(b) for a, b in zip(data, back))
    # one shape: version 2 as before, readable by a version-2 reader
    one = Dataset(_pushes(SQUARE, 2, 3))
    assert one.shape == SQUARE and one.shapes == (SQUARE,)
    one.save(tmp_path / "one.npz")
    assert json.loads(np.load(tmp_path / "one.npz")["metadata"].tobytes())[
        "format_version"] == 2
    assert Dataset.load(tmp_path / "one.npz").shape == SQUARE


@pytest.mark.parametrize("edit, match", [
    (lambda m: m["trials"][1].update(shape=5), r"trial 1's 'shape' 5 is not an index"),
    (lambda m: m["trials"][0].pop("shape"), r"trial 0's 'shape' None"),
    (lambda m: m.pop("shapes"), r"neither a 'shape' nor a list of 'shapes'"),
])
def test_damaged_shape_lists_are_refused(tmp_path, edit, match):
    data = Dataset(_pushes(SQUARE, 1, 0) + _pushes(TRIANGLE, 1, 1))
    data.save(tmp_path / "d.npz")
    npz = dict(np.load(tmp_path / "d.npz"))
    meta = json.loads(npz["metadata"].tobytes())
    edit(meta)
    npz["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "bad.npz", **npz)
    with pytest.raises(DatasetFormatError, match=r"bad.npz.*" + match):
        Dataset.load(tmp_path / "bad.npz")


def test_one_model_learns_every_shape_and_predicts_a_new_one():
    learn = Dataset(_pushes(SQUARE, 30, 0) + _pushes(TRIANGLE, 30, 1))
    model = PushPredictor().fit(learn)
    assert sorted(s["name"] for s in model.training_shapes) == ["square", "triangle"]
    # the Dataset's trials, each with its shape, are what fit sees: as the list of trials
    same = PushPredictor().fit(list(learn))
    test = _pushes(HEXAGON, 8, 5)
    for t in test:
        p = model.predict_trajectory(HEXAGON, t.object_pose[0], t.finger_pose, seed=0)
        q = same.predict_trajectory(HEXAGON, t.object_pose[0], t.finger_pose, seed=0)
        np.testing.assert_array_equal(p, q)
    # pushes on a shape the model has not seen: it carries the object along the push (as in
    # every learning push), half as far off as not moving it (0.43 of the travel here)
    err = [np.linalg.norm(model.predict_trajectory(HEXAGON, t.object_pose[0], t.finger_pose,
                                                   seed=0)[-1, :2] - t.object_pose[-1, :2])
           for t in test]
    moved = [np.linalg.norm(t.object_pose[-1, :2] - t.object_pose[0, :2]) for t in test]
    assert np.mean(err) < 0.5 * np.mean(moved)


def test_dataset_shape_contract_unchanged():
    data = Dataset(_pushes(SQUARE, 2, 0))
    assert data.shape is SQUARE or data.shape == SQUARE
    with pytest.raises(ValueError, match="expected 'square'"):
        Dataset(_pushes(TRIANGLE, 1, 0), shape=SQUARE)
    assert pushrs.data.FORMAT_VERSION == 3
