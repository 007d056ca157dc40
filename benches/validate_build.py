"""Validation of a change that is a build, not an option (a constant of the core): the default
predictor of whichever build ``PYTHONPATH`` imports, on the validation sets of
``benches/ablation_cap.py``, per trial, saved so that two builds can be paired.

    MUJOCO_GL=osmesa PYTHONPATH=<build A> python benches/validate_build.py run A.npz \
        [--val val30-s1002,val50-s1003] [--data /work/cache/val]
    MUJOCO_GL=osmesa PYTHONPATH=<build B> python benches/validate_build.py run B.npz ...
    python benches/validate_build.py pair A.npz B.npz

``run`` fits ``PushPredictor()`` and ``follow`` on each learning set (100 trials, learn seed
1001) and evaluates both on every learnt -> predicted pair of each validation set; ``pair``
prints B minus A per pair, paired per trial, with ``follow`` beside them.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from ablation_cap import SHAPES, dataset


def run(args: argparse.Namespace) -> None:
    import pushrs
    from pushrs import baselines, experiments
    from pushrs.predictor import PushPredictor

    out: dict[str, np.ndarray] = {"core": np.array(os.path.abspath(pushrs._core.__file__))}
    for learn_shape in SHAPES:
        learn = dataset(args.data, learn_shape, "learn100-s1001")
        models = {"poe": PushPredictor().fit(learn),
                  "follow": baselines.FollowPredictor().fit(learn)}
        for tag in args.val.split(","):
            for val_shape in SHAPES:
                val = dataset(args.data, val_shape, tag)
                res = experiments.evaluate(models, val, seed=5, progress=False)
                for name, r in res.items():
                    key = f"{tag}/{learn_shape}->{val_shape}/{name}"
                    out[f"{key}/cm"] = np.asarray(r.per_trial_cm)
                    out[f"{key}/agree"] = np.array(r.outcome_agreement)
                    out[f"{key}/seconds"] = np.array(r.seconds)
                    print(f"{key:40s} E {r.error_cm:.3f} ± {r.error_sem_cm:.3f} cm  agree "
                          f"{r.outcome_agreement:.3f}  {r.seconds:.1f} s", flush=True)
    np.savez(args.out, **out)


def pair(args: argparse.Namespace) -> None:
    a, b = np.load(args.a), np.load(args.b)
    print(f"A {a['core']}\nB {b['core']}")
    for key in sorted(k[:-len("/poe/cm")] for k in a.files if k.endswith("/poe/cm")):
        pa, pb, fo = a[f"{key}/poe/cm"], b[f"{key}/poe/cm"], a[f"{key}/follow/cm"]
        d = pb - pa
        sem = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
        print(f"{key:32s} A {pa.mean():.3f}  B {pb.mean():.3f}  B - A {d.mean():+.3f} ± {sem:.3f} "
              f"cm  follow {fo.mean():.3f}  agree {float(a[f'{key}/poe/agree']):.3f} -> "
              f"{float(b[f'{key}/poe/agree']):.3f}  time {float(a[f'{key}/poe/seconds']):.1f} -> "
              f"{float(b[f'{key}/poe/seconds']):.1f} s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out")
    r.add_argument("--val", default="val30-s1002,val50-s1003")
    r.add_argument("--data", default="/work/cache/val")
    p = sub.add_parser("pair")
    p.add_argument("a")
    p.add_argument("b")
    args = parser.parse_args(argv)
    run(args) if args.cmd == "run" else pair(args)


if __name__ == "__main__":
    main()
