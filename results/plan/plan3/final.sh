#!/bin/bash
# The seed-0 runs of 2026-12-21 (branch plan3; docs/plan.md, "Results"): the learnt model only,
# the planner's defaults, 50 tasks of each planar suite, one suite after the other. The learning
# trials (100 per shape, learn seed 1001) were collected once into /work/cache/plan3/models/ and
# are copied to each folder's models/ so plan-suite does not collect them again.
cd "$(dirname "$0")/../../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/plan3/out/final
for S in box novel; do mkdir -p $OUT/$S/models
  cp /work/cache/plan3/models/box-100-1001.data.npz $OUT/$S/models/; done
mkdir -p $OUT/poly/models && cp /work/cache/plan3/models/polyflap-100-1001.data.npz $OUT/poly/models/
run() { nice -n 19 .venv/bin/pushrs plan-suite "$@" --models learnt --tasks 50 --seed 0 --no-progress; }
run --suite box-planar --out $OUT/box > $OUT/box.log 2>&1
run --suite polyflap-planar --out $OUT/poly > $OUT/poly.log 2>&1
run --suite novel-planar --out $OUT/novel > $OUT/novel.log 2>&1
