"""Seeded task suites for the planner, and a runner that resumes and saves as it goes.

`suite(name, n, seed)` gives n `Task`s (prefix-stable: the first k tasks do not depend on n):

- ``box-planar``: the box, upright, moved 10-20 cm to a goal (x, y, yaw) within 2 cm and 15
  degrees, at most 8 pushes; the heading changes by up to `YAW_CHANGE_DEG`;
- ``polyflap-planar``: the same for the polyflap;
- ``polyflap-tip``: the polyflap standing on its two edges made to rest on one of its flaps
  (`FaceGoal`, 20 degrees), at most 4 pushes;
- ``novel-planar``: the box-planar task on box-widened-30 and box-narrowed-40 (alternately), with
  a model learnt on the box.

`run_suite(name, model, ...)` runs the tasks one after the other and rewrites its results file
(atomically) after each task; run again with the same file, it skips the tasks already there.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pushrs._io import atomic_write_text
from pushrs.geometry import quat_mul
from pushrs.plan.goals import FaceGoal, Goal, PlanarGoal, goal_from_dict
from pushrs.plan.learning import LEARN_PUSHES, PLACE_SETTLE_TIME, PUSH_KINDS, learning_trials
from pushrs.plan.loop import run
from pushrs.plan.push import yaw_of, yaw_quat
from pushrs.shapes import as_shape
from pushrs.sim.trials import TrialConfig, settle_object
from pushrs.sim.world import World

__all__ = ["LEARN_SEED", "MODELS", "SUITES", "YAW_CHANGE_DEG", "Task", "build_model", "run_suite",
           "suite", "summarise"]

#: name -> (learned shape, task shapes, kind, max pushes).
SUITES: dict[str, tuple[str, tuple[str, ...], str, int]] = {
    "box-planar": ("box", ("box",), "planar", 8),
    "polyflap-planar": ("polyflap", ("polyflap",), "planar", 8),
    "polyflap-tip": ("polyflap", ("polyflap",), "tip", 4),
    "novel-planar": ("box", ("box-widened-30", "box-narrowed-40"), "planar", 8),
}
#: Models `build_model` knows: the learnt predictor, MuJoCo with the true physics (the oracle)
#: and with mis-specified friction and mass, the follow baseline, random pushes.
MODELS = ("learnt", "oracle", "friction-x0.5", "friction-x2", "mass-x2", "follow", "random")
#: Seed of the learning trials of the suites' learnt models (docs/predictor.md's learn seed).
LEARN_SEED = 1001
#: Start: the object's centre this far (m) from the arm's base, within `START_AZIMUTH_DEG`.
START_DISTANCE = (0.30, 0.36)
START_AZIMUTH_DEG = 15.0
#: Start heading: within this many degrees of facing the arm (x axis along the base's +y).
START_YAW_DEG = 30.0
#: Planar goals: moved this far (m), the heading turned by at most this many degrees, the goal's
#: centre kept within `GOAL_DISTANCE` of the base and `GOAL_AZIMUTH_DEG` of straight ahead.
MOVE = (0.10, 0.20)
YAW_CHANGE_DEG = 45.0
GOAL_DISTANCE = (0.24, 0.46)
GOAL_AZIMUTH_DEG = 35.0
PLANAR_TOLERANCE = (0.02, math.radians(15.0))
TIP_TOLERANCE = math.radians(20.0)


@dataclass(frozen=True)
class Task:
    """One planning task: an object at rest at `start_pose`, a goal, a push budget.

    Attributes:
        suite: the suite's name.
        index: position in the suite.
        shape: preset name of the object.
        learned_shape: preset name of the shape the suite's learnt model is learnt on.
        start_pose: (7,) resting pose, as a tuple.
        goal: the goal.
        max_pushes: pushes allowed.
    """

    suite: str
    index: int
    shape: str
    learned_shape: str
    start_pose: tuple[float, ...]
    goal: Goal
    max_pushes: int

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite, "index": self.index, "shape": self.shape,
                "learned_shape": self.learned_shape, "start_pose": list(self.start_pose),
                "goal": self.goal.to_dict(), "max_pushes": self.max_pushes}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Task:
        return cls(d["suite"], int(d["index"]), d["shape"], d["learned_shape"],
                   tuple(d["start_pose"]), goal_from_dict(d["goal"]), int(d["max_pushes"]))


def _task(name: str, index: int, seed: np.random.SeedSequence) -> Task:
    learned, shapes, kind, max_pushes = SUITES[name]
    rng = np.random.default_rng(seed)
    shape_name = shapes[index % len(shapes)]
    shape = as_shape(shape_name)
    dist = rng.uniform(*START_DISTANCE)
    az = math.radians(rng.uniform(-START_AZIMUTH_DEG, START_AZIMUTH_DEG))
    # Planar tasks: the object's x axis across the line from the base (the box's broad face to
    # the arm); tipping: the polyflap's hinge across it, one flap facing the arm.
    yaw0 = (0.0 if kind == "tip" else math.pi / 2) + math.radians(
        rng.uniform(-START_YAW_DEG, START_YAW_DEG))
    world = World(shape)
    pose, _ = settle_object(world, (dist * math.cos(az), dist * math.sin(az)), yaw_quat(yaw0),
                            TrialConfig(settle_time=PLACE_SETTLE_TIME))
    if kind == "tip":
        c = math.cos(math.radians(45.0))
        down = (c, 0.0, c) if rng.integers(2) == 0 else (-c, 0.0, c)
        goal: Goal = FaceGoal(down, tolerance=TIP_TOLERANCE)
    else:
        yaw = float(yaw_of(pose))
        while True:
            d = rng.uniform(*MOVE)
            phi = rng.uniform(-math.pi, math.pi)
            xy = pose[:2] + d * np.array([math.cos(phi), math.sin(phi)])
            r, a = float(np.hypot(*xy)), math.degrees(math.atan2(xy[1], xy[0]))
            if GOAL_DISTANCE[0] <= r <= GOAL_DISTANCE[1] and abs(a) <= GOAL_AZIMUTH_DEG:
                break
        dyaw = math.radians(rng.uniform(-YAW_CHANGE_DEG, YAW_CHANGE_DEG))
        goal_yaw = (yaw + dyaw + math.pi) % (2 * math.pi) - math.pi
        goal = PlanarGoal(float(xy[0]), float(xy[1]), goal_yaw, tolerance=PLANAR_TOLERANCE[0],
                          yaw_tolerance=PLANAR_TOLERANCE[1])
    return Task(name, index, shape_name, learned, tuple(float(x) for x in pose), goal,
                max_pushes)


def suite(name: str, n: int, seed: int = 0) -> list[Task]:
    """The first `n` tasks of suite `name` for `seed` (see the module's docstring).

    Raises:
        ValueError: for an unknown suite name or a non-positive `n`.
    """
    if name not in SUITES:
        raise ValueError(f"name: unknown suite {name!r}; expected one of {sorted(SUITES)}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    children = np.random.SeedSequence([int(seed), sum(map(ord, name))]).spawn(int(n))
    return [_task(name, i, s) for i, s in enumerate(children)]


def goal_pose(goal: Goal, start_pose: np.ndarray) -> np.ndarray | None:
    """(7,) a pose that meets a planar goal (the start's tilt, the goal's place and heading), or
    a pose goal's pose; None for the other kinds. For pictures."""
    from pushrs.plan.goals import PoseGoal

    start = np.asarray(start_pose, dtype=np.float64)
    if isinstance(goal, PoseGoal):
        return np.asarray(goal.pose)
    if isinstance(goal, PlanarGoal):
        turn = yaw_quat(goal.yaw - float(yaw_of(start)))
        return np.r_[goal.x, goal.y, start[2], quat_mul(turn, start[3:])]
    return None


def _load_rows(path: str) -> list[dict[str, Any]]:
    if not os.path.exists(path):
        return []
    from pushrs import _files

    data = _files.read_json(path, "plan-suite results file")
    rows = data.get("rows", []) if isinstance(data, dict) else None
    keys = ("suite", "model", "seed", "index")
    if not isinstance(rows, list) or not all(isinstance(r, dict) and all(k in r for k in keys)
                                             for r in rows):
        raise ValueError(f"results: {path!r} is not a plan-suite results file (expected "
                         f"{{\"rows\": [{{{', '.join(keys)}, ...}}]}}); move it away to start "
                         "afresh")
    return list(rows)


def run_suite(
    name: str,
    model: Any,
    *,
    model_name: str,
    n: int,
    seed: int = 0,
    results: str | os.PathLike[str] | None = None,
    progress: bool = False,
    **options: Any,
) -> list[dict[str, Any]]:
    """Run the first `n` tasks of suite `name` with one model (`pushrs.plan.run`).

    Args:
        name: suite name (`SUITES`).
        model: the planner's model (or "random"). Built for the suite's learned shape; every
            task's object is planned with it.
        model_name: the row label.
        n, seed: which tasks (`suite`).
        results: a JSON file: rows already there (same suite, model name, seed and task index)
            are kept and skipped, and the file is rewritten atomically after each new task.
        progress: print one line per task.
        **options: passed to `run` (samples, iterations, horizon).

    Returns:
        One row per task: the task, success, pushes, final and best errors, planning seconds
        per push, wall seconds.
    """
    path = None if results is None else os.fspath(results)
    rows = _load_rows(path) if path else []
    done = {(r["suite"], r["model"], r["seed"], r["index"]) for r in rows}
    for task in suite(name, n, seed):
        key = (name, model_name, int(seed), task.index)
        if key in done:
            continue
        t0 = time.perf_counter()
        res = run(task.shape, model, np.asarray(task.start_pose), task.goal,
                  max_pushes=task.max_pushes, seed=int(seed) * 1000 + task.index, **options)
        plan_s = res.planning_seconds
        row = {
            "suite": name, "model": model_name, "seed": int(seed), "index": task.index,
            "shape": task.shape, "success": res.success, "pushes": res.n_pushes,
            "skipped": res.skipped,
            "final_translation": res.final_error["translation"],
            "final_rotation": res.final_error["rotation"],
            "best_translation": res.best_error["translation"],
            "best_rotation": res.best_error["rotation"],
            "plan_seconds_per_push": float(np.mean(plan_s)) if plan_s else 0.0,
            "plan_cpu_seconds_per_push": float(np.mean([p.cpu_seconds for p in res.plans]))
            if res.plans else 0.0,
            "wall_seconds": time.perf_counter() - t0,
            "task": task.to_dict(), "result": res.to_dict(),
        }
        rows.append(row)
        if path:
            atomic_write_text(path, json.dumps({"rows": rows}, indent=1))
        if progress:
            print(f"{name} {model_name} task {task.index}: success {res.success}, "
                  f"{res.n_pushes} pushes, error {100 * row['final_translation']:.1f} cm "
                  f"{math.degrees(row['final_rotation']):.0f} deg, "
                  f"{row['plan_seconds_per_push']:.1f} s/push", flush=True)
    return [r for r in rows if r["suite"] == name and r["model"] == model_name
            and r["seed"] == int(seed) and r["index"] < n]


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (suite, model): tasks, success rate, mean pushes, mean final translation (m) and
    rotation (rad) errors, mean planning seconds (wall and CPU) per push."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["suite"], r["model"]), []).append(r)
    out = []
    for (s, m), g in groups.items():
        out.append({
            "suite": s, "model": m, "tasks": len(g),
            "success_rate": float(np.mean([r["success"] for r in g])),
            "mean_pushes": float(np.mean([r["pushes"] for r in g])),
            "final_translation": float(np.mean([r["final_translation"] for r in g])),
            "final_rotation": float(np.mean([r["final_rotation"] for r in g])),
            "plan_seconds_per_push": float(np.mean([r["plan_seconds_per_push"] for r in g])),
            "plan_cpu_seconds_per_push": float(np.nanmean([r.get("plan_cpu_seconds_per_push",
                                                              np.nan) for r in g])),
        })
    return out


def build_model(name: str, learned_shape: str, *, learn_trials: int = 100,
                cache_dir: str | os.PathLike[str] | None = None, progress: bool = False,
                bandwidth: str | None = None, learn_pushes: str = LEARN_PUSHES) -> Any:
    """The model `name` (`MODELS`) for a suite whose learnt model is learnt on `learned_shape`.

    "learnt" is a `pushrs.PushPredictor` fitted on `learn_trials` learning trials (seed
    `LEARN_SEED`, of kind `learn_pushes`: `pushrs.plan.learning_trials`; by default half the
    paper's random trials, half the planner's random pushes), saved to / loaded from `cache_dir`
    when given (``<shape>-<trials>-<seed>[-<kind>]``, the kind named unless "random"); "oracle"
    and the mis-specified ones are `pushrs.baselines.PhysicsPredictor`s
    (`pushrs.baselines.physics_baseline`: friction x 0.5 and x 2 scale the table's and the
    finger's, mass x 2 the density);
    "follow" is `pushrs.baselines.FollowPredictor` fitted on the same trials; "random" is the
    string "random" (`pushrs.plan.run` draws random pushes). ``bandwidth`` (a
    `pushrs.model.config.BANDWIDTH_RULES` name) fits the learnt model with that bandwidth rule
    instead of `PushPredictor`'s default; its cached model file is named after it
    (``<shape>-<trials>-<seed>-<bandwidth>.model.npz``), the learning trials are shared.

    Raises:
        ValueError: for an unknown name or `learn_pushes`; ImportError when `pushrs.baselines`
            is missing.
    """
    if name not in MODELS:
        raise ValueError(f"name: unknown model {name!r}; expected one of {MODELS}")
    if learn_pushes not in PUSH_KINDS:
        raise ValueError(f"learn_pushes: expected one of {PUSH_KINDS}, got {learn_pushes!r}")
    if bandwidth is not None:
        from pushrs.model.config import BANDWIDTH_RULES

        if bandwidth not in BANDWIDTH_RULES:
            raise ValueError(f"bandwidth: expected one of {BANDWIDTH_RULES} or None, got "
                             f"{bandwidth!r}")
    if name == "random":
        return "random"
    from pushrs.model import PushPredictor

    cache = None
    if cache_dir is not None:
        os.makedirs(cache_dir, exist_ok=True)
        kind = "" if learn_pushes == "random" else f"-{learn_pushes}"
        cache = os.path.join(os.fspath(cache_dir),
                             f"{learned_shape}-{learn_trials}-{LEARN_SEED}{kind}")
    data = None

    def dataset():
        nonlocal data
        if data is None:
            if cache and os.path.exists(cache + ".data.npz"):
                from pushrs.data import Dataset

                data = Dataset.load(cache + ".data.npz")
            else:
                data = learning_trials(learned_shape, learn_trials, seed=LEARN_SEED,
                                       pushes=learn_pushes, progress=progress)
                if cache:
                    data.save(cache + ".data.npz")
        return data

    if name == "learnt":
        model_file = None if cache is None else \
            cache + ("" if bandwidth is None else f"-{bandwidth}") + ".model.npz"
        if model_file and os.path.exists(model_file):
            return PushPredictor.load(model_file)
        kw = {} if bandwidth is None else {"bandwidth": bandwidth}
        model = PushPredictor(**kw).fit(dataset())
        if model_file:
            model.save(model_file)
        return model
    from pushrs import baselines

    if name == "follow":
        return baselines.FollowPredictor().fit(dataset())
    if name == "oracle":
        return baselines.PhysicsPredictor(name="oracle").fit(dataset())
    return baselines.physics_baseline(f"physics-{name}", dataset())
