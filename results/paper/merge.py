"""Make results/paper/<experiment>.json and .csv (the README's tables) from a change's folder:
its rerun of every learnt method and `follow` (`FOLDER/run.sh`, into `FOLDER/run/`) and the
physics rows of the previous tables, kept in `FOLDER/before/` (copied there from
results/paper/ on the first call; the engine replays do not use the predictor: the same seeds,
trials and code give the same rows), and their plots.

    python results/paper/merge.py results/paper/cap256-2026-12-24
"""

import json
import os
import shutil
import sys

from pushrs import experiments, plots

PAPER = os.path.dirname(os.path.abspath(__file__))
HERE = os.path.abspath(sys.argv[1]) if len(sys.argv) == 2 else sys.exit(
    "usage: python results/paper/merge.py FOLDER")
BEFORE = os.path.join(HERE, "before")

for t in ["table1", "table2", "table3", "fig6", "rod"]:
    if not os.path.exists(os.path.join(BEFORE, f"{t}.json")):
        os.makedirs(BEFORE, exist_ok=True)
        for ext in ("json", "csv"):
            shutil.copy(os.path.join(PAPER, f"{t}.{ext}"), os.path.join(BEFORE, f"{t}.{ext}"))
    old = experiments.load_rows(os.path.join(BEFORE, f"{t}.json"))
    new = experiments.load_rows(os.path.join(HERE, "run", f"{t}.json"))
    assert len(old) == len(new), t
    for a, b in zip(old, new):
        assert (a.learned, a.predicted, a.n_learning_samples, a.true_outcomes) == \
            (b.learned, b.predicted, b.n_learning_samples, b.true_outcomes), t
        b.results.update({m: r for m, r in a.results.items() if m.startswith("physics-")})
    with open(os.path.join(HERE, "run", f"{t}.json")) as f:
        meta = json.load(f)["meta"]
    with open(os.path.join(BEFORE, f"{t}.json")) as f:
        old_meta = json.load(f)["meta"]
    # The date of the run that made the physics rows (the previous tables may be a merge too).
    meta["physics_rows_from"] = old_meta.get("physics_rows_from", old_meta.get("date"))
    experiments.save_rows(new, PAPER, t, meta=meta)
    if t == "fig6":
        experiments.plot_fig6(new, os.path.join(PAPER, "fig6.png"))
    plots.experiment_plots(t, new, PAPER, methods=tuple(new[0].results))
    print(t, "merged")
