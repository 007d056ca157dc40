"""Paired per-trial comparison of `poe` between two runs of the paper's experiments, row by row:

    python results/paper/paired.py BEFORE_DIR AFTER_DIR [EXPERIMENT ...]

Each folder holds <experiment>.json files written by `pushrs experiment` (or merged from them);
the experiments default to those found in both. Prints, per row, the mean E before and after,
the paired difference ± its standard error, how many trials changed by more than 0.01 mm, the
before run's standard error and the outcome agreement before and after.
"""

import json
import os
import sys

from pushrs.validation import paired

EXPERIMENTS = ("table1", "table2", "table3", "fig6", "rod")


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        raise SystemExit(__doc__)
    before, after = argv[0], argv[1]
    names = argv[2:] or [t for t in EXPERIMENTS
                         if all(os.path.exists(os.path.join(d, f"{t}.json"))
                                for d in (before, after))]
    for t in names:
        with open(os.path.join(before, f"{t}.json")) as f:
            rows_a = json.load(f)["rows"]
        with open(os.path.join(after, f"{t}.json")) as f:
            rows_b = json.load(f)["rows"]
        for a, b in zip(rows_a, rows_b):
            ra, rb = a["results"]["poe"], b["results"]["poe"]
            pa, pb = ra["per_trial_cm"], rb["per_trial_cm"]
            d = paired(pa, pb)
            print(f"{t:6s} {a['learned']:8s} -> {a['predicted']:22s} {a['n_learning_samples']:6d}: "
                  f"{ra['error_cm']:.2f} -> {rb['error_cm']:.2f} (paired {d.mean:+.3f} ± "
                  f"{d.sem:.3f}; trials changed {d.better + d.worse}/{d.n}; "
                  f"s.e. {ra['error_sem_cm']:.2f}) agree {ra['outcome_agreement']:.2f} -> "
                  f"{rb['outcome_agreement']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
