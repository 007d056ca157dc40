"""Prediction error of planner-style pushes for models learnt from the paper's trials and from the
mixed learning trials (docs/plan.md, "Learning trials for planning").

The start poses of the planar suite's validation tasks (seeds 101 and 102, 20 tasks each), two
random planner pushes each (`pushrs.plan.push.random_push`, seed 7), executed in MuJoCo; each
model rolls the executed finger path out, and its final pose is compared with MuJoCo's.

    python results/plan/learning_errors.py box --cache /work/cache/learn
"""

import argparse
import math
import os

import numpy as np

import pushrs
from pushrs import plan, sim
from pushrs.plan import push as P
from pushrs.plan.learning import learning_trials
from pushrs.plan.loop import EXECUTE_SETTLE
from pushrs.plan.suites import LEARN_SEED


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _trials(shape, kind, cache):
    path = None if cache is None else os.path.join(cache, f"{shape}-100-{LEARN_SEED}-{kind}.npz")
    if path and os.path.exists(path):
        return pushrs.Dataset.load(path)
    data = learning_trials(shape, 100, seed=LEARN_SEED, pushes=kind, progress=False)
    if path:
        os.makedirs(cache, exist_ok=True)
        data.save(path)
    return data


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("shape", choices=["box", "polyflap"])
    p.add_argument("--cache", default=None, help="folder for the learning trials")
    args = p.parse_args()
    shape = args.shape
    models = {kind: pushrs.PushPredictor().fit(_trials(shape, kind, args.cache))
              for kind in ("random", "mixed")}
    rng = np.random.default_rng(7)
    world = sim.World(shape)
    err = {k: [] for k in models}
    yaw = {k: [] for k in models}
    turned = []
    for seed in (101, 102):
        for task in plan.suite(f"{shape}-planar", 20, seed):
            pose = np.asarray(task.start_pose)
            for _ in range(2):
                push, line = P.random_push(shape, pose, rng)
                n = math.ceil(((P.APPROACH + push.length) / push.speed + EXECUTE_SETTLE) / 0.1
                              - 1e-9)
                config = sim.TrialConfig(duration=round(n * 0.1, 9), sample_dt=0.1)
                trial = sim.simulate_push(shape, pose, line, config=config, world=world)
                true = trial.object_pose[-1]
                turned.append(abs(_wrap(float(P.yaw_of(true) - P.yaw_of(pose)))))
                for kind, model in models.items():
                    pred = model.predict_trajectory(shape, pose, trial.finger_pose)[-1]
                    err[kind].append(100 * np.linalg.norm(pred[:2] - true[:2]))
                    yaw[kind].append(math.degrees(abs(_wrap(float(P.yaw_of(pred)
                                                                   - P.yaw_of(true))))))
    big = np.degrees(turned) > 10
    for kind in models:
        e, y = np.array(err[kind]), np.array(yaw[kind])
        print(f"{shape} {kind:6s} translation {e.mean():.2f} cm (median {np.median(e):.2f}), "
              f"heading {y.mean():.1f} deg (median {np.median(y):.1f}); on the {big.sum()} "
              f"pushes that turned it > 10 deg: heading {y[big].mean():.1f} deg")
    d = np.array(err["mixed"]) - np.array(err["random"])
    dy = np.array(yaw["mixed"]) - np.array(yaw["random"])
    se = math.sqrt(len(d))
    print(f"{shape} mixed - random, paired over {len(d)} pushes: translation {d.mean():+.2f} "
          f"+- {d.std() / se:.2f} cm, heading {dy.mean():+.1f} +- {dy.std() / se:.1f} deg")


if __name__ == "__main__":
    main()
