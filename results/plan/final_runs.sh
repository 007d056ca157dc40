#!/bin/bash
# The runs behind docs/plan.md's 2026-12-16 suite table, as they were made (seed 0, default
# planner settings, the learnt and follow models from the 100 learning trials of learn seed 1001,
# /work/cache/val/<shape>-learn100-s1001.npz, copied to each folder's models/ so plan-suite
# does not collect them again). Several processes, each with its own --out folder; then
#   python results/plan/merge_rows.py out/final/*/
# merges their rows into results/plan/ and writes the CSV, JSON and plots.
cd "$(dirname "$0")/../.." && source .venv/bin/activate && export MUJOCO_GL=osmesa
F=out/final
for d in box-a box-b box-c poly-a poly-b poly-c extra; do mkdir -p $F/$d/models; done
for d in box-a box-b box-c extra; do
  cp /work/cache/val/box-learn100-s1001.npz $F/$d/models/box-100-1001.data.npz; done
for d in poly-a poly-b poly-c extra; do
  cp /work/cache/val/polyflap-learn100-s1001.npz $F/$d/models/polyflap-100-1001.data.npz; done
run() { nice -n 10 pushrs plan-suite "$@" --seed 0 --no-progress; }
# 19:25 UTC: the two planar suites, in rounds of 5 tasks per model.
run --suite box-planar --models learnt follow random --tasks 50 --chunk 5 --out $F/box-a &
run --suite polyflap-planar --models learnt follow random --tasks 50 --chunk 5 --out $F/poly-a &
# (19:25-19:37 the four physics models ran in one process per suite, in box-b and poly-b; at
# 19:37 that process was stopped and its rows copied to box-c and poly-c, and two processes per
# suite went on, resuming from the rows already there:)
run --suite box-planar --models oracle friction-x0.5 --tasks 50 --chunk 5 --out $F/box-b &
run --suite box-planar --models friction-x2 mass-x2 --tasks 50 --chunk 5 --out $F/box-c &
run --suite polyflap-planar --models oracle friction-x0.5 --tasks 50 --chunk 5 --out $F/poly-b &
run --suite polyflap-planar --models friction-x2 mass-x2 --tasks 50 --chunk 5 --out $F/poly-c &
# 19:45 UTC: the other two suites, one after the other.
(run --suite polyflap-tip --models learnt oracle random --tasks 6 --chunk 3 --out $F/extra
 run --suite novel-planar --models learnt oracle random --tasks 10 --chunk 2 --out $F/extra
 run --suite novel-planar --models learnt oracle random --tasks 20 --chunk 2 --out $F/extra
 # 20:03 UTC, extended:
 run --suite novel-planar --models learnt oracle random --tasks 40 --chunk 4 --out $F/extra
 run --suite polyflap-tip --models learnt oracle random --tasks 12 --chunk 3 --out $F/extra
 # 20:14 UTC:
 run --suite novel-planar --models learnt oracle random --tasks 50 --chunk 5 --out $F/extra) &
wait
# All had finished by 20:20 UTC: every model ran all the tasks asked for.
