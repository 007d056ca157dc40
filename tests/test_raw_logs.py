"""Headerless logs named by `--columns` (Zhou's logs through `pushrs import`), the raw MIT push
files (`datasets.mit_push`, `.json` and `.h5` in the dataset's own layout) and their bad input."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from test_datasets import SHAPES_M, _write_log, _zhou_rows

import pushrs
from pushrs import datasets, logs
from pushrs.cli import main
from pushrs.errors import DatasetFormatError

ZHOU = Path(os.environ.get("PUSHRS_DATA", Path(__file__).resolve().parents[2] / "shared"
                           / "data")) / "zhou-isrr2017" / "robot_exp_logs"
ZHOU_NAMES = "time,object_x,object_y,object_yaw,pusher_x,pusher_y,pusher_yaw,action"


# ---------------------------------------------------------------------------- headerless logs


def test_read_csv_with_names_and_a_shared_time_column(tmp_path):
    f = _write_log(tmp_path / "a.txt", _zhou_rows())
    names = ZHOU_NAMES.split(",")
    cols = logs.read_csv(f, {"object_time": "time", "pusher_time": "time"}, names=names,
                         skip_rows=1)
    rows = np.array(_zhou_rows()[1:])
    np.testing.assert_allclose(cols["object_time"], rows[:, 0], atol=1e-6)
    np.testing.assert_array_equal(cols["object_time"], cols["pusher_time"])
    np.testing.assert_allclose(cols["pusher_x"], rows[:, 4], atol=1e-6)
    np.testing.assert_array_equal(cols["action"], rows[:, 7])
    # without skip_rows the stale first row is data too
    assert len(logs.read_csv(f, {"object_time": "time", "pusher_time": "time"},
                             names=names)["object_time"]) == len(rows) + 1
    with pytest.raises(ValueError, match=r"a.txt.*line 1 has 8 fields, the names 7"):
        logs.read_csv(f, {"object_time": "time", "pusher_time": "time"}, names=names[:-1])
    with pytest.raises(ValueError, match=r"no column 'object_time'.*--columns are"):
        logs.read_csv(f, names=["t", *names[1:]])
    with pytest.raises(ValueError, match=r"names: .*'x' twice"):
        logs.read_csv(f, names=["x", "x"])


def _zhou_import(tmp_path, log, capsys, *extra):
    out = tmp_path / "z.npz"
    argv = ["import", str(log), "--shape", "box:0.05,0.035,0.013", "--out", str(out),
            "--columns", ZHOU_NAMES, "--column", "object_time=time", "--column",
            "pusher_time=time", "--skip-rows", "1", "--units", "mm", "--sentinel", "0",
            "--finger-radius", "0.0025", "--dt", str(1 / 30), "--max-gap", "2.5", *extra]
    assert main(argv) == 0, capsys.readouterr().err
    return pushrs.Dataset.load(out)


def test_zhou_log_through_pushrs_import(tmp_path, capsys):
    log = _write_log(tmp_path / "bigrect_3pts" / "bigrect_3pts_20_neg30_90" / "a.txt",
                     _zhou_rows(lag=0.15))
    data = _zhou_import(tmp_path, log, capsys, "--offset", "0.15")
    assert [t.meta["action"] for t in data] == [3, 1]  # one trial per push action
    assert data.shape.kind == "box"
    np.testing.assert_allclose(data.shape.extent, [0.05, 0.035, 0.013])
    # the object keeps 22.5 mm ahead of the pusher once the clocks are matched
    for t in data:
        gap = t.finger_pose[:, 0] - t.object_pose[:, 0]
        np.testing.assert_allclose(gap[3:-3], 0.0225, atol=3e-4)
    # the reader made for the logs sees the same object poses (on a clock of its own, its
    # samples 1 mm apart)
    ref = datasets.zhou_isrr2017(log, lag=0.15, unit="action")
    for t, r in zip(data, ref):
        for k in (t.n_steps // 4, t.n_steps // 2):
            near = np.linalg.norm(r.object_pose[:, :2] - t.object_pose[k, :2], axis=1)
            assert near.min() < 1.2e-3


def test_import_column_errors_are_one_line(tmp_path, capsys):
    log = _write_log(tmp_path / "a.txt", _zhou_rows())
    out = tmp_path / "z.npz"
    assert main(["import", str(log), "--shape", "box", "--out", str(out),
                 "--columns", "a,,b"]) == 2
    err = capsys.readouterr().err
    assert "--columns" in err and "non-empty" in err and err.count("\n") == 1
    with pytest.raises(SystemExit):
        main(["import", str(log), "--shape", "box:0.05,0.035", "--out", str(out)])
    assert "a box takes 3 sizes" in capsys.readouterr().err


@pytest.mark.skipif(not ZHOU.is_dir(), reason=f"Zhou's logs are not at {ZHOU} (set "
                    "PUSHRS_DATA; docs/real-data.md)")
def test_real_zhou_log_through_pushrs_import(tmp_path, capsys):
    log = min((ZHOU / "bigrect_3pts").rglob("*.txt"))
    data = _zhou_import(tmp_path, log, capsys, "--offset", str(datasets.ZHOU_LAG))
    ref = datasets.zhou_isrr2017(log, unit="action")
    assert len(data) == len(ref) >= 2
    # each action's object pose, as the dedicated reader has it, within a millimetre at the
    # middle of the action (the two resample on clocks of their own)
    for t, r in zip(data, ref):
        mid = t.object_pose[t.n_steps // 2, :2]
        assert np.min(np.linalg.norm(r.object_pose[:, :2] - mid, axis=1)) < 1e-3


# ---------------------------------------------------------------------------- raw MIT pushes

NAME = "motion_surface=abs_shape=sq_a=0_v=10_i=0.000_s=0.000_t=0.000"


def _raw_push(n=1250, rate=250.0):
    """A 5 s push at 10 mm/s: the probe along +x into the 8 x 6 cm square's -x face at the
    origin, the square carried along from 1 s on; the streams on one clock with a little
    jitter, the wrench a constant 1 N along x."""
    rng = np.random.default_rng(0)
    t = 100.0 + np.arange(n) / rate + rng.uniform(0, 1e-4, n)
    tip_x = -0.04 - 0.00475 - 0.01 + 0.01 * (t - 100.0)
    obj_x = np.maximum(tip_x + 0.04 + 0.00475, 0.0)
    tip = np.c_[t, tip_x, np.zeros(n), np.zeros(n)]
    obj = np.c_[t + 0.002, obj_x, np.zeros(n), np.zeros(n)]
    ft = np.c_[t, np.ones(n), np.zeros(n), np.zeros(n)]
    return tip, obj, ft


def _write_raw(folder: Path, fmt: str, name: str = NAME, edit=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "get_shape.m").write_text(SHAPES_M)
    tip, obj, ft = _raw_push()
    streams = {"tip_pose": tip, "object_pose": obj, "ft_wrench": ft}
    if edit is not None:
        edit(streams)
    path = folder / f"{name}.{fmt}"
    if fmt == "json":
        path.write_text(json.dumps({k: np.asarray(v).tolist() for k, v in streams.items()}))
    else:
        h5py = pytest.importorskip("h5py")
        with h5py.File(path, "w") as f:
            for k, v in streams.items():
                f.create_dataset(k, data=v)
    return path


@pytest.mark.parametrize("fmt", ["json", "h5"])
def test_raw_push_is_one_trial(tmp_path, fmt):
    path = _write_raw(tmp_path, fmt)
    data = datasets.mit_push(path)
    assert len(data) == 1 and data.shape.name == "sq" and data.shape.kind == "prism"
    t = data[0]
    assert t.dt == datasets.MIT_DT and t.n_steps >= 95
    assert t.pusher == pushrs.pushers.sphere(datasets.PROBE_RADIUS)
    assert t.meta["surface"] == "abs" and t.meta["velocity"] == 10.0
    assert t.meta["fields"]["shape"] == "sq"
    h = datasets.OBJECT_HEIGHT / 2
    np.testing.assert_allclose(t.object_pose[:, 2], h)
    np.testing.assert_allclose(t.finger_pose[:, 2], h)
    # the probe starts 1 cm from the face and then carries the square: 3.9 cm in 3.9 s
    assert t.proximity.distance[0] == pytest.approx(0.01, abs=1e-3)
    assert t.object_pose[-1, 0] - t.object_pose[0, 0] == pytest.approx(0.039, abs=1e-3)
    assert np.abs(t.proximity.distance[40:]).max() < 1e-3


def test_raw_folder_json_and_h5_agree(tmp_path):
    pytest.importorskip("h5py")
    _write_raw(tmp_path / "runs", "json")
    _write_raw(tmp_path / "runs", "h5")  # the same stem: read once
    _write_raw(tmp_path / "runs", "json", NAME.replace("shape=sq", "shape=tri"))
    both = datasets.mit_push(tmp_path / "runs")
    assert len(both) == 2 and [s.name for s in both.shapes] == ["sq", "tri"]
    assert both.shape is None  # several shapes
    js = datasets.mit_push(tmp_path / "runs" / f"{NAME}.json")
    h5 = datasets.mit_push(tmp_path / "runs" / f"{NAME}.h5")
    np.testing.assert_allclose(js[0].object_pose, h5[0].object_pose, atol=1e-12)
    assert len(datasets.mit_push(tmp_path / "runs", shape="tri")) == 1
    with pytest.raises(DatasetFormatError, match="no raw MIT push.*of surface 'plywood'"):
        datasets.mit_push(tmp_path / "runs", surface="plywood")


def test_raw_push_through_pushrs_import(tmp_path, capsys):
    path = _write_raw(tmp_path, "json")
    out = tmp_path / "p.npz"
    assert main(["import", str(path), "--shape", f"{tmp_path / 'get_shape.m'}:sq", "--out",
                 str(out), "--dt", "0.05", "--finger-radius", str(datasets.PROBE_RADIUS),
                 "--height", str(datasets.OBJECT_HEIGHT / 2)]) == 0
    data = pushrs.Dataset.load(out)
    ref = datasets.mit_push(path)
    assert len(data) == 1 and data.shape == ref.shape
    np.testing.assert_allclose(data[0].object_pose[:, :2], ref[0].object_pose[:, :2], atol=1e-9)


def _drop(key):
    return lambda s: s.pop(key)


def _nan(s):
    s["object_pose"] = s["object_pose"].copy()
    s["object_pose"][7, 1] = np.nan


def _short(s):
    s["tip_pose"] = s["tip_pose"][:, :3]


def _backwards(s):
    s["tip_pose"] = s["tip_pose"][::-1].copy()


@pytest.mark.parametrize("fmt", ["json", "h5"])
@pytest.mark.parametrize("edit, match", [
    (_drop("object_pose"), r"object_pose"),
    (_drop("tip_pose"), r"tip_pose"),
    (_nan, r"object_pose row 7 holds NaN"),
    (_backwards, r"tip_pose's timestamps go backwards"),
])
def test_raw_bad_files_give_one_line(tmp_path, fmt, edit, match):
    path = _write_raw(tmp_path, fmt, edit=edit)
    with pytest.raises(DatasetFormatError, match=match) as err:
        datasets.mit_push(path)
    assert path.name in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("case, match", [
    ("short_rows", r"tip_pose: expected rows of numbers \[t, x, y, yaw\]"),
    ("a_list", r"not an MIT push log \(a JSON list"),
    ("not_json", r"is not a JSON file"),
    ("unknown_shape", r"get_shape.m.*no shape 'star'"),
    ("no_shape_in_name", r"its name has no shape=... field"),
])
def test_raw_json_bad_layouts(tmp_path, case, match):
    if case == "short_rows":
        path = _write_raw(tmp_path, "json", edit=_short)
    elif case == "a_list":
        path = _write_raw(tmp_path, "json")
        path.write_text("[[0, 1, 2, 3]]")
    elif case == "not_json":
        path = _write_raw(tmp_path, "json")
        path.write_bytes(b"\x89HDF not json")
    elif case == "unknown_shape":
        path = _write_raw(tmp_path, "json", NAME.replace("shape=sq", "shape=star"))
    else:
        path = _write_raw(tmp_path, "json", "push_0001")
    with pytest.raises(DatasetFormatError, match=match) as err:
        datasets.mit_push(path)
    assert "\n" not in str(err.value)
    assert path.name in str(err.value) or "get_shape.m" in str(err.value)


def test_raw_h5_of_the_wrong_layout(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = tmp_path / f"{NAME}.h5"
    (tmp_path / "get_shape.m").write_text(SHAPES_M)
    with h5py.File(path, "w") as f:
        f.create_dataset("tip_pose", data=np.zeros((5, 2)))
        f.create_dataset("object_pose", data=np.zeros((5, 4)))
    with pytest.raises(DatasetFormatError, match=r"tip_pose: expected rows \[t, x, y"):
        datasets.mit_push(path)
    path.write_bytes(b"not hdf5" * 100)
    with pytest.raises(DatasetFormatError, match=r"is not an HDF5 file"):
        datasets.mit_push(path)


@pytest.mark.parametrize("v", ["abc", "nan", "inf", "-5"])
def test_raw_push_with_a_speed_that_is_not_a_positive_number(tmp_path, v):
    path = _write_raw(tmp_path, "json", name=NAME.replace("v=10", f"v={v}"))
    with pytest.raises(datasets.DatasetFormatError, match=f"v='{v}' is not a positive number"):
        datasets.mit_push(path)


def test_raw_push_with_an_integer_beyond_a_float(tmp_path):
    path = _write_raw(tmp_path, "json")
    text = path.read_text()
    path.write_text(text.replace("[100.0", "[" + "9" * 400, 1))
    with pytest.raises(datasets.DatasetFormatError, match="out of the range of a float"):
        datasets.mit_push(path)


def test_an_hdf5_cycle_of_hard_links_is_walked_once(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = _write_raw(tmp_path, "h5")
    with h5py.File(path, "a") as f:
        g = f.create_group("g")
        g["loop"] = g
    assert len(datasets.mit_push(path)) == 1


def test_mit_file_fields():
    assert datasets.mit_file_fields(f"x/{NAME}.json") == {
        "surface": "abs", "shape": "sq", "a": "0", "v": "10", "i": "0.000", "s": "0.000",
        "t": "0.000"}
    assert math.isclose(float(datasets.mit_file_fields(NAME)["v"]), 10.0)
