#!/bin/bash
# The learnt model's rows with the cross-validated bandwidths (`PushPredictor(bandwidth="lcv")`,
# the coming default) and the planner's defaults (rotation_weight 2 since 2026-12-16),
# seed 0, 50 tasks, the two suites one after the other, into out/ (the lead merges into results/plan/).
# The learning trials are /work/cache/val/<shape>-learn100-s1001.npz (learn seed 1001), copied to
# each folder's models/ so plan-suite does not collect them again; the lcv model is fitted there
# once (models/<shape>-100-1001-lcv.model.npz, ~20 s).
cd "$(dirname "$0")/../.." && source .venv/bin/activate && export MUJOCO_GL=osmesa
F=out/final-lcv
mkdir -p $F/box/models $F/poly/models
cp /work/cache/val/box-learn100-s1001.npz $F/box/models/box-100-1001.data.npz
cp /work/cache/val/polyflap-learn100-s1001.npz $F/poly/models/polyflap-100-1001.data.npz
run() { nice -n 10 pushrs plan-suite "$@" --models learnt --bandwidth lcv --tasks 50 --chunk 5 \
          --seed 0 --no-progress; }
run --suite box-planar --out $F/box > $F/box.log 2>&1
run --suite polyflap-planar --out $F/poly > $F/poly.log 2>&1
