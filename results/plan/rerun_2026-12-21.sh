#!/bin/bash
# The learnt rows of the README's suite table of 2026-12-21 (seed 0, 50 tasks, the planner's
# defaults and today's predictor defaults: lcv, rescore, the conditional's cap of 512), run from
# /work/main at 14:58-15:15 UTC (box and polyflap side by side, then novel; a full pytest ran
# beside the novel suite), then
#   python results/plan/merge_rows.py /work/cache/plan512/box /work/cache/plan512/poly \
#       /work/cache/plan512/novel results/plan
# (the other models' rows are kept from 2026-12-16). The learning trials are learn seed 1001,
# 100 trials per shape, collected on 2026-12-21 into /work/cache/plan3/models/ (two polyflap
# trials found no reachable push: 98), copied so plan-suite does not collect them again.
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/plan512
for S in box novel; do mkdir -p $OUT/$S/models; cp /work/cache/plan3/models/box-100-1001.data.npz $OUT/$S/models/; done
mkdir -p $OUT/poly/models && cp /work/cache/plan3/models/polyflap-100-1001.data.npz $OUT/poly/models/
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
