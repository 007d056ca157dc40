"""Validation ablation of the hard contact constraint and the cross-validated bandwidths
(issue 12, items 2 and 4; docs/predictor.md).

Learns from the 100-trial validation learning sets (seed 1001) and predicts the 30-trial
validation sets (seed 1002) of the same object and of the other one (Table III's transfer); no
experiment test seed is used. For every configuration it prints E (cm, mean ± s.e.m.), E per
true outcome class, outcome agreement, the finger's penetration into the predicted object
(deepest over all steps, and the mean of each trial's deepest, mm) and the rollout's cost per
step, next to ``static`` and ``follow`` from the same run.

    MUJOCO_GL=osmesa python benches/ablation_contact.py --data /work/cache/val --out results.json

``--data`` holds ``{shape}-learn100-s1001.npz`` and ``{shape}-val30-s1002.npz`` (collect them
with ``pushrs.sim.collect(shape, 100, seed=1001)`` / ``(shape, 30, seed=1002)`` and ``save``).
"""

from __future__ import annotations

import argparse
import json
import os

import pushrs
from pushrs import experiments
from pushrs.baselines import FollowPredictor
from pushrs.predictor import PredictorConfig, PushPredictor

_SILVERMAN = {"bandwidth": "silverman", "contact_constraint": "off"}
"""The default before 2026-12-16, which the switches below were measured against."""

CONFIGS: dict[str, dict] = {
    "default": {},
    "previous default (silverman, no contact constraint)": _SILVERMAN,
    "contact correct": {**_SILVERMAN, "contact_constraint": "correct"},
    "contact correct, no non-penetration": {**_SILVERMAN, "contact_constraint": "correct",
                                            "non_penetration": False},
    "contact rescore": {**_SILVERMAN, "contact_constraint": "rescore"},
    "lcv bandwidth": {"bandwidth": "lcv", "contact_constraint": "off"},
    "lcv bandwidth + contact correct": {"bandwidth": "lcv", "contact_constraint": "correct"},
    "lcv bandwidth + contact rescore": {"bandwidth": "lcv", "contact_constraint": "rescore"},
}
"""Configurations measured (changes from the default :class:`PredictorConfig`, which since
2026-12-16 is ``lcv bandwidth + contact rescore``). Those with the same ``bandwidth`` share one
fitted memory (``with_config``)."""

ROWS = (("polyflap", "polyflap"), ("box", "box"), ("box", "polyflap"), ("polyflap", "box"))


def _summary(res, n_steps: int) -> dict:
    return {"E": res.error_cm, "sem": res.error_sem_cm, "agreement": res.outcome_agreement,
            "by_outcome": res.error_by_outcome_cm, "pen_max_mm": res.penetration_max_mm,
            "pen_mean_mm": res.penetration_mean_mm, "ms_per_step": 1000 * res.seconds / n_steps}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="/work/cache/val", help="folder of the datasets")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--rows", nargs="+", default=[f"{a}->{b}" for a, b in ROWS],
                        choices=[f"{a}->{b}" for a, b in ROWS], help="learnt->predicted rows")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    load = {}
    for name in ("polyflap", "box"):
        load[name, "learn"] = pushrs.Dataset.load(
            os.path.join(args.data, f"{name}-learn100-s1001.npz"))
        load[name, "val"] = pushrs.Dataset.load(os.path.join(args.data, f"{name}-val30-s1002.npz"))
    out: dict = {}
    for learned, predicted in (r.split("->") for r in args.rows):
        learn, val = load[learned, "learn"], load[predicted, "val"]
        n_steps = sum(t.n_steps - 1 for t in val)
        row = out.setdefault(f"{learned}->{predicted}", {})
        base = {"static": PushPredictor(method="static").fit(learn),
                "follow": FollowPredictor().fit(learn)}
        res = experiments.evaluate(base, val, seed=5, progress=False)
        for m in base:
            row[m] = _summary(res[m], n_steps)
        fitted: dict = {}
        for name in args.configs:
            cfg = CONFIGS[name]
            bw = cfg.get("bandwidth", PredictorConfig.bandwidth)
            if bw not in fitted:
                fitted[bw] = PushPredictor(bandwidth=bw).fit(learn)
            model = fitted[bw].with_config(**cfg)
            res = experiments.evaluate({"poe": model}, val, seed=5, progress=False)["poe"]
            row[name] = _summary(res, n_steps)
            s = row[name]
            print(f"{learned:8s}->{predicted:8s} {name:38s} E {s['E']:.2f} ± {s['sem']:.2f} "
                  f"agree {s['agreement']:.2f} pen {s['pen_max_mm']:.1f}/{s['pen_mean_mm']:.1f} mm "
                  f"{s['ms_per_step']:.1f} ms/step", flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump(out, f, indent=1)
    print()
    print(markdown(out))


def markdown(out: dict) -> str:
    """The ablation as a Markdown table: one line per (row, configuration)."""
    lines = [("| learnt -> predicted | configuration | E (cm) | none | slide | tilt | topple "
              "| agreement | pen. max / mean (mm) | ms/step |"), "|---" * 10 + "|"]
    for row, by_cfg in out.items():
        for name, s in by_cfg.items():
            cls = [("-" if s["by_outcome"].get(k) is None else f"{s['by_outcome'][k]:.2f}")
                   for k in ("none", "slide", "tilt", "topple")]
            lines.append(f"| {row} | {name} | {s['E']:.2f} ± {s['sem']:.2f} | "
                         + " | ".join(cls)
                         + f" | {s['agreement']:.2f} | {s['pen_max_mm']:.1f} / "
                           f"{s['pen_mean_mm']:.1f} | {s['ms_per_step']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
