"""Scoring predictions of test trials: every method on the same trials and attached points.

`evaluate` predicts each test trial with each fitted method and scores it (E, final error,
outcome agreement, penetration) into a `MethodResult`; `seed_for` derives the seed of each named
part (a trial's prediction, its attached points) so that every backend scores alike. The
experiments (`pushrs.experiments`) and the Ray backend (`pushrs.distributed`) both build on this
module.
"""

from __future__ import annotations

import contextlib
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from pushrs import baselines, metrics
from pushrs._check import check_workers
from pushrs.geometry import proximity_query
from pushrs.model import PushPredictor
from pushrs.sim.engines import auto_workers

__all__ = ["OVER_TIME_TRIALS", "MethodResult", "evaluate", "penetration_depth", "seed_for"]


OVER_TIME_TRIALS = 3
"""Test trials whose per-step errors :func:`evaluate` keeps (the first ones of the test set)."""


@dataclass
class MethodResult:
    """Scores of one method on one predicted object (E and final error in cm)."""

    method: str
    error_cm: float
    error_sem_cm: float
    final_error_cm: float
    outcome_agreement: float
    seconds: float
    per_trial_cm: list[float] = field(default_factory=list)
    over_time_cm: list[list[float]] = field(default_factory=list)
    """Mean point distance (cm) at every step of the first :data:`OVER_TIME_TRIALS` test trials
    (what the error-over-time plot draws)."""
    error_by_outcome_cm: dict[str, float | None] = field(default_factory=dict)
    """E (cm) over the test trials of each true outcome class (none/slide/tilt/topple; None
    where the test set has no trial of that class)."""
    params: dict = field(default_factory=dict)
    """Fitted parameters of the method where it fits some (``physics-identified``: the
    identified frictions and the fit's record)."""
    penetration_max_mm: float | None = None
    """Deepest penetration (mm) of the finger into the *predicted* object over every step of
    every test trial (signed distance of :func:`pushrs.geometry.proximity_query`; 0 when it never
    penetrates; None in results written before it was measured)."""
    penetration_mean_mm: float | None = None
    """Mean over the test trials of each trial's deepest penetration (mm) into the predicted
    object."""


def seed_for(seed: int, *words: str) -> int:
    """A seed for a named part of an experiment, stable across runs and Python versions."""
    return int(np.random.SeedSequence([seed, *(zlib.crc32(w.encode()) for w in words)])
               .generate_state(1)[0])


def _rollouts(predictor, shape, trials, seed: int, executor=None) -> list[np.ndarray]:
    """Every trial's predicted poses, the trials of one length rolled out side by side
    (:meth:`PushPredictor.predict_trajectories`, the same poses as one trial at a time; a
    `PhysicsPredictor`'s replays in the processes of ``executor`` when one is given)."""
    if not hasattr(predictor, "predict_trajectories"):  # a model without batched rollouts
        return [predictor.predict_trajectory(shape, t.object_pose[0], t.finger_pose,
                                             seed=seed_for(seed, "predict", str(k)))
                for k, t in enumerate(trials)]
    extra = ({"executor": executor}
             if isinstance(predictor, baselines.PhysicsPredictor) and executor else {})
    out: list = [None] * len(trials)
    by_len: dict[int, list[int]] = {}
    for k, trial in enumerate(trials):
        by_len.setdefault(len(trial.finger_pose), []).append(k)
    for ks in by_len.values():
        poses = predictor.predict_trajectories(
            shape, np.array([trials[k].object_pose[0] for k in ks]),
            np.array([trials[k].finger_pose for k in ks]),
            seeds=[seed_for(seed, "predict", str(k)) for k in ks], **extra)
        for k, p in zip(ks, poses):
            out[k] = p
    return out


def penetration_depth(shape, trial, poses) -> float:
    """Deepest penetration (metres, >= 0) of ``trial``'s finger into the object at ``poses``
    (T, 7) over the trial's steps, from the shape's geometry (``mj_geomDistance``)."""
    query = proximity_query(shape, trial.pusher)
    dist = query.query(np.asarray(trial.finger_pose), np.asarray(poses)).distance
    return max(0.0, float(-np.min(dist)))


def evaluate(models, test, *, methods=None, seed: int = 0, progress=True,
             label: str = "", workers: int | None = 1, executor=None) -> dict[str, MethodResult]:
    """Predict every test trial with every method and score them on the same attached points.

    Args:
        models: method name -> fitted predictor (see :func:`predictors`), or one fitted
            predictor, which is then run with each of ``methods`` through ``with_config``.
        test: a :class:`pushrs.Dataset` of test trials.
        methods: with a single predictor, the methods of :data:`pushrs.model.config.METHODS` to
            compare (default ``poe`` and ``static``).
        seed: seed of predictions and of the attached points.
        progress: show a progress bar.
        label: text in the progress bar.
        workers: processes that replay the physics baselines' trials (`PhysicsPredictor`; one
            pool for all of them, :func:`pushrs.baselines.replay_pool`); 1 (default): this
            process; None: one per CPU, or this process for fewer test trials than
            :data:`pushrs.sim.engines.MIN_PARALLEL_TASKS`. The results are the same whatever
            the count.
        executor: a pool of :func:`pushrs.baselines.replay_pool` to replay them in instead
            (``workers`` is then unused; the caller shuts it down), so that several calls share
            one pool's workers.

    Returns:
        method name -> :class:`MethodResult`.

    Raises:
        ValueError: naming both, when a model was learnt with another pusher than a test trial
            was pushed with.
    """
    from tqdm.auto import tqdm

    if isinstance(models, PushPredictor):
        models = {m: models.with_config(method=m) for m in (methods or ("poe", "static"))}
    shape = test.shape
    trials = list(test)
    from pushrs._contract import check_trials_pusher

    for name, model in models.items():  # a model scores only its own pusher's pushes
        check_trials_pusher(model, trials, f"test: {name}")
    bar = tqdm(total=len(models) * len(trials), desc=f"predict {label}".strip(),
               unit="trial", disable=not progress, leave=False)
    results = {}
    check_workers(workers, allow_none=True)
    n_workers = auto_workers(workers, len(trials))
    physics = any(isinstance(p, baselines.PhysicsPredictor) for p in models.values())
    with contextlib.ExitStack() as stack:
        pool = executor if physics else None
        if pool is None and physics and n_workers > 1 and len(trials) > 1:
            pool = baselines.replay_pool(min(n_workers, len(trials)))
            # On an error or a Ctrl-C the queued replays are dropped, not run to the end.
            stack.callback(pool.shutdown, cancel_futures=True)
        for method, predictor in models.items():
            results[method] = _evaluate_method(method, predictor, shape, trials, seed, pool, bar)
    bar.close()
    return results


def _evaluate_method(method, predictor, shape, trials, seed, pool, bar) -> MethodResult:
    """:func:`evaluate` of one method."""
    errors, finals, preds, over_time, depths = [], [], [], [], []
    start = time.perf_counter()
    rollouts = _rollouts(predictor, shape, trials, seed, pool)
    for k, trial in enumerate(trials):
        pred = rollouts[k]
        point_seed = seed_for(seed, "points", str(k))
        errors.append(metrics.trajectory_error(shape, trial.object_pose, pred,
                                               seed=point_seed))
        finals.append(metrics.final_error(shape, trial.object_pose, pred, seed=point_seed))
        if k < OVER_TIME_TRIALS:
            d = metrics.point_distances(shape, trial.object_pose, pred, seed=point_seed)
            over_time.append((d * 100).tolist())
        preds.append(pred)
        depths.append(penetration_depth(shape, trial, pred))
        bar.update()
    seconds = time.perf_counter() - start
    e = np.asarray(errors) * 100
    return MethodResult(
        method=method,
        error_cm=float(e.mean()),
        error_sem_cm=float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else 0.0,
        final_error_cm=float(np.mean(finals) * 100),
        outcome_agreement=metrics.outcome_agreement([t.object_pose for t in trials], preds),
        seconds=seconds,
        per_trial_cm=e.tolist(),
        over_time_cm=over_time,
        error_by_outcome_cm=metrics.errors_by_outcome([t.object_pose for t in trials], e),
        penetration_max_mm=float(np.max(depths) * 1000),
        penetration_mean_mm=float(np.mean(depths) * 1000),
        params=dict(getattr(predictor, "identification", {}) or {}),
    )
