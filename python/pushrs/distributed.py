"""Predicting test trials on Ray: each (method, trial) is one task (`pip install pushrs[ray]`).

`evaluate_ray` gives the same `MethodResult`s as `pushrs.evaluation.evaluate` (the same
per-trial seeds, the same scores, bit for bit); only `seconds` differs: the sum of the tasks'
times instead of the wall time. Models travel as the bytes of `PushPredictor.save`, put into
Ray's object store once per method.
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import Any

import numpy as np

from pushrs import metrics, pushers
from pushrs.data import Dataset, Trial
from pushrs.evaluation import OVER_TIME_TRIALS, MethodResult, penetration_depth, seed_for
from pushrs.predictor import PushPredictor
from pushrs.shapes import from_dict
from pushrs.sim.engines import import_ray

__all__ = ["evaluate_ray", "model_bytes", "model_from_bytes"]


def model_bytes(model: PushPredictor) -> bytes:
    """The bytes of `model.save(...)` (what a Ray task or another process rebuilds it from)."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "model.npz")
        model.save(path)
        with open(path, "rb") as f:
            return f.read()


def model_from_bytes(raw: bytes, method: str) -> PushPredictor:
    """Rebuild a model from `model_bytes`, running `method`."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "model.npz")
        with open(path, "wb") as f:
            f.write(raw)
        return PushPredictor.load(path).with_config(method=method)


def score_trial(predictor: PushPredictor, trial: Trial, k: int, seed: int,
                keep_over_time: bool) -> dict[str, Any]:
    """Predict test trial `k` and score it as `pushrs.evaluation.evaluate` does."""
    start = time.perf_counter()
    shape = trial.shape
    pred = predictor.predict_trajectory(shape, trial.object_pose[0], trial.finger_pose,
                                        seed=seed_for(seed, "predict", str(k)))
    point_seed = seed_for(seed, "points", str(k))
    out = {
        "error": metrics.trajectory_error(shape, trial.object_pose, pred, seed=point_seed),
        "final": metrics.final_error(shape, trial.object_pose, pred, seed=point_seed),
        "pred": pred,
        "over_time": None,
    }
    if keep_over_time:
        d = metrics.point_distances(shape, trial.object_pose, pred, seed=point_seed)
        out["over_time"] = (d * 100).tolist()
    out["seconds"] = time.perf_counter() - start
    return out


def _remote_score(raw: Any, method: str, trial_arrays: tuple, k: int, seed: int,
                  keep_over_time: bool) -> dict[str, Any]:
    shape_d, fp, op, dt, pusher_d = trial_arrays
    trial = Trial(from_dict(shape_d), fp, op, dt, pusher=pushers.from_dict(pusher_d))
    # A PushPredictor travels as the bytes of its file; a baseline (pure Python) as itself.
    model = model_from_bytes(raw, method) if isinstance(raw, bytes) else raw
    return score_trial(model, trial, k, seed, keep_over_time)


def evaluate_ray(models: Any, test: Dataset, *, methods=None, seed: int = 0,
                 address: str | None = None, workers: int | None = None,
                 progress: bool = True, label: str = "") -> dict[str, Any]:
    """`pushrs.evaluation.evaluate` with every (method, test trial) a Ray task.

    Uses the Ray already initialised in this process, else starts a local Ray with `workers`
    CPUs (`address` None) or joins the cluster at `address`, and shuts down what it started.

    Raises:
        ValueError: if Ray is not installed.
    """
    from tqdm.auto import tqdm

    ray = import_ray()
    started = False
    if not ray.is_initialized():
        opts = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is None:
            ray.init(num_cpus=workers or os.cpu_count() or 1, **opts)
        else:
            ray.init(address=address, **opts)
        started = True
    try:
        if isinstance(models, PushPredictor):
            models = {m: models.with_config(method=m) for m in (methods or ("poe", "static"))}
        trials = list(test)
        remote = ray.remote(num_cpus=1, max_retries=1)(_remote_score)
        trial_refs = [ray.put((t.shape.to_dict(), t.finger_pose, t.object_pose, t.dt,
                               t.pusher.to_dict())) for t in trials]
        refs = {}
        for method, predictor in models.items():
            raw = ray.put(model_bytes(predictor) if isinstance(predictor, PushPredictor)
                          else predictor)
            for k, tref in enumerate(trial_refs):
                refs[remote.remote(raw, method, tref, k, seed, k < OVER_TIME_TRIALS)] = (method, k)
        scores: dict[tuple[str, int], dict[str, Any]] = {}
        with tqdm(total=len(refs), desc=f"predict {label}".strip(), unit="trial",
                  disable=not progress, leave=False) as bar:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=len(pending), timeout=0.5)
                for ref in done:
                    scores[refs[ref]] = ray.get(ref)
                    bar.update()
    finally:
        if started:
            ray.shutdown()
    results = {}
    for method in models:
        per = [scores[(method, k)] for k in range(len(trials))]
        e = np.asarray([p["error"] for p in per]) * 100
        depths = [penetration_depth(t.shape, t, p["pred"]) for t, p in zip(trials, per)]
        results[method] = MethodResult(
            method=method,
            error_cm=float(e.mean()),
            error_sem_cm=float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else 0.0,
            final_error_cm=float(np.mean([p["final"] for p in per]) * 100),
            outcome_agreement=metrics.outcome_agreement([t.object_pose for t in trials],
                                                        [p["pred"] for p in per]),
            seconds=float(sum(p["seconds"] for p in per)),
            per_trial_cm=e.tolist(),
            over_time_cm=[p["over_time"] for p in per if p["over_time"] is not None],
            error_by_outcome_cm=metrics.errors_by_outcome([t.object_pose for t in trials], e),
            penetration_max_mm=float(max(depths) * 1000),
            penetration_mean_mm=float(np.mean(depths) * 1000),
        )
    return results
