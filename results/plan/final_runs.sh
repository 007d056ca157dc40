#!/bin/bash
# usage: final.sh OPTS...   (planner options for every run)
cd /work/wt/planner && source .venv/bin/activate && export MUJOCO_GL=osmesa
OPTS="$*"
F=out/final
for d in box-a box-b poly-a poly-b; do mkdir -p $F/$d/models; done
for d in box-a box-b; do cp /work/cache/val/box-learn100-s1001.npz $F/$d/models/box-100-1001.data.npz; done
for d in poly-a poly-b; do cp /work/cache/val/polyflap-learn100-s1001.npz $F/$d/models/polyflap-100-1001.data.npz; done
run() { nice -n 10 pushrs plan-suite "$@" --seed 0 --chunk 5 --no-progress $OPTS; }
(run --suite box-planar --models learnt follow random --tasks 50 --out $F/box-a > $F/box-a.log 2>&1;
 run --suite novel-planar --models learnt oracle random --tasks 20 --out $F/box-a >> $F/box-a.log 2>&1) &
(run --suite polyflap-planar --models learnt follow random --tasks 50 --out $F/poly-a > $F/poly-a.log 2>&1;
 run --suite polyflap-tip --models learnt oracle random --tasks 10 --out $F/poly-a >> $F/poly-a.log 2>&1) &
(run --suite box-planar --models oracle friction-x0.5 friction-x2 mass-x2 --tasks 50 --out $F/box-b > $F/box-b.log 2>&1) &
(run --suite polyflap-planar --models oracle friction-x0.5 friction-x2 mass-x2 --tasks 50 --out $F/poly-b > $F/poly-b.log 2>&1) &
wait
