#!/bin/bash
# The learnt rows with the conditional's cap at 192 (a trial on 2026-12-24, not adopted:
# docs/plan.md; run with the default set to 192): as rerun_2026-12-24f.sh (only the learnt
# model uses the cap; refitted from the learning trials of rerun_2026-12-24e.sh), into
# /work/cache/plancap192, not merged into results/plan (the learnt rows' files are copied to
# results/plan/cap192-2026-12-24/).
OUT=/work/cache/plancap192 exec bash "$(dirname "$0")/rerun_2026-12-24f.sh"
