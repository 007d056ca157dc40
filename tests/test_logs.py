"""Importing tracking logs: CSV with a lag, dropouts, jitter and 3 pushes; HDF5 in the MIT layout."""

from __future__ import annotations

import numpy as np
import pytest

import pushrs
from pushrs import logs

LAG = 0.17  # s: the robot's clock reads this much behind the vision clock
RATE = 30.0  # Hz, both streams
PUSH_STARTS = (0.5, 7.5, 14.5)  # s, on the vision clock; each push and reposition takes 7 s
PUSH_DIRS = (0.0, 0.6, -0.4)  # rad
GAP = 0.05  # m between the tip and the object's near side at each push's start
REACH = 0.09  # m from the tip's centre to the object's centre in contact


def _min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def truth(t):
    """Generating trajectory at true times t: (tip (n, 2), object (n, 3) x, y, yaw), metres.

    Push k from PUSH_STARTS[k]: the tip rests 1 s, moves 0.22 m in 3 s (minimum jerk) and pushes
    the object once it has closed the gap (the object then moves with the tip and turns 0.8 rad
    per metre pushed), rests 1 s, moves to the next push's start in 1.5 s and rests 0.5 s.
    """
    t = np.asarray(t, dtype=np.float64)
    tip = np.zeros((len(t), 2))
    obj = np.zeros((len(t), 3))
    o, yaw = np.array([0.39, -0.05]), 0.0
    d = np.array([np.cos(PUSH_DIRS[0]), np.sin(PUSH_DIRS[0])])
    start = o - REACH * d - GAP * d
    for j, t0 in enumerate(PUSH_STARTS):
        last = j == len(PUSH_STARTS) - 1
        m = (t >= t0) & (t < t0 + 7.0) if not last else t >= t0
        if j == 0:
            m |= t < t0
        travel = 0.22 * _min_jerk((t[m] - t0 - 1.0) / 3.0)
        pushed = np.maximum(0.0, travel - GAP)
        end_o = o + (0.22 - GAP) * d
        end_yaw = yaw + 0.8 * (0.22 - GAP)
        obj[m, :2] = o + pushed[:, None] * d
        obj[m, 2] = yaw + 0.8 * pushed
        tip[m] = start + travel[:, None] * d
        if not last:
            d2 = np.array([np.cos(PUSH_DIRS[j + 1]), np.sin(PUSH_DIRS[j + 1])])
            start2 = end_o - REACH * d2 - GAP * d2
            back = _min_jerk((t[m] - t0 - 5.0) / 1.5)
            tip[m] += back[:, None] * (start2 - (start + 0.22 * d))
            o, yaw, d, start = end_o, end_yaw, d2, start2
    return tip, obj


def write_csv_log(path, *, seed=0, noise_mm=0.2):
    """A 30 Hz log in mm and radians: jittered timestamps on both clocks, the robot's LAG behind,
    position noise, zero rows where tracking dropped out, a push id per row."""
    rng = np.random.default_rng(seed)
    n = int(21.5 * RATE)
    t_vis = np.arange(n) / RATE + rng.uniform(-0.003, 0.003, n)
    t_rob_true = np.arange(n) / RATE + 0.011 + rng.uniform(-0.003, 0.003, n)
    _, obj = truth(t_vis)
    tip, _ = truth(t_rob_true)
    obj_mm = obj.copy()
    obj_mm[:, :2] = obj[:, :2] * 1000 + rng.normal(0, noise_mm, (n, 2))
    tip_mm = tip * 1000 + rng.normal(0, noise_mm, (n, 2))
    drop = (t_vis > 10.5) & (t_vis < 10.65)  # 4-5 samples mid-push: interpolated
    obj_mm[drop] = 0.0
    push_id = np.clip(np.searchsorted(PUSH_STARTS, t_vis, side="right"), 1, 3)
    with open(path, "w") as f:
        f.write("t_vision,obj_x_mm,obj_y_mm,obj_theta,t_robot,tip_x_mm,tip_y_mm,push\n")
        f.writelines(f"{t_vis[i]:.4f},{obj_mm[i, 0]:.3f},{obj_mm[i, 1]:.3f},{obj_mm[i, 2]:.5f},"
                    f"{t_rob_true[i] - LAG:.4f},{tip_mm[i, 0]:.3f},{tip_mm[i, 1]:.3f},"
                    f"{push_id[i]}\n" for i in range(n))
    return drop.sum()


COLUMNS = {"object_time": "t_vision", "object_x": "obj_x_mm", "object_y": "obj_y_mm",
           "object_yaw": "obj_theta", "pusher_time": "t_robot", "pusher_x": "tip_x_mm",
           "pusher_y": "tip_y_mm", "action": "push"}
OPTIONS = {"length_unit": "mm", "angle_unit": "rad", "sentinel": 0.0, "smooth": 5, "dt": 0.1}


def _errors(trial):
    """Max position error (m) of object and pusher, max yaw error (rad) against `truth`."""
    t = trial.meta["t_start"] + trial.time
    tip, obj = truth(t)
    e_obj = np.max(np.linalg.norm(trial.object_pose[:, :2] - obj[:, :2], axis=1))
    e_tip = np.max(np.linalg.norm(trial.finger_pose[:, :2] - tip, axis=1))
    yaw = 2 * np.arctan2(trial.object_pose[:, 6], trial.object_pose[:, 3])
    e_yaw = np.max(np.abs(np.angle(np.exp(1j * (yaw - obj[:, 2])))))
    return e_obj, e_tip, e_yaw


def test_csv_log_with_lag_dropouts_and_jitter_gives_three_pushes_within_a_millimetre(tmp_path):
    path = tmp_path / "rig.csv"
    assert write_csv_log(path) >= 4
    data = pushrs.data.from_log(path, "box", columns=COLUMNS, **OPTIONS)
    assert isinstance(data, pushrs.Dataset) and len(data) == 3
    assert [t.meta["action"] for t in data] == [1, 2, 3]
    offset = data[0].meta["offset"]
    assert abs(offset - LAG) < 1 / RATE, offset  # the lag, within one sample
    assert data[1].meta["filled"] >= 4
    for trial in data:
        assert trial.dt == 0.1 and trial.n_steps >= 60
        e_obj, e_tip, e_yaw = _errors(trial)
        assert e_obj < 1e-3, e_obj
        assert e_yaw < 0.01, e_yaw
        # the pusher is as good as the offset: off by at most |offset error| * peak speed
        assert e_tip < 1e-3 + abs(offset - LAG) * 0.14, e_tip
        z = trial.object_pose[:, 2]
        assert np.allclose(z, pushrs.shapes.preset("box").extent[2] / 2)
        assert np.allclose(trial.finger_pose[:, 2], trial.finger_radius)


def test_given_offset_puts_the_pusher_within_a_millimetre(tmp_path):
    path = tmp_path / "rig.csv"
    write_csv_log(path, seed=1)
    data = pushrs.data.from_log(path, "box", columns=COLUMNS, offset=LAG, **OPTIONS)
    for trial in data:
        assert trial.meta["offset"] == LAG
        assert _errors(trial)[1] < 1e-3


def test_without_the_offset_the_pusher_is_off_by_centimetres(tmp_path):
    path = tmp_path / "rig.csv"
    write_csv_log(path)
    data = pushrs.data.from_log(path, "box", columns=COLUMNS, offset=None, **OPTIONS)
    assert max(_errors(t)[1] for t in data) > 0.01


def test_split_by_pauses_finds_the_three_pushes_without_ids(tmp_path):
    path = tmp_path / "rig.tsv"
    write_csv_log(path)
    text = path.read_text().replace(",", "\t")
    path.write_text(text)
    cols = {k: v for k, v in COLUMNS.items() if k != "action"}
    data = pushrs.data.from_log(path, "box", columns=cols, split="pauses", min_duration=2.0,
                                **OPTIONS)
    assert len(data) == 3
    for trial, t0 in zip(data, PUSH_STARTS):
        t = trial.meta["t_start"] + trial.time
        assert t[0] < t0 + 1.0 and t[-1] > t0 + 4.0  # each holds its whole push
        assert _errors(trial)[0] < 1e-3


def test_long_dropout_splits_a_trial_and_degrees_are_converted(tmp_path):
    t = np.arange(0, 6, 1 / RATE)
    tip, obj = truth(t + 7.0)  # the second push, from 7 s
    obj_deg = obj.copy()
    obj_deg[:, 2] = np.degrees(obj[:, 2])
    obj_deg[(t > 2.5) & (t < 3.0)] = np.nan  # 0.5 s > max_gap
    data = logs.from_streams("box", t, obj_deg, t, tip, angle_unit="deg", offset=0.0,
                             max_gap=0.25, min_duration=1.0)
    assert len(data) == 2
    assert data[0].meta["t_start"] + data[0].time[-1] <= 2.5
    assert data[1].meta["t_start"] >= 3.0
    for trial in data:
        tt = trial.meta["t_start"] + trial.time + 7.0
        _, o = truth(tt)
        assert np.max(np.linalg.norm(trial.object_pose[:, :2] - o[:, :2], axis=1)) < 1e-4
        yaw = 2 * np.arctan2(trial.object_pose[:, 6], trial.object_pose[:, 3])
        assert np.allclose(yaw, o[:, 2], atol=1e-3)


def test_full_poses_are_slerped_and_kept_at_their_height():
    t = np.arange(0, 3, 0.05)
    ang = 0.4 * t
    obj = np.zeros((len(t), 7))
    obj[:, 0] = 0.3 + 0.01 * t
    obj[:, 2] = 0.07
    obj[:, 3] = np.cos(ang / 2)
    obj[:, 4] = np.sin(ang / 2)  # turning about x
    tip = np.stack([0.2 + 0.01 * t, np.zeros_like(t), np.full_like(t, 0.03)], axis=1)
    data = logs.from_streams("box", t, obj, t, tip, dt=0.1, offset=0.0)
    (trial,) = data
    a = 0.4 * trial.time
    assert np.allclose(trial.object_pose[:, 2], 0.07)
    assert np.allclose(trial.object_pose[:, 3], np.cos(a / 2), atol=1e-9)
    assert np.allclose(trial.object_pose[:, 4], np.sin(a / 2), atol=1e-9)
    assert np.allclose(trial.finger_pose[:, 2], 0.03)


def _write_mit_h5(path, pushes):
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        for name, t0 in pushes:
            g = f.create_group(name)
            t_obj = np.arange(0, 6, 1 / 250.0)
            t_tip = np.arange(0, 6, 1 / 180.0) + 0.002
            tip, _ = truth(t_tip + t0)
            _, obj = truth(t_obj + t0)
            g["tip_pose"] = np.column_stack([t_tip, tip, np.zeros(len(t_tip))])
            g["object_pose"] = np.column_stack([t_obj, obj])
            g["ft_wrench"] = np.zeros((10, 4))


def test_hdf5_in_the_mit_layout(tmp_path):
    path = tmp_path / "motion_surface=abs_shape=rect1_a=0_v=10_i=0.000_s=0.000_t=0.000.h5"
    _write_mit_h5(path, [("push0", 1.0), ("push1", 8.0)])
    data = pushrs.data.from_log(path, "box", dt=0.05)
    assert len(data) == 2
    for trial, t0 in zip(data, (1.0, 8.0)):
        assert trial.meta["offset"] == 0.0 and trial.meta["source"].endswith(":/push" + str(
            int(t0 > 1)))
        tt = trial.meta["t_start"] + trial.time + t0
        tip, obj = truth(tt)
        assert np.max(np.linalg.norm(trial.object_pose[:, :2] - obj[:, :2], axis=1)) < 1e-3
        assert np.max(np.linalg.norm(trial.finger_pose[:, :2] - tip, axis=1)) < 1e-3


def test_malformed_logs_raise_value_errors_naming_the_problem(tmp_path):
    good = tmp_path / "rig.csv"
    write_csv_log(good)
    with pytest.raises(ValueError, match="no column 'nope'"):
        pushrs.data.from_log(good, "box", columns={**COLUMNS, "object_x": "nope"})
    bad = tmp_path / "bad.csv"
    lines = good.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[1], "abc", 1)
    bad.write_text("\n".join(lines))
    with pytest.raises(ValueError, match="not a number"):
        pushrs.data.from_log(bad, "box", columns=COLUMNS, **OPTIONS)
    short = tmp_path / "short.csv"
    short.write_text(lines[0] + "\n" + lines[1] + "\n" + ",".join(lines[2].split(",")[:3]))
    with pytest.raises(ValueError, match="fields"):
        pushrs.data.from_log(short, "box", columns=COLUMNS, **OPTIONS)
    with pytest.raises(ValueError, match="unknown key"):
        pushrs.data.from_log(good, "box", columns={"object_tiem": "t"})
    with pytest.raises(ValueError, match="length_unit"):
        pushrs.data.from_log(good, "box", columns=COLUMNS, length_unit="inch")
    (tmp_path / "x.yaml").write_text("{}")
    with pytest.raises(ValueError, match=r"expected a \.csv"):
        pushrs.data.from_log(tmp_path / "x.yaml", "box")
    (tmp_path / "x.json").write_text("{}")  # JSON: the MIT layout, which needs its streams
    with pytest.raises(ValueError, match=r"x.json.*not an MIT push log \(no 'tip_pose'"):
        pushrs.data.from_log(tmp_path / "x.json", "box")
    fake = tmp_path / "fake.h5"
    fake.write_text("not hdf5")
    h5py = pytest.importorskip("h5py")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        pushrs.data.from_log(fake, "box")
    half = tmp_path / "half.h5"
    with h5py.File(half, "w") as f:
        f["tip_pose"] = np.zeros((10, 3))
    with pytest.raises(ValueError, match="no 'object_pose'"):
        pushrs.data.from_log(half, "box")
    with pytest.raises(FileNotFoundError):
        pushrs.data.from_log(tmp_path / "missing.csv", "box")
