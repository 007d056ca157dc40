"""Validation runs of planner settings (2026-12-21, branch plan3; docs/plan.md, "Results").

    python results/plan/plan3/val.py NAME '{"contact_constraint": "off"}' [TASKS]

runs the learnt model (`suites.build_model("learnt", ...)`, cached learning trials and models
in /work/cache/plan3/models: 100 trials, learn seed 1001) with the planner settings given (JSON,
`plan.run`'s keyword arguments; everything else at its default) on box-planar and
polyflap-planar, suite seeds 101 and 102 (validation only), TASKS tasks each (20), in rounds
of 5 tasks over the four suite-seeds so that a run stopped early is balanced. Rows go to
/work/cache/plan3/out/val/NAME/<suite>-s<seed>-rows.json (resumed when rerun); a summary
line per suite-seed is printed at the end (and by `--summary NAME...`).
"""

import json
import math
import os
import sys
import time

import numpy as np

from pushrs.plan import suites

CACHE = "/work/cache/plan3"
RUNS = [("box-planar", 101), ("polyflap-planar", 101), ("box-planar", 102),
        ("polyflap-planar", 102)]


def rows_path(name, suite, seed):
    return os.path.join(CACHE, "out", "val", name, f"{suite}-s{seed}-rows.json")


def summary(name):
    for suite, seed in RUNS:
        p = rows_path(name, suite, seed)
        if not os.path.exists(p):
            continue
        with open(p) as f:
            rows = json.load(f)["rows"]
        if not rows:
            continue
        ok = sum(r["success"] for r in rows)
        fails = [r for r in rows if not r["success"]]
        heading = sum(r["final_translation"] <= 0.02 for r in fails)
        print(f"{name:24s} {suite:16s} {seed} {ok:2d}/{len(rows):2d} "
              f"pushes {np.mean([r['pushes'] for r in rows]):.1f} "
              f"err {100 * np.mean([r['final_translation'] for r in rows]):.1f} cm "
              f"{math.degrees(np.mean([r['final_rotation'] for r in rows])):.0f} deg "
              f"cpu/push {np.mean([r['plan_cpu_seconds_per_push'] for r in rows]):.2f} "
              f"wall/push {np.mean([r['plan_seconds_per_push'] for r in rows]):.2f} "
              f"(fails with centre within 2 cm: {heading}/{len(fails)})", flush=True)


def main():
    if sys.argv[1] == "--summary":
        for name in sys.argv[2:]:
            summary(name)
        return
    name, settings = sys.argv[1], json.loads(sys.argv[2])
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 20
    models = {s: suites.build_model("learnt", s, cache_dir=os.path.join(CACHE, "models"))
              for s in ("box", "polyflap")}
    t0 = time.time()
    for k in [*range(5, n, 5), n]:
        for suite, seed in RUNS:
            p = rows_path(name, suite, seed)
            os.makedirs(os.path.dirname(p), exist_ok=True)
            suites.run_suite(suite, models[suites.SUITES[suite][0]], model_name="learnt",
                             n=k, seed=seed, results=p, **settings)
        print(f"{name}: {k} tasks each after {time.time() - t0:.0f} s", flush=True)
    summary(name)


if __name__ == "__main__":
    main()
