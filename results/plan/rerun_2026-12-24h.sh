#!/bin/bash
# The learnt rows after the Newton search's coarse climb began to sum its kernel moments in f32
# (2026-12-24): as rerun_2026-12-24f.sh (refitted from the learning trials of
# rerun_2026-12-24e.sh), into /work/cache/planf32, not merged into results/plan (the same
# outcomes on 160 of the 162 tasks; the learnt rows' files are copied to
# results/plan/f32coarse-2026-12-24/).
OUT=/work/cache/planf32 exec bash "$(dirname "$0")/rerun_2026-12-24f.sh"
