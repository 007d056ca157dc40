#!/bin/bash
# Reproduce the planning suites of docs/results.md (seed 0, every suite, the planner's and the
# predictor's defaults), two suites at a time, and print their table.
#
#   bash results/plan/reproduce.sh [--cache DIR] [--update]
#
# Each suite runs in DIR/plan/<suite> (DIR: --cache, else $PUSHRS_CACHE, else
# ${XDG_CACHE_HOME:-~/.cache}/pushrs), where plan-suite keeps its learning trials and models and
# resumes an interrupted run. --update copies the summaries into results/plan/.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
CACHE="${PUSHRS_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/pushrs}"
UPDATE=0
while [ $# -gt 0 ]; do
    case "$1" in
        --cache) CACHE="${2:?--cache needs a folder}"; shift 2 ;;
        --update) UPDATE=1; shift ;;
        *) echo "usage: reproduce.sh [--cache DIR] [--update]" >&2; exit 2 ;;
    esac
done
OUT="$CACHE/plan"
mkdir -p "$OUT/summary"
export MUJOCO_GL="${MUJOCO_GL:-osmesa}"
run() {
    local suite="$1"; shift
    pushrs plan-suite --suite "$suite" --seed 0 --no-progress --out "$OUT/$suite" "$@" \
        > "$OUT/$suite.log" 2>&1
}
run box-planar --tasks 50 --chunk 10 & run polyflap-planar --tasks 50 --chunk 10 & wait
run novel-planar --models learnt oracle random --tasks 50 --chunk 10 &
run polyflap-tip --models learnt oracle random --tasks 12 --chunk 4 & wait
for suite in box-planar polyflap-planar novel-planar polyflap-tip; do
    cp "$OUT/$suite/$suite"{.csv,.json,.png,-rows.json} "$OUT/summary/"
done
python3 "$HERE/../paper/readme_tables.py" --readme --plan "$OUT/summary" | sed -n '/#### Planning/,$p'
if [ "$UPDATE" = 1 ]; then
    cp "$OUT/summary"/* "$HERE/"
fi
