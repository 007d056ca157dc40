"""Learn how a polyflap moves when pushed, then predict pushes of a skewed polyflap.

The predictor has never seen the skewed shape: it transfers what it learned through the local
contact expert (Kopicki et al., Table I). Run: ``python examples/learn_and_predict.py``
(about 30 s on 2 cores). Set MUJOCO_GL=osmesa and pass ``--render out.gif`` to also render the
first prediction against the simulation.
"""

import argparse

from pushrs import metrics, outcomes, sim
from pushrs.predictor import PushPredictor

LEARN_TRIALS = 20
TEST_TRIALS = 4


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--render", metavar="PATH", help="write a PNG/GIF of the first test trial")
    args = ap.parse_args()

    learn = sim.collect("polyflap", LEARN_TRIALS, seed=0, workers=2, progress=False)
    model = PushPredictor().fit(learn)
    print(f"learned {model.n_samples} samples from {len(learn)} polyflap pushes")

    test = sim.collect("polyflap-skewed-30", TEST_TRIALS, seed=1, workers=2, progress=False)
    static = model.with_config(method="static")
    errors = []
    for k, trial in enumerate(test):
        pred = model.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose,
                                        seed=k)
        still = static.predict_trajectory(trial.shape, trial.object_pose[0], trial.finger_pose)
        e = metrics.trajectory_error(trial.shape, trial.object_pose, pred)
        e0 = metrics.trajectory_error(trial.shape, trial.object_pose, still)
        errors.append((e, e0))
        print(f"skewed polyflap trial {k} ({outcomes.classify(trial.object_pose)}): "
              f"E = {e * 100:.2f} cm (an object that never moves: {e0 * 100:.2f} cm)")
        if args.render and k == 0:
            from pushrs import render

            render.trial(trial, pred, out=args.render, stride=2)
            print(f"wrote {args.render}")
    e, e0 = (sum(v) / len(v) * 100 for v in zip(*errors))
    print(f"mean E over {len(errors)} trials: {e:.2f} cm (never moves: {e0:.2f} cm)")


if __name__ == "__main__":  # collect's worker processes re-import this file
    main()
