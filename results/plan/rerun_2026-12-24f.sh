#!/bin/bash
# The README's suite table after the conditional's default cap went from 512 to 256
# (2026-12-24, seed 0, the planner's defaults): only the learnt model uses the cap, so only its
# rows are rerun, refitted with today's defaults from the learning trials of
# rerun_2026-12-24e.sh (its OUT/<suite>/models/*.data.npz, copied; not its fitted models, which
# keep the cap they recorded), box and polyflap side by side, then novel and polyflap-tip. Then
#   python results/plan/merge_rows.py /work/cache/plancap/box /work/cache/plancap/poly \
#       /work/cache/plancap/novel /work/cache/plancap/tip results/plan
# (the first rows of a task win: the new learnt rows, the other models' from results/plan).
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=${OUT:-/work/cache/plancap}
FROM=${FROM:-/work/cache/planmax}
for s in box poly novel tip; do
    mkdir -p $OUT/$s/models
    cp $FROM/$s/models/*.data.npz $OUT/$s/models/
done
run() { .venv/bin/pushrs plan-suite "$@" --models learnt --seed 0 --no-progress; }
date -u +"start %H:%M:%S" >> $OUT.times
run --suite box-planar --tasks 50 --chunk 10 --out $OUT/box > $OUT/box.log 2>&1 &
run --suite polyflap-planar --tasks 50 --chunk 10 --out $OUT/poly > $OUT/poly.log 2>&1 &
wait
date -u +"box+poly done %H:%M:%S" >> $OUT.times
run --suite novel-planar --tasks 50 --chunk 10 --out $OUT/novel > $OUT/novel.log 2>&1 &
run --suite polyflap-tip --tasks 12 --chunk 4 --out $OUT/tip > $OUT/tip.log 2>&1 &
wait
date -u +"novel+tip done %H:%M:%S" >> $OUT.times
