#!/bin/bash
# The paper's experiments at paper scale, seed 0, with the conditional's cap at 192 (a trial on
# 2026-12-24, not adopted: docs/predictor.md, "The caps of 256 and 192"; run with the default
# set to 192): every method that uses a learnt predictor, and follow, two at a time into run/.
# Then python results/paper/cap192-2026-12-24/paired.py.
cd "$(dirname "$0")/../../.." && export MUJOCO_GL=osmesa
OUT=results/paper/cap192-2026-12-24/run
M="poe poe-paper global local regression static follow"
run() { .venv/bin/pushrs experiment $1 --scale paper --seed 0 --out $OUT --methods $M \
        --workers 1 --no-progress > $OUT/$1.log 2>&1; }
mkdir -p $OUT
run table1 & run table2 & wait
run table3 & run fig6 & wait
run rod
