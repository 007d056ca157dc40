"""The Ray backend: the same datasets and scores as the local one, on a local Ray of 2 CPUs."""

from __future__ import annotations

import pytest

import pushrs
from pushrs import experiments
from pushrs.sim import TrialConfig, collect

ray = pytest.importorskip("ray")

SHORT = TrialConfig(duration=0.5, settle_time=(0.1, 0.2))


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def _same(a, b) -> bool:
    return len(a) == len(b) and all(x.equal(y) and x.meta == y.meta for x, y in zip(a, b))


@pytest.mark.slow
def test_ray_collect_and_evaluate_equal_the_local_backend(local_ray, tmp_path):
    local = collect("box", 8, seed=3, workers=2, progress=False, config=SHORT)
    remote = collect("box", 8, seed=3, progress=False, config=SHORT, backend="ray")
    assert _same(remote, local)
    assert remote.failures == local.failures
    out = tmp_path / "ray-shards"
    sharded = collect("box", 8, seed=3, progress=False, config=SHORT, backend="ray", out=out,
                      shard_size=3)
    assert _same(sharded, local)
    resumed = collect("box", 8, seed=3, progress=False, config=SHORT, backend="ray", out=out,
                      resume=True, shard_size=3)
    assert _same(resumed, local)

    model = pushrs.PushPredictor(popsize=8, max_generations=3).fit(local)
    test = collect("box", 3, seed=4, workers=1, progress=False, config=SHORT)
    want = experiments.evaluate_on("local", model, test, methods=["poe", "static"], seed=2,
                                   progress=False)
    got = experiments.evaluate_on("ray", model, test, methods=["poe", "static"], seed=2,
                                  progress=False)
    for m in ("poe", "static"):
        assert got[m].per_trial_cm == want[m].per_trial_cm
        assert got[m].error_cm == want[m].error_cm
        assert got[m].final_error_cm == want[m].final_error_cm
        assert got[m].outcome_agreement == want[m].outcome_agreement
        assert got[m].over_time_cm == want[m].over_time_cm
        assert got[m].error_by_outcome_cm == want[m].error_by_outcome_cm
        assert got[m].penetration_max_mm == want[m].penetration_max_mm
        assert got[m].penetration_mean_mm == want[m].penetration_mean_mm

    # The baselines (pure Python, shipped to the tasks as themselves) and a whole experiment.
    models = experiments.predictors(local, ["poe", "follow", "physics-friction-x2"],
                                    {"popsize": 8, "max_generations": 3})
    want = experiments.evaluate_on("local", models, test, seed=2, progress=False)
    got = experiments.evaluate_on("ray", models, test, seed=2, progress=False)
    for m in models:
        assert got[m].per_trial_cm == want[m].per_trial_cm, m


def test_ray_collects_planner_trials_as_the_local_backend(local_ray):
    from pushrs.plan.learning import planner_trial

    local = collect("polyflap", 3, seed=5, workers=1, progress=False, trial=planner_trial)
    remote = collect("polyflap", 3, seed=5, progress=False, backend="ray", trial=planner_trial)
    assert _same(remote, local)
    assert [t.meta["protocol"] for t in remote] == ["planner"] * 3


def test_ray_backend_arguments_are_checked():
    with pytest.raises(ValueError, match="backend"):
        collect("box", 1, seed=0, backend="dask")
    with pytest.raises(ValueError, match="address"):
        collect("box", 1, seed=0, address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="backend"):
        experiments.evaluate_on("dask", None, None)
    from pushrs import cli

    assert cli.main(["experiment", "table1", "--scale", "tiny", "--address", "127.0.0.1:1"]) == 2


def _ray_task_pids() -> list[int]:
    """Ray workers below this process that are running a collection task right now."""
    import os

    from test_collect_shards import _descendants

    out = []
    for pid in _descendants(os.getpid()):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if f.read().startswith(b"ray::_run_one"):
                    out.append(pid)
        except OSError:
            pass
    return out


@pytest.mark.slow
def test_a_ray_worker_killed_mid_trial_is_recorded_and_retried(local_ray):
    import os
    import signal
    import threading
    import time

    n = 16
    local = collect("box", n, seed=8, workers=1, progress=False, config=SHORT)
    killed = []

    def killer():
        end = time.monotonic() + 60
        while time.monotonic() < end and not killed:
            pids = _ray_task_pids()
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.01)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        data = collect("box", n, seed=8, progress=False, config=SHORT, backend="ray")
    finally:
        thread.join()
    assert killed
    died = [f for f in data.failures if f["error"].startswith("WorkerDied")]
    assert len(died) == 1 and died[0]["retried"] and "Ray worker died" in died[0]["error"]
    assert _same(data, local)
