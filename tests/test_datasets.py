"""pushrs.datasets: the MIT push evaluation records, on files the tests write and on the real ones."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy import io as sio

from pushrs import datasets, pushers, shapes
from pushrs.errors import DatasetFormatError

#: The real records (GPL-2.0, not in the tree): PUSHRS_DATA, else ../shared/data next to the
#: repository (docs/real-data.md says where to get them).
DATA = Path(os.environ.get("PUSHRS_DATA", Path(__file__).resolve().parents[2] / "shared"
                           / "data")) / "mit-push-eval"
needs_data = pytest.mark.skipif(not (DATA / "get_shape.m").is_file(),
                                reason=f"the MIT push evaluation records are not at {DATA} "
                                       "(set PUSHRS_DATA; docs/real-data.md)")

SHAPES_M = """function shape = get_shape(shape_id)
% outlines for the tests
if strcmp(shape_id,'sq')
        a = 0.08/2.0;
        b = 0.06/2.0;
        shape = [[a,b];[-a,b];[-a,-b];[a,-b]; [a,b]];
elseif strcmp(shape_id,'tri')
        a = 0.1;
        d = 0.090/2.0;  % a corner frame
        shape = [[d, d]; [d-a,d]; [d,d-a]; [d,d]];
elseif strcmp(shape_id,'disc')
        gamma = linspace(0,2*pi);
        shape = [0.05/2, 0.03/2];
        shape = [shape(1)*cos(gamma'), shape(2)*sin(gamma')];
elseif strcmp(shape_id,'vee')
        shape = [[0, 0]; [0.05, 0.05]; [0, 0.02]; [-0.05, 0.05]; [0, 0]];
elseif strcmp(shape_id,'hex')
        shape = [];
        for i = 1:6
            theta = (pi/3)*i;
            shape = [shape; 0.06*[cos(theta), sin(theta)]];
        end
        shape = [shape; shape(1,:)];
elseif strcmp(shape_id,'hexf')
        shape = [];
        for i = 1:6.7
            theta = (pi/3)*i;
            shape = [shape; 0.06*[cos(theta), sin(theta)]];
        end
elseif strcmp(shape_id,'nested')
        shape = [[0, 0]; [0.05, 0]; [0, 0.05]];
        for i = 1:10000
            for j = 1:10000
                x = 1;
            end
        end
elseif strcmp(shape_id,'doubling')
        shape = [[0, 0]; [0.05, 0]; [0, 0.05]];
        for i = 1:40
            shape = [shape; shape];
        end
elseif strcmp(shape_id,'outer')
        g = linspace(0,1,200000)'*linspace(0,1,200000);
elseif strcmp(shape_id,'huge')
        g = linspace(0,1,3e9);
elseif strcmp(shape_id,'never')
        shape = [[0, 0]; [0.05, 0]; [0, 0.05]];
        for i = 1:0
            y = i;
        end
elseif strcmp(shape_id,'loop')
        shape = [[0, 0]; [0.05, 0]; [0, 0.05]];
        while 1
        end
elseif strcmp(shape_id,'cross')
        shape = [[0, 0]; [0.05, 0.05]; [0.05, 0]; [0, 0.05]];
end
"""


def _record(start, end, sim, tip0, tip1):
    return {"init_pose_gt": np.array(start, float), "final_pose_gt": np.array(end, float),
            "final_pose_sim": np.array(sim, float), "init_tip_pt": np.array(tip0, float),
            "final_tip_pt": np.array(tip1, float)}


def _write(folder: Path, name="abs_sq_poly4_v10.mat", shape_id="sq", records=None, **over):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "get_shape.m").write_text(SHAPES_M)
    if records is None:
        records = [_record([0.3, 0.0, 0.0], [0.32, 0.001, 0.1], [0.321, 0.0, 0.09],
                           [0.3 - 0.04 - 0.00475, 0.0], [0.3 + 0.006, 0.0]),
                   _record([0.1, 0.2, -3.0], [0.1, 0.23, -2.9], [0.1, 0.22, -2.95],
                           [0.1, 0.2 - 0.03 - 0.00475], [0.1, 0.2 + 0.02])]
    fields = {"surface_type": "abs", "shape_id": shape_id, "ls_type": "poly4", "vel": 10.0,
              "mu": 0.25, "record_all": np.array(records, dtype=object)}
    fields.update(over)
    sio.savemat(folder / name, fields)
    return folder / name


def test_outlines_from_get_shape(tmp_path):
    _write(tmp_path)
    sq = datasets.read_outline(tmp_path / "get_shape.m", "sq")
    np.testing.assert_allclose(sq, [[0.04, 0.03], [-0.04, 0.03], [-0.04, -0.03], [0.04, -0.03]])
    tri = datasets.read_outline(tmp_path / "get_shape.m", "tri")
    np.testing.assert_allclose(tri, [[0.045, 0.045], [-0.055, 0.045], [0.045, -0.055]])
    disc = datasets.read_outline(tmp_path / "get_shape.m", "disc")
    assert disc.shape == (99, 2)  # linspace's 100 points, the closing one dropped
    np.testing.assert_allclose((disc[:, 0] / 0.025) ** 2 + (disc[:, 1] / 0.015) ** 2, 1.0)
    # a for loop and a row index: the hexagon's six corners, 60 degrees apart from 60
    hexagon = datasets.read_outline(tmp_path / "get_shape.m", "hex")
    a = np.pi / 3 * np.arange(1, 7)
    np.testing.assert_allclose(hexagon, 0.06 * np.c_[np.cos(a), np.sin(a)], atol=1e-15)
    # a loop that never runs skips its body, as MATLAB does
    assert datasets.read_outline(tmp_path / "get_shape.m", "never").shape == (3, 2)
    # MATLAB's 1:6.7 stops at 6, as 1:6 does
    np.testing.assert_array_equal(datasets.read_outline(tmp_path / "get_shape.m", "hexf"),
                                  hexagon)
    # a non-convex outline is a prism of convex pieces, its concavity kept
    vee = datasets.mit_shape("vee", tmp_path / "get_shape.m")
    assert vee.n_geoms == 2 and vee.volume == pytest.approx(0.001 * datasets.OBJECT_HEIGHT)


def test_shape_errors_name_the_file_and_shape(tmp_path):
    _write(tmp_path)
    f = tmp_path / "get_shape.m"
    with pytest.raises(DatasetFormatError, match=r"get_shape.m.*no shape 'star'.*sq, tri"):
        datasets.read_outline(f, "star")
    with pytest.raises(DatasetFormatError, match=r"get_shape.m.*'loop'.*while blocks"):
        datasets.read_outline(f, "loop")
    with pytest.raises(DatasetFormatError, match=r"get_shape.m.*'cross'.*not a simple polygon"):
        datasets.mit_shape("cross", f)
    with pytest.raises(FileNotFoundError):
        datasets.read_outline(tmp_path / "nope.m", "sq")


def test_reads_pushes_as_two_pose_trials(tmp_path):
    path = _write(tmp_path)
    data = datasets.mit_push_eval(path)
    assert len(data) == 2 and data.shape.kind == "prism" and data.shape.name == "sq"
    assert data.config["surface"] == "abs" and data.config["model"] == "poly4"
    assert data.config["mu"] == 0.25 and data.config["velocity"] == 10.0
    t = data[0]
    assert t.n_steps == 2 and t.pusher.kind == "sphere"
    assert t.pusher.radius == datasets.PROBE_RADIUS
    h = datasets.OBJECT_HEIGHT / 2
    np.testing.assert_allclose(t.object_pose[0], [0.3, 0.0, h, 1, 0, 0, 0])
    np.testing.assert_allclose(t.object_pose[1], [0.32, 0.001, h, math.cos(0.05), 0, 0,
                                                  math.sin(0.05)])
    np.testing.assert_allclose(t.finger_pose[:, :3], [[0.3 - 0.04475, 0.0, h], [0.306, 0, h]])
    assert t.dt == pytest.approx(0.05075 / 0.010)  # 50.75 mm at 10 mm/s
    # The probe starts touching the square's -x face.
    assert abs(t.proximity.distance[0]) < 1e-6
    model = datasets.model_end_poses(data)
    np.testing.assert_allclose(model[1], datasets.planar_pose([0.1, 0.22, -2.95])[0])
    # The shape's extent is the outline's, the prism centred on its height.
    np.testing.assert_allclose(data.shape.extent, [0.08, 0.06, datasets.OBJECT_HEIGHT])


def test_folder_filters_and_errors(tmp_path):
    _write(tmp_path, "abs_sq_poly4_v10.mat")
    _write(tmp_path, "abs_sq_quadratic_v10.mat", ls_type="quadratic")
    _write(tmp_path, "abs_sq_poly4_v20.mat", vel=20.0)
    both = datasets.mit_push_eval(tmp_path, velocity=10)
    assert list(both) == ["abs_sq_poly4_v10", "abs_sq_quadratic_v10"]
    assert list(datasets.mit_push_eval(tmp_path, model="quadratic", velocity=10)) == [
        "abs_sq_quadratic_v10"]
    with pytest.raises(DatasetFormatError, match="no .mat evaluation record"):
        datasets.mit_push_eval(tmp_path, velocity=50)
    with pytest.raises(ValueError, match="model"):
        datasets.mit_push_eval(tmp_path, model="poly5")


@pytest.mark.parametrize("case, match", [
    ("nan", r"bad.mat.*record 1: final_pose_gt holds NaN"),
    ("no_records", r"bad.mat.*no 'record_all'"),
    ("short", r"bad.mat.*record 0: init_pose_gt has 2 values, expected 3"),
    ("missing_field", r"bad.mat.*record 0 has no field 'final_pose_sim'"),
    ("unknown_shape", r"get_shape.m.*no shape 'star'"),
    ("not_mat", r"bad.mat.*not a MATLAB .mat file"),
])
def test_bad_files_give_one_clear_error(tmp_path, case, match):
    good = _record([0.3, 0.0, 0.1], [0.32, 0.0, 0.2], [0.32, 0.0, 0.2], [0.25, 0.0], [0.3, 0.0])
    if case == "nan":
        bad = dict(good, final_pose_gt=np.array([0.3, np.nan, 0.1]))
        _write(tmp_path, "bad.mat", records=[good, bad])
    elif case == "no_records":
        _write(tmp_path, "bad.mat")
        m = sio.loadmat(tmp_path / "bad.mat")
        del m["record_all"]
        sio.savemat(tmp_path / "bad.mat", {k: v for k, v in m.items() if k[0] != "_"})
    elif case == "short":
        _write(tmp_path, "bad.mat", records=[dict(good, init_pose_gt=np.array([0.3, 0.0]))] * 2)
    elif case == "missing_field":
        rec = {k: v for k, v in good.items() if k != "final_pose_sim"}
        _write(tmp_path, "bad.mat", records=[rec, rec])
    elif case == "unknown_shape":
        _write(tmp_path, "bad.mat", shape_id="star")
    else:
        _write(tmp_path, "x.mat")
        (tmp_path / "bad.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(DatasetFormatError, match=match):
        datasets.mit_push_eval(tmp_path / "bad.mat")


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.mat"):
        datasets.mit_push_eval(tmp_path / "nope.mat")


def test_prism_round_trips_and_refuses_bad_outlines():
    p = shapes.prism([[0, 0], [0.1, 0], [0, 0.05]], 0.02, name="t")
    assert shapes.from_dict(p.to_dict()) == p
    np.testing.assert_allclose(p.extent, [0.1, 0.05, 0.02])
    assert p.volume == pytest.approx(0.5 * 0.1 * 0.05 * 0.02)
    with pytest.raises(ValueError, match="outline"):
        shapes.prism([[0, 0], [1, 1], [2, 2]], 0.01)
    with pytest.raises(ValueError, match="height"):
        shapes.prism([[0, 0], [0.1, 0], [0, 0.05]], 0.0)


@needs_data
def test_real_records():
    folder = DATA / "motion_model_eval_logs"
    data = datasets.mit_push_eval(folder / "abs_tri1_poly4_v10.mat")
    assert len(data) == 297 and data.config["mu"] == 0.25
    # The triangle's frame is a corner of its rectangle: its outline is not centred.
    assert np.abs(data.shape.hull_points[:, :2].mean(axis=0)).min() > 0.002
    quad = datasets.mit_push_eval(folder / "abs_tri1_quadratic_v10.mat")
    np.testing.assert_array_equal(
        np.stack([t.object_pose for t in data]), np.stack([t.object_pose for t in quad]))
    # Each push starts with the probe touching the object (within the tracking's few mm).
    gaps = np.array([t.proximity.distance[0] for t in data])
    assert np.median(np.abs(gaps)) < 1e-3 and np.abs(gaps).max() < 0.01
    # The files' own summary: the model's mean end-position error.
    from scipy import io as sio2
    m = sio2.loadmat(folder / "abs_tri1_poly4_v10.mat", squeeze_me=True)
    model = datasets.model_end_poses(data)
    ends = np.stack([t.object_pose[-1] for t in data])
    assert np.linalg.norm(model[:, :2] - ends[:, :2], axis=1).mean() == pytest.approx(
        float(m["avg_diff_disp"]), rel=1e-6)
    every = datasets.mit_push_eval(folder, velocity=10)
    assert len(every) == 36 and sum(len(d) for k, d in every.items() if "poly4" in k) == 6318


# ---------------------------------------------------------------------------- Zhou ISRR 2017

ZHOU = DATA.parent / "zhou-isrr2017"
needs_zhou = pytest.mark.skipif(not (ZHOU / "robot_exp_logs").is_dir(),
                                reason=f"the Zhou ISRR 2017 logs are not at {ZHOU} "
                                       "(set PUSHRS_DATA; docs/real-data.md)")


def _zhou_rows(n=60, lag=0.15, dropouts=(20, 21), ahead=22.5):
    """A log of two push actions: the pusher moves along -x at 30 mm/s pushing the block, whose
    stream lags by `lag`; the second action starts after a gap of 1 s, 10 mm aside."""
    def px(t):  # mm: an uneven speed, so that the lag shows in the velocities
        return 40.0 - 30.0 * (t - 1.0) - 6.0 * math.sin(5.0 * t)

    rows = [[0.0, 99.0, 99.0, 9.0, 0.0, 0.0, 0.0, 7]]  # the first row, discarded
    for k in range(n):
        t = 1.0 + k / 30
        action, t = (3, t) if k < n // 2 else (1, t + 1.0)
        py = -300.0 + (0.0 if action == 3 else 10.0)
        ox = px(t - lag) - ahead         # the object seen at t is where it was at t - lag
        obj = [0.0, 0.0, 0.0] if k in dropouts else [ox, -300.0, 0.5 * math.pi]
        rows.append([t, *obj, px(t), py, math.pi, action])
    return rows


def _write_log(path: Path, rows, fmt="{:.6f}") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(",".join(fmt.format(v) for v in r) + "\n" for r in rows))
    return path


def test_zhou_log_resampled_with_lag_and_dropouts(tmp_path):
    f = _write_log(tmp_path / "bigrect_3pts" / "bigrect_3pts_20_neg30_90" / "a.txt",
                   _zhou_rows(lag=0.15))
    data = datasets.zhou_isrr2017(f, lag=0.15)
    assert len(data) == 1
    t = data[0]
    assert t.meta["support"] == "3pts" and t.meta["start"] == "20_neg30_90"
    assert t.meta["actions"] == [3, 1] and t.meta["dropouts"] == 2
    assert t.pusher == datasets.rod_plate() and t.pusher.params["width"] == pytest.approx(0.023)
    assert t.dt == pytest.approx(1 / 30)
    # With the right lag, the object keeps 22.5 mm ahead of the pusher (up to the linear
    # interpolation of both streams, and across dropouts), away from the gap between the two
    # actions (the synthetic pusher keeps moving through it, unseen).
    a = t.meta["action_starts"][1]
    gap = t.finger_pose[:, 0] - t.object_pose[:, 0]
    np.testing.assert_allclose(np.r_[gap[: a - 6], gap[a + 6:]], 0.0225, atol=2e-4)
    assert t.finger_pose[a, 1] - t.finger_pose[a - 1, 1] == pytest.approx(0.01)
    # The plate's frame: x the push direction (world -x), z down.
    from pushrs.rotations import quat_to_mat
    r = quat_to_mat(t.finger_pose[0, 3:])
    np.testing.assert_allclose(r[:, 0], [-1, 0, 0], atol=1e-5)
    np.testing.assert_allclose(r[:, 2], [0, 0, -1], atol=1e-5)
    np.testing.assert_allclose(t.object_pose[0, 2], datasets.OBJECT_HEIGHT / 2)
    # Without the lag the gap is off by about 30 mm/s x 0.15 s.
    t0 = datasets.zhou_isrr2017(f, lag=0.0)[0]
    off = np.median(t0.finger_pose[:, 0] - t0.object_pose[:, 0]) - 0.0225
    assert -0.0065 < off < -0.0025
    assert datasets.estimate_lag(f) == pytest.approx(0.15, abs=1 / 30)  # within a row
    # The rods themselves in the plate's frame: the same poses
    rods = datasets.zhou_isrr2017(f, lag=0.15, pusher="rods")[0]
    assert rods.pusher == pushers.two_rods(datasets.ROD_RADIUS, datasets.ROD_SPACING)
    np.testing.assert_array_equal(rods.finger_pose, t.finger_pose)
    per = datasets.zhou_isrr2017(f, lag=0.15, unit="action")
    assert [tr.meta["action"] for tr in per] == [3, 1]
    assert sum(tr.n_steps for tr in per) == t.n_steps


def test_zhou_folder_groups_by_support(tmp_path):
    for sup in ("3pts", "ridge"):
        for start in ("20_neg30_90", "30_50_60"):
            _write_log(tmp_path / f"bigrect_{sup}" / f"bigrect_{sup}_{start}" / "x.txt",
                       _zhou_rows())
    out = datasets.zhou_isrr2017(tmp_path)
    assert sorted(out) == ["3pts", "ridge"]
    assert [t.meta["start"] for t in out["ridge"]] == ["20_neg30_90", "30_50_60"]
    assert out["ridge"].config["support"] == "ridge"


@pytest.mark.parametrize("rows, match", [
    ([], "empty log"),
    ([[0.0] * 8, [1.0] * 7], "line 2 has 7 columns, expected 8"),
    ([[0.0] * 8, [1.0, float("nan")] + [1.0] * 6, [2.0] * 8], "line 2 holds NaN"),
    ([[0.0] * 8, [1.0] * 8], "fewer than two rows"),
])
def test_zhou_bad_logs_name_the_file(tmp_path, rows, match):
    f = _write_log(tmp_path / "bad.txt", rows, fmt="{}")
    with pytest.raises(DatasetFormatError, match=match) as err:
        datasets.zhou_isrr2017(f)
    assert "bad.txt" in str(err.value) and "\n" not in str(err.value)


def test_zhou_bad_arguments(tmp_path):
    f = _write_log(tmp_path / "a.txt", _zhou_rows())
    with pytest.raises(ValueError, match="unit"):
        datasets.zhou_isrr2017(f, unit="push")
    with pytest.raises(ValueError, match="spacing"):
        datasets.zhou_isrr2017(f, spacing=0)
    with pytest.raises(ValueError, match="pusher: expected 'plate' or 'rods'"):
        datasets.zhou_isrr2017(f, pusher="rod")
    with pytest.raises(FileNotFoundError):
        datasets.zhou_isrr2017(tmp_path / "missing.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetFormatError, match="no .txt log"):
        datasets.zhou_isrr2017(tmp_path / "empty")


@needs_zhou
def test_zhou_real_logs():
    out = datasets.zhou_isrr2017(ZHOU)
    assert sorted(out) == ["3pts", "ridge"]
    assert len(out["3pts"]) + len(out["ridge"]) == 31
    starts = {t.meta["start"] for d in out.values() for t in d}
    assert starts == {"20_neg30_90", "30_50_60", "60_20_150"}
    for d in out.values():
        for t in d:
            # Every log ends near the goal, the table centre (0, -317.5 mm), within 2 cm.
            assert np.linalg.norm(t.object_pose[-1, :2] - [0.0, -0.3175]) < 0.02
            assert 250 < t.n_steps < 450
    lags = [datasets.estimate_lag(ZHOU / "robot_exp_logs" / "bigrect_ridge" / f.parent.name
                                  / f.name)
            for f in sorted((ZHOU / "robot_exp_logs" / "bigrect_ridge").glob("*/*.txt"))]
    assert 0.12 <= float(np.median(lags)) <= 0.22


@pytest.mark.parametrize("shape_id, match", [
    ("nested", "more than 100,000 statements"), ("doubling", "more than 1,000,000"),
    ("outer", "200000 x 200000 entries"), ("huge", "1 x 3000000000 entries")])
def test_outlines_that_would_run_for_minutes_or_take_gigabytes(tmp_path, shape_id, match):
    _write(tmp_path)
    with pytest.raises(datasets.DatasetFormatError, match=match):
        datasets.read_outline(tmp_path / "get_shape.m", shape_id)


def test_an_outline_nested_beyond_the_stack_is_one_error(tmp_path):
    path = tmp_path / "get_shape.m"
    path.write_text("if strcmp(shape_id,'x')\n  shape = " + "(" * 5000 + "1" + ")" * 5000
                    + ";\nend\n")
    with pytest.raises(datasets.DatasetFormatError, match="RecursionError"):
        datasets.read_outline(path, "x")
