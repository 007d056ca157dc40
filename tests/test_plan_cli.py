"""``pushrs plan`` and ``pushrs plan-suite`` driven as a user would."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest


def pushrs(*args, cwd, check=True):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    proc = subprocess.run([sys.executable, "-m", "pushrs", *map(str, args)], cwd=cwd, env=env,
                          check=False, capture_output=True, text=True, timeout=300)
    if check and proc.returncode not in (0, 1):
        raise AssertionError(f"pushrs {' '.join(map(str, args))} failed ({proc.returncode}):\n"
                             f"{proc.stderr}")
    return proc


@pytest.mark.slow
def test_plan_random_pushes_writes_json_and_a_still(tmp_path):
    out = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 0.1, 0.05, 30,
                 "--max-pushes", 2, "--seed", 3, "--json", "run.json", "--render", "plan.png",
                 cwd=tmp_path)
    assert out.returncode == 1  # random pushes do not reach the goal in two pushes
    assert "not reached after 2 pushes" in out.stdout
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["n_pushes"] == 2 and summary["success"] is False
    goal = summary["goal"]
    assert goal["x"] == pytest.approx(0.43) and goal["y"] == pytest.approx(0.05)
    import imageio.v3 as iio

    img = iio.imread(tmp_path / "plan.png")
    assert img.shape == (360, 480, 3)
    # The goal's green outline is drawn.
    green = (img[..., 1] > 150) & (img[..., 0] < 60) & (img[..., 2] < 80)
    assert green.sum() > 50
    # Same seed, same pushes.
    again = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 0.1, 0.05, 30,
                   "--max-pushes", 2, "--seed", 3, "--json", "again.json", cwd=tmp_path)
    assert json.loads((tmp_path / "again.json").read_text())["pushes"] == summary["pushes"]
    assert again.stdout.splitlines()[:2] == out.stdout.splitlines()[:2]


def test_plan_bad_goal_is_a_clear_error(tmp_path):
    out = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 2, 0, 0, cwd=tmp_path,
                 check=False)
    assert out.returncode == 2
    assert "pushrs: error: goal: position" in out.stderr and "off the table" in out.stderr
    out = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 0.4, 0, 0,
                 cwd=tmp_path, check=False)
    assert out.returncode == 2 and "out of its reach" in out.stderr
    out = pushrs("plan", "--model", "missing.npz", "--shape", "box", "--goal", 0.1, 0, 0,
                 cwd=tmp_path, check=False)
    assert out.returncode == 2 and "model file not found" in out.stderr
    out = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 0.1, 0, cwd=tmp_path,
                 check=False)
    assert out.returncode == 2 and "--goal" in out.stderr
    for opt, bad in (("--rollout-settle", 2.0), ("--length-scale", -1), ("--motion-weight", -1),
                     ("--rotation-weight", -1)):
        out = pushrs("plan", "--model", "random", "--shape", "box", "--goal", 0.1, 0, 0, opt, bad,
                     cwd=tmp_path, check=False)
        assert out.returncode == 2 and f"pushrs: error: {opt}:" in out.stderr, out.stderr


def test_plan_options_reach_the_planner():
    import dataclasses

    from pushrs.cli import build_parser
    from pushrs.plan import PlannerConfig
    from pushrs.plan.cli import planner_kwargs

    parser = build_parser()
    base = ["plan-suite", "--suite", "box-planar"]
    kw = planner_kwargs(parser.parse_args(base), user_error=ValueError)
    # Every planner setting but the per-run ones (dt, finger radius, seed, elite) has an option,
    # and the defaults are the planner's.
    fields = {f.name for f in dataclasses.fields(PlannerConfig)}
    assert set(kw) == fields - {"dt", "finger_radius", "seed", "elite"}
    assert PlannerConfig(**kw) == PlannerConfig()
    kw = planner_kwargs(parser.parse_args([*base, "--samples", "12", "--cost", "sum",
                                           "--rollout-seeds", "2", "--length-turn"]),
                        user_error=ValueError)
    assert (kw["samples"], kw["cost"], kw["rollout_seeds"], kw["length_turn"]) == \
        (12, "sum", 2, True)
    # The retired switches are no options any more.
    for retired in (["--contact-constraint", "off"], ["--warm-start"], ["--init", "lhs"]):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*base, *retired])
        assert exc.value.code == 2


def test_plan_suite_bad_bandwidth(tmp_path):
    out = pushrs("plan-suite", "--suite", "box-planar", "--models", "learnt", "--tasks", 1,
                 "--bandwidth", "widest", "--out", "res", cwd=tmp_path, check=False)
    assert out.returncode == 2 and "pushrs: error: --bandwidth:" in out.stderr, out.stderr


@pytest.mark.slow
def test_plan_suite_writes_csv_json_plot_and_resumes(tmp_path):
    args = ("plan-suite", "--suite", "box-planar", "--models", "random", "--tasks", 1,
            "--out", "res", "--no-progress", "--chunk", 1)
    first = pushrs(*args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    res = tmp_path / "res"
    for ext in ("csv", "json", "png"):
        assert (res / f"box-planar.{ext}").exists()
    rows = json.loads((res / "box-planar-rows.json").read_text())["rows"]
    assert len(rows) == 1 and rows[0]["model"] == "random"
    header, line = (res / "box-planar.csv").read_text().splitlines()
    assert header.startswith("suite,model,tasks,success_rate")
    assert line.startswith("box-planar,random,1,")
    summary = json.loads((res / "box-planar.json").read_text())["summary"][0]
    assert summary["success_rate"] == float(rows[0]["success"])
    assert summary["mean_pushes"] == rows[0]["pushes"]
    # A second run finds the task done and does not redo it.
    second = pushrs(*args, cwd=tmp_path)
    assert second.returncode == 0
    again = json.loads((res / "box-planar-rows.json").read_text())["rows"]
    assert again == rows
    assert np.isfinite(summary["final_translation"])
