"""Learning trials of the planner's push space (`pushrs.plan.learning`), alone and mixed with the
paper's, through `pushrs.sim.collect(trial=)`, the suites and the CLI."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import pushrs
from pushrs import pushers
from pushrs.geometry import quat_to_mat
from pushrs.plan import learning, suites
from pushrs.plan.push import APPROACH, BOUNDS, Push, random_push, reachable
from pushrs.sim.collect import trial_seeds


def _same(a, b):
    return len(a) == len(b) and all(x.equal(y) for x, y in zip(a, b))


@pytest.fixture(name="trial", scope="module")
def fixture_trial():
    return learning.planner_trial("polyflap", 7)


def test_planner_trial_is_an_upright_object_in_the_region_pushed_as_the_planner_pushes(trial):
    meta = trial.meta
    assert meta["protocol"] == "planner" and meta["seed"] == 7
    push = Push(**meta["push"])
    for (lo, hi), v in zip(BOUNDS.values(), push.to_vector()):
        assert lo <= v <= hi
    start = np.asarray(meta["initial_object_pose"])
    np.testing.assert_allclose(trial.object_pose[0], start)
    r = np.hypot(*start[:2])
    assert learning.PLACE_DISTANCE[0] - 0.02 <= r <= learning.PLACE_DISTANCE[1] + 0.02
    assert abs(np.degrees(np.arctan2(start[1], start[0]))) <= learning.PLACE_AZIMUTH_DEG + 3
    assert quat_to_mat(start[3:])[2, 2] > 0.99  # settled upright, as the planar tasks start
    # The recorded path is the push's own line from its start pose, `APPROACH` before contact.
    line = push.finger_line("polyflap", start)
    assert reachable(line)
    np.testing.assert_allclose(meta["path"]["start"], line.start)
    np.testing.assert_allclose(meta["path"]["end"], line.end)
    np.testing.assert_allclose(np.linalg.norm(np.subtract(line.end, line.start)),
                               APPROACH + push.length)
    # Recorded to the push's end and `PLANNER_SETTLE` after it, every 0.1 s.
    duration = (APPROACH + push.length) / push.speed + learning.PLANNER_SETTLE
    assert trial.n_steps == int(np.ceil(duration / 0.1 - 1e-9)) + 1 and trial.dt == 0.1


def test_planner_trial_is_determined_by_its_seed_and_apart_from_run_trial(trial):
    assert learning.planner_trial("polyflap", 7).equal(trial)
    other = learning.planner_trial("polyflap", 8)
    assert other.meta["push"] != trial.meta["push"]
    paper = pushrs.sim.run_trial("polyflap", 7)
    assert not np.allclose(paper.meta["initial_object_pose"], trial.meta["initial_object_pose"],
                           atol=0.01)


def test_planner_trial_refuses_other_pushers():
    with pytest.raises(ValueError, match="pusher"):
        learning.planner_trial("box", 1, pusher=pushers.rod(0.01, 0.1))
    with pytest.raises(ValueError, match="seed"):
        learning.planner_trial("box", -1)
    for kw, name in (({"config": "fast"}, "config"), ({"physics": {"timestep": 1}}, "physics"),
                     ({"pusher": "sphere"}, "pusher")):
        with pytest.raises(ValueError, match=name):
            learning.planner_trial("box", 1, **kw)


def test_random_push_touches_the_object_in_reach():
    pose = np.array([0.33, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    for _ in range(5):
        push, line = random_push("box", pose, rng)
        assert reachable(line) and push.finger_line("box", pose) == line
    far = np.array([5.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])  # nothing there is in reach
    assert random_push("box", far, rng, max_draws=20) is None


def test_collect_runs_planner_trials_by_seed_and_shards_keep_the_kind(tmp_path):
    n, seed = 4, 11
    direct = [learning.planner_trial("box", s) for s in trial_seeds(seed, n)]
    data = pushrs.sim.collect("box", n, seed=seed, trial=learning.planner_trial, workers=1,
                              progress=False)
    assert _same(list(data), direct)
    pool = pushrs.sim.collect("box", n, seed=seed, trial=learning.planner_trial, workers=2,
                              progress=False)
    assert _same(list(pool), direct)
    out = tmp_path / "planner"
    sharded = pushrs.sim.collect("box", n, seed=seed, trial=learning.planner_trial, workers=1,
                                 progress=False, out=out, shard_size=3)
    assert _same(list(sharded), direct)
    manifest = json.loads((out / "collection.json").read_text())
    assert manifest["trial"] == "pushrs.plan.learning.planner_trial"
    again = pushrs.sim.collect("box", n, seed=seed, trial=learning.planner_trial, workers=1,
                               progress=False, out=out, resume=True)
    assert _same(list(again), direct)
    # Resuming with the paper's trials would mix two kinds in one collection.
    with pytest.raises(ValueError, match="trial differs"):
        pushrs.sim.collect("box", n, seed=seed, workers=1, progress=False, out=out, resume=True)
    with pytest.raises(ValueError, match="trial"):
        pushrs.sim.collect("box", 1, seed=0, trial=lambda *a, **k: None, progress=False)


def test_learning_trials_mixed_is_the_papers_first_half_and_the_planners_rest():
    mixed = learning.learning_trials("box", 3, seed=5, pushes="mixed", workers=1, progress=False)
    paper = pushrs.sim.collect("box", 2, seed=5, workers=1, progress=False)
    planner = pushrs.sim.collect("box", 1, seed=5, trial=learning.planner_trial, workers=1,
                                 progress=False)
    assert _same(list(mixed), [*paper, *planner])
    assert [t.meta.get("protocol") for t in mixed] == [None, None, "planner"]
    only = learning.learning_trials("box", 1, seed=5, pushes="planner", workers=1,
                                    progress=False)
    assert _same(list(only), list(planner))
    assert _same(list(learning.learning_trials("box", 2, seed=5, pushes="random", workers=1,
                                               progress=False)), list(paper))
    assert len(learning.learning_trials("box", 0, seed=5, progress=False)) == 0
    # A mixed set fits and round-trips like any dataset.
    model = pushrs.PushPredictor().fit(mixed)
    assert model.n_samples == sum(t.n_steps - 1 for t in mixed)


@pytest.mark.parametrize("kwargs,match", [
    ({"pushes": "paper"}, "pushes"),
    ({"n": -1}, "n:"),
    ({"n": 2.5}, "n:"),
    ({"out": "folder"}, "out"),
    ({"pusher": pushers.plate(0.04, 0.01)}, "pusher"),
    ({"physics": "x"}, "physics"),
    ({"config": {"duration": 1}}, "config"),
    ({"seed": -1}, "seed"),
])
def test_learning_trials_bad_arguments(kwargs, match):
    kw = {"n": 2, "seed": 0, "progress": False, **kwargs}
    with pytest.raises(ValueError, match=match):
        learning.learning_trials("box", **kw)


def test_build_model_names_its_learning_kind_in_the_cache(tmp_path):
    with pytest.raises(ValueError, match="learn_pushes"):
        suites.build_model("follow", "box", learn_pushes="paper")
    follow = suites.build_model("follow", "box", learn_trials=2, cache_dir=tmp_path)
    assert follow.n_samples > 0
    saved = pushrs.Dataset.load(tmp_path / "box-2-1001-mixed.data.npz")
    assert [t.meta.get("protocol") for t in saved] == [None, "planner"]
    suites.build_model("follow", "box", learn_trials=1, cache_dir=tmp_path,
                       learn_pushes="random")
    assert (tmp_path / "box-1-1001.data.npz").exists()  # the paper's trials keep their name


def test_learning_region_is_the_planar_goals_region():
    assert learning.PLACE_DISTANCE == suites.GOAL_DISTANCE
    assert learning.PLACE_AZIMUTH_DEG == suites.GOAL_AZIMUTH_DEG
    assert suites.LEARN_SEED == 1001 and learning.LEARN_PUSHES in learning.PUSH_KINDS


def _cli(*args, cwd):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    return subprocess.run([sys.executable, "-m", "pushrs", *map(str, args)], cwd=cwd, env=env,
                          check=False, capture_output=True, text=True, timeout=300)


def test_cli_collect_pushes(tmp_path):
    out = _cli("collect", "--shape", "box", "--trials", 2, "--pushes", "mixed", "--out",
               "m.npz", "--workers", 1, "--no-progress", "--seed", 5, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "wrote m.npz: 2 trials" in out.stdout
    saved = pushrs.Dataset.load(tmp_path / "m.npz")
    assert _same(list(saved), list(learning.learning_trials("box", 2, seed=5, workers=1,
                                                            progress=False)))
    out = _cli("collect", "--shape", "box", "--trials", 1, "--pushes", "planner", "--out",
               "p/", "--workers", 1, "--no-progress", "--seed", 5, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "p" / "collection.json").read_text())["trial"].endswith(
        "planner_trial")
    for args, message in [
        (["--pushes", "mixed", "--out", "f/"], "--pushes mixed"),
        (["--pushes", "planner", "--pusher", "rod:0.01,0.1", "--out", "r.npz"], "--pusher"),
        (["--pushes", "sideways", "--out", "r.npz"], "invalid choice"),
    ]:
        bad = _cli("collect", "--shape", "box", "--trials", 1, *args, cwd=tmp_path)
        assert bad.returncode == 2 and "Traceback" not in bad.stderr
        assert message in bad.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "f").exists() and not (tmp_path / "r.npz").exists()
