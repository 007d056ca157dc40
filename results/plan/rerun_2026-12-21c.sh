#!/bin/bash
# The learnt rows of the README's suite table after "heading" became the predictor's default
# representation (2026-12-21, seed 0, 50 tasks, the planner's defaults), run from /work/main
# (box and polyflap side by side, then novel), then
#   python results/plan/merge_rows.py /work/cache/planheading/box /work/cache/planheading/poly \
#       /work/cache/planheading/novel results/plan
# The learning trials are those of rerun_2026-12-21.sh (learn seed 1001, 100 trials per shape,
# /work/cache/plan3/models/), copied so plan-suite does not collect them again; the models are
# fitted anew with today's defaults.
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/planheading
for S in box novel; do mkdir -p $OUT/$S/models; cp /work/cache/plan3/models/box-100-1001.data.npz $OUT/$S/models/; done
mkdir -p $OUT/poly/models && cp /work/cache/plan3/models/polyflap-100-1001.data.npz $OUT/poly/models/
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
date -u +"start %H:%M:%S" > $OUT.times
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
date -u +"novel done %H:%M:%S" >> $OUT.times
