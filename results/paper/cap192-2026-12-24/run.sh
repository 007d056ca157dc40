#!/bin/bash
# The paper's experiments with the conditional's cap at 192 (a trial on 2026-12-24, not adopted:
# docs/predictor.md, "The caps of 256 and 192"; run with the default set to 192): the learnt
# methods and follow into run/. paired.txt holds
#   python results/paper/paired.py results/paper/cap256-2026-12-24/before results/paper/cap192-2026-12-24/run
#   python results/paper/paired.py results/paper/cap256-2026-12-24/run results/paper/cap192-2026-12-24/run
# (against the caps of 512 and 256).
exec bash "$(dirname "$0")/../rerun_learnt.sh" results/paper/cap192-2026-12-24/run
