#!/bin/bash
# The README's suite table after the planner's default samples went from 24 to 48 a round
# (2026-12-24, seed 0, 50 tasks, every model, the planner's defaults; the learnt model from
# the mixed learning trials, collected by plan-suite into OUT/<suite>/models/), box and
# polyflap side by side, then novel and polyflap-tip, on this session's machine. Then
#   python results/plan/merge_rows.py /work/cache/plan48/box /work/cache/plan48/poly \
#       /work/cache/plan48/novel /work/cache/plan48/tip
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=${OUT:-/work/cache/plan48}
mkdir -p $OUT
run() { .venv/bin/pushrs plan-suite "$@" --seed 0 --no-progress; }
date -u +"start %H:%M:%S" >> $OUT.times
run --suite box-planar --tasks 50 --chunk 10 --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --tasks 50 --chunk 10 --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --models learnt oracle random --tasks 50 --chunk 10 --out $OUT/novel \
    > $OUT/novel.log 2>&1 &
run --suite polyflap-tip --models learnt oracle random --tasks 12 --chunk 4 --out $OUT/tip \
    > $OUT/tip.log 2>&1 &
wait
date -u +"novel+tip done %H:%M:%S" >> $OUT.times
