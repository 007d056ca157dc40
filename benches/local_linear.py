"""Validation of the local linear conditional (docs/predictor.md, "Local linear conditionals").

Learns `--learn` trials of each object (seed 1001), then for every setting (`--ridges`) predicts the
validation sets (seeds 1002 and 1003, `--val` trials each) of both objects (both learnt ->
predicted pairs), and prints E (cm, mean ± s.e.m.) per set, E per outcome class, the outcome
agreement, and the paired difference from the first setting over both sets. With `--plan`,
it also runs the planner's validation suites (box-planar and polyflap-planar, suite seeds
101-103, 20 tasks each) with the learnt model of each setting. No seed of the experiments or
of the reported suites is used:

    MUJOCO_GL=osmesa python benches/local_linear.py [--learn 100] [--val 30 50] \
        [--ridges none 1 1:1] [--pairs polyflap:polyflap box:box polyflap:box \
        box:polyflap] [--plan] [--cache DIR]

A setting is `none` (the paper's local constant conditionals), one prior weight for the global
expert (`1`, the predictor's `local_linear`), or `G:L` for the global and the local expert
(`none:1`: the local expert only).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from representation import trials  # benches/, beside this script

from pushrs import _core, experiments
from pushrs.predictor import PushPredictor

SEEDS = {"learn": 1001, "val": (1002, 1003), "plan": (101, 102, 103)}


def model_for(base: PushPredictor, setting: str) -> PushPredictor:
    """``base`` (fitted) with the setting ``setting``; ``G:L`` replaces the cached product of a
    copy by one with a prior weight per expert (the predictor's setting has the global's only)."""
    parse = lambda v: None if v == "none" else float(v)
    if ":" not in setting:
        return base.with_config(local_linear=parse(setting))
    m = base.with_config(local_linear=None)
    dims = m._product("poe").cond_dims
    m._poe["poe"] = _core.ProductOfExperts(m._experts(), dims, local_linear=[
        parse(v) for v in setting.split(":")])
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learn", type=int, default=100)
    ap.add_argument("--val", type=int, nargs=2, default=(30, 50))
    ap.add_argument("--ridges", nargs="+", default=["none", "1"])
    ap.add_argument("--pairs", nargs="+",
                    default=["polyflap:polyflap", "box:box", "polyflap:box", "box:polyflap"])
    ap.add_argument("--plan", action="store_true")
    ap.add_argument("--cache", default=None)
    a = ap.parse_args()
    learnt = {}
    for pair in a.pairs:
        src, dst = pair.split(":")
        if src not in learnt:
            learnt[src] = PushPredictor().fit(trials(src, a.learn, SEEDS["learn"], a.cache))
        vals = [trials(dst, n, s, a.cache) for n, s in zip(a.val, SEEDS["val"])]
        first = None
        for setting in a.ridges:
            m = model_for(learnt[src], setting)
            t0 = time.perf_counter()
            per, cells = [], []
            for s, val in zip(SEEDS["val"], vals):
                r = experiments.evaluate({"poe": m}, val, seed=5, progress=False)["poe"]
                per.append(np.asarray(r.per_trial_cm))
                cls = ", ".join(f"{k} {v:.2f}" for k, v in r.error_by_outcome_cm.items()
                                if v is not None)
                cells.append(f"{s}: {r.error_cm:.3f} ± {r.error_sem_cm:.3f} "
                             f"({100 * r.outcome_agreement:.0f}%; {cls})")
            per = np.concatenate(per)
            first = per if first is None else first
            d = per - first
            print(f"{src} -> {dst}  {setting:>10}  " + "  ".join(cells)
                  + f"  paired {d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(len(d)):.3f}"
                  + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    if a.plan:
        from pushrs.plan.suites import run_suite

        for suite, shape in (("box-planar", "box"), ("polyflap-planar", "polyflap")):
            if shape not in learnt:
                learnt[shape] = PushPredictor().fit(trials(shape, a.learn, SEEDS["learn"],
                                                           a.cache))
            for setting in a.ridges:
                m = model_for(learnt[shape], setting)
                ok = [r["success"] for s in SEEDS["plan"]
                      for r in run_suite(suite, m, model_name=setting, n=20, seed=s)]
                print(f"plan {suite} {setting:>10}: {sum(ok)} of {len(ok)} "
                      f"({100 * np.mean(ok):.0f}%)", flush=True)


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
