#!/bin/bash
# The engine, follow and random rows of the README's suite table rerun on this session's machine
# with today's planner (2026-12-24, seed 0, 50 tasks, the planner's defaults; the rows before were
# from the previous machine, 2026-12-16, and novel-planar's oracle from the planner branch with
# rotation_weight 1), box and polyflap side by side, then novel. These models take only the
# finger and the time step from the learning trials. Then
#   python results/plan/merge_rows.py /work/cache/planmix/box /work/cache/planeng/box \
#       /work/cache/planmix/poly /work/cache/planeng/poly /work/cache/planmix/novel \
#       /work/cache/planeng/novel results/plan
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=/work/cache/planeng
mkdir -p $OUT
run() { .venv/bin/pushrs plan-suite "$@" --tasks 50 --seed 0 --chunk 10 --no-progress; }
date -u +"start %H:%M:%S" >> $OUT.times
run --suite box-planar --models oracle friction-x0.5 friction-x2 mass-x2 follow random \
    --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --models oracle friction-x0.5 friction-x2 mass-x2 follow random \
    --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --models oracle random --out $OUT/novel > $OUT/novel.log 2>&1
date -u +"novel done %H:%M:%S" >> $OUT.times
# polyflap-tip, 12 tasks, the learnt model (mixed learning trials, as the other suites) beside the
# oracle and random pushes; merged with /work/cache/planeng/tip as well.
mkdir -p $OUT/tip/models && cp /work/cache/planmix/poly/models/polyflap-100-1001-mixed.data.npz $OUT/tip/models/
.venv/bin/pushrs plan-suite --suite polyflap-tip --models learnt oracle random --tasks 12 --seed 0 --chunk 4 --no-progress --out $OUT/tip > $OUT/tip.log 2>&1
date -u +"tip done %H:%M:%S" >> $OUT.times
