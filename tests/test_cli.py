"""The ``pushrs`` command line driven as a user would: subprocesses, files, exit codes."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def pushrs(*args, cwd, check=True):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    proc = subprocess.run([sys.executable, "-m", "pushrs", *map(str, args)], cwd=cwd, env=env,
                          check=False, capture_output=True, text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"pushrs {' '.join(map(str, args))} failed ({proc.returncode}):\n"
                             f"{proc.stderr}")
    return proc


@pytest.fixture(name="workdir", scope="module")
def fixture_workdir(tmp_path_factory):
    """A folder holding a 3-trial polyflap dataset and a model fitted on it."""
    d = tmp_path_factory.mktemp("cli")
    out = pushrs("collect", "--shape", "polyflap", "--trials", 3, "--seed", 0, "--workers", 1,
                 "--out", "data.npz", cwd=d)
    assert "wrote data.npz: 3 trials" in out.stdout
    out = pushrs("fit", "data.npz", "--out", "model.npz", "--popsize", 12, "--generations", 10,
                 cwd=d)
    assert "wrote model.npz" in out.stdout
    return d


def test_collect_fit_predict(workdir):
    import pushrs as lib

    data = lib.Dataset.load(workdir / "data.npz")
    assert len(data) == 3 and data.n_samples == 3 * (data[0].n_steps - 1)
    model = lib.predictor.PushPredictor.load(workdir / "model.npz")
    assert model.n_samples == data.n_samples and model.config.popsize == 12

    out = pushrs("predict", "model.npz", "--shape", "polyflap", "--trials", 2, "--seed", 1,
                 "--workers", 1, "--per-trial", "--no-progress", cwd=workdir)
    lines = out.stdout.splitlines()
    # An aligned table: the header, a rule as wide as the header's columns, one row.
    assert lines[0].split()[:4] == ["learned", "predicted", "samples", "tests"]
    assert len(lines[1]) == len(lines[2]) and set(lines[1]) == {"-", " "}
    assert lines[2].split()[:4] == ["polyflap", "polyflap", str(data.n_samples), "2"]
    # Per-trial table: two trials, poe and static errors in cm.
    k = lines.index(next(x for x in lines if x.startswith("trial")))
    rows = [r.split() for r in lines[k + 2:k + 4]]
    assert [r[0] for r in rows] == ["0", "1"]
    errors = np.array([[float(v) for v in r[2:]] for r in rows])
    assert errors.shape == (2, 2) and np.all(errors >= 0)
    assert out.stderr == ""  # --no-progress: no bars


def test_shapes_lists_presets_with_dimensions(tmp_path):
    import pushrs as lib

    out = pushrs("shapes", cwd=tmp_path).stdout.splitlines()
    assert out[0].split()[:2] == ["name", "kind"]
    names = [line.split()[0] for line in out[1:]]
    assert names == list(lib.shapes.PRESET_NAMES)
    box = next(line for line in out if line.startswith("box "))
    assert "16.0 x 5.0 x 12.0" in box


def test_help_on_each_command(tmp_path):
    for cmd in ("collect", "fit", "predict", "experiment", "render", "shapes"):
        out = pushrs(cmd, "--help", cwd=tmp_path)
        assert f"usage: pushrs {cmd}" in out.stdout
    assert "usage: pushrs bench" in pushrs("bench", "--help", cwd=tmp_path).stdout


@pytest.mark.parametrize("args,message", [
    (["collect", "--shape", "teapot", "--trials", "3", "--out", "x.npz"], "unknown shape 'teapot'"),
    (["collect", "--shape", "box", "--trials", "0", "--out", "x.npz"], "positive integer"),
    (["fit", "missing.npz", "--out", "m.npz"], "dataset file not found: missing.npz"),
    (["predict", "data.npz", "--shape", "box"], "is not a pushrs model file"),
    (["render", "--shape", "box", "--model", "nope.npz", "--out", "r.png"],
     "model file not found: nope.npz"),
    (["render", "--shape", "box", "--out", "r.bmp"], "expected a .png, .jpg, .gif or .mp4"),
    (["experiment", "table9"], "invalid choice: 'table9'"),
])
def test_bad_input_gives_one_line_error_and_nonzero_exit(workdir, args, message):
    out = pushrs(*args, cwd=workdir, check=False)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    # argparse prints its usage line first; the error itself is one line.
    assert lines[-1].startswith("pushrs") and "error: " in lines[-1] and message in lines[-1]
    assert not (workdir / "x.npz").exists()


def test_render_writes_a_still_and_a_video(workdir):
    import imageio.v3 as iio

    out = pushrs("render", "--shape", "polyflap", "--model", "model.npz", "--seed", 1,
                 "--out", "r.png", "r.gif", "--stride", 20, "--width", 160, "--height", 120,
                 "--no-progress", cwd=workdir)
    assert "E = " in out.stdout and "wrote r.png" in out.stdout and "wrote r.gif" in out.stdout
    img = iio.imread(workdir / "r.png")
    assert img.shape == (120, 160, 3) and img.std() > 10
    frames = iio.imread(workdir / "r.gif", index=None)
    # Samples 0, 20, ..., 100 (the copies that hold the last frame are merged into it by the GIF
    # writer), each frame different from the one before.
    assert frames.shape[0] == 6 and frames.shape[1:3] == (120, 160)
    assert all(np.abs(np.diff(frames[:, ..., :3].astype(int), axis=0)).sum(axis=(1, 2, 3)) > 0)


def test_experiment_writes_table_and_plots(tmp_path):
    import imageio.v3 as iio

    out = pushrs("experiment", "table3", "--scale", "tiny", "--methods", "poe", "static",
                 "--popsize", 12, "--generations", 10, "--workers", 1, "--no-progress",
                 "--out", "exp", cwd=tmp_path)
    lines = out.stdout.splitlines()
    assert [line.split()[:2] for line in lines[3:5]] == [["box", "polyflap"], ["polyflap", "box"]]
    for name in ("table3.csv", "table3.json", "table3-per-trial.png",
                 "table3-error-over-time.png"):
        assert (tmp_path / "exp" / name).stat().st_size > 0, name
    img = iio.imread(tmp_path / "exp" / "table3-error-over-time.png")
    assert img.ndim == 3 and img[..., :3].std() > 5
