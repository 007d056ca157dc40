"""Paired per-trial comparison of `poe` in this folder's run (`run/`, the cap of 192, not adopted)
against the tables with the cap of 512 (`../cap256-2026-12-24/before/`) and with 256, the default
(`../cap256-2026-12-24/run/`), row by row: python results/paper/cap192-2026-12-24/paired.py"""

import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
AFTER = os.path.join(HERE, "run")
BEFORE = {"512": os.path.join(HERE, "..", "cap256-2026-12-24", "before"),
          "256": os.path.join(HERE, "..", "cap256-2026-12-24", "run")}

for cap, before in BEFORE.items():
    print(f"## against the cap of {cap}")
    for t in ["table1", "table2", "table3", "fig6", "rod"]:
        with open(os.path.join(before, f"{t}.json")) as f:
            rows_a = json.load(f)["rows"]
        with open(os.path.join(AFTER, f"{t}.json")) as f:
            rows_b = json.load(f)["rows"]
        for a, b in zip(rows_a, rows_b):
            pa = np.array(a["results"]["poe"]["per_trial_cm"])
            pb = np.array(b["results"]["poe"]["per_trial_cm"])
            d = pb - pa
            n = len(d)
            print(f"{t:6s} {a['learned']:8s} -> {a['predicted']:22s} {a['n_learning_samples']:6d}: "
                  f"{pa.mean():.2f} -> {pb.mean():.2f} (paired {d.mean():+.3f} ± "
                  f"{d.std(ddof=1) / np.sqrt(n):.3f}; trials changed {np.sum(np.abs(d) > 1e-3)}/{n}; "
                  f"s.e. {a['results']['poe']['error_sem_cm']:.2f}) agree "
                  f"{a['results']['poe']['outcome_agreement']:.2f} -> "
                  f"{b['results']['poe']['outcome_agreement']:.2f}")
