"""Validation of ``warm_start`` (docs/predictor.md, "Warm starts of the Newton search").

Fits today's default predictor on each learning set (``/work/cache/val``, 100 trials, seed 1001)
and evaluates it, its ``warm_start="seed"`` and ``"few"`` variants and ``follow`` on each
validation set (30 trials, seed 1002), all four learnt -> predicted pairs, in one run:

    MUJOCO_GL=osmesa python benches/warm_start.py [--data /work/cache/val] [--json out.json]
"""

from __future__ import annotations

import argparse
import json

import pushrs
from pushrs import baselines, experiments
from pushrs.predictor import PushPredictor

SHAPES = ("polyflap", "box")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="/work/cache/val")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    out: dict = {}
    for learn_shape in SHAPES:
        learn = pushrs.Dataset.load(f"{args.data}/{learn_shape}-learn100-s1001.npz")
        base = PushPredictor().fit(learn)
        follow = baselines.FollowPredictor().fit(learn)
        for val_shape in SHAPES:
            val = pushrs.Dataset.load(f"{args.data}/{val_shape}-val30-s1002.npz")
            models = {"default": base, "warm-seed": base.with_config(warm_start="seed"),
                      "warm-few": base.with_config(warm_start="few"), "follow": follow}
            res = experiments.evaluate(models, val, seed=5, progress=False)
            key = f"{learn_shape}->{val_shape}"
            out[key] = {}
            for name, r in res.items():
                out[key][name] = {"E": r.error_cm, "sem": r.error_sem_cm,
                                  "agree": r.outcome_agreement, "by": r.error_by_outcome_cm}
                print(f"{key:18s} {name:10s} E {r.error_cm:.3f} ± {r.error_sem_cm:.3f} cm  "
                      f"agree {r.outcome_agreement:.3f}  by {r.error_by_outcome_cm}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
