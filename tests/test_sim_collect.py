"""Collections: reproducible whatever the worker count; diverging trials recorded, not fatal."""

import importlib

import numpy as np
import pytest

import pushrs
from pushrs.sim import PhysicsParams, TrialConfig, collect, run_trial, trial_seeds

#: A timestep 25x the default: the stiff arm servos blow up within a few steps.
DIVERGING = PhysicsParams(timestep=0.05)

collect_module = importlib.import_module("pushrs.sim.collect")


@pytest.fixture(autouse=True)
def _mujoco_log_in_tmp(tmp_path, monkeypatch):
    """MuJoCo appends its divergence warnings to ./MUJOCO_LOG.TXT: keep it out of the checkout."""
    monkeypatch.chdir(tmp_path)


def _same(a, b):
    assert len(a) == len(b)
    assert a.seed == b.seed and a.physics == b.physics and a.config == b.config
    for ta, tb in zip(a, b):
        assert ta.equal(tb)
        assert ta.meta == tb.meta


def test_same_seed_gives_identical_datasets_with_1_and_2_workers():
    one = collect("box", 4, seed=99, workers=1, progress=False)
    two = collect("box", 4, seed=99, workers=2, progress=False)
    _same(one, two)
    assert isinstance(one, pushrs.Dataset) and len(one) == 4
    # Trial i is run_trial(shape, trial_seeds(seed, n)[i]).
    seeds = trial_seeds(99, 4)
    assert [t.meta["seed"] for t in one] == seeds
    assert run_trial("box", seeds[2]).equal(one[2])
    # A different seed gives different trials.
    other = collect("box", 1, seed=100, workers=1, progress=False)
    assert not np.array_equal(other[0].object_pose, one[0].object_pose)


def test_trial_seeds_are_prefix_stable_and_distinct():
    s10 = trial_seeds(5, 10)
    assert trial_seeds(5, 3) == s10[:3]
    assert len(set(s10)) == 10
    assert trial_seeds(6, 3) != s10[:3]


def test_dataset_is_a_sequence_of_trials():
    data = collect("polyflap-narrowed-50", 2, seed=3, workers=1, progress=False)
    assert data.shape == pushrs.shapes.preset("polyflap-narrowed-50")
    for t in data:
        assert isinstance(t, pushrs.Trial)
        assert t.finger_pose.shape == (101, 7) and t.object_pose.shape == (101, 7)
        assert t.dt == 0.1 and t.shape == data.shape
    assert data[-1] is data[1] and len(data[0:2]) == 2
    assert data.n_samples == 200
    assert PhysicsParams.from_dict(data.physics) == PhysicsParams()
    assert TrialConfig.from_dict(data.config) == TrialConfig()


def test_diverging_simulation_raises_simulation_error_with_the_seed():
    with pytest.raises(pushrs.SimulationError, match="trial seed 1234") as info:
        run_trial("box", 1234, physics=DIVERGING)
    assert info.value.seed == 1234
    assert isinstance(info.value, pushrs.PushrsError)


def test_collect_records_failed_trials_and_goes_on(monkeypatch):
    seeds = trial_seeds(7, 4)
    real = collect_module.run_trial

    def flaky(shape, seed, config=None, physics=None, pusher=None):
        # Trial 1 of the collection runs with a timestep that makes MuJoCo diverge.
        return real(shape, seed, config, DIVERGING if seed == seeds[1] else physics,
                    pusher=pusher)

    monkeypatch.setattr(collect_module, "run_trial", flaky)
    with pytest.warns(RuntimeWarning, match="1 of 4 trials failed"):
        data = collect("box", 4, seed=7, workers=1, progress=False)
    assert len(data) == 3
    assert [t.meta["seed"] for t in data] == [seeds[0], seeds[2], seeds[3]]
    assert len(data.failures) == 1
    assert data.failures[0]["seed"] == seeds[1]
    assert data.failures[0]["error"].startswith("SimulationError")


def test_collect_with_all_trials_diverging_in_workers_returns_an_empty_dataset():
    with pytest.warns(RuntimeWarning, match="2 of 2 trials failed"):
        data = collect("box", 2, seed=1, workers=2, progress=False, physics=DIVERGING)
    assert len(data) == 0
    assert sorted(f["seed"] for f in data.failures) == sorted(trial_seeds(1, 2))


def test_collect_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_trials"):
        collect("box", -1, seed=0)
    with pytest.raises(ValueError, match="workers"):
        collect("box", 1, seed=0, workers=0)
    with pytest.raises(ValueError, match="unknown preset 'bxo'"):
        collect("bxo", 1, seed=0)


def test_unreachable_push_target_is_refused():
    pose = np.array([0.35, 0.0, 0.025, 1.0, 0.0, 0.0, 0.0])
    path = pushrs.sim.FingerPath((0.3, 0.0, 0.03), (1.5, 0.0, 0.03))
    with pytest.raises(ValueError, match="push target .* is out of the arm's reach"):
        pushrs.sim.simulate_push("box", pose, path)
    # A random trial that can never reach its object gives up with a clear message.
    far = TrialConfig(object_distance=(1.5, 1.6), max_attempts=2)
    with pytest.raises(ValueError, match="no reachable push in 2 attempts for seed 3"):
        run_trial("box", 3, far)


def test_bad_physics_and_config_values_are_named():
    with pytest.raises(ValueError, match="timestep"):
        PhysicsParams(timestep=0.0)
    with pytest.raises(ValueError, match="table_friction"):
        PhysicsParams(table_friction=-1.0)
    with pytest.raises(ValueError, match="solver"):
        PhysicsParams(solver="magic")
    with pytest.raises(ValueError, match="unknown PhysicsParams fields"):
        PhysicsParams.from_dict({"timestepp": 0.1})
    with pytest.raises(ValueError, match="push_length"):
        TrialConfig(push_length=(0.3, 0.2))
    with pytest.raises(ValueError, match="sample_dt"):
        pushrs.sim.simulate_push("box", np.array([0.35, 0, 0.025, 1, 0, 0, 0.0]),
                                 pushrs.sim.FingerPath((0.2, 0, 0.03), (0.3, 0, 0.03)),
                                 config=TrialConfig(sample_dt=0.0031))


def test_timing_the_physics_steps_leaves_the_trial_as_it_was():
    """``run_trial(..., step_times=...)`` (what ``pushrs.bench`` times MuJoCo pushing with)
    records one entry per physics step of the push, and the same trial as without it."""
    plain = run_trial("box", 5)
    times: list = []
    timed = run_trial("box", 5, step_times=times)
    assert np.array_equal(plain.object_pose, timed.object_pose)
    assert np.array_equal(plain.finger_pose, timed.finger_pose)
    # One entry per physics step of the recording (the trial's samples are 0.1 s, 50 steps).
    assert len(times) == 50 * (len(plain.object_pose) - 1)
    assert all(t >= 0 for t, _ in times)
    assert any(c for _, c in times) and not all(c for _, c in times)


def test_auto_workers_runs_few_trials_in_this_process():
    import os

    from pushrs.sim.engines import MIN_PARALLEL_TASKS, auto_workers

    assert auto_workers(None, MIN_PARALLEL_TASKS - 1) == 1
    assert auto_workers(None, MIN_PARALLEL_TASKS) == min(os.cpu_count() or 1, MIN_PARALLEL_TASKS)
    # A count given is kept, within the tasks (at least one).
    assert auto_workers(2, MIN_PARALLEL_TASKS - 1) == 2
    assert auto_workers(3, 2) == 2 and auto_workers(2, 0) == 1 and auto_workers(1, 100) == 1
