"""Rollouts of two builds of pushrs, alternating (docs/benchmarks.md, 2026-12-21).

Two long-lived worker processes, each importing pushrs from its own folder (a copy of
``python/pushrs`` with its own built ``_core`` extension), fit the bench's model (30 simulated
polyflap trials, ``/work/cache/bench_roll.pkl``, collected on first use) and are asked in turn for
one 100-step ``predict_trajectory`` each: the load of a shared machine then falls on both alike.
With ``batch``, each also times ``predict_trajectories`` over 64 trials on 1 and 2 threads:

    python benches/ab_rollout.py OLD_DIR NEW_DIR [ROLLOUTS] [batch]
"""
import os
import pickle
import subprocess
import sys

CACHE = "/work/cache/bench_roll.pkl"


def ensure_cache():
    if not os.path.exists(CACHE):
        from pushrs import sim
        os.makedirs(os.path.dirname(CACHE), exist_ok=True)
        with open(CACHE, "wb") as f:
            pickle.dump(list(sim.collect("polyflap", 31, seed=0, workers=1, progress=False)), f)
WORKER = r'''
CACHE = %r
import sys, time, pickle, numpy as np, pushrs
from pushrs.data import Dataset
trials = pickle.load(open(CACHE, "rb"))
test, train = trials[0], trials[1:]
model = pushrs.PushPredictor(method="poe").fit(Dataset(train))
finger = test.finger_pose[:101]
src = [tr for tr in train if len(tr.finger_pose) > 100]
init = np.array([src[k % len(src)].object_pose[0] for k in range(64)])
fing = np.array([src[k % len(src)].finger_pose[:101] for k in range(64)])
print("ready", model.config.max_samples, flush=True)
for line in sys.stdin:
    cmd = line.split()
    if cmd[0] == "roll":
        c0 = time.process_time(); t0 = time.perf_counter()
        p = model.predict_trajectory(test.shape, test.object_pose[0], finger, seed=0)
        print(time.process_time() - c0, time.perf_counter() - t0, flush=True)
    elif cmd[0] == "batch":
        th = int(cmd[1]); c0 = time.process_time(); t0 = time.perf_counter(); m0 = time.thread_time()
        model.predict_trajectories(test.shape, init, fing, seed=0, threads=th)
        print(time.process_time() - c0, time.perf_counter() - t0, time.thread_time() - m0, flush=True)
'''
def start(pkg):
    ensure_cache()
    p = subprocess.Popen([sys.executable, "-c", WORKER % CACHE], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, env={"PYTHONPATH": pkg, "MUJOCO_GL": "osmesa", "PATH": "/usr/bin:/bin",
                                          "OPENBLAS_NUM_THREADS": "1"})
    print(pkg, p.stdout.readline().strip(), flush=True)
    return p
def ask(p, cmd):
    p.stdin.write(cmd + "\n"); p.stdin.flush()
    return [float(v) for v in p.stdout.readline().split()]
pk = {"old": sys.argv[1], "new": sys.argv[2]}
procs = {k: start(v) for k, v in pk.items()}
n = int(sys.argv[3]) if len(sys.argv) > 3 else 20
res = {k: [] for k in pk}
for _ in range(3):
    for k in pk: ask(procs[k], "roll")
for i in range(n):
    for k in pk: res[k].append(ask(procs[k], "roll"))
for k in pk:
    cpu = sorted(r[0] for r in res[k]); wall = sorted(r[1] for r in res[k])
    print(f"{k}: rollout CPU least {cpu[0]*1e3:.1f} median {cpu[len(cpu)//2]*1e3:.1f} ms; wall least {wall[0]*1e3:.1f} median {wall[len(wall)//2]*1e3:.1f}")
if len(sys.argv) > 4:
    for th in (1, 2, 1, 2):
        for k in pk:
            r = ask(procs[k], f"batch {th}")
            print(f"{k} batch threads {th}: cpu {r[0]:.2f} wall {r[1]:.2f} main {r[2]:.2f}", flush=True)
