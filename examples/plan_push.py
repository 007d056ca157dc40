"""Push a box to a goal with a learned model: plan, execute in MuJoCo, replan.

The planner (the cross-entropy method over push parameters) scores candidate pushes with the
model's predictions; each chosen push is executed by the simulated arm and the next one planned
from the pose observed. Run: ``python examples/plan_push.py`` (a minute or so on 2 cores: a small
model and a small search, so the goal may not be reached; `pushrs plan-suite` measures the
defaults). Set MUJOCO_GL=osmesa and pass ``--render out.gif`` to render the run.
"""

import argparse
import math

import numpy as np

from pushrs import plan, sim
from pushrs.predictor import PushPredictor

LEARN_TRIALS = 10


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--render", metavar="PATH", help="write a PNG/GIF of the run")
    args = ap.parse_args()

    learn = sim.collect("box", LEARN_TRIALS, seed=0, workers=2, progress=False)
    model = PushPredictor().fit(learn)
    print(f"learned {model.n_samples} samples from {len(learn)} box pushes")

    # The box where the first task of the box-planar suite starts it (upright, about 33 cm in
    # front of the arm, its broad face to the arm); the goal 8 cm further out and 3 cm to the
    # left, turned by 20 degrees.
    start = np.asarray(plan.suite("box-planar", 1, seed=0)[0].start_pose)
    goal = plan.PlanarGoal(start[0] + 0.08, start[1] + 0.03,
                           float(plan.yaw_of(start)) + math.radians(20))
    result = plan.run("box", model, start, goal, max_pushes=2, seed=0, samples=8, iterations=2)
    for k, (push, plan_) in enumerate(zip(result.pushes, result.plans)):
        predicted = plan_.predicted[0][-1]
        executed = result.trials[k].object_pose[-1]
        print(f"push {k + 1}: angle {math.degrees(push.angle):.0f} deg, length "
              f"{100 * push.length:.1f} cm; predicted end {np.round(predicted[:2], 3)}, "
              f"executed {np.round(executed[:2], 3)}")
    e = result.final_error
    print(f"success {result.success} after {result.n_pushes} pushes: "
          f"{100 * e['translation']:.1f} cm, {math.degrees(e['rotation']):.0f} deg from the goal")
    if args.render:
        from pushrs.plan.render import run_frames

        run_frames(result, "box", start, out=args.render)
        print(f"wrote {args.render}")


if __name__ == "__main__":
    main()
