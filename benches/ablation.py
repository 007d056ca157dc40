"""Validation ablation of the predictor's improvements over the paper (docs/predictor.md).

Learns from `--learn` polyflap/box trials (seed 1001) and predicts `--val` validation trials
(seed 1002); neither seed is used by the experiments, so choices made here never see the test
trials. Prints E (cm, mean ± s.e.m.) for each configuration.

    MUJOCO_GL=osmesa python benches/ablation.py --learn 100 --val 20
"""

from __future__ import annotations

import argparse

import pushrs
from pushrs import experiments
from pushrs.predictor import PAPER_CONFIG, PushPredictor

CONFIGS: dict[str, dict] = {
    "paper (PAPER_CONFIG)": dict(PAPER_CONFIG),
    "paper + non-penetration": {**PAPER_CONFIG, "non_penetration": True},
    "paper + non-penetration + moving bandwidth": {
        **PAPER_CONFIG, "non_penetration": True, "bandwidth": "silverman-moving"},
    "gravity + non-penetration (default)": {},
    "gravity + non-penetration + moving bandwidth": {"bandwidth": "silverman-moving"},
    "gravity + moving bandwidth, no non-penetration": {
        "bandwidth": "silverman-moving", "non_penetration": False},
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learn", type=int, default=100, help="learning trials per object")
    parser.add_argument("--val", type=int, default=20, help="validation trials per object")
    parser.add_argument("--shapes", nargs="+", default=["polyflap", "box"])
    args = parser.parse_args(argv)
    rows = {name: {} for name in ["static", *CONFIGS]}
    for shape in args.shapes:
        learn = pushrs.sim.collect(shape, args.learn, seed=1001, progress=False)
        val = pushrs.sim.collect(shape, args.val, seed=1002, progress=False)
        for name, cfg in CONFIGS.items():
            model = PushPredictor(**cfg).fit(learn)
            methods = ["poe", "static"] if name.endswith("(default)") else ["poe"]
            res = experiments.evaluate(model, val, methods=methods, seed=5, progress=False)
            rows[name][shape] = res["poe"]
            if "static" in res:
                rows["static"][shape] = res["static"]
            print(f"{shape:10s} {name:48s} E {res['poe'].error_cm:.2f} cm", flush=True)
    print()
    print("| configuration | " + " | ".join(args.shapes) + " |")
    print("|---|" + "---|" * len(args.shapes))
    for name, by_shape in rows.items():
        cells = [f"{by_shape[s].error_cm:.2f} ± {by_shape[s].error_sem_cm:.2f}"
                 if s in by_shape else "-" for s in args.shapes]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
