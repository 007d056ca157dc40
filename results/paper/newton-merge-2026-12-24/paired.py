"""Paired per-trial comparison of `poe` in this folder's rerun against results/paper/ (the README's
tables), row by row: python results/paper/newton-merge-2026-12-24/paired.py"""

import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
# The README's tables then; results/paper/ holds later ones since the cap of 256.
BEFORE = os.path.join(HERE, "..", "cap256-2026-12-24", "before")

for t in ["table1", "table2", "table3", "fig6"]:
    with open(os.path.join(BEFORE, f"{t}.json")) as f:
        rows_a = json.load(f)["rows"]
    with open(os.path.join(HERE, f"{t}.json")) as f:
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
