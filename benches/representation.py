"""Validation of the global expert's representations (docs/predictor.md, "The heading
representation").

Learns `--learn` trials of each object (seed 1001) with each representation and predicts two
validation sets (seeds 1002 and 1003, `--val` trials each); no seed of the experiments is used.
Prints, per object and representation, E (cm, mean ± s.e.m.) on each set, E per outcome class,
the outcome agreement, the heading change of the trials that turned more than 15 degrees
(predicted / true), the rollouts' wall time per step (all validation trials in one
`predict_trajectories` call, best of 3) and, against the first representation, the paired
difference of E over both sets (mean ± s.e.m., trials better / worse by more than 0.5 mm):

    MUJOCO_GL=osmesa python benches/representation.py [--learn 100] [--val 30 50] \
        [--shapes box polyflap] [--representations gravity heading] [--cache DIR]

With `--cache DIR` the collected trials are kept in DIR and read back on the next run.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from plan_rotation import heading_change_deg  # benches/, beside this script

import pushrs
from pushrs import experiments
from pushrs.predictor import PushPredictor

SEEDS = {"learn": 1001, "val": (1002, 1003)}


def trials(shape: str, n: int, seed: int, cache: str | None):
    """``n`` trials of ``shape`` of ``seed``, from ``cache`` when it has them."""
    path = os.path.join(cache, f"{shape}-{n}-s{seed}.npz") if cache else None
    if path and os.path.exists(path):
        return pushrs.Dataset.load(path)
    data = pushrs.sim.collect(shape, n, seed=seed, progress=False)
    if path:
        os.makedirs(cache, exist_ok=True)
        data.save(path)
    return data


def score(model, val) -> dict:
    """E and its breakdown on ``val``, and the turn of its turning trials."""
    res = experiments.evaluate(model, val, methods=["poe"], seed=5, progress=False)["poe"]
    shape, ts = val.shape, list(val)
    init, fingers = np.array([t.object_pose[0] for t in ts]), np.array([t.finger_pose for t in ts])
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        pred = model.predict_trajectories(shape, init, fingers, seed=5)
        times.append(time.perf_counter() - t0)
    p = np.array([heading_change_deg(x) for x in pred])
    true = np.array([heading_change_deg(t.object_pose) for t in ts])
    big = np.abs(true) > 15
    return {"E": res.error_cm, "sem": res.error_sem_cm, "per_trial": np.array(res.per_trial_cm),
            "by_outcome": res.error_by_outcome_cm, "outcome": res.outcome_agreement,
            "turn": (float(np.abs(p[big]).mean()), float(np.abs(true[big]).mean()))
            if big.any() else None,
            "ms_per_step": 1e3 * min(times) / (fingers.shape[0] * (fingers.shape[1] - 1))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learn", type=int, default=100, help="learning trials per object")
    parser.add_argument("--val", type=int, nargs=2, default=[30, 50],
                        help="trials of the two validation sets")
    parser.add_argument("--shapes", nargs="+", default=["box", "polyflap"])
    parser.add_argument("--representations", nargs="+", default=["gravity", "heading"])
    parser.add_argument("--cache", default=None, help="folder that keeps the collected trials")
    args = parser.parse_args(argv)
    for shape in args.shapes:
        learn = trials(shape, args.learn, SEEDS["learn"], args.cache)
        vals = [trials(shape, n, s, args.cache) for n, s in zip(args.val, SEEDS["val"])]
        print(f"\n{shape}:\n| representation | E val {SEEDS['val'][0]} | E val {SEEDS['val'][1]}"
              " | E by outcome | outcome agreement | turn, predicted / true (deg) | ms / step "
              "| paired difference |\n|---|---|---|---|---|---|---|---|")
        base = None
        for rep in args.representations:
            model = PushPredictor(representation=rep).fit(learn)
            s = [score(model, v) for v in vals]
            per = np.concatenate([x["per_trial"] for x in s])
            if base is None:
                base, diff = per, "-"
            else:
                d = per - base
                diff = (f"{d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(len(d)):.3f} "
                        f"({int((d < -0.05).sum())} better / {int((d > 0.05).sum())} worse)")
            by = "; ".join(f"{k} " + " / ".join("-" if x["by_outcome"].get(k) is None
                                                 else f"{x['by_outcome'][k]:.2f}" for x in s)
                           for k in ("slide", "tilt", "topple"))
            turn = ", ".join("-" if x["turn"] is None else f"{x['turn'][0]:.1f} / {x['turn'][1]:.1f}"
                             for x in s)
            print(f"| {rep} | {s[0]['E']:.2f} ± {s[0]['sem']:.2f} | {s[1]['E']:.2f} ± "
                  f"{s[1]['sem']:.2f} | {by} | {s[0]['outcome']:.0%} / {s[1]['outcome']:.0%} "
                  f"| {turn} | {s[0]['ms_per_step']:.2f} / {s[1]['ms_per_step']:.2f} | {diff} |",
                  flush=True)


if __name__ == "__main__":
    main()
