"""A model of a million samples: fit, save, load and predict, with time and memory.

    nice -n 10 python -m pushrs collect --shape polyflap --trials 10000 --out /tmp/pushrs-10k
    python benches/scale.py /tmp/pushrs-10k [--test-trials 3]

Reads the sharded collection lazily (`Dataset.open`), fits the default `PushPredictor` on all of
it, saves and reloads the model, and predicts a few fresh test trials with the loaded model
(checking that the reloaded model predicts exactly what the fitted one does). Prints each phase's
wall time and the process's peak resident memory after it (`ru_maxrss`), the model's sample
arrays and its file size.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

import numpy as np

import pushrs
from pushrs import metrics


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data", help="a sharded dataset folder or a dataset file")
    p.add_argument("--test-trials", type=int, default=3)
    p.add_argument("--seed", type=int, default=1002)
    args = p.parse_args(argv)
    report = []

    def phase(name, start):
        took = time.perf_counter() - start
        report.append((name, took, _peak_mib()))
        print(f"{name:8s} {took:8.1f} s   peak RSS {_peak_mib():8.0f} MiB", flush=True)

    t = time.perf_counter()
    data = pushrs.Dataset.open(args.data)
    print(f"{data!r}: {len(data)} trials, {data.n_samples} samples", flush=True)
    phase("open", t)
    t = time.perf_counter()
    model = pushrs.PushPredictor().fit(data)
    phase("fit", t)
    arrays = sum(np.asarray(k.samples).nbytes for k in (model._global, model._local))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "model.npz")
        t = time.perf_counter()
        model.save(path)
        phase("save", t)
        size = os.path.getsize(path)
        t = time.perf_counter()
        loaded = pushrs.PushPredictor.load(path)
        phase("load", t)
    test = pushrs.sim.collect(data.shape, args.test_trials, seed=args.seed, workers=1,
                              progress=False)
    t = time.perf_counter()
    errors = []
    for k, trial in enumerate(test):
        pred = loaded.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose,
                                         seed=k)
        if k == 0:
            same = model.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose,
                                            seed=k)
            assert np.array_equal(pred, same), "the reloaded model predicts differently"
        errors.append(metrics.trajectory_error(trial.shape, trial.object_pose, pred, seed=k))
    phase("predict", t)
    print(f"model: {model.n_samples} samples; sample arrays {arrays / 2**20:.0f} MiB; "
          f"file {size / 2**20:.0f} MiB; E on {len(test)} test trials "
          f"{np.mean(errors) * 100:.2f} cm; "
          f"{report[-1][1] / max(1, sum(t.n_steps - 1 for t in test)) * 1000:.0f} ms per "
          "predicted step (incl. the first-trial check)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
