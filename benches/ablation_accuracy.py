"""Validation ablation of issue 12's memory of motion and table-contact expert (docs/predictor.md).

Learns on the pre-collected validation learning sets (100 trials, seed 1001) and predicts the
30 validation trials (seed 1002) of the same object and of the other one (Table III's transfer),
with ``experiments.evaluate(..., seed=5)``. Prints, per learnt -> predicted pair and
configuration, E (cm, mean ± s.e.m.), E per true outcome class (none / slide / tilt / topple),
outcome agreement and the cost per predicted step, next to ``follow`` and ``static`` (and any
other baseline of ``experiments.METHODS`` named in ``--baselines``, e.g. ``physics-mass-x2``).
Results are also written as JSON (``--out``), one entry per row, so that a long run can be
resumed row by row (``--resume``).

    MUJOCO_GL=osmesa python benches/ablation_accuracy.py --out /tmp/ablation.json

``--timing N`` instead times the rollouts of the first N validation trials of each pair under
each configuration, the configurations interleaved and repeated (``--repeats``) so that a load
that changes during the run hits them alike; it prints the fastest ms per predicted step.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import pushrs
from pushrs import experiments
from pushrs.predictor import PushPredictor

VAL = "/work/cache/val"

CONFIGS: dict[str, dict] = {
    "default": {},
    "memory=global": {"memory": "global"},
    "memory=expert": {"memory": "expert"},
    "table_expert": {"table_expert": True},
    "memory=expert + table_expert": {"memory": "expert", "table_expert": True},
}

BASELINES = ("follow", "static")

PAIRS = (("polyflap", "polyflap"), ("box", "box"), ("box", "polyflap"), ("polyflap", "box"))


def _row(res) -> dict:
    return {"E": res.error_cm, "sem": res.error_sem_cm, "agreement": res.outcome_agreement,
            "by_outcome": res.error_by_outcome_cm, "seconds": res.seconds,
            "per_trial_cm": res.per_trial_cm}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--pairs", nargs="+", default=[f"{a}:{b}" for a, b in PAIRS],
                        help="learnt:predicted object pairs")
    parser.add_argument("--baselines", nargs="*", default=list(BASELINES))
    parser.add_argument("--val", type=int, default=30, help="validation trials (first n)")
    parser.add_argument("--data", default=VAL, help="folder of the validation datasets")
    parser.add_argument("--out", default="ablation_accuracy.json")
    parser.add_argument("--resume", action="store_true", help="skip rows already in --out")
    parser.add_argument("--timing", type=int, default=0,
                        help="time the rollouts of this many trials instead of scoring")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if args.timing:
        return timing(args)
    rows: dict = {}
    if args.resume and os.path.exists(args.out):
        with open(args.out) as f:
            rows = json.load(f)
    for pair in args.pairs:
        learnt, predicted = pair.split(":")
        learn = pushrs.Dataset.load(f"{args.data}/{learnt}-learn100-s1001.npz")
        val = pushrs.Dataset.load(f"{args.data}/{predicted}-val30-s1002.npz")
        trials = list(val)[: args.val]
        val = pushrs.Dataset(trials) if len(trials) < len(val) else val
        steps = sum(len(t.finger_pose) - 1 for t in trials)
        todo = [(n, CONFIGS[n]) for n in args.configs] + [(b, None) for b in args.baselines]
        for name, cfg in todo:
            key = f"{pair} {name}"
            if key in rows:
                continue
            t0 = time.perf_counter()
            if cfg is None:
                models = experiments.predictors(learn, methods=[name])
            else:
                models = {"poe": PushPredictor(**cfg).fit(learn)}
            fit_s = time.perf_counter() - t0
            res = next(iter(experiments.evaluate(models, val, seed=5, progress=False).values()))
            rows[key] = {**_row(res), "fit_seconds": fit_s, "ms_per_step":
                         1000 * res.seconds / steps}
            by = " / ".join("-" if v is None else f"{v:.2f}" for v in res.error_by_outcome_cm.values())
            print(f"{pair:18s} {name:32s} E {res.error_cm:.2f} ± {res.error_sem_cm:.2f}  "
                  f"[{by}]  agree {res.outcome_agreement:.0%}  "
                  f"{rows[key]['ms_per_step']:.1f} ms/step", flush=True)
            with open(args.out, "w") as f:
                json.dump(rows, f, indent=1)
    print()
    print("| learnt -> predicted | configuration | E (cm) | none / slide / tilt / topple | "
          "outcome agreement | ms / step |")
    print("|---|---|---|---|---|---|")
    for key, r in rows.items():
        pair, name = key.split(" ", 1)
        by = " / ".join("-" if v is None else f"{v:.2f}" for v in r["by_outcome"].values())
        print(f"| {pair.replace(':', ' -> ')} | {name} | {r['E']:.2f} ± {r['sem']:.2f} | {by} | "
              f"{r['agreement']:.0%} | {r['ms_per_step']:.1f} |")


def timing(args) -> None:
    """Fastest ms per predicted step of each configuration (interleaved repeats)."""
    for pair in args.pairs:
        learnt, predicted = pair.split(":")
        learn = pushrs.Dataset.load(f"{args.data}/{learnt}-learn100-s1001.npz")
        trials = list(pushrs.Dataset.load(f"{args.data}/{predicted}-val30-s1002.npz"))
        trials = trials[: args.timing]
        init = np.array([t.object_pose[0] for t in trials])
        fing = np.array([t.finger_pose for t in trials])
        steps = len(trials) * (fing.shape[1] - 1)
        models = {n: PushPredictor(**CONFIGS[n]).fit(learn) for n in args.configs}
        best = {n: np.inf for n in models}
        for _ in range(args.repeats):
            for name, model in models.items():
                t0 = time.perf_counter()
                model.predict_trajectories(trials[0].shape, init, fing, seed=5)
                best[name] = min(best[name], time.perf_counter() - t0)
        base = best[args.configs[0]]
        for name, sec in best.items():
            print(f"{pair:18s} {name:32s} {1000 * sec / steps:7.2f} ms/step  "
                  f"x{sec / base:.2f} of {args.configs[0]}", flush=True)


if __name__ == "__main__":
    main()
