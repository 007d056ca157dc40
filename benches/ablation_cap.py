"""Validation of the conditional's cap (docs/predictor.md, "The conditional's cap").

Fits today's default predictor with each ``max_samples`` cap on each learning set (100 trials,
learn seed 1001) and evaluates it, with ``follow`` beside it, on a validation set (``val30-s1002``:
30 trials of seed 1002, or ``val50-s1003``: 50 trials of seed 1003), all four learnt -> predicted
pairs, then prints each cap's paired per-trial difference from the first cap:

    MUJOCO_GL=osmesa python benches/ablation_cap.py [--caps 1024,512,256] [--val val30-s1002] \
        [--data /work/cache/val] [--json out.json]

Missing data files are collected into ``--data`` with the seeds their names give.
"""

from __future__ import annotations

import argparse
import json
import os
import re

import numpy as np

import pushrs
from pushrs import baselines, experiments, sim
from pushrs.predictor import PushPredictor

SHAPES = ("polyflap", "box")


def dataset(data: str, shape: str, tag: str) -> pushrs.Dataset:
    """``{data}/{shape}-{tag}.npz`` (tag ``learn100-s1001``, ``val30-s1002``...), collected first
    when missing."""
    path = os.path.join(data, f"{shape}-{tag}.npz")
    if not os.path.exists(path):
        m = re.fullmatch(r"[a-z]+(\d+)-s(\d+)", tag)
        if m is None:
            raise ValueError(f"val: expected a tag like val30-s1002, got {tag!r}")
        os.makedirs(data, exist_ok=True)
        sim.collect(shape, int(m.group(1)), seed=int(m.group(2)), workers=1,
                    progress=False).save(path)
    return pushrs.Dataset.load(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--caps", default="1024,512,256")
    parser.add_argument("--val", default="val30-s1002")
    parser.add_argument("--data", default="/work/cache/val")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    caps = [None if c.lower() == "none" else int(c) for c in args.caps.split(",")]
    out: dict = {}
    per_trial: dict = {}
    for learn_shape in SHAPES:
        learn = dataset(args.data, learn_shape, "learn100-s1001")
        models = {f"cap {c}": PushPredictor(max_samples=c).fit(learn) for c in caps}
        models["follow"] = baselines.FollowPredictor().fit(learn)
        for val_shape in SHAPES:
            val = dataset(args.data, val_shape, args.val)
            res = experiments.evaluate(models, val, seed=5, progress=False)
            key = f"{learn_shape}->{val_shape}"
            out[key] = {}
            for name, r in res.items():
                out[key][name] = {"E": r.error_cm, "sem": r.error_sem_cm, "seconds": r.seconds,
                                  "agree": r.outcome_agreement, "by": r.error_by_outcome_cm}
                per_trial[(key, name)] = np.asarray(r.per_trial_cm)
                print(f"{key:18s} {name:10s} E {r.error_cm:.3f} ± {r.error_sem_cm:.3f} cm  "
                      f"agree {r.outcome_agreement:.3f}  {r.seconds:.1f} s", flush=True)
    base = f"cap {caps[0]}"
    for key, row in out.items():
        for c in caps[1:]:
            d = per_trial[(key, f"cap {c}")] - per_trial[(key, base)]
            sem = float(d.std(ddof=1) / np.sqrt(len(d)))
            row[f"cap {c} - {base}"] = {"mean": float(d.mean()), "sem": sem}
            print(f"{key:18s} cap {c} - {base}: {d.mean():+.3f} ± {sem:.3f} cm")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
