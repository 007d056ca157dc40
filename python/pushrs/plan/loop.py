"""The closed loop: plan a push, execute it in MuJoCo with the arm, observe, replan.

Each chosen push runs through `pushrs.sim.simulate_push` as the trials do (IK on the commanded
fingertip path, servos with their lag fed forward), from the object's observed pose, and lasts
the push plus `EXECUTE_SETTLE` seconds so the object comes to rest before it is observed again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pushrs._check import check_count, check_pose
from pushrs.data import Trial
from pushrs.plan.goals import Goal, as_goal
from pushrs.plan.planner import (
    DEFAULT_DT,
    DEFAULT_ITERATIONS,
    DEFAULT_SAMPLES,
    INVALID_COST,
    Plan,
    Planner,
    RandomPlanner,
)
from pushrs.plan.push import APPROACH, REACH, Push
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import PhysicsParams
from pushrs.sim.trials import TrialConfig, simulate_push
from pushrs.sim.world import World

__all__ = ["EXECUTE_SETTLE", "RunResult", "run"]

#: Seconds simulated after the finger stops, so the executed object is at rest when observed
#: (longer than the planner's `SETTLE_TIME`: a toppling object may take a second to land).
EXECUTE_SETTLE = 1.5


@dataclass
class RunResult:
    """What a closed-loop run did.

    Attributes:
        success: whether the goal was reached within the pushes allowed.
        pushes: the executed `Push` list (in order).
        plans: the `Plan` behind each executed push.
        trials: the executed pushes as `pushrs.Trial`s (finger and object poses every dt).
        object_pose: (N, 7) the executed object trajectory, all pushes one after the other.
        finger_pose: (N, 7) the finger's, likewise.
        final_pose: (7,) the object's pose at the end.
        final_error: the goal's `error` of the final pose (translation m, rotation rad).
        best_pose: (7,) the observed pose of lowest goal cost (the start included).
        best_error: its `error`.
        planning_seconds: wall time of each plan.
        skipped: plans that found no push to execute (no valid candidate, or IK failed).
        goal: the goal.
    """

    success: bool
    pushes: list[Push]
    plans: list[Plan]
    trials: list[Trial]
    object_pose: np.ndarray
    finger_pose: np.ndarray
    final_pose: np.ndarray
    final_error: dict[str, float]
    best_pose: np.ndarray
    best_error: dict[str, float]
    planning_seconds: list[float] = field(default_factory=list)
    skipped: int = 0
    goal: Goal | None = None

    @property
    def n_pushes(self) -> int:
        return len(self.pushes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no trajectories)."""
        return {
            "success": self.success, "pushes": [p.to_dict() for p in self.pushes],
            "n_pushes": self.n_pushes, "final_pose": self.final_pose.tolist(),
            "final_error": self.final_error, "best_pose": self.best_pose.tolist(),
            "best_error": self.best_error, "planning_seconds": self.planning_seconds,
            "skipped": self.skipped, "goal": None if self.goal is None else self.goal.to_dict(),
        }


def _planner(model: Any, shape: Shape, seed: int, dt: float, **options: Any):
    if isinstance(model, str):
        if model != "random":
            raise ValueError(f"model: expected a model with predict_trajectory or 'random', "
                             f"got {model!r}")
        return RandomPlanner(shape, dt=dt, seed=seed)
    return Planner(model, shape, dt=dt, seed=seed, **options)


#: Largest `max_pushes` of `run` (each push is a plan and a simulated push).
MAX_PUSHES = 1_000


def run(
    shape: Shape | str,
    model: Any,
    start_pose: Any,
    goal: Any,
    *,
    max_pushes: int = 8,
    seed: int = 0,
    horizon: int = 1,
    samples: int = DEFAULT_SAMPLES,
    iterations: int = DEFAULT_ITERATIONS,
    dt: float = DEFAULT_DT,
    physics: PhysicsParams | None = None,
    world: World | None = None,
    adapt: Any = None,
    **planner_options: Any,
) -> RunResult:
    """Push the object from `start_pose` to `goal`, replanning after every executed push.

    Args:
        shape: the object (or a preset name).
        model: the forward model behind the `Planner` (anything with `predict_trajectory`), or
            "random" for random pushes (`RandomPlanner`).
        start_pose: (7,) the object's pose at rest on the table.
        goal: a goal (`pushrs.plan.goals`) or what `as_goal` takes ((x, y, yaw) radians, a pose).
        max_pushes: pushes allowed (plans that find nothing to execute count too).
        seed: seeds the planner; the same seed gives the same pushes and trajectory.
        horizon, samples, iterations: the `Planner`'s; only the first push of a plan is executed.
        dt: sampling interval of paths and recordings (s).
        physics: the simulated world's parameters (default `PhysicsParams()`).
        adapt: the learning trials of a memory-based `model` (a `pushrs.Dataset` or trials):
            after every executed push the planner's model is refitted on them and the pushes
            executed so far (a new model with the same settings; `model` is left alone), so it
            learns online from what it sees. None (default): the model stays as given.
        world: a `World` of this shape to reuse.
        **planner_options: the `Planner`'s other settings (search, threads, rollout_settle,
            length_scale, length_margin, length_turn, motion_weight, early_stop, cost,
            rotation_weight, rollout_seeds: `PlannerConfig`); ignored for random pushes.

    Returns:
        A `RunResult`; `success` False with the best pose reached when `max_pushes` run out.

    Raises:
        ValueError: before any simulation, for a malformed pose or goal, a goal off the table or
            out of the arm's reach, a start out of reach, bad settings, or a `model` learnt with
            another pusher than the world's arm pushes with (naming both).
        SimulationError: if the simulation diverges.
    """
    shape = as_shape(shape)
    pose = check_pose("start_pose", start_pose)
    goal = as_goal(goal)
    goal.check(shape)
    max_pushes = check_count("max_pushes", max_pushes, MAX_PUSHES)
    r = float(np.hypot(*pose[:2]))
    if not REACH[0] <= r <= REACH[1]:
        raise ValueError(f"start_pose: the object is {r:.3f} m from the arm's base, out of its "
                         f"reach ({REACH[0]:.2f} to {REACH[1]:.2f} m)")
    base_trials = None
    if adapt is not None:
        if isinstance(model, str) or not callable(getattr(model, "fit", None)) \
                or not hasattr(model, "config"):
            raise ValueError("adapt: needs a memory-based model with fit and config "
                             "(a PushPredictor)")
        base_trials = list(adapt)
        if not base_trials:
            raise ValueError("adapt: expected learning trials, got none")
    planner = _planner(model, shape, int(np.random.SeedSequence(seed).generate_state(1)[0]), dt,
                       horizon=horizon, samples=samples, iterations=iterations,
                       **planner_options)
    world = world or World(shape, physics)
    if not isinstance(model, str):  # the arm pushes with the world's pusher
        from pushrs._contract import check_pusher

        check_pusher(model, world.pusher, "model: the planner's arm")
    pushes: list[Push] = []
    plans: list[Plan] = []
    trials: list[Trial] = []
    seconds: list[float] = []
    skipped = 0
    best_pose, best_cost = pose, float(goal.cost(pose)[0])
    for _ in range(max_pushes):
        if goal.reached(pose):
            break
        plan = planner.plan(pose, goal)
        seconds.append(plan.seconds)
        if not plan.pushes or plan.cost >= INVALID_COST:
            skipped += 1
            continue
        push = plan.pushes[0]
        line = push.finger_line(shape, pose, world.physics.finger_radius)
        if line is None:  # cannot happen for a valid plan; guard against a changed world
            skipped += 1
            continue
        duration = (APPROACH + push.length) / push.speed + EXECUTE_SETTLE
        n = math.ceil(duration / dt - 1e-9)
        config = TrialConfig(duration=round(n * dt, 9), sample_dt=dt)
        try:
            trial = simulate_push(shape, pose, line, config=config, world=world, seed=seed)
        except ValueError:  # the IK left the arm's reach on this path
            skipped += 1
            continue
        pushes.append(push)
        plans.append(plan)
        trials.append(trial)
        if base_trials is not None:
            refit = type(model)(**dataclasses.asdict(model.config)).fit([*base_trials, *trials])
            planner.set_model(refit)
        pose = trial.object_pose[-1].copy()
        c = float(goal.cost(pose)[0])
        if c < best_cost:
            best_pose, best_cost = pose, c
    if trials:
        obj = np.concatenate([t.object_pose for t in trials])
        fin = np.concatenate([t.finger_pose for t in trials])
    else:
        obj = pose[None].copy()
        fin = np.zeros((0, 7))
    return RunResult(
        success=goal.reached(pose), pushes=pushes, plans=plans, trials=trials,
        object_pose=obj, finger_pose=fin, final_pose=pose, final_error=goal.error(pose),
        best_pose=best_pose, best_error=goal.error(best_pose), planning_seconds=seconds,
        skipped=skipped, goal=goal,
    )

