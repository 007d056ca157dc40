#!/bin/bash
# Reproduce the paper's experiments of docs/results.md (Tables I-III, Fig. 6, the rod) at paper
# scale, seed 0, two at a time, and compare them with the checked-in results, trial by trial.
#
#   bash results/paper/reproduce.sh [--cache DIR] [--update]
#
# The run's JSON, CSV, plots and logs go to DIR/paper (DIR: --cache, else $PUSHRS_CACHE, else
# ${XDG_CACHE_HOME:-~/.cache}/pushrs). --update then copies them into results/paper/ and prints
# the README's and docs/results.md's tables from them.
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
OUT="$CACHE/paper"
mkdir -p "$OUT"
export MUJOCO_GL="${MUJOCO_GL:-osmesa}"
run() {
    local name="$1"; shift
    pushrs experiment "$name" --scale paper --seed 0 --out "$OUT" --no-progress "$@" \
        > "$OUT/$name.log" 2>&1
}
run table1 & run table2 & wait
run table3 & run fig6 --methods poe poe-paper global local regression static follow & wait
run rod
python3 "$HERE/paired.py" "$HERE" "$OUT"
if [ "$UPDATE" = 1 ]; then
    for name in table1 table2 table3 fig6 rod; do
        cp "$OUT/$name".{csv,json} "$HERE/"
    done
    cp "$OUT"/*.png "$HERE/"
    python3 "$HERE/readme_tables.py" --readme
    python3 "$HERE/readme_tables.py" --results
fi
