#!/bin/bash
# The learnt rows of the README's suite table after the local linear conditional became the
# predictor's default (2026-12-24, seed 0, 50 tasks, the planner's defaults), run from /work/main
# (box and polyflap side by side, then novel), then
#   python results/plan/merge_rows.py /work/cache/planll/box /work/cache/planll/poly \
#       /work/cache/planll/novel results/plan
# The learning trials are pushrs.sim.collect(shape, 100, seed=1001), the suites' LEARN_SEED (the
# validation learning trials of docs/predictor.md), copied so plan-suite does not collect them
# again; the models are fitted anew with today's defaults.
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/planll
for S in box novel; do mkdir -p $OUT/$S/models; cp /work/cache/rep/box-100-s1001.npz $OUT/$S/models/box-100-1001.data.npz; done
mkdir -p $OUT/poly/models && cp /work/cache/rep/polyflap-100-s1001.npz $OUT/poly/models/polyflap-100-1001.data.npz
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
date -u +"start %H:%M:%S" > $OUT.times
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
date -u +"novel done %H:%M:%S" >> $OUT.times
