"""The CLI never overwrites an input, never loses a collection at its final write, never prints a
traceback, and refuses a model of another pusher (issue 34)."""

from __future__ import annotations

import errno
import hashlib
import os
import sys

import pytest
from test_logs import COLUMNS, write_csv_log

import pushrs
from pushrs import cli, pushers
from pushrs.cli import main
from pushrs.sim import TrialConfig

SHORT = TrialConfig(duration=0.5, settle_time=(0.1, 0.2))


def _digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety")
    data = pushrs.sim.collect("box", 2, seed=0, workers=1, progress=False, config=SHORT)
    data.save(d / "d.npz")
    pushrs.PushPredictor(popsize=8, max_generations=3).fit(data).save(d / "m.npz")
    rod = pushrs.sim.collect("box", 2, seed=0, workers=1, progress=False, config=SHORT,
                             pusher=pushers.rod(0.005, 0.1))
    rod.save(d / "rod.npz")
    pushrs.PushPredictor(popsize=8, max_generations=3).fit(rod).save(d / "rod-model.npz")
    return d


def _one_line(capsys, *names) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pushrs: error: "), err
    assert "Traceback" not in err
    for n in names:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def test_import_onto_its_own_log_leaves_the_log_byte_identical(tmp_path, capsys):
    log = tmp_path / "rig.csv"
    write_csv_log(log)
    before = _digest(log)
    cols = [a for k, v in COLUMNS.items() for a in ("--column", f"{k}={v}")]
    assert main(["import", str(log), "--shape", "box", "--out", str(log), *cols,
                 "--units", "mm"]) == 2
    _one_line(capsys, "--out", "rig.csv", "input log")
    # through a symbolic link and a path with '..' too
    os.symlink(log, tmp_path / "link.npz")
    assert main(["import", str(log), "--shape", "box", "--out", str(tmp_path / "link.npz"),
                 *cols, "--units", "mm"]) == 2
    _one_line(capsys, "link.npz", "rig.csv")
    other = tmp_path / "sub"
    other.mkdir()
    assert main(["import", str(log), "--shape", "box", "--out", str(other / ".." / "rig.csv"),
                 *cols]) == 2
    _one_line(capsys, "rig.csv")
    assert _digest(log) == before


def test_fit_onto_its_own_dataset_leaves_it_byte_identical(files, tmp_path, capsys):
    data = tmp_path / "d.npz"
    data.write_bytes((files / "d.npz").read_bytes())
    before = _digest(data)
    assert main(["fit", str(data), "--out", str(data), "--popsize", "8",
                 "--generations", "2"]) == 2
    _one_line(capsys, "--out", "d.npz", "input dataset")
    os.link(data, tmp_path / "hard.npz")  # a hard link is the same file too
    assert main(["fit", str(data), "--out", str(tmp_path / "hard.npz")]) == 2
    _one_line(capsys, "hard.npz")
    assert _digest(data) == before


def test_fit_into_its_own_shard_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "shards"
    pushrs.sim.collect("box", 2, seed=0, workers=1, progress=False, config=SHORT, out=folder)
    assert main(["fit", str(folder), "--out", str(folder / "m.npz")]) == 2
    _one_line(capsys, "shards")
    assert not (folder / "m.npz").exists()


def test_plan_json_onto_its_model_is_refused(files, tmp_path, capsys):
    model = tmp_path / "m.npz"
    model.write_bytes((files / "m.npz").read_bytes())
    before = _digest(model)
    assert main(["plan", "--model", str(model), "--shape", "box", "--goal", "0.05", "0", "0",
                 "--json", str(model)]) == 2
    _one_line(capsys, "--json", "m.npz")
    assert _digest(model) == before


def test_a_failed_final_write_keeps_every_simulated_trial(tmp_path, capsys, monkeypatch):
    out = tmp_path / "c.npz"
    collect_module = sys.modules["pushrs.sim.collect"]

    real_save = pushrs.Dataset.save

    def full_disk(self, path):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(pushrs.Dataset, "save", full_disk)
    args = ["collect", "--shape", "box", "--trials", "3", "--out", str(out), "--workers", "1",
            "--no-progress"]
    assert main(args) == 2
    line = _one_line(capsys, "c.npz", "3 simulated trials are kept in", "c.npz.collecting")
    assert "No space left" in line
    folder = pushrs.Dataset.open(tmp_path / "c.npz.collecting")
    assert folder.complete
    kept = list(folder)
    assert len(kept) == 3
    # the rerun writes the file from the checkpoint without simulating anything
    monkeypatch.setattr(pushrs.Dataset, "save", real_save)

    def no_simulation(*a, **k):
        raise AssertionError("simulated again")

    monkeypatch.setattr(collect_module, "run_trial", no_simulation)
    assert main(args) == 0
    capsys.readouterr()
    data = pushrs.Dataset.load(out)
    assert len(data) == 3 and all(a.equal(b) for a, b in zip(data, kept))
    assert not (tmp_path / "c.npz.collecting").exists()


def test_a_collection_without_any_trial_exits_non_zero(tmp_path, capsys, monkeypatch):
    collect_module = sys.modules["pushrs.sim.collect"]

    def always_fails(shape, seed, *a, **k):
        raise ValueError("object out of reach")

    monkeypatch.setattr(collect_module, "run_trial", always_fails)
    out = tmp_path / "none.npz"
    assert main(["collect", "--shape", "box", "--trials", "2", "--out", str(out),
                 "--workers", "1", "--no-progress"]) == 2
    _one_line(capsys, "none of the 2 trials", "object out of reach")
    assert not out.exists()


def test_predict_refuses_data_of_another_pusher(files, capsys):
    assert main(["predict", str(files / "rod-model.npz"), "--data", str(files / "d.npz"),
                 "--methods", "static", "--no-progress"]) == 2
    _one_line(capsys, "--data", "d.npz", "sphere", "rod")
    assert main(["predict", str(files / "rod-model.npz"), "--data", str(files / "rod.npz"),
                 "--methods", "static", "--no-progress"]) == 0


def test_plan_refuses_a_model_of_another_pusher(files, capsys):
    assert main(["plan", "--model", str(files / "rod-model.npz"), "--shape", "box",
                 "--goal", "0.05", "0", "0", "--max-pushes", "1"]) == 2
    _one_line(capsys, "--model", "rod-model.npz", "rod", "sphere")


def test_plan_run_refuses_a_model_of_another_pusher(files):
    model = pushrs.PushPredictor.load(files / "rod-model.npz")
    from pushrs import plan

    with pytest.raises(ValueError, match="the planner's arm: pushed with sphere.*learnt with rod"):
        plan.run("box", model, [0.33, 0, 0.06, 1, 0, 0, 0], (0.38, 0, 0), max_pushes=1)


@pytest.mark.parametrize("exc", [KeyError("x"), IndexError("index 0 is out of bounds"),
                                 TypeError("bad operand"), MemoryError(),
                                 pushrs.PushrsError("bandwidth: 1e-320 underflows")])
def test_errors_from_deep_inside_are_one_line_and_debug_shows_the_traceback(
        files, capsys, monkeypatch, exc):
    def broken(args):
        raise exc

    monkeypatch.setitem(cli.COMMANDS, "fit", broken)
    assert main(["fit", str(files / "d.npz"), "--out", "x.npz"]) == 2
    line = _one_line(capsys)
    if not isinstance(exc, pushrs.PushrsError):
        assert "d.npz" in line  # names the input
    with pytest.raises(type(exc)):
        main(["--debug", "fit", str(files / "d.npz"), "--out", "x.npz"])
    monkeypatch.setenv("PUSHRS_DEBUG", "1")
    with pytest.raises(type(exc)):
        main(["fit", str(files / "d.npz"), "--out", "x.npz"])


def test_a_csv_whose_rows_are_empty_is_one_line_naming_it(tmp_path, capsys):
    log = tmp_path / "empty.csv"
    log.write_text("object_time,object_x,object_y,object_yaw,pusher_time,pusher_x,pusher_y\n"
                   ",,,,,,\n,,,,,,\n")
    assert main(["import", str(log), "--shape", "box", "--out", str(tmp_path / "x.npz")]) == 2
    _one_line(capsys, "empty.csv")


def test_scoring_refuses_test_trials_of_another_pusher(files):
    from pushrs.experiments import evaluate

    model = pushrs.PushPredictor.load(files / "rod-model.npz")
    with pytest.raises(ValueError, match=r"test: static: pushed with sphere.*learnt with rod"):
        evaluate(model, pushrs.Dataset.load(files / "d.npz"), methods=["static"],
                 progress=False)
    assert "static" in evaluate(model, pushrs.Dataset.load(files / "rod.npz"),
                                methods=["static"], progress=False)
