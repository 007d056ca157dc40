#!/bin/bash
# The paper's experiments at paper scale, seed 0, for every method that uses a learnt predictor
# and follow (not the physics rows, which do not use the predictor), two at a time, into OUT:
#   bash results/paper/rerun_learnt.sh OUT
# With the predictor's defaults of the checkout; results/paper/<change>/run.sh records a call.
set -euo pipefail
cd "$(dirname "$0")/../.." && export MUJOCO_GL=osmesa
OUT=${1:?usage: rerun_learnt.sh OUT}
M="poe poe-paper global local regression static follow"
run() { .venv/bin/pushrs experiment $1 --scale paper --seed 0 --out $OUT --methods $M \
        --workers 1 --no-progress > $OUT/$1.log 2>&1; }
mkdir -p $OUT
run table1 & run table2 & wait
run table3 & run fig6 & wait
run rod
