"""Plan pushes with a forward model: move an object to a goal, closed loop in MuJoCo.

- `Push`: a push as a user thinks of one (contact angle round the outline at the finger's height,
  direction from the normal, length, speed); `Push.to_finger_path` gives the (T, 7) finger poses.
- Goals: `PlanarGoal` (x, y, yaw), `PoseGoal` (a full pose), `FaceGoal` (resting on a face),
  `RegionGoal` (a rectangle of the table); `as_goal`.
- `Planner(model, shape, horizon=, samples=, iterations=, seed=).plan(object_pose, goal)`: the
  cross-entropy method over push parameters, scored with the model's rollouts; `RandomPlanner`;
  both take their settings as a `PlannerConfig` or by keyword.
- `run(shape, model, start_pose, goal, max_pushes=, seed=)`: plan, execute in MuJoCo, replan.
- `planner_trial(shape, seed)`, `learning_trials(shape, n, seed=, pushes=)`: learning trials
  of the planner's own push space (alone or mixed with the paper's), what the suites learn from.
- `suite(name, n, seed)`: seeded task suites (`SUITES`, module `pushrs.plan.suites`);
  `run_suite` runs one for a model, resuming from and rewriting a results file.

See docs/plan.md.
"""

from pushrs.plan.goals import FaceGoal, PlanarGoal, PoseGoal, RegionGoal, as_goal, goal_from_dict
from pushrs.plan.learning import LEARN_PUSHES, learning_trials, planner_trial
from pushrs.plan.loop import RunResult, run
from pushrs.plan.planner import Plan, Planner, PlannerConfig, RandomPlanner
from pushrs.plan.push import Push, yaw_of
from pushrs.plan.suites import SUITES, Task, run_suite, suite, summarise

__all__ = [
    "LEARN_PUSHES",
    "SUITES",
    "FaceGoal",
    "Plan",
    "PlanarGoal",
    "Planner",
    "PlannerConfig",
    "PoseGoal",
    "Push",
    "RandomPlanner",
    "RegionGoal",
    "RunResult",
    "Task",
    "as_goal",
    "goal_from_dict",
    "learning_trials",
    "planner_trial",
    "run",
    "run_suite",
    "suite",
    "summarise",
    "yaw_of",
]
