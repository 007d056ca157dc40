#!/bin/bash
# The runs behind the README's suite table of 2026-12-16 23:40 UTC (seed 0, 50 tasks, today's
# planner and predictor defaults), as they were made from a detached worktree of commit 9ca3dbd:
# the learnt rows at 22:53-23:18 UTC (three processes), the other models at 23:19-23:38 UTC (two
# processes), then
#   python results/plan/merge_rows.py out/final3/box out/final3/poly out/final3/novel \
#       out/final4/box out/final4/poly results/plan
# (rows of the folders named first win; results/plan keeps the rows not rerun: novel-planar's
# oracle and random, polyflap-tip). The learning trials are /work/cache/val/<shape>-learn100-
# s1001.npz (learn seed 1001), copied to each folder's models/ so plan-suite does not collect them.
cd "$(dirname "$0")/../.." && source .venv/bin/activate && export MUJOCO_GL=osmesa
for F in out/final3/box out/final3/novel out/final4/box; do mkdir -p $F/models
  cp /work/cache/val/box-learn100-s1001.npz $F/models/box-100-1001.data.npz; done
for F in out/final3/poly out/final4/poly; do mkdir -p $F/models
  cp /work/cache/val/polyflap-learn100-s1001.npz $F/models/polyflap-100-1001.data.npz; done
run() { nice -n 5 pushrs plan-suite "$@" --tasks 50 --chunk 5 --seed 0 --no-progress; }
run --suite box-planar --models learnt --out out/final3/box &
run --suite polyflap-planar --models learnt --out out/final3/poly &
run --suite novel-planar --models learnt --out out/final3/novel &
wait
others="oracle follow random friction-x0.5 friction-x2 mass-x2"
run --suite box-planar --models $others --out out/final4/box &
run --suite polyflap-planar --models $others --out out/final4/poly &
wait
