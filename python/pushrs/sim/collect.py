"""Collect many random push trials in parallel worker processes, reproducibly."""

from __future__ import annotations

import multiprocessing
import os
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from pushrs import pushers as _pushers
from pushrs._check import check_seed
from pushrs.data import Dataset, Trial
from pushrs.errors import SimulationError
from pushrs.shapes import Shape, as_shape
from pushrs.shapes import from_dict as shape_from_dict
from pushrs.sim.params import PhysicsParams
from pushrs.sim.trials import TrialConfig, run_trial

__all__ = ["collect", "trial_seeds"]


def trial_seeds(seed: int, n_trials: int) -> list[int]:
    """Per-trial seeds of a collection: 64-bit ints from `SeedSequence(seed).spawn(n_trials)`.

    Trial i of `collect(shape, n, seed=s)` equals `run_trial(shape, trial_seeds(s, n)[i])`, and the
    first k seeds do not depend on n.
    """
    out = []
    for child in np.random.SeedSequence(check_seed(seed)).spawn(n_trials):
        a, b = child.generate_state(2, dtype=np.uint32)
        out.append(int(a) << 32 | int(b))
    return out


def _run_one(shape_d: dict, seed: int, config_d: dict, physics_d: dict,
             pusher_d: dict) -> tuple[str, Any]:
    try:
        trial = run_trial(shape_from_dict(shape_d), seed, TrialConfig.from_dict(config_d),
                          PhysicsParams.from_dict(physics_d), pusher=_pushers.from_dict(pusher_d))
    except (SimulationError, ValueError) as exc:
        return "error", f"{exc.__class__.__name__}: {exc}"
    return "ok", (trial.finger_pose, trial.object_pose, trial.dt, trial.meta)


def _context() -> multiprocessing.context.BaseContext:
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def collect(
    shape: Shape | str,
    n_trials: int,
    *,
    seed: int,
    workers: int | None = None,
    progress: bool = True,
    config: TrialConfig | None = None,
    physics: PhysicsParams | None = None,
    pusher: _pushers.Pusher | None = None,
) -> Dataset:
    """Run `n_trials` random push trials (`run_trial`) and gather them into a `Dataset`.

    Trial i uses seed `trial_seeds(seed, n_trials)[i]`, so the dataset is identical whatever the
    number of workers. Workers are "forkserver" processes, which import the main module: a script
    calling `collect` with workers > 1 needs the `if __name__ == "__main__":` guard. Trials that fail (a diverging simulation, no reachable push) are left out,
    listed in `Dataset.failures` as {"seed", "error"} and reported with a warning; the rest go on.

    Args:
        shape: the object or a preset name.
        n_trials: number of trials (>= 0).
        seed: the collection's seed.
        workers: worker processes (default: the CPU count, at most n_trials); 1 runs in this
            process.
        progress: show a tqdm progress bar.
        config: trial variability (default `TrialConfig()`).
        physics: physics parameters (default `PhysicsParams()`).
        pusher: what the arm pushes with (`pushrs.pushers`; default: a sphere of
            `physics.finger_radius`). A sphere pusher also sets the recorded
            `physics.finger_radius` to its radius.

    Returns:
        A `Dataset` of the successful trials in seed order.

    Raises:
        ValueError: for a negative `n_trials`, `workers` < 1 or an unknown preset name.
        RuntimeError: if a worker process dies (e.g. a script without the main guard).
    """
    shape = as_shape(shape)
    if n_trials < 0:
        raise ValueError(f"n_trials: must be >= 0, got {n_trials}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    config = config or TrialConfig()
    physics = physics or PhysicsParams()
    if pusher is None:
        pusher = _pushers.sphere(physics.finger_radius)
    elif not isinstance(pusher, _pushers.Pusher):
        raise ValueError(f"pusher: expected a pushrs.pushers.Pusher, got {pusher!r}")
    elif pusher.kind == "sphere" and pusher.radius != physics.finger_radius:
        physics = physics.replace(finger_radius=pusher.radius)
    seeds = trial_seeds(seed, n_trials)
    workers = min(workers or os.cpu_count() or 1, max(n_trials, 1))
    args = (shape.to_dict(), config.to_dict(), physics.to_dict(), pusher.to_dict())
    results: list[tuple[str, Any] | None] = [None] * n_trials
    bar = tqdm(total=n_trials, disable=not progress, desc=f"collect {shape.name}", unit="trial")
    try:
        if workers == 1:
            for i, s in enumerate(seeds):
                results[i] = _run_one(args[0], s, *args[1:])
                bar.update()
        else:
            try:
                with ProcessPoolExecutor(max_workers=workers, mp_context=_context()) as pool:
                    futures = {pool.submit(_run_one, args[0], s, *args[1:]): i
                               for i, s in enumerate(seeds)}
                    for fut in as_completed(futures):
                        results[futures[fut]] = fut.result()
                        bar.update()
            except BrokenProcessPool as exc:
                raise RuntimeError(
                    "collect: a worker process died. Worker processes re-import the main script, "
                    "so a script that calls collect(..., workers > 1) at top level must guard it "
                    "with `if __name__ == \"__main__\":` (or use workers=1)"
                ) from exc
    finally:
        bar.close()
    trials: list[Trial] = []
    failures: list[dict[str, Any]] = []
    for s, res in zip(seeds, results):
        assert res is not None
        status, payload = res
        if status == "ok":
            fp, op, dt, meta = payload
            trials.append(Trial(shape, fp, op, dt, meta=meta, pusher=pusher))
        else:
            failures.append({"seed": s, "error": payload})
    if failures:
        warnings.warn(
            f"{len(failures)} of {n_trials} trials failed (see Dataset.failures); first: "
            f"seed {failures[0]['seed']}: {failures[0]['error']}",
            RuntimeWarning,
            stacklevel=2,
        )
    return Dataset(trials, shape=shape, physics=physics.to_dict(), config=config.to_dict(),
                   seed=seed, failures=failures)
