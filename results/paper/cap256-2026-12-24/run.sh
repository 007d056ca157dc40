#!/bin/bash
# The paper's experiments after the conditional's default cap went from 512 to 256
# (2026-12-24): the learnt methods and follow into run/, then `python results/paper/merge.py
# results/paper/cap256-2026-12-24` (the physics rows from
# the previous tables, kept in before/) and
#   python results/paper/paired.py results/paper/cap256-2026-12-24/before \
#       results/paper/cap256-2026-12-24/run > results/paper/cap256-2026-12-24/paired.txt
exec bash "$(dirname "$0")/../rerun_learnt.sh" results/paper/cap256-2026-12-24/run
