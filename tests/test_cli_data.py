"""The CLI with the user's own data: import a log, predict given trials, mesh shapes."""

from __future__ import annotations

import numpy as np
import pytest
from test_logs import COLUMNS, LAG, write_csv_log

import pushrs
from pushrs.cli import main

TET = "v 0 0 0\nv 0.08 0 0\nv 0 0.08 0\nv 0 0 0.06\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def test_import_then_predict_the_imported_trials(tmp_path, capsys):
    log = tmp_path / "rig.csv"
    write_csv_log(log)
    out = tmp_path / "pushes.npz"
    cols = [a for k, v in COLUMNS.items() for a in ("--column", f"{k}={v}")]
    assert main(["import", str(log), "--shape", "box", "--out", str(out), *cols, "--units", "mm",
                 "--sentinel", "0", "--smooth", "5"]) == 0
    said = capsys.readouterr().out
    assert "3 trials" in said
    data = pushrs.Dataset.load(out)
    assert len(data) == 3 and abs(data[0].meta["offset"] - LAG) < 1 / 30
    model = pushrs.PushPredictor(popsize=8, max_generations=3).fit(data)
    model.save(tmp_path / "m.npz")
    assert main(["predict", str(tmp_path / "m.npz"), "--data", str(out), "--methods", "static",
                 "--per-trial", "--no-progress"]) == 0
    table = capsys.readouterr().out
    # static: E is the mean over attached points of how far each pushed object moved
    assert "box" in table and table.count("\n") >= 8
    rows = [r.split() for r in table.splitlines() if r.split()[:1] in (["0"], ["1"], ["2"])]
    assert len(rows) == 3 and all(float(r[-1]) > 1.0 for r in rows)


def test_predict_data_errors(tmp_path, capsys):
    data = pushrs.sim.collect("box", 2, seed=0, workers=1, progress=False)
    data.save(tmp_path / "d.npz")
    pushrs.PushPredictor(popsize=8, max_generations=3).fit(data).save(tmp_path / "m.npz")
    assert main(["predict", str(tmp_path / "m.npz"), "--no-progress"]) == 2
    assert "--shape: needed" in capsys.readouterr().err
    assert main(["predict", str(tmp_path / "m.npz"), "--data", str(tmp_path / "d.npz"),
                 "--shape", "polyflap", "--no-progress"]) == 2
    assert "differs from the dataset's shape" in capsys.readouterr().err
    assert main(["predict", str(tmp_path / "m.npz"), "--data", str(tmp_path / "nope.npz")]) == 2


def test_shape_takes_a_mesh_path(tmp_path, capsys):
    mesh = tmp_path / "tet.obj"
    mesh.write_text(TET)
    out = tmp_path / "tet.npz"
    assert main(["collect", "--shape", str(mesh), "--trials", "2", "--out", str(out),
                 "--workers", "1", "--no-progress"]) == 0
    data = pushrs.Dataset.load(out)
    assert data.shape.kind == "mesh" and data.shape.name == "tet"
    assert np.allclose(data.shape.extent, [0.08, 0.08, 0.06])
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:  # argparse refuses it
        main(["collect", "--shape", str(tmp_path / "missing.stl"), "--trials", "1", "--out",
              str(out)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "mesh file not found" in err


def test_collect_out_folder_and_resume_flags(tmp_path, capsys):
    out = tmp_path / "shards"
    assert main(["collect", "--shape", "box", "--trials", "3", "--out", str(out), "--workers",
                 "1", "--shard-size", "2", "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["collection.json", "collection.lock",
                                                     "shard-0000000.npz", "shard-0000002.npz"]
    assert main(["collect", "--shape", "box", "--trials", "3", "--out", str(out),
                 "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["collect", "--shape", "box", "--trials", "3", "--out", str(out), "--resume",
                 "--no-progress"]) == 0
    model = tmp_path / "m.npz"
    assert main(["fit", str(out), "--out", str(model), "--popsize", "5", "--generations",
                 "2"]) == 0  # fit reads a sharded folder
    assert pushrs.PushPredictor.load(model).n_samples == 300
    assert main(["collect", "--shape", "box", "--trials", "3", "--out",
                 str(tmp_path / "f.npz"), "--resume"]) == 2
    assert main(["collect", "--shape", "box", "--trials", "3", "--out", str(out),
                 "--address", "1.2.3.4:6379"]) == 2
