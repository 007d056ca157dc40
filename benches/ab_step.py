"""The bench's Newton step (1 thread) of two builds, asked in turn (docs/benchmarks.md,
"Comparing two builds").

    python benches/ab_step.py OLD_DIR NEW_DIR [--sizes 100000,1000000] [--steps 400]

Each build runs in a long-lived worker process importing pushrs from its own folder (a copy of
``python/pushrs`` with its own built ``_core`` extension). Every size's samples and queries are
the bench's (`pushrs.bench`, synthetic generator, seed 1 and 2), indexed as a fit indexes them.
The workers are asked for one step each in turn, their order swapped every step, so a shared
machine's load falls on both alike; prints each build's median step, the median of the per-pair
ratios NEW / OLD, whether the predictions are the same bits, and each build's stored bytes per
sample (the columns it still holds and its indexes).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

WORKER = r'''
import sys, time
import numpy as np
from pushrs import _core
from pushrs import bench as B
n = int(sys.argv[1])
synth = B.GENERATORS["synthetic"]()
g, lo = synth.samples(n, 1)
kg, kl = _core.KernelDensity(g), _core.KernelDensity(lo)
del g, lo
ib = kg.build_index(list(range(B.KG))) + kl.build_index(list(range(B.KL)))
held = getattr(kg, "column_bytes", 8 * n * kg.dim) + getattr(kl, "column_bytes", 8 * n * kl.dim)
poe = _core.ProductOfExperts([kg, kl], [list(range(B.KG)), list(range(B.KL))])
q = 256
yg, yl, frames, _ = synth.queries(q, 2)
cond, newton = B.core_options(B._step_settings(_core.DEFAULT_MAX_SAMPLES), "newton")
offs = [np.array([B.IDENTITY, frames[i]]) for i in range(q)]
for i in range(16):
    poe.condition([yg[i], yl[i]], offs[i], cond, threads=1).search(newton, i, threads=1)
print("ready", (held + ib) / n, flush=True)
for line in sys.stdin:
    i = int(line) % q
    t0 = time.perf_counter()
    p = poe.condition([yg[i], yl[i]], offs[i], cond, threads=1).search(newton, i, threads=1)
    dt = time.perf_counter() - t0
    print(dt, np.asarray(p.motion).tobytes().hex(), flush=True)
'''


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--sizes", default="100000,1000000")
    ap.add_argument("--steps", type=int, default=400)
    a = ap.parse_args(argv)
    for n in [int(float(s)) for s in a.sizes.split(",")]:
        procs, stored = [], []
        for d in (a.old, a.new):
            env = {**os.environ, "PYTHONPATH": os.path.abspath(d)}
            p = subprocess.Popen([sys.executable, "-c", WORKER, str(n)], env=env, text=True,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            procs.append(p)
        for p in procs:
            stored.append(float(p.stdout.readline().split()[1]))
        times: list[list[float]] = [[], []]
        same = True
        for s in range(a.steps):
            order = (0, 1) if s % 2 == 0 else (1, 0)
            out = {}
            for w in order:
                procs[w].stdin.write(f"{s}\n")
                procs[w].stdin.flush()
                t, h = procs[w].stdout.readline().split()
                out[w] = h
                times[w].append(float(t))
            same &= out[0] == out[1]
        for p in procs:
            p.stdin.close()
            p.wait()
        ratio = statistics.median(b / a_ for a_, b in zip(*times))
        print(f"N={n:,}: old {statistics.median(times[0]) * 1e3:.3f} ms, new "
              f"{statistics.median(times[1]) * 1e3:.3f} ms, new/old in turn {ratio:.3f} "
              f"({a.steps} pairs); same predictions: {same}; stored B/sample old "
              f"{stored[0]:.0f}, new {stored[1]:.0f}; load {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
