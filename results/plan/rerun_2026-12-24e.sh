#!/bin/bash
# The README's suite table after the planner's default cost went from "sum" to "max" (with 48
# samples a round; 2026-12-24, seed 0, 50 tasks, every model, the planner's defaults): the runs
# of rerun_2026-12-24d.sh, on the code of that change, into /work/cache/planmax. Then
#   python results/plan/merge_rows.py /work/cache/planmax/box /work/cache/planmax/poly \
#       /work/cache/planmax/novel /work/cache/planmax/tip
OUT=/work/cache/planmax exec bash "$(dirname "$0")/rerun_2026-12-24d.sh"
