"""Rollouts of two builds of pushrs, alternating (docs/benchmarks.md, "Comparing two builds").

Two long-lived worker processes, each importing pushrs from its own folder (a copy of
``python/pushrs`` with its own built ``_core`` extension), fit the bench's model (30 simulated
polyflap trials, ``bench_roll.pkl`` in ``$PUSHRS_CACHE`` or ``~/.cache/pushrs``, collected on
first use) and are asked in turn for one 100-step ``predict_trajectory`` each: the load of a
shared machine then falls on both alike. With ``batch``, each also times
``predict_trajectories`` over 64 trials on 1 and 2 threads:

    python benches/ab_rollout.py OLD_DIR NEW_DIR [ROLLOUTS] [batch]
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

CACHE = os.path.join(os.environ.get("PUSHRS_CACHE") or os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "pushrs"), "bench_roll.pkl")

WORKER = r'''
import pickle, sys, time
import numpy as np
import pushrs
from pushrs.data import Dataset
with open(sys.argv[1], "rb") as f:
    trials = pickle.load(f)
test, train = trials[0], trials[1:]
model = pushrs.PushPredictor(method="poe").fit(Dataset(train))
finger = test.finger_pose[:101]
src = [tr for tr in train if len(tr.finger_pose) > 100]
init = np.array([src[k % len(src)].object_pose[0] for k in range(64)])
fing = np.array([src[k % len(src)].finger_pose[:101] for k in range(64)])
print("ready, max_samples", model.config.max_samples, flush=True)
for line in sys.stdin:
    cmd = line.split()
    c0, t0, m0 = time.process_time(), time.perf_counter(), time.thread_time()
    if cmd[0] == "roll":
        model.predict_trajectory(test.shape, test.object_pose[0], finger, seed=0)
    else:  # "batch THREADS"
        model.predict_trajectories(test.shape, init, fing, seed=0, threads=int(cmd[1]))
    print(time.process_time() - c0, time.perf_counter() - t0, time.thread_time() - m0, flush=True)
'''


def ensure_cache() -> None:
    """The bench's learning and test trials (``pushrs.bench.bench_rollout``'s), collected once."""
    if not os.path.exists(CACHE):
        from pushrs import sim
        os.makedirs(os.path.dirname(CACHE), exist_ok=True)
        with open(CACHE, "wb") as f:
            pickle.dump(list(sim.collect("polyflap", 31, seed=0, workers=1, progress=False)), f)


def start(pkg: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": pkg, "MUJOCO_GL": "osmesa", "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-c", WORKER, CACHE], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=env)
    print(pkg, p.stdout.readline().strip(), flush=True)
    return p


def ask(p: subprocess.Popen, cmd: str) -> list[float]:
    """``(process CPU, wall, calling-thread CPU)`` seconds of one command."""
    p.stdin.write(cmd + "\n")
    p.stdin.flush()
    return [float(v) for v in p.stdout.readline().split()]


def main(argv: list[str]) -> None:
    ensure_cache()
    procs = {"old": start(argv[0]), "new": start(argv[1])}
    n = int(argv[2]) if len(argv) > 2 else 20
    for _ in range(3):  # warm-up
        for p in procs.values():
            ask(p, "roll")
    res: dict[str, list[list[float]]] = {k: [] for k in procs}
    for _ in range(n):
        for k, p in procs.items():
            res[k].append(ask(p, "roll"))
    for k, rows in res.items():
        cpu, wall = sorted(r[0] for r in rows), sorted(r[1] for r in rows)
        print(f"{k}: rollout CPU least {cpu[0] * 1e3:.1f} median {cpu[len(cpu) // 2] * 1e3:.1f} ms;"
              f" wall least {wall[0] * 1e3:.1f} median {wall[len(wall) // 2] * 1e3:.1f}")
    if len(argv) > 3:
        for threads in (1, 2, 1, 2):
            for k, p in procs.items():
                r = ask(p, f"batch {threads}")
                print(f"{k} batch threads {threads}: cpu {r[0]:.2f} wall {r[1]:.2f} "
                      f"main {r[2]:.2f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
