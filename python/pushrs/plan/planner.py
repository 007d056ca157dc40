"""Choose pushes with a forward model by the cross-entropy method (CEM).

A candidate is `horizon` pushes, each a `Push` parameter vector; it is scored by rolling the pushes
out one after the other with the model (each from the pose the last one is predicted to leave)
and taking the goal's cost of the predicted final pose. CEM draws `samples` candidates (the first
round uniformly within `BOUNDS`), keeps the best `elite` fraction, fits a Gaussian to them (a
circular mean for the contact angle) and draws the next round from it, `iterations` rounds in all;
the elites are carried over unscored. Pushes whose finger misses the object or leaves the arm's
reach cost `INVALID_COST`.

Any model with `predict_trajectory(shape, initial_object_pose (7,), finger_pose (T, 7), *, seed)`
works; one that also has `predict_trajectories(shape, initial_poses (K, 7), finger_poses (K, T,
7), *, seed)` gets each round's candidates in one call (paths padded with the finger at rest to
the longest, each candidate's final pose read at the end of its own path).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pushrs._check import check_count, check_pose, check_positive_int
from pushrs.plan.goals import FaceGoal, Goal, PlanarGoal, PoseGoal, as_goal
from pushrs.plan.push import (
    BOUNDS_HI,
    BOUNDS_LO,
    FINGER_RADIUS,
    SETTLE_TIME,
    Push,
    finger_orientation,
    random_push,
    reachable,
)
from pushrs.shapes import Shape, as_shape

__all__ = [
    "COSTS",
    "DEFAULT_COST",
    "DEFAULT_EARLY_STOP",
    "DEFAULT_ITERATIONS",
    "DEFAULT_LENGTH_MARGIN",
    "DEFAULT_LENGTH_SCALE",
    "DEFAULT_MOTION_WEIGHT",
    "DEFAULT_ROLLOUT_SEEDS",
    "DEFAULT_ROLLOUT_SETTLE",
    "DEFAULT_ROTATION_WEIGHT",
    "DEFAULT_SAMPLES",
    "DEFAULT_SEARCH",
    "DEFAULT_THREADS",
    "INVALID_COST",
    "Plan",
    "Planner",
    "PlannerConfig",
    "RandomPlanner",
]

#: Candidates per CEM round, and rounds, by default (docs/plan.md: the planning time they give;
#: 48 since the learnt model learns from the planner's own pushes, chosen on validation seeds).
#: Ceilings of the planner's sizes (each multiplies the predictions one plan makes: samples x
#: iterations x horizon x rollout_seeds rollouts; the defaults are 48 x 3 x 1 x 1).
PLANNER_CEILINGS = {"samples": 10_000, "iterations": 1_000, "horizon": 20, "rollout_seeds": 100}
DEFAULT_SAMPLES = 48
DEFAULT_ITERATIONS = 3
#: Fraction of a round's candidates kept as elites (at least 2).
ELITE_FRACTION = 0.25
#: Cost of a candidate with a push that misses the object or leaves the arm's reach.
INVALID_COST = 1e6
#: Smallest standard deviation of a CEM round, as a fraction of each parameter's range, so the
#: search never collapses onto one point before its last round.
MIN_STD_FRACTION = 0.02
#: Sampling interval (s) of the finger paths rolled out: the learning trials' (TrialConfig).
DEFAULT_DT = 0.1
#: The learnt model's search in planning rollouts (a planner-side setting: the model's own
#: default is left alone); None keeps the model's. docs/plan.md: Newton is ~10x cheaper a step.
DEFAULT_SEARCH: str | None = "newton"
#: Defaults of the `Planner`'s closed-loop settings (docs/plan.md: what they were chosen on).
DEFAULT_ROLLOUT_SETTLE = 0.1
DEFAULT_LENGTH_SCALE: float | None = 1.5
DEFAULT_LENGTH_MARGIN = 0.02
DEFAULT_MOTION_WEIGHT = 0.3
DEFAULT_EARLY_STOP: float | None = None
#: "max" (docs/plan.md, "Learning trials for planning"): over 120 validation
#: tasks each, box 110 -> 113, polyflap 108 -> 117, novel 109 -> 108 with 48 samples.
DEFAULT_COST = "max"
#: docs/plan.md ("Results"): with twice the goal's heading weight the
#: learnt model turns the object while it still has room to; 64 of 80 validation tasks against
#: 52 (lcv bandwidths).
DEFAULT_ROTATION_WEIGHT = 2.0
DEFAULT_ROLLOUT_SEEDS = 1
#: Candidate costs the planner knows (`Planner`'s ``cost``).
COSTS = ("sum", "max")
#: Threads of a batched rollout (`predict_trajectories(..., threads=)`), when the model takes it.
DEFAULT_THREADS: int | None = 2


@dataclass
class Plan:
    """The pushes a planner chose and what its model predicts they do.

    Attributes:
        pushes: the chosen `Push` sequence (length `horizon`).
        cost: the goal's cost of the predicted final pose.
        predicted: per push, the (T, 7) object poses the model predicts (empty for random pushes).
        finger_paths: per push, the (T, 7) finger poses rolled out.
        rollouts: candidate rollouts run (pushes rolled out, invalid ones not counted).
        seconds: wall time of planning.
        cpu_seconds: CPU time of the process while planning (all threads; on a shared machine
            a steadier measure of the work than the wall time).
    """

    pushes: list[Push]
    cost: float
    predicted: list[np.ndarray] = field(default_factory=list)
    finger_paths: list[np.ndarray] = field(default_factory=list)
    rollouts: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"pushes": [p.to_dict() for p in self.pushes], "cost": self.cost,
                "rollouts": self.rollouts, "seconds": self.seconds,
                "cpu_seconds": self.cpu_seconds}


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of a `Planner`, checked when built; `RandomPlanner` takes the same and uses its
    `dt`, `finger_radius` and `seed`.

    Attributes:
        horizon: pushes per plan.
        samples: candidates per CEM round.
        iterations: CEM rounds.
        elite: fraction of each round kept.
        dt: sampling interval of the rolled-out finger paths (s; the model's learning dt).
        finger_radius: the fingertip sphere's radius (m).
        seed: seeds the CEM draws and the rollouts; the same seed gives the same plans.
        search: for a model with ``with_config`` and a ``config.search`` (`PushPredictor`), the
            product-of-experts search its rollouts use here ("newton", "de"); None: the model's.
        threads: threads of a batched rollout, for a model whose `predict_trajectories` takes
            ``threads``; None: the model's default (all).
        rollout_settle: seconds of the finger's final rest rolled out (at most `SETTLE_TIME`;
            the executed push always rests `SETTLE_TIME` and more).
        length_scale: when set, the push lengths searched are at most ``length_scale`` times the
            goal's remaining distance plus ``length_margin`` (m; within `BOUNDS`), so pushes
            shrink as the goal nears (planar and pose goals only). The distance is the centre's;
            with ``length_turn``, plus the heading (or rotation) error times half the object's
            larger horizontal extent: the arc its far end travels to turn to the goal.
        length_margin: see ``length_scale``.
        length_turn: see ``length_scale``.
        motion_weight: adds this times the predicted centre displacement over the goal's
            tolerance (2 cm for goals without one) to each candidate's cost: a model's error grows
            with the motion it predicts, so of two equally good predicted outcomes the one
            reached with the smaller, surer move is preferred.
        early_stop: stop the CEM after a round whose best cost is at most this (1 is just within
            tolerance); None: always run ``iterations`` rounds.
        cost: "sum" (the goal's `cost`: weighted translation plus rotation) or "max" (for planar
            and pose goals: the larger of the two weighted errors plus a tenth of their sum, so
            a candidate within both tolerances costs less than 1.2 and one outside either costs
            more than 1, as the goal's test of success counts them).
        rotation_weight: multiplies the goal's heading (or rotation) weight in the candidates'
            cost (planar and pose goals), so the planner turns the object while it still has
            room to, rather than bringing it to the goal's place and then turning it in place
            (docs/plan.md). The goal's own cost and test of success are left alone.
        rollout_seeds: rollouts of each candidate, on as many seeds (the first the plan's, the
            others derived from it); its cost is their mean, so a push is not chosen for one
            lucky sample of a stochastic model. Costs that many times the rollouts.

    Raises:
        ValueError: naming the bad setting.
    """

    horizon: int = 1
    samples: int = DEFAULT_SAMPLES
    iterations: int = DEFAULT_ITERATIONS
    elite: float = ELITE_FRACTION
    dt: float = DEFAULT_DT
    finger_radius: float = FINGER_RADIUS
    seed: int = 0
    search: str | None = DEFAULT_SEARCH
    threads: int | None = DEFAULT_THREADS
    rollout_settle: float = DEFAULT_ROLLOUT_SETTLE
    length_scale: float | None = DEFAULT_LENGTH_SCALE
    length_margin: float = DEFAULT_LENGTH_MARGIN
    length_turn: bool = False
    motion_weight: float = DEFAULT_MOTION_WEIGHT
    early_stop: float | None = DEFAULT_EARLY_STOP
    cost: str = DEFAULT_COST
    rotation_weight: float = DEFAULT_ROTATION_WEIGHT
    rollout_seeds: int = DEFAULT_ROLLOUT_SEEDS

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        for name in ("horizon", "samples", "iterations", "rollout_seeds"):
            put(name, check_count(name, getattr(self, name), PLANNER_CEILINGS[name]))
        if not (isinstance(self.elite, float) and 0 < self.elite <= 1):
            raise ValueError(f"elite: expected a fraction in (0, 1], got {self.elite!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be positive, got {self.dt!r}")
        put("dt", float(self.dt))
        put("finger_radius", float(self.finger_radius))
        settle = self.rollout_settle
        if not (isinstance(settle, (int, float)) and 0 <= settle <= SETTLE_TIME):
            raise ValueError(f"rollout_settle: expected seconds in [0, {SETTLE_TIME}], got "
                             f"{settle!r}")
        put("rollout_settle", float(settle))
        for name in ("length_scale", "early_stop"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive number or None, got {v!r}")
            put(name, None if v is None else float(v))
        for name in ("length_margin", "motion_weight", "rotation_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a non-negative number, got {v!r}")
            put(name, float(v))
        if self.length_turn is not True and self.length_turn is not False:
            raise ValueError(f"length_turn: expected True or False, got {self.length_turn!r}")
        if self.cost not in COSTS:
            raise ValueError(f"cost: expected one of {COSTS}, got {self.cost!r}")
        if self.threads is not None:
            put("threads", check_positive_int("threads", self.threads))

    def replace(self, **settings: Any) -> PlannerConfig:
        """A copy with some settings changed (checked as on construction)."""
        return dataclasses.replace(self, **settings)


def _config(config: PlannerConfig | None, settings: dict[str, Any]) -> PlannerConfig:
    """`config` (default `PlannerConfig()`) with the keyword `settings` applied over it."""
    if config is not None and not isinstance(config, PlannerConfig):
        raise ValueError(f"config: expected a PlannerConfig or None, got {type(config).__name__}")
    unknown = sorted(set(settings) - {f.name for f in dataclasses.fields(PlannerConfig)})
    if unknown:
        raise TypeError(f"unexpected planner setting {unknown[0]!r}")
    return (config or PlannerConfig()).replace(**settings)


class Planner:
    """Cross-entropy-method push planner over a forward model (see the module's docstring).

    Args:
        model: a fitted model with `predict_trajectory` (e.g. `pushrs.PushPredictor`, the
            baselines of `pushrs.baselines`).
        shape: the object (or a preset name).
        config: the settings (`PlannerConfig`; default its defaults).
        **settings: settings of `PlannerConfig` by name, over `config` (``horizon=2``, ...).

    The settings are also attributes of the planner (``planner.samples``, ...); ``n_elite`` is
    the number of elites a round keeps.

    Raises:
        ValueError: naming the bad argument; TypeError for a model without `predict_trajectory`
            or an unknown setting.
    """

    def __init__(self, model: Any, shape: Shape | str, config: PlannerConfig | None = None,
                 **settings: Any) -> None:
        if not callable(getattr(model, "predict_trajectory", None)):
            raise TypeError(f"model: expected an object with predict_trajectory, got "
                            f"{type(model).__name__}")
        self.config = cfg = _config(config, settings)
        self.shape = as_shape(shape)
        self.n_elite = max(2, min(cfg.samples, round(cfg.elite * cfg.samples)))
        self.set_model(model)
        self._hi = BOUNDS_HI.copy()
        self._turn_radius = 0.5 * float(np.max(np.asarray(self.shape.extent)[:2]))
        self.rng = np.random.default_rng(cfg.seed)

    def __getattr__(self, name: str) -> Any:
        # The settings read as attributes (``self.samples``): the config's.
        if name != "config" and "config" in self.__dict__ and name in _SETTINGS:
            return getattr(self.__dict__["config"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def set_model(self, model: Any) -> None:
        """Plan with ``model`` from now on (the same settings; e.g. a model refitted online)."""
        if not callable(getattr(model, "predict_trajectory", None)):
            raise TypeError(f"model: expected an object with predict_trajectory, got "
                            f"{type(model).__name__}")
        self.model = model = _with_config(model, search=self.config.search)
        # Candidates are batched with their paths padded (the finger at rest), which only a
        # model whose poses up to t do not depend on the path after t may take: a model says
        # otherwise with ``causal_rollouts = False`` (`PhysicsPredictor`: the arm replay's
        # references look ahead), and is rolled out one candidate at a time.
        self.batched = (callable(getattr(model, "predict_trajectories", None))
                        and getattr(model, "causal_rollouts", True))
        params = _parameters(model.predict_trajectories) if self.batched else set()
        # Every candidate of a plan is rolled out on the same seed; a batched call that takes
        # per-trial seeds (PushPredictor's) is given that seed for each.
        self._per_trial_seeds = "seeds" in params
        threads = self.config.threads
        self._batch_kw = {"threads": threads} if threads is not None and "threads" in params else {}

    # ------------------------------------------------------------------ rollouts
    def _paths(self, poses: np.ndarray, vectors: np.ndarray) -> list[np.ndarray | None]:
        out: list[np.ndarray | None] = []
        cut = round((SETTLE_TIME - self.rollout_settle) / self.dt + 1e-9)
        for pose, v in zip(poses, vectors):
            push = Push.from_vector(v)
            line = push.finger_line(self.shape, pose, self.finger_radius)
            if line is None or not reachable(line):
                out.append(None)
                continue
            t = np.arange(max(2, push.n_steps(self.dt) - cut)) * self.dt
            pts = line.position(t)
            out.append(np.c_[pts, finger_orientation(pts)])
        return out

    def _predict(self, poses: np.ndarray, paths: list[np.ndarray], seed: int) -> list[np.ndarray]:
        """Predicted (T_k, 7) object poses of each path from each pose."""
        if self.batched and len(paths) > 1 and self._per_trial_seeds:
            # Per-trial seeds make a trial's rollout independent of its batch: roll the paths
            # out in groups of similar length, so few steps are spent on padding.
            out: list[np.ndarray] = [np.zeros((0, 7))] * len(paths)
            for group in _length_groups([len(p) for p in paths]):
                t_max = max(len(paths[k]) for k in group)
                fingers = np.stack([np.concatenate([paths[k], np.repeat(
                    paths[k][-1:], t_max - len(paths[k]), axis=0)]) for k in group])
                res = np.asarray(self.model.predict_trajectories(
                    self.shape, poses[group], fingers, seeds=[seed] * len(group),
                    **self._batch_kw))
                for j, k in enumerate(group):
                    out[k] = res[j, :len(paths[k])]
            return out
        if self.batched and len(paths) > 1:
            t_max = max(len(p) for p in paths)
            fingers = np.stack([np.concatenate([p, np.repeat(p[-1:], t_max - len(p), axis=0)])
                                for p in paths])
            out_b = np.asarray(self.model.predict_trajectories(self.shape, poses, fingers,
                                                               seed=seed, **self._batch_kw))
            return [out_b[k, :len(p)] for k, p in enumerate(paths)]
        return [np.asarray(self.model.predict_trajectory(self.shape, pose, path, seed=seed))
                for pose, path in zip(poses, paths)]

    def rollout(self, object_pose: np.ndarray, candidates: np.ndarray, seed: int,
                goal: Goal) -> tuple[np.ndarray, list[list[np.ndarray]], list[list[np.ndarray]],
                                     int]:
        """Roll out candidates (K, horizon, 5) from `object_pose`.

        Returns:
            (costs (K,), predicted object poses per candidate and push, finger paths likewise,
            pushes rolled out).
        """
        k = len(candidates)
        poses = np.repeat(object_pose[None], k, axis=0)
        valid = np.ones(k, dtype=bool)
        preds: list[list[np.ndarray]] = [[] for _ in range(k)]
        fingers: list[list[np.ndarray]] = [[] for _ in range(k)]
        n = 0
        for h in range(self.horizon):
            idx = np.flatnonzero(valid)
            paths = self._paths(poses[idx], candidates[idx, h])
            ok = [i for i, p in zip(idx, paths) if p is not None]
            valid[[i for i, p in zip(idx, paths) if p is None]] = False
            if not ok:
                break
            ok_paths = [p for p in paths if p is not None]
            traj = self._predict(poses[ok], ok_paths, seed)
            n += len(ok)
            for i, p, tr in zip(ok, ok_paths, traj):
                poses[i] = tr[-1]
                preds[i].append(tr)
                fingers[i].append(p)
        costs = np.full(k, INVALID_COST)
        if valid.any():
            costs[valid] = self._goal_cost(goal, poses[valid])
            if self.motion_weight > 0:
                tol = float(getattr(goal, "tolerance", 0.02)) if not isinstance(
                    goal, FaceGoal) else 0.02
                moved = np.hypot(*(poses[valid, :2] - object_pose[:2]).T)
                costs[valid] += self.motion_weight * moved / tol
        return costs, preds, fingers, n

    def _goal_cost(self, goal: Goal, poses: np.ndarray) -> np.ndarray:
        planar = isinstance(goal, (PlanarGoal, PoseGoal))
        if planar and (self.cost == "max" or self.rotation_weight != 1.0):
            dt, dr = goal.errors(poses)
            a, b = goal.weights[0] * dt, self.rotation_weight * goal.weights[1] * dr
            if self.cost == "max":
                return np.maximum(a, b) + 0.1 * (a + b)
            return a + b
        return goal.cost(poses)

    # ------------------------------------------------------------------ CEM
    def _draw(self, mean: np.ndarray | None, std: np.ndarray | None, n: int) -> np.ndarray:
        shape = (n, self.horizon, len(BOUNDS_LO))
        hi = self._hi
        if mean is None:
            return self.rng.uniform(BOUNDS_LO, hi, size=shape)
        x = mean + std * self.rng.standard_normal(size=shape)
        x[..., 0] = (x[..., 0] + math.pi) % (2 * math.pi) - math.pi
        x[..., 1:] = np.clip(x[..., 1:], BOUNDS_LO[1:], hi[1:])
        return x

    def _length_bound(self, pose: np.ndarray, goal: Goal) -> float:
        """Longest push searched now (`length_scale`), within `BOUNDS`."""
        if self.length_scale is None or not isinstance(goal, (PlanarGoal, PoseGoal)):
            return float(BOUNDS_HI[2])
        dt, dr = goal.errors(pose)
        # The distance left to go: the centre's, plus the arc the object's far corners travel to
        # turn to the goal's heading (a turn needs a push as long as that arc).
        d = float(dt[0]) + (float(dr[0]) * self._turn_radius if self.length_turn else 0.0)
        return float(np.clip(self.length_scale * d + self.length_margin, BOUNDS_LO[2] + 0.005,
                             BOUNDS_HI[2]))

    def plan(self, object_pose: Any, goal: Any) -> Plan:
        """The best push sequence found for moving the object from `object_pose` to `goal`.

        Args:
            object_pose: (7,) the object's pose now, at rest.
            goal: a goal (`pushrs.plan.goals`) or what `as_goal` takes.

        Returns:
            A `Plan`; its cost is `INVALID_COST` when no candidate touched the object in reach.

        Raises:
            ValueError: for a malformed pose or goal, or a goal out of reach.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        pose = check_pose("object_pose", object_pose)
        goal = as_goal(goal)
        goal.check(self.shape)
        seed = int(self.rng.integers(2**31))
        # More rollout seeds (`rollout_seeds`) come from this one, so the candidates drawn are
        # the same whatever their number.
        extra = [int(x) % 2**31 for x in np.random.SeedSequence(seed).generate_state(
            self.rollout_seeds - 1)] if self.rollout_seeds > 1 else []
        self._hi = BOUNDS_HI.copy()
        self._hi[2] = self._length_bound(pose, goal)
        mean = std = None
        span = self._hi - BOUNDS_LO
        best_x = best_c = None
        elite_x = np.zeros((0, self.horizon, len(BOUNDS_LO)))
        elite_c = np.zeros(0)
        keep: dict[bytes, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        rollouts = 0
        for it in range(self.iterations):
            x = self._draw(mean, std, self.samples)
            c, preds, fingers, n = self.rollout(pose, x, seed, goal)
            rollouts += n
            for s_extra in extra:  # the mean cost over several rollout seeds
                c_extra, _, _, n_extra = self.rollout(pose, x, s_extra, goal)
                c = c + c_extra
                rollouts += n_extra
            if extra:
                c = c / (1 + len(extra))
            for xi, pi, fi in zip(x, preds, fingers):
                keep[xi.tobytes()] = (pi, fi)
            all_x = np.concatenate([elite_x, x])
            all_c = np.concatenate([elite_c, c])
            order = np.argsort(all_c, kind="stable")[: self.n_elite]
            elite_x, elite_c = all_x[order], all_c[order]
            best_x, best_c = elite_x[0], float(elite_c[0])
            if self.early_stop is not None and best_c <= self.early_stop:
                break
            ok = elite_c < INVALID_COST
            if ok.sum() < 2:  # nothing to fit yet: draw uniformly again
                mean = std = None
                continue
            e = elite_x[ok]
            mean = e.mean(axis=0)
            mean[:, 0] = np.arctan2(np.sin(e[:, :, 0]).mean(axis=0),
                                    np.cos(e[:, :, 0]).mean(axis=0))
            dev = e - mean
            dev[..., 0] = (dev[..., 0] + math.pi) % (2 * math.pi) - math.pi
            std = np.maximum(np.sqrt((dev**2).mean(axis=0)), MIN_STD_FRACTION * span)
        assert best_x is not None and best_c is not None
        preds, fingers = keep[best_x.tobytes()]
        return Plan([Push.from_vector(v) for v in best_x], best_c, list(preds), list(fingers),
                    rollouts, time.perf_counter() - t0, time.process_time() - c0)


class RandomPlanner:
    """Random pushes, the lower bound: each plan is one push drawn uniformly within `BOUNDS`
    among those that touch the object within the arm's reach (no model, no prediction).

    Args:
        shape: the object (or a preset name).
        config: the settings (`PlannerConfig`, shared with `Planner`): `dt`, the sampling
            interval of the finger paths (s), `finger_radius` and `seed`, which seeds the draws,
            are used; the others concern a model's rollouts and are ignored.
        **settings: settings of `PlannerConfig` by name, over `config`.
    """

    #: Draws tried before giving up on finding a push that touches the object in reach.
    MAX_DRAWS = 200

    def __init__(self, shape: Shape | str, config: PlannerConfig | None = None,
                 **settings: Any) -> None:
        cfg = _config(config, settings)
        self.shape = as_shape(shape)
        self.dt = cfg.dt
        self.finger_radius = cfg.finger_radius
        self.horizon = 1
        self.rng = np.random.default_rng(cfg.seed)

    def plan(self, object_pose: Any, goal: Any) -> Plan:
        """One random push valid at `object_pose` (see the class); `goal` is only checked."""
        t0, c0 = time.perf_counter(), time.process_time()
        pose = check_pose("object_pose", object_pose)
        goal = as_goal(goal)
        goal.check(self.shape)
        drawn = random_push(self.shape, pose, self.rng, finger_radius=self.finger_radius,
                            max_draws=self.MAX_DRAWS)
        if drawn is not None:
            push = drawn[0]
            path = push.to_finger_path(self.shape, pose, self.dt, self.finger_radius)
            return Plan([push], float("nan"), [], [path], 0, time.perf_counter() - t0,
                        time.process_time() - c0)
        return Plan([], INVALID_COST, [], [], 0, time.perf_counter() - t0,
                    time.process_time() - c0)


def _with_config(model: Any, **settings: str | None) -> Any:
    """``model`` with some predictor settings changed for planning (``search``: its
    product-of-experts search; a copy that shares its samples, `with_config`), or ``model``
    itself when it has no such settings or they are already so. A setting given as None keeps
    the model's."""
    cfg = getattr(model, "config", None)
    if cfg is None or not callable(getattr(model, "with_config", None)):
        return model
    changes = {k: v for k, v in settings.items()
               if v is not None and hasattr(cfg, k) and getattr(cfg, k) != v}
    return model.with_config(**changes) if changes else model



#: The names of `PlannerConfig`'s settings (read as a `Planner`'s attributes).
_SETTINGS = frozenset(f.name for f in dataclasses.fields(PlannerConfig))


def _length_groups(lengths: list[int], max_groups: int = 3) -> list[list[int]]:
    """Indices of `lengths` in at most `max_groups` groups of similar length (sorted, split
    where it saves the most padded steps), each with at least 2 members."""
    order = sorted(range(len(lengths)), key=lambda k: (lengths[k], k))
    groups = [order]
    while len(groups) < max_groups:
        best = None
        for gi, g in enumerate(groups):
            ls = [lengths[k] for k in g]
            whole = len(g) * ls[-1]
            for cut in range(2, len(g) - 1):
                saved = whole - cut * ls[cut - 1] - (len(g) - cut) * ls[-1]
                if best is None or saved > best[0]:
                    best = (saved, gi, cut)
        if best is None or best[0] <= 0:
            break
        _, gi, cut = best
        g = groups.pop(gi)
        groups[gi:gi] = [g[:cut], g[cut:]]
    return groups


def _parameters(fn) -> set[str]:
    """Names of the parameters of ``fn`` (empty when it has no signature)."""
    try:
        return set(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        return set()
