"""One push planned with the `Planner`'s defaults against MuJoCo's 0.1 s step, timed in turn.

    python benches/plan_speed.py [--tasks 8] [--cache DIR] [--repeats 3]

The model is the box suites' learnt one (`pushrs.plan.suites.build_model("learnt", "box")`, 100 mixed
learning trials, cached in ``--cache``); the pushes are the first plans of the `box-planar`
tasks (seed 0), each planned ``--repeats`` times with the `Planner`'s defaults. Between two
plans MuJoCo simulates 0.1 s of the arm scene at rest 20 times (`pushrs.bench.mujoco_at_rest`):
the ratio of each plan to the median of the MuJoCo steps around it is one pair, and the median
ratio is the figure (the issue's target: at most 700). A shared machine's speed moves between
minutes, so only the ratio measured in turn is compared across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cache", default=os.path.join("runs", "plan-speed"))
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from pushrs import plan
    from pushrs.bench import mujoco_at_rest
    from pushrs.plan.suites import build_model

    model = build_model("learnt", "box", cache_dir=a.cache, progress=True)
    physics = mujoco_at_rest()[0]
    tasks = plan.suite("box-planar", a.tasks, seed=0)
    planner_cpu, plans, mj, ratios = [], [], [], []
    for _ in range(3):  # warm-up: the pool, the caches
        physics()
    for r in range(a.repeats):
        for t in tasks:
            p = plan.Planner(model, t.shape, seed=t.index)
            before = [physics() for _ in range(10)]
            c0, t0 = time.process_time(), time.perf_counter()
            p.plan(np.asarray(t.start_pose), t.goal)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            after = [physics() for _ in range(10)]
            m = statistics.median(before + after)
            plans.append(dt)
            planner_cpu.append(dc)
            mj.append(m)
            ratios.append(dt / m)
    out = {
        "plan_median_s": statistics.median(plans),
        "plan_cpu_median_s": statistics.median(planner_cpu),
        "mujoco_median_s": statistics.median(mj),
        "ratio_median": statistics.median(ratios),
        "ratio_p90": float(np.percentile(ratios, 90)),
        "pairs": len(ratios),
        "load": os.getloadavg(),
    }
    print(f"plan {out['plan_median_s'] * 1e3:.1f} ms (CPU {out['plan_cpu_median_s'] * 1e3:.1f}"
          f" ms), MuJoCo 0.1 s {out['mujoco_median_s'] * 1e3:.3f} ms, in turn: median ratio "
          f"{out['ratio_median']:.0f}x (p90 {out['ratio_p90']:.0f}x, {out['pairs']} pairs; "
          f"target <= 700); load {out['load'][0]:.1f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
