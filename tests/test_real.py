"""pushrs.real: the residual's frames, the splits, and the experiment end to end on files the test
writes (pushes made by a known limit surface) and, when present, on the real records."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_datasets import DATA, _record, _write, needs_data

from pushrs import Trial, cli, datasets, features, pushers, real, se3
from pushrs.limit_surface import LimitSurfacePredictor

R = datasets.PROBE_RADIUS
SQ_HALF = (0.04, 0.03)


def _random_pose(rng, n):
    th = rng.uniform(-math.pi, math.pi, n)
    p = np.zeros((n, 7))
    p[:, :3] = rng.normal(size=(n, 3))
    p[:, 3], p[:, 6] = np.cos(th / 2), np.sin(th / 2)
    return p


def test_residual_learns_the_correction_in_the_physics_end_frame():
    rng = np.random.default_rng(0)
    starts, ends, phys = (_random_pose(rng, 5) for _ in range(3))
    fingers = np.zeros((2, 7))
    fingers[:, 3] = 1
    fingers[1, 0] = 0.05
    shape = datasets.shapes.prism([[0, 0], [0.1, 0], [0, 0.1]], 0.01)
    trials = [Trial(shape, fingers, np.stack([s, e]), 1.0, pusher=pushers.sphere(R))
              for s, e in zip(starts, ends)]
    res = real.residual_trials(trials, phys)
    # What the predictor learns of each push, log(B_0^-1 B_1), is the correction phys^-1 truth.
    learnt = features.object_motion(np.stack([t.object_pose[0] for t in res]),
                                    np.stack([t.object_pose[1] for t in res]))
    np.testing.assert_allclose(learnt, se3.log(se3.relative(phys, ends)), atol=1e-9)
    # Predicting exactly the learnt residual end puts the truth back.
    back = real.recompose(starts, phys, np.stack([t.object_pose[1] for t in res]))
    np.testing.assert_allclose(se3.log(se3.relative(back, ends)), 0, atol=1e-9)
    # A residual of nothing (the prediction at the start) gives the physics prediction.
    np.testing.assert_allclose(real.recompose(starts, phys, starts), phys, atol=1e-12)


def test_splits():
    li, ti = real.split_indices(11, "random", 3)
    assert sorted(np.concatenate([li, ti])) == list(range(11)) and len(li) == 5
    np.testing.assert_array_equal(li, real.split_indices(11, "random", 3)[0])
    assert not np.array_equal(li, real.split_indices(11, "random", 4)[0])
    li, ti = real.split_indices(10, "order", 0)
    assert list(li) == [0, 1, 2, 3, 4] and list(ti) == [5, 6, 7, 8, 9]
    with pytest.raises(ValueError, match="split"):
        real.split_indices(10, "shape", 0)


def _pushes(shape, truth, rng, n):
    """n records of pushes on the square `shape` made by the limit surface `truth`."""
    recs = []
    for _ in range(n):
        th = rng.uniform(-math.pi, math.pi)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        b0 = np.array([*rng.uniform(-0.2, 0.2, 2), th])
        side = rng.integers(4)
        normal = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]][side], float)  # inward
        half = SQ_HALF[0] if side % 2 == 0 else SQ_HALF[1]
        along = np.array([-normal[1], normal[0]])
        local = -normal * half + along * rng.uniform(-0.6, 0.6) * (
            SQ_HALF[1] if side % 2 == 0 else SQ_HALF[0])
        tip0 = b0[:2] + rot @ (local - normal * R)
        d = normal + along * rng.uniform(-0.3, 0.3)
        tip1 = tip0 + rot @ (0.03 * d / np.linalg.norm(d))
        f = np.zeros((2, 7))
        f[:, :2] = [tip0, tip1]
        f[:, 2] = datasets.OBJECT_HEIGHT / 2
        f[:, 3] = 1
        end = truth.predict_trajectory(shape, datasets.planar_pose(b0)[0], f)[-1]
        b1 = [end[0], end[1], 2 * math.atan2(end[6], end[3])]
        sim = [b1[0] + 0.002, b1[1], b1[2] + 0.02]
        recs.append(_record(b0, b1, sim, tip0, tip1))
    return recs


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """A records folder: shapes sq and tri, on one surface, poly4 and quadratic files."""
    folder = tmp_path_factory.mktemp("mit")
    _write(folder, "x.mat")
    (folder / "x.mat").unlink()
    truth = LimitSurfacePredictor(mu=0.3).fit(
        [Trial("box", np.zeros((2, 7)) + [0, 0, 0, 1, 0, 0, 0], np.zeros((2, 7)) +
               [0, 0, 0, 1, 0, 0, 0], 1.0, pusher=pushers.sphere(R))])
    rng = np.random.default_rng(5)
    for shape_id in ("sq", "sq2"):
        sq = datasets.shapes.prism([[0.04, 0.03], [-0.04, 0.03], [-0.04, -0.03],
                                    [0.04, -0.03]], datasets.OBJECT_HEIGHT)
        recs = _pushes(sq, truth, rng, 24)
        for model in ("poly4", "quadratic"):
            _write(folder, f"abs_{shape_id}_{model}_v10.mat", shape_id=shape_id, records=recs,
                   ls_type=model)
    # Two copies of one outline stand for two shapes.
    text = (folder / "get_shape.m").read_text().replace(
        "elseif strcmp(shape_id,'tri')",
        "elseif strcmp(shape_id,'sq2')\n        shape = [[0.04,0.03];[-0.04,0.03];[-0.04,-0.03];"
        "[0.04,-0.03]];\nelseif strcmp(shape_id,'tri')")
    (folder / "get_shape.m").write_text(text)
    return folder


@pytest.mark.parametrize("split", ["random", "order", "shape"])
def test_run_on_pushes_of_a_known_limit_surface(records, split):
    methods = ("poe", "poe+LS residual", "limit surface", "static", "poly4")
    res = real.run(records, split=split, methods=methods, progress=False)
    rows = {(r["shape"], r["method"]): r for r in res["rows"]}
    assert len(res["rows"]) == 3 * len(methods)
    n_test = 24 if split == "shape" else 12
    assert rows[("sq", "static")]["n"] == n_test and rows[("all", "static")]["n"] == 2 * n_test
    # The pushes are the limit surface's own (mu 0.3): its fitted friction finds them.
    for shape in ("sq", "sq2"):
        assert rows[(shape, "limit surface")]["ls_mu"] == pytest.approx(0.3, abs=0.02)
        assert rows[(shape, "limit surface")]["pos_mm"] < 0.2
        assert rows[(shape, "static")]["pos_mm"] > 10
        # poly4 here is the truth moved 2 mm and turned 0.02 rad.
        assert rows[(shape, "poly4")]["pos_mm"] == pytest.approx(2.0, abs=1e-6)
        assert rows[(shape, "poly4")]["angle_deg"] == pytest.approx(math.degrees(0.02), abs=1e-6)
        # On top of an exact physics the residual learner stays close to it.
        assert rows[(shape, "poe+LS residual")]["pos_mm"] < 1.0
    assert res["beats_poly4"]["limit surface"] == 2
    md = real.markdown(res)
    assert "**pooled**" in md and "limit surface 2/2" in md


def test_cli_writes_the_tables(records, tmp_path, capsys):
    out = tmp_path / "o"
    code = cli.main(["experiment", "mit", "--data", str(records), "--split", "order", "--out",
                     str(out), "--methods", "static", "poly4", "ellipsoid", "--no-progress"])
    assert code == 0
    assert "split order" in capsys.readouterr().out
    data = json.loads((out / "mit_order.json").read_text())
    assert data["meta"]["split"] == "order" and len(data["rows"]) == 3 * 3
    assert (out / "mit_order.csv").read_text().startswith("split,surface,shape,method")
    assert "| **pooled** |" in (out / "mit_order.md").read_text()
    assert cli.main(["experiment", "mit", "--data", str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_unpaired_file_is_refused(records, tmp_path):
    for f in records.iterdir():
        if "quadratic" not in f.name or "sq2" in f.name:
            shutil.copy(f, tmp_path / f.name)
    with pytest.raises(ValueError, match="abs/sq has only a poly4 file"):
        real.load_cases(tmp_path)


@needs_data
def test_real_file_residual_beats_both_parts(tmp_path):
    src = DATA / "motion_model_eval_logs"
    shutil.copy(DATA / "get_shape.m", tmp_path / "get_shape.m")
    for model in ("poly4", "quadratic"):
        (tmp_path / f"abs_rect1_{model}_v10.mat").symlink_to(src / f"abs_rect1_{model}_v10.mat")
    res = real.run(tmp_path, split="random", methods=("poe", "poe+LS residual", "limit surface",
                                                      "static", "poly4"), progress=False)
    rows = {r["method"]: r for r in res["rows"] if r["shape"] == "rect1"}
    assert rows["static"]["pos_mm"] > 20
    for m in ("poe", "limit surface"):
        assert rows["poe+LS residual"]["pos_mm"] < rows[m]["pos_mm"] + rows[m]["pos_se_mm"]
    assert rows["poe"]["pos_mm"] < 6 and rows["limit surface"]["pos_mm"] < 6


def test_validation_never_sees_the_test_pushes(records, capsys):
    scores = real.validate(records, methods=("limit surface", "static"), seeds=(1001,))
    # 24 pushes a file: 12 learnt in the split, 6 of them learnt and 6 scored in validation.
    assert scores["static"]["n"] == 2 * 6
    assert scores["limit surface"]["pos_mm"] < 0.2 < scores["static"]["pos_mm"]
    assert cli.main(["experiment", "mit", "--data", str(records), "--validate", "--methods",
                     "static", "--split", "order"]) == 0
    assert "validation halves of the order split" in capsys.readouterr().out
    assert cli.main(["experiment", "mit", "--data", str(records), "--validate",
                     "--split", "shape"]) == 2


def test_learning_curve(records, tmp_path):
    res = real.curve(records, sizes=(4, None), methods=("limit surface", "static", "poly4"),
                     progress=False)
    by = {(r["learning_pushes"], r["method"]): r for r in res["rows"]}
    assert set(by) == {(n, m) for n in (4, 12) for m in ("limit surface", "static", "poly4")}
    # The test halves are the same whatever the learning set: static and poly4 do not change.
    assert by[(4, "static")]["pos_mm"] == by[(12, "static")]["pos_mm"]
    assert by[(12, "limit surface")]["pos_mm"] < 0.2
    png = real.plot_curve(res, tmp_path / "c.png")
    assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "o"
    assert cli.main(["experiment", "mit", "--data", str(records), "--curve", "--out", str(out),
                     "--methods", "static", "poly4", "--no-progress"]) == 0
    assert (out / "mit_curve.png").is_file() and "| 12 |" in (out / "mit_curve.md").read_text()
