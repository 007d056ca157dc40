"""Collect many random push trials in parallel, reproducibly, without losing finished work.

Trial i of a collection always uses seed `trial_seeds(seed, n)[i]`, so the result does not depend
on the backend (this process, a pool of worker processes, or Ray), the number of workers, or how
often the collection was interrupted and resumed. The engines (`_engines`) yield finished trials
in any order; `collect` gathers them, writes shards as it goes (`out=DIR`), and sorts them into
collection order.
"""

from __future__ import annotations

import os
import signal
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from pushrs import pushers as _pushers
from pushrs._check import check_seed
from pushrs.data import Dataset, Trial
from pushrs.errors import SimulationError
from pushrs.shapes import Shape, as_shape
from pushrs.shapes import from_dict as shape_from_dict
from pushrs.shards import ShardStore, open_sharded
from pushrs.sim.engines import BACKENDS, Engine, auto_workers, make_engine
from pushrs.sim.params import PhysicsParams
from pushrs.sim.trials import TrialConfig, check_trial_settings, run_trial

__all__ = ["DEFAULT_SHARD_SIZE", "WORKER_RETRIES", "collect", "trial_seeds"]

#: Finished trials per shard of `collect(..., out=DIR)`: about 1 MB for the paper's trials, and
#: at most this many finished trials lost to a SIGKILL.
DEFAULT_SHARD_SIZE = 100
#: A trial whose worker process died is run this many more times before it is left out.
WORKER_RETRIES = 1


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
             pusher_d: dict, trial_fn: Callable[..., Trial] | None = None) -> tuple[str, Any]:
    fn = trial_fn or run_trial  # (looked up at call time: tests replace run_trial)
    try:
        trial = fn(shape_from_dict(shape_d), seed, TrialConfig.from_dict(config_d),
                   PhysicsParams.from_dict(physics_d), pusher=_pushers.from_dict(pusher_d))
    except (SimulationError, ValueError) as exc:
        return "error", f"{exc.__class__.__name__}: {exc}"
    return "ok", (trial.finger_pose, trial.object_pose, trial.dt, trial.meta)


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
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    backend: str = "local",
    address: str | None = None,
    shard_size: int | None = None,
    trial: Callable[..., Trial] | None = None,
) -> Dataset:
    """Run `n_trials` random push trials (`run_trial`) and gather them into a `Dataset`.

    Trial i uses seed `trial_seeds(seed, n_trials)[i]`, so the dataset is identical whatever the
    backend, the number of workers and the interruptions. Local workers are "forkserver"
    processes, which import the main module: a script calling `collect` with workers > 1 needs
    the `if __name__ == "__main__":` guard. Trials that fail (a diverging simulation, no
    reachable push) are left out, listed in `Dataset.failures` as {"seed", "error", "index"} and
    reported with a warning; the rest go on. A worker process that dies (a segfault, the OOM
    killer) is recorded there too, as {"seed", "error": "WorkerDied: ...", "index", "attempt",
    "retried"}, and its trial is run once more (`WORKER_RETRIES`); only when that fails as well is
    the trial left out.

    With `out`, finished trials are written as they go to shards in the folder `out`
    (docs/data-format.md, "Sharded datasets"): every `shard_size` finished trials become one
    atomically renamed file, so a kill loses at most the last unwritten batch; `resume=True`
    runs only the trials that no shard holds yet. One Ctrl-C (KeyboardInterrupt) stops the
    workers at once, writes the finished trials and re-raises; a second Ctrl-C while that
    happens, or a SIGTERM during the collection, kills every worker and ends the process at
    once.

    Args:
        shape: the object or a preset name.
        n_trials: number of trials (>= 0).
        seed: the collection's seed.
        workers: worker processes, or Ray CPUs of a local Ray (default: the CPU count, at most
            n_trials; with the local backend, this process alone for fewer than
            `pushrs.sim.engines.MIN_PARALLEL_TASKS` trials); with the local backend, 1 runs in
            this process. The trials are the same whatever the count.
        progress: show a tqdm progress bar.
        config: trial variability (default `TrialConfig()`).
        physics: physics parameters (default `PhysicsParams()`).
        pusher: what the arm pushes with (`pushrs.pushers`; default: a sphere of
            `physics.finger_radius`). A sphere pusher also sets the recorded
            `physics.finger_radius` to its radius.
        out: folder of a sharded dataset to write (default: keep everything in memory).
        resume: continue the collection in `out` (the same shape, n_trials, seed, config,
            physics, pusher, trial and shard size: `pushrs.shards.IDENTITY`) instead of refusing
            a folder that holds one. One collection writes into a folder at a time: a second
            gets a `pushrs._files.FolderBusyError` naming the first's pid and host.
        backend: "local" (this process or a process pool) or "ray" (`pip install pushrs[ray]`).
        address: with backend "ray", the cluster to join ("HOST:PORT" or "auto"); default: the
            Ray already initialised in this process, else a new local Ray with `workers` CPUs.
        shard_size: finished trials per shard (>= 1; default: with `resume`, the folder's,
            else `DEFAULT_SHARD_SIZE`). A resumed collection keeps its shard size.
        trial: what one trial is: a module-level function `trial(shape, seed, config, physics,
            pusher=)` returning a `Trial`, fully determined by its seed and raising ValueError or
            `SimulationError` for a trial to leave out (default None: `run_trial`, the paper's
            random pushes; `pushrs.plan.planner_trial`: the planner's random pushes). Worker
            processes and Ray import it by name. Any other is recorded in a sharded collection's
            manifest, so `resume` does not mix two kinds.

    Returns:
        A `Dataset` of the successful trials in seed order; with `out`, the lazily read
        `pushrs.io.open_dataset(out)`.

    Raises:
        ValueError: for a negative `n_trials`, `workers` or `shard_size` < 1, an unknown preset
            name or backend, a `config`, `physics` or `trial` of the wrong kind, `resume` or
            `address` without what they need, or an `out` that holds another collection.
        RuntimeError: if the worker processes die before any trial finishes (a script without
            the main guard, or a broken installation).
        KeyboardInterrupt: after a Ctrl-C, once the finished trials are written.
    """
    shape = as_shape(shape)
    if n_trials < 0:
        raise ValueError(f"n_trials: must be >= 0, got {n_trials}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("address: only for backend='ray'")
    if resume and out is None:
        raise ValueError("resume: needs out (the folder of the collection to continue)")
    if shard_size is not None and shard_size < 1:
        raise ValueError(f"shard_size: must be >= 1, got {shard_size}")
    if trial is not None and (not callable(trial)
                              or "<" in getattr(trial, "__qualname__", "<")):
        raise ValueError(f"trial: expected a module-level function (worker processes import it "
                         f"by name), got {trial!r}")
    check_trial_settings(config, physics)
    config = config or TrialConfig()
    physics = physics or PhysicsParams()
    if pusher is None:
        pusher = _pushers.sphere(physics.finger_radius)
    elif not isinstance(pusher, _pushers.Pusher):
        raise ValueError(f"pusher: expected a pushrs.pushers.Pusher, got {pusher!r}")
    elif pusher.kind == "sphere" and pusher.radius != physics.finger_radius:
        physics = physics.replace(finger_radius=pusher.radius)
    seeds = trial_seeds(seed, n_trials)
    if backend == "ray":
        workers = min(workers or os.cpu_count() or 1, max(n_trials, 1))
    else:
        workers = auto_workers(workers, n_trials)
    kwargs = {"shape_d": shape.to_dict(), "config_d": config.to_dict(),
              "physics_d": physics.to_dict(), "pusher_d": pusher.to_dict()}
    identity = {"shape": shape.to_dict(), "n_trials": n_trials, "seed": seed,
                "config": config.to_dict(), "physics": physics.to_dict(),
                "pusher": pusher.to_dict()}
    if trial is not None and trial is not run_trial:  # (the paper's keep their manifests)
        kwargs["trial_fn"] = trial
        identity["trial"] = f"{trial.__module__}.{trial.__qualname__}"
    store = None
    if out is not None:
        store = ShardStore(out, {**identity, "shard_size": shard_size}, resume=resume,
                           default_shard_size=DEFAULT_SHARD_SIZE)
        shard_size = store.shard_size
    shard_size = shard_size or DEFAULT_SHARD_SIZE
    try:
        return _collect(shape, n_trials, seeds, workers, kwargs, store, shard_size, progress,
                        backend, address, physics, config, seed, pusher)
    finally:
        if store is not None:
            store.close()


def _collect(shape: Shape, n_trials: int, seeds: list[int], workers: int, kwargs: dict,
             store: ShardStore | None, shard_size: int, progress: bool, backend: str,
             address: str | None, physics: PhysicsParams, config: TrialConfig, seed: int,
             pusher: _pushers.Pusher) -> Dataset:
    todo = [i for i in range(n_trials) if store is None or i not in store.done]
    batch = _Batch(shape, physics, config, seed, store, shard_size)
    bar = tqdm(total=n_trials, initial=n_trials - len(todo), disable=not progress,
               desc=f"collect {shape.name}", unit="trial")
    engine = make_engine(backend, _run_one, kwargs, workers=min(workers, max(len(todo), 1)),
                         address=address) if todo else None
    restore = _hard_stop_on_sigterm(engine)
    try:
        for i in todo:
            engine.submit(i, seeds[i])
        attempts: dict[int, int] = {}
        finished = 0
        for kind, i, payload in engine.events() if engine else ():
            if kind == "died":
                attempts[i] = attempts.get(i, 0) + 1
                if not finished and sum(attempts.values()) >= 2 * workers:
                    raise RuntimeError(
                        "collect: worker processes die before finishing any trial "
                        f"({payload}). Worker processes re-import the main script, so a script "
                        "that calls collect(..., workers > 1) at top level must guard it with "
                        "`if __name__ == \"__main__\":` (or use workers=1)")
                retry = attempts[i] <= WORKER_RETRIES
                batch.failures.append({"seed": seeds[i], "error": f"WorkerDied: {payload}",
                                       "index": i, "attempt": attempts[i], "retried": retry})
                if retry:
                    engine.submit(i, seeds[i])
                    continue
                batch.finish(i)
            else:
                finished += 1
                status, result = payload
                if status == "ok":
                    fp, op, dt, meta = result
                    batch.finish(i, Trial(shape, fp, op, dt, meta=meta, pusher=pusher))
                else:
                    batch.failures.append({"seed": seeds[i], "error": result, "index": i})
                    batch.finish(i)
            bar.update()
    except KeyboardInterrupt:
        # A second Ctrl-C while the workers stop and the shard is written ends everything.
        previous = _hard_stop_on_sigint(engine)
        try:
            if engine is not None:
                engine.close(fast=True)
            batch.flush()
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        raise
    finally:
        if engine is not None:
            engine.close()
        bar.close()
        restore()
    batch.flush()
    data = batch.dataset() if store is None else open_sharded(store.folder)
    final = [f for f in data.failures if not f.get("retried")]
    if final:
        warnings.warn(
            f"{len(final)} of {n_trials} trials failed (see Dataset.failures); first: "
            f"seed {final[0]['seed']}: {final[0]['error']}",
            RuntimeWarning,
            stacklevel=3,
        )
    return data


class _Batch:
    """Finished trials not yet written: all of them in memory, or the next shard with `out`."""

    def __init__(self, shape: Shape, physics: PhysicsParams, config: TrialConfig, seed: int,
                 store: ShardStore | None, shard_size: int) -> None:
        self.shape, self.physics, self.config, self.seed = shape, physics, config, seed
        self.store, self.shard_size = store, shard_size
        self.trials: dict[int, Trial] = {}
        self.done: list[int] = []
        self.failures: list[dict[str, Any]] = []

    def finish(self, i: int, trial: Trial | None = None) -> None:
        if trial is not None:
            self.trials[i] = trial
        self.done.append(i)
        if self.store is not None and len(self.done) >= self.shard_size:
            self.flush()

    def dataset(self) -> Dataset:
        order = sorted(self.trials)
        return Dataset([self.trials[i] for i in order], shape=self.shape,
                       physics=self.physics.to_dict(), config=self.config.to_dict(),
                       seed=self.seed, failures=sorted(self.failures, key=_failure_order))

    def flush(self) -> None:
        if self.store is None or not self.done:
            return
        self.store.write(self.dataset(), sorted(self.trials), self.done)
        self.trials, self.done, self.failures = {}, [], []


def _failure_order(f: dict[str, Any]) -> tuple[int, int]:
    return f.get("index", -1), f.get("attempt", 0)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _hard_stop(engine: Engine | None, code: int) -> Any:
    def handler(signum: int, frame: Any) -> None:
        if engine is not None:
            engine.kill_now()
        os._exit(code)

    return handler


def _hard_stop_on_sigterm(engine: Engine | None) -> Any:
    """Make SIGTERM kill the workers and end the process at once, if nobody else handles it
    (the default handler, or the CLI's, which would only unwind: marked ``pushrs_unwind``);
    returns the function that puts the old handler back."""
    if not _in_main_thread():
        return lambda: None
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL and not getattr(previous, "pushrs_unwind", False):
        return lambda: None
    signal.signal(signal.SIGTERM, _hard_stop(engine, 128 + signal.SIGTERM))
    return lambda: signal.signal(signal.SIGTERM, previous)


def _hard_stop_on_sigint(engine: Engine | None) -> Any:
    """Make SIGINT kill the workers and end the process at once; returns the old handler."""
    if not _in_main_thread():
        return None
    return signal.signal(signal.SIGINT, _hard_stop(engine, 128 + signal.SIGINT))
