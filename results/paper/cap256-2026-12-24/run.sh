#!/bin/bash
# The paper's experiments at paper scale, seed 0, after the conditional's default cap went from
# 512 to 256 (2026-12-24): every method that uses a learnt predictor, and follow, two at a time
# into run/ (the physics rows do not use the predictor; merge.py takes them from the previous
# tables). Then python results/paper/cap256-2026-12-24/merge.py and
# python results/paper/cap256-2026-12-24/paired.py.
cd "$(dirname "$0")/../../.." && export MUJOCO_GL=osmesa
OUT=results/paper/cap256-2026-12-24/run
M="poe poe-paper global local regression static follow"
run() { .venv/bin/pushrs experiment $1 --scale paper --seed 0 --out $OUT --methods $M \
        --workers 1 --no-progress > $OUT/$1.log 2>&1; }
mkdir -p $OUT
run table1 & run table2 & wait
run table3 & run fig6 & wait
run rod
