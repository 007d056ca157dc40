"""Trials from plain arrays and the dataset file format: validation, exact round trip, atomicity."""

import json
import os

import numpy as np
import pytest

import pushrs
from pushrs import Dataset, Trial
from pushrs.data import FORMAT_VERSION, validate_poses
from pushrs.errors import DatasetFormatError


def _poses(n, rng, centre=(0.35, 0.0, 0.05)):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.c_[np.asarray(centre) + rng.normal(scale=0.05, size=(n, 3)), q]


@pytest.fixture
def dataset():
    rng = np.random.default_rng(0)
    trials = [Trial("box", _poses(n, rng, (0.25, 0, 0.05)), _poses(n, rng), 0.1,
                    meta={"seed": i, "note": "x" * i}) for i, n in enumerate((5, 2, 9))]
    return Dataset(trials, physics=pushrs.sim.PhysicsParams().to_dict(),
                   config=pushrs.sim.TrialConfig().to_dict(), seed=42,
                   failures=[{"seed": 17, "error": "SimulationError: boom"}])


# ------------------------------------------------------------------ Trial from plain arrays


def test_trial_from_arrays_keeps_the_exact_arrays():
    rng = np.random.default_rng(1)
    fp, op = _poses(4, rng), _poses(4, rng)
    t = Trial("polyflap", fp, op, 0.05)
    assert np.array_equal(t.finger_pose, fp) and np.array_equal(t.object_pose, op)
    assert t.n_steps == 4 and np.allclose(t.time, [0, 0.05, 0.1, 0.15])
    assert t.shape == pushrs.shapes.preset("polyflap")
    assert not t.finger_pose.flags.writeable  # a trial is immutable
    fp[0, 0] = 99.0
    assert t.finger_pose[0, 0] != 99.0  # and owns a copy


def test_trial_from_arrays_gets_contact_geometry_from_the_shape():
    # A box resting at the origin, upright; the finger sphere (r = 1.5 cm) 5 cm in front of its
    # +x face (half width 8 cm), then touching it.
    obj = np.tile([0.0, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0], (2, 1))
    finger = np.array([[0.08 + 0.05 + 0.015, 0.0, 0.06, 1, 0, 0, 0],
                       [0.08 + 0.015, 0.01, 0.03, 1, 0, 0, 0]], float)
    t = Trial("box", finger, obj, 0.1)
    np.testing.assert_allclose(t.proximity.distance, [0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(t.proximity.object_point, [[0.08, 0, 0.06], [0.08, 0.01, 0.03]],
                               atol=1e-9)
    np.testing.assert_allclose(t.proximity.normal, [[1, 0, 0], [1, 0, 0]], atol=1e-9)
    bp = t.object_contact_frame
    np.testing.assert_allclose(bp[:, :3], t.proximity.object_point)
    assert t.finger_contact_frame.shape == (2, 7)


def test_slightly_off_unit_quaternions_are_normalised_and_exact_ones_kept_bitwise():
    rng = np.random.default_rng(2)
    p = _poses(3, rng)
    q = p.copy()
    q[1, 3:] *= 1.0005
    out = validate_poses("finger_pose", q)
    assert np.allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-15)
    assert np.array_equal(validate_poses("x", p), p)


@pytest.mark.parametrize(
    "fp,match",
    [
        (np.zeros((5, 6)), r"finger_pose: expected shape \(T, 7\), got \(5, 6\)"),
        (np.zeros(7), r"finger_pose: expected shape \(T, 7\), got \(7,\)"),
        (np.tile([0, 0, 0, 1, 0, 0, 0.0], (1, 1)), r"finger_pose: expected at least 2 poses"),
        ([[0, 0, np.nan, 1, 0, 0, 0]] * 3, r"finger_pose: contains NaN .* row 0"),
        ([[0, 0, 0, 1, 0, 0, 0]] * 2 + [[0, 0, np.inf, 1, 0, 0, 0]], r"first at row 2"),
        ([[0, 0, 0, 1, 0, 0, 0], [0, 0, 0, 2, 0, 0, 0]],
         r"finger_pose: quaternion at row 1 has norm 2.*unit quaternions"),
        ([[0, 0, 0, 0, 0, 0, 0]] * 2, r"finger_pose: quaternion at row 0 has norm 0"),
        ([["a"] * 7] * 2, r"finger_pose: not a numeric array"),
    ],
)
def test_malformed_finger_arrays_are_named(fp, match):
    op = np.tile([0.35, 0, 0.06, 1, 0, 0, 0.0], (3, 1))
    with pytest.raises(ValueError, match=match):
        Trial("box", fp, op, 0.1)


def test_other_bad_trial_arguments_are_named():
    p3 = np.tile([0.35, 0, 0.06, 1, 0, 0, 0.0], (3, 1))
    p4 = np.tile([0.35, 0, 0.06, 1, 0, 0, 0.0], (4, 1))
    with pytest.raises(ValueError, match=r"object_pose: expected shape \(3, 7\) like finger_pose"):
        Trial("box", p3, p4, 0.1)
    with pytest.raises(ValueError, match=r"object_pose: quaternion at row 2"):
        bad = p3.copy()
        bad[2, 3] = 0.5
        Trial("box", p3, bad, 0.1)
    for dt in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="dt: must be a positive number"):
            Trial("box", p3, p3, dt)
    with pytest.raises(ValueError, match="finger_radius"):
        Trial("box", p3, p3, 0.1, finger_radius=0.0)
    with pytest.raises(ValueError, match="unknown preset"):
        Trial("boxx", p3, p3, 0.1)
    with pytest.raises(TypeError, match="shape"):
        Trial(3, p3, p3, 0.1)


def test_dataset_of_one_given_shape_rejects_others():
    p = np.tile([0.35, 0, 0.06, 1, 0, 0, 0.0], (3, 1))
    with pytest.raises(ValueError, match="trial 1 has shape 'polyflap', expected 'box'"):
        Dataset([Trial("box", p, p, 0.1), Trial("polyflap", p, p, 0.1)], shape="box")
    both = Dataset([Trial("box", p, p, 0.1), Trial("polyflap", p, p, 0.1)])
    assert both.shape is None and [s.name for s in both.shapes] == ["box", "polyflap"]
    with pytest.raises(ValueError, match="shape: needed for an empty dataset"):
        Dataset([])


# ------------------------------------------------------------------ file format


def test_save_load_round_trip_is_exact(tmp_path, dataset):
    path = tmp_path / "d.npz"
    dataset.save(path)
    back = Dataset.load(path)
    assert len(back) == len(dataset)
    for a, b in zip(dataset, back):
        assert a.finger_pose.tobytes() == b.finger_pose.tobytes()
        assert a.object_pose.tobytes() == b.object_pose.tobytes()
        assert a.dt == b.dt and a.finger_radius == b.finger_radius and a.meta == b.meta
        assert b.finger_pose.dtype == np.float64
    assert back.shape == dataset.shape
    assert back.physics == dataset.physics and back.config == dataset.config
    assert back.seed == 42 and back.failures == dataset.failures
    # Saving the loaded dataset again gives the same bytes' content.
    path2 = tmp_path / "e.npz"
    back.save(path2)
    a, b = np.load(path), np.load(path2)
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k


def test_open_dataset_reads_a_file_and_keeps_the_old_names(tmp_path, dataset):
    path = tmp_path / "d.npz"
    dataset.save(path)
    for opened in (pushrs.io.open_dataset(path), Dataset.open(path)):
        assert len(opened) == len(dataset)
        for a, b in zip(dataset, opened):
            assert a.object_pose.tobytes() == b.object_pose.tobytes()
    # The names kept on pushrs.data are the functions of the modules above it.
    assert Dataset.open is pushrs.io.open_dataset
    assert pushrs.data.from_log is pushrs.io.from_log is pushrs.logs.from_log
    with pytest.raises(FileNotFoundError):
        pushrs.io.open_dataset(tmp_path / "missing.npz")
    with pytest.raises(DatasetFormatError, match="without collection.json"):
        pushrs.io.open_dataset(tmp_path)


def test_simulated_dataset_round_trip_is_exact(tmp_path):
    data = pushrs.sim.collect("polyflap-skewed-30", 2, seed=5, workers=1, progress=False)
    data.save(tmp_path / "sim.npz")
    back = Dataset.load(tmp_path / "sim.npz")
    assert back.shape == data.shape  # skewed flaps are meshes: vertices survive JSON exactly
    for a, b in zip(data, back):
        assert a.equal(b) and a.meta == b.meta
    np.testing.assert_array_equal(back[0].proximity.distance, data[0].proximity.distance)


def test_file_holds_the_documented_metadata(tmp_path, dataset):
    path = tmp_path / "d.npz"
    dataset.save(path)
    npz = np.load(path)
    assert set(npz.files) == {"metadata", "offsets", "finger_pose", "object_pose"}
    meta = json.loads(npz["metadata"].tobytes().decode("utf-8"))
    assert meta["format"] == "pushrs-dataset" and meta["format_version"] == 2  # one shape
    assert meta["library_version"] == pushrs.__version__
    assert meta["shape"]["kind"] == "box" and meta["seed"] == 42 and meta["n_trials"] == 3
    assert npz["offsets"].tolist() == [0, 5, 7, 16]
    assert npz["finger_pose"].shape == (16, 7)


def test_empty_dataset_round_trip(tmp_path):
    Dataset([], shape="box", seed=1).save(tmp_path / "e.npz")
    back = Dataset.load(tmp_path / "e.npz")
    assert len(back) == 0 and back.shape.name == "box" and back.seed == 1


def test_failing_save_leaves_no_file_and_keeps_an_old_one(tmp_path, dataset, monkeypatch):
    path = tmp_path / "d.npz"

    def broken_savez(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        dataset.save(path)
    assert os.listdir(tmp_path) == []  # neither the final name nor a temporary file
    monkeypatch.undo()

    dataset.save(path)
    before = path.read_bytes()
    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        Dataset(dataset[:1], shape="box").save(path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["d.npz"]


def test_meta_that_is_not_json_is_refused_before_writing(tmp_path):
    p = np.tile([0.35, 0, 0.06, 1, 0, 0, 0.0], (2, 1))
    data = Dataset([Trial("box", p, p, 0.1, meta={"x": object()})])
    with pytest.raises(TypeError):
        data.save(tmp_path / "d.npz")
    assert os.listdir(tmp_path) == []


def _rewrite(path, out, **changes):
    npz = dict(np.load(path))
    meta = json.loads(npz["metadata"].tobytes().decode("utf-8"))
    meta.update(changes)
    npz["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(out, **npz)


def test_files_that_are_not_pushrs_datasets_are_refused(tmp_path, dataset):
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(DatasetFormatError, match="is not a pushrs dataset"):
        Dataset.load(text)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(DatasetFormatError, match="no metadata entry"):
        Dataset.load(other)
    single = tmp_path / "single.npy"
    np.save(single, np.arange(3))
    with pytest.raises(DatasetFormatError, match="not an .npz archive"):
        Dataset.load(single)
    good = tmp_path / "d.npz"
    dataset.save(good)
    _rewrite(good, tmp_path / "model.npz", format="pushrs-model")
    with pytest.raises(DatasetFormatError, match="format field 'pushrs-model'"):
        Dataset.load(tmp_path / "model.npz")
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[:200])
    with pytest.raises(DatasetFormatError):
        Dataset.load(trunc)
    with pytest.raises(FileNotFoundError):
        Dataset.load(tmp_path / "missing.npz")
    # DatasetFormatError is both a PushrsError and a ValueError.
    assert issubclass(DatasetFormatError, pushrs.PushrsError)
    assert issubclass(DatasetFormatError, ValueError)


def test_newer_format_version_is_refused(tmp_path, dataset):
    good = tmp_path / "d.npz"
    dataset.save(good)
    _rewrite(good, tmp_path / "new.npz", format_version=FORMAT_VERSION + 1)
    with pytest.raises(DatasetFormatError, match=f"format version {FORMAT_VERSION + 1}, newer"):
        Dataset.load(tmp_path / "new.npz")
    _rewrite(good, tmp_path / "bad.npz", format_version="1")
    with pytest.raises(DatasetFormatError, match="bad format_version"):
        Dataset.load(tmp_path / "bad.npz")


def test_damaged_arrays_are_refused(tmp_path, dataset):
    good = tmp_path / "d.npz"
    dataset.save(good)
    npz = dict(np.load(good))
    npz["offsets"] = npz["offsets"][:-1]
    np.savez(tmp_path / "off.npz", **npz)
    with pytest.raises(DatasetFormatError, match="damaged pushrs dataset.*offsets"):
        Dataset.load(tmp_path / "off.npz")
    npz = dict(np.load(good))
    npz["object_pose"] = npz["object_pose"].copy()
    npz["object_pose"][3, 4] = np.nan
    np.savez(tmp_path / "nan.npz", **npz)
    with pytest.raises(DatasetFormatError, match="object_pose: contains NaN"):
        Dataset.load(tmp_path / "nan.npz")


def test_dataset_items_must_be_trials():
    with pytest.raises(TypeError, match="item 0 is a dict, not a Trial"):
        Dataset([{}], shape="box")
