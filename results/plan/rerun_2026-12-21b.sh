#!/bin/bash
# The learnt rows of the README's suite table with the core rollouts (1c83e03; docs/benchmarks.md,
# "Rollouts in the core"): seed 0, 50 tasks, the planner's and the predictor's defaults, the
# learning trials of rerun_2026-12-21.sh (learn seed 1001, 100 trials per shape), one suite at a
# time on the otherwise idle 2-core machine (16:49-17:00 UTC), then
#   python results/plan/merge_rows.py /work/cache/plancore/box /work/cache/plancore/poly \
#       /work/cache/plancore/novel results/plan
# (the other models' rows are kept from 2026-12-16). The plans are those of the Python loop:
# the validation suites (seeds 101/102, 80 tasks) gave the same successes, pushes and errors
# task for task (docs/plan.md).
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/plancore
for S in box novel; do mkdir -p $OUT/$S/models; cp /work/cache/plan3/models/box-100-1001.data.npz $OUT/$S/models/; done
mkdir -p $OUT/poly/models && cp /work/cache/plan3/models/polyflap-100-1001.data.npz $OUT/poly/models/
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
