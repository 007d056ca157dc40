"""One tuning run of the planner on a suite's validation seed (1001, never the test seed 0).

    python results/plan/tune-s1001/tune.py SUITE MODEL N TAG '{"setting": value, ...}'

Runs the first N tasks of SUITE at seed 1001 with MODEL (`pushrs.plan.suites.build_model`, the
learning trials read from out/tune/models/<shape>-100-1001.data.npz when there: copy
/work/cache/val/<shape>-learn100-s1001.npz there) and the planner settings given as JSON, writes
the rows to out/tune/TAG-SUITE-MODEL.json (resuming) and prints the summary line. A setting
"adapt": true passes the learning trials as `plan.run`'s ``adapt``.
"""
import json
import math
import sys

from pushrs.plan import suites

suite_name, model_name, n, tag = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
opts = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
learned = suites.SUITES[suite_name][0]
m = suites.build_model(model_name, learned, cache_dir="out/tune/models")
if opts.pop("adapt", False):  # learn online from the executed pushes (plan.run's adapt)
    from pushrs import Dataset

    opts["adapt"] = Dataset.load(f"out/tune/models/{learned}-100-1001.data.npz")
rows = suites.run_suite(suite_name, m, model_name=model_name, n=n, seed=1001,
                        results=f"out/tune/{tag}-{suite_name}-{model_name}.json", **opts)
s = suites.summarise(rows)[0]
print(f"{tag} {suite_name} {model_name} {opts} tasks {s['tasks']} success "
      f"{s['success_rate']:.2f} pushes {s['mean_pushes']:.1f} err "
      f"{100 * s['final_translation']:.1f} cm {math.degrees(s['final_rotation']):.0f} deg plan "
      f"{s['plan_seconds_per_push']:.2f} s cpu {s['plan_cpu_seconds_per_push']:.2f}", flush=True)
