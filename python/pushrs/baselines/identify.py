"""`identify_friction`: the engine's sliding frictions fitted to learning trials by minimising E."""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from scipy import optimize

from pushrs import metrics
from pushrs.baselines.common import learning_trials, one_dt, one_pusher
from pushrs.baselines.physics import PhysicsPredictor, check_replay, check_workers, with_pusher
from pushrs.sim.params import PhysicsParams

#: Grid (per coefficient) of `identify_friction`'s coarse search: 0.1 to 1.6 in factors of sqrt(2),
#: not containing the world's true values (0.5 table, 0.3 finger), so the fit has to find them.
#: E is sharp in the frictions (on 10 box trials: 0.75 mm at the truth, 5.5 mm at a table friction
#: of 0.6), so a coarser grid (factors of 2) let Nelder-Mead settle in a wrong basin.
FRICTION_GRID = tuple(round(0.1 * 2 ** (k / 2), 4) for k in range(9))


_IDENTIFY: dict[str, Any] = {}
"""A worker process's share of `identify_friction`: the trials, the other parameters, the replay."""


def _identify_init(trials, base: PhysicsParams, replay: str) -> None:
    from pushrs.sim.engines import worker_setup

    worker_setup()
    _IDENTIFY.update(trials=trials, base=base, replay=replay)


def _replay_error(trials, base: PhysicsParams, replay: str, table: float, finger: float,
                  k: int, last: dict | None = None) -> float:
    """E of learning trial ``k`` replayed with the frictions ``(table, finger)``; ``last`` keeps
    the predictor of the last frictions asked, whose MuJoCo worlds the next trials reuse (a
    replay resets its world, and `PhysicsPredictor.set_friction` changes the frictions in place:
    the same numbers as new worlds, tested)."""
    if last is not None and "model" in last:
        model = last["model"]
        if last["key"] != (table, finger):
            model.set_friction(table, finger)
            last["key"] = (table, finger)
    else:
        p = base.replace(table_friction=table, finger_friction=finger)
        model = PhysicsPredictor(p, replay=replay).fit(trials)
        if last is not None:
            last.update(key=(table, finger), model=model)
    t = trials[k]
    pred = model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose)
    return metrics.trajectory_error(t.shape, t.object_pose, pred, seed=k)


def _identify_task(table: float, finger: float, ks: list[int]) -> list[float]:
    """E of the learning trials ``ks`` replayed with ``(table, finger)`` (one world for them)."""
    s = _IDENTIFY
    last = s.setdefault("last", {})
    return [_replay_error(s["trials"], s["base"], s["replay"], table, finger, k, last)
            for k in ks]


#: Learning trials that every grid cell of `identify_friction` is first replayed on, and how
#: many more each surviving cell gets per round of the race.
RACE_FIRST, RACE_STEP = 2, 2


def _fit_settings(dataset, max_trials, bounds, grid) -> tuple[list, float, float, list[float]]:
    """The learning trials, the bounds and the grid of a friction fit, checked."""
    trials = learning_trials(dataset)
    if isinstance(max_trials, bool) or not isinstance(max_trials, int) or max_trials < 1:
        raise ValueError(f"max_trials: expected a positive integer, got {max_trials!r}")
    lo, hi = (float(b) for b in bounds)
    if not (0 < lo < hi):
        raise ValueError(f"bounds: expected 0 < lo < hi, got {bounds!r}")
    grid = [float(g) for g in grid]
    if not grid or any(not (lo <= g <= hi) for g in grid):
        raise ValueError(f"grid: expected values within bounds {bounds!r}, got {grid!r}")
    return trials, lo, hi, grid


def identify_friction(dataset, *, physics: PhysicsParams | None = None, max_trials: int = 10,
                      grid=FRICTION_GRID, bounds=(0.02, 3.0), maxfev: int = 40,
                      return_record: bool = False, replay: str = "arm",
                      workers: int | None = 1):
    """Fit the engine's sliding frictions to learning trials by minimising E (eq. 15).

    Two coefficients are fitted: ``table_friction`` (object on table) and ``finger_friction``
    (finger on object); the fingertip and the table geoms have MuJoCo priority over the object's,
    so each contact takes its coefficient from them, and both shape a push (whether the finger
    slides along the object or turns it). Mass and centre of mass stay at ``physics``'s. The
    mean E of the replays (``replay``, as `PhysicsPredictor`'s) of the first ``max_trials``
    learning trials is minimised: a
    grid search over ``grid`` x ``grid``, then Nelder-Mead in log coordinates from the best cell
    (`scipy.optimize.minimize`, at most ``maxfev`` evaluations), within ``bounds``.

    Args:
        dataset: the learning trials (`pushrs.Dataset` or a sequence of `pushrs.Trial`).
        physics: the other parameters (default `PhysicsParams()`).
        max_trials: learning trials used (the first ones); bounds the cost.
        grid: candidate values of each coefficient for the coarse search.
        bounds: (lo, hi) range of both coefficients.
        maxfev: Nelder-Mead's evaluation limit.

        return_record: also return the fit's record.
        replay: "arm" (default) or "kinematic": how the trials are replayed (`PhysicsPredictor`).
        workers: processes that replay the trials (1: this process; None: one per CPU). The
            grid's cells are replayed all at once, and each Nelder-Mead evaluation's trials side
            by side; every replay is the same whatever the count (so is the fit, tested).

    Returns:
        ``physics`` with the fitted ``table_friction`` and ``finger_friction``; with
        ``return_record``, ``(params, record)``, the record a JSON-able dict of the fitted values,
        the fitted E ("error_m"), E at ``physics``'s own values ("error_at_given_m"), the best
        grid cell and the number of distinct evaluations.

    Raises:
        ValueError: on an empty dataset or bad settings.
    """
    trials, lo, hi, grid = _fit_settings(dataset, max_trials, bounds, grid)
    check_replay(replay)
    n_workers = check_workers(workers, allow_none=True)
    pusher = one_pusher(trials)
    base = with_pusher(physics or PhysicsParams(), pusher)
    one_dt(trials)  # one sampling interval
    used = trials[:max_trials]
    n = len(used)
    # Per (table, finger): the E of its first trials, in trial order; and the mean E of the
    # pairs replayed on all of them (the same np.mean of the same list as a full evaluation).
    errs: dict[tuple[float, float], list[float]] = {}
    cache: dict[tuple[float, float], float] = {}
    pool = None
    if n_workers > 1:
        from pushrs.sim.engines import context

        # No more workers than replays at once (the grid's first round, the given values').
        pool = ProcessPoolExecutor(min(n_workers, (len(grid) ** 2 + 1) * n),
                                   mp_context=context(), initializer=_identify_init,
                                   initargs=(used, base, replay))

    def key_of(a: float, b: float) -> tuple[float, float]:
        return (round(a, 6), round(b, 6))

    # This process's world, its frictions changed for each pair (as a worker's).
    last: dict = {}

    def advance(wants: dict[tuple[float, float], int]) -> None:
        """Replays every key's next trials up to ``wants[key]`` of them, all at once (a key's
        trials in contiguous chunks, one world each, as many chunks as workers when the keys
        are fewer than the workers)."""
        parts = n_workers if (pool is not None and len(wants) < n_workers) else 1
        tasks = []
        for key, upto in wants.items():
            ks = list(range(len(errs.setdefault(key, [])), min(upto, n)))
            if ks:
                size = -(-len(ks) // parts)
                tasks += [(key, ks[i:i + size]) for i in range(0, len(ks), size)]
        if pool is None:
            results = [[_replay_error(used, base, replay, *key, k, last) for k in ks]
                       for key, ks in tasks]
        else:
            results = [f.result() for f in
                       [pool.submit(_identify_task, *key, ks) for key, ks in tasks]]
        for (key, _), r in zip(tasks, results):
            errs[key].extend(r)  # the chunks of a key are in trial order
        for key in wants:
            if len(errs[key]) == n and key not in cache:
                cache[key] = float(np.mean(errs[key]))

    def mean_error(table: float, finger: float) -> float:
        key = key_of(table, finger)
        if key not in cache:
            advance({key: n})
        return cache[key]

    def objective(x: np.ndarray) -> float:
        table, finger = np.clip(np.exp(x), lo, hi)
        return mean_error(float(table), float(finger))

    def race() -> list[tuple[float, float, float]]:
        """``(mean E, table, finger)`` of the grid's cells that can be its best: every cell is
        replayed on the first trials, then the most promising one on all of them, and the
        rest a few trials more per round while their partial sum / n, a lower bound of their
        mean E (each trial's E is >= 0), is within the best complete cell's mean E. A cell
        beyond it cannot be the best, so the best cell, and the fit, are those of the full
        grid (tested) at a fraction of its replays."""
        cells = {key_of(a, b): (a, b) for a in grid for b in grid}
        advance({key: RACE_FIRST for key in cells if key not in cache}
                | {key_of(base.table_friction, base.finger_friction): n})
        while True:
            done = [cache[key] for key in cells if key in cache]
            best = min(done, default=math.inf)
            # Beyond the best complete mean by more than the sums' rounding: not the best.
            live = [key for key in cells if key not in cache
                    and sum(errs[key]) / n <= best * (1 + 1e-9) + 1e-300]
            if not live:
                break
            lead = min(live, key=lambda key: (sum(errs[key]) / len(errs[key]), key))
            advance({key: n if key == lead else len(errs[key]) + RACE_STEP for key in live})
        return [(cache[key], a, b) for key, (a, b) in cells.items() if key in cache]

    try:
        cells = race()
        start_error = mean_error(base.table_friction, base.finger_friction)
        _, a0, b0 = min(cells)
        res = optimize.minimize(objective, np.log([a0, b0]), method="Nelder-Mead",
                                options={"maxfev": maxfev, "xatol": 0.02, "fatol": 1e-5})
        table, finger = (float(v) for v in np.clip(np.exp(res.x), lo, hi))
        final_error = mean_error(table, finger)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    fitted = base.replace(table_friction=table, finger_friction=finger)
    record = {
        "table_friction": table,
        "finger_friction": finger,
        "error_m": final_error,
        "error_at_given_m": start_error,
        "grid_best": [a0, b0],
        # Distinct pairs looked at (the grid's cells whether the race finished them or not).
        "evaluations": len(set(cache) | {key_of(a, b) for a in grid for b in grid}),
        "replays": sum(len(v) for v in errs.values()),
        "trials": len(used),
        "replay": replay,
    }
    return (fitted, record) if return_record else fitted


# ---------------------------------------------------------------------------- end poses only

#: Interval (s) at which `replay_end_poses` samples a recorded probe path for the kinematic
#: replay: a multiple of the physics step. A push recorded by its start and end only (the MIT
#: records, 4-6 s each) is a straight line, so the interval only sets the spline's knots.
END_POSE_DT = 0.1


def _resampled_finger(trial, dt: float) -> np.ndarray:
    """(K, 7) the trial's finger path at interval ``dt`` over its duration (rounded to a
    multiple of ``dt``, at least one): positions linear in time, orientations normalised
    linear blends (a planar probe's are constant)."""
    duration = trial.dt * (trial.n_steps - 1)
    k = max(1, round(duration / dt))
    src = np.linspace(0.0, 1.0, trial.n_steps)
    at = np.linspace(0.0, 1.0, k + 1)
    out = np.stack([np.interp(at, src, trial.finger_pose[:, c]) for c in range(7)], axis=1)
    out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return out


def replay_end_poses(trials, physics: PhysicsParams, *, dt: float = END_POSE_DT,
                     worlds: dict | None = None) -> np.ndarray:
    """(N, 7) each trial's object pose at the end of its probe path, replayed kinematically
    (`pushrs.sim.replay.replay`) in the world of ``physics`` from the trial's first object pose:
    what MuJoCo predicts of a push recorded by its start and end only. ``worlds`` caches one
    `ReplayWorld` per shape and pusher between calls of the same ``physics``."""
    from pushrs.sim.replay import ReplayWorld, replay

    worlds = {} if worlds is None else worlds
    out = []
    for t in trials:
        key = (t.shape, t.pusher)
        if key not in worlds:
            worlds[key] = ReplayWorld(t.shape, with_pusher(physics, t.pusher), pusher=t.pusher)
        out.append(replay(t.shape, t.object_pose[0], _resampled_finger(t, dt), dt,
                          world=worlds[key])[-1])
    return np.stack(out)


def identify_friction_end_poses(dataset, *, physics: PhysicsParams | None = None,
                                max_trials: int = 10, grid=FRICTION_GRID, bounds=(0.02, 3.0),
                                maxfev: int = 30, dt: float = END_POSE_DT,
                                return_record: bool = False):
    """Fit the engine's table and finger frictions to pushes recorded by their start and end
    (planar real data such as the MIT records), by the end pose alone.

    `identify_friction` scores whole trajectories at their recorded sampling interval; a record
    of two poses over a duration that is no multiple of the physics step has neither. Here each
    of the first ``max_trials`` pushes is replayed along its probe path (`replay_end_poses`)
    and scored by the mean distance of points drawn in the object between its recorded and its
    replayed end pose (`pushrs.metrics.final_error`); their mean is minimised over a grid
    (``grid`` x ``grid``), then by Nelder-Mead in log coordinates from the best cell, within
    ``bounds``. Mass and centre of mass stay at ``physics``'s.

    Returns:
        ``physics`` with the fitted frictions; with ``return_record``, ``(params, record)``
        (the fitted values, the fitted mean error "error_m", the best grid cell, the replays).

    Raises:
        ValueError: on an empty dataset or bad settings.
    """
    trials, lo, hi, grid = _fit_settings(dataset, max_trials, bounds, grid)
    base = physics or PhysicsParams()
    used = trials[:max_trials]
    cache: dict[tuple[float, float], float] = {}

    def mean_error(table: float, finger: float) -> float:
        key = (round(table, 6), round(finger, 6))
        if key not in cache:
            p = base.replace(table_friction=table, finger_friction=finger)
            ends = replay_end_poses(used, p, dt=dt)
            cache[key] = float(np.mean([
                metrics.final_error(t.shape, t.object_pose[[0, -1]],
                                    np.stack([t.object_pose[0], e]), seed=k)
                for k, (t, e) in enumerate(zip(used, ends))]))
        return cache[key]

    a0, b0 = min(((a, b) for a in grid for b in grid), key=lambda c: mean_error(*c))
    res = optimize.minimize(
        lambda x: mean_error(*(float(v) for v in np.clip(np.exp(x), lo, hi))),
        np.log([a0, b0]), method="Nelder-Mead",
        options={"maxfev": maxfev, "xatol": 0.02, "fatol": 1e-6})
    table, finger = (float(v) for v in np.clip(np.exp(res.x), lo, hi))
    if mean_error(table, finger) > mean_error(a0, b0):
        table, finger = a0, b0
    fitted = base.replace(table_friction=table, finger_friction=finger)
    record = {"table_friction": table, "finger_friction": finger,
              "error_m": mean_error(table, finger), "grid_best": [a0, b0],
              "evaluations": len(cache), "replays": len(cache) * len(used),
              "trials": len(used)}
    return (fitted, record) if return_record else fitted
