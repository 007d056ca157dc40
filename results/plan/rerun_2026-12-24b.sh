#!/bin/bash
# The learnt rows of the README's suite table after the suites' learnt models moved to mixed
# learning trials (pushrs.plan.learning_trials(shape, 100, seed=1001, pushes="mixed"): the first
# 50 of the paper's random trials and 50 of the planner's random pushes; 2026-12-24, seed 0, 50
# tasks, the planner's defaults), run from /work/main (box and polyflap side by side, then novel),
# then
#   python results/plan/merge_rows.py /work/cache/planmix/box /work/cache/planmix/poly \
#       /work/cache/planmix/novel results/plan
# plan-suite collects the learning trials itself (into OUT/models/, about 10 s a shape).
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/planmix
mkdir -p $OUT
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
date -u +"start %H:%M:%S" > $OUT.times
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
date -u +"novel done %H:%M:%S" >> $OUT.times
