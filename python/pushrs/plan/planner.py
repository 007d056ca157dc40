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

import inspect
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
from pushrs.predictor import CONTACT_CONSTRAINTS
from pushrs.shapes import Shape, as_shape

__all__ = [
    "COSTS",
    "DEFAULT_CONTACT_CONSTRAINT",
    "DEFAULT_COST",
    "DEFAULT_EARLY_STOP",
    "DEFAULT_INIT",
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
    "DEFAULT_WARM_START",
    "INITS",
    "INVALID_COST",
    "Plan",
    "Planner",
    "RandomPlanner",
]

#: Candidates per CEM round, and rounds, by default (docs/plan.md: the planning time they give;
#: 48 since the learnt model learns from the planner's own pushes, chosen on validation seeds).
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
#: The learnt model's hard contact constraint in planning rollouts (``config.contact_constraint``
#: of a `PushPredictor`, set planner-side as `DEFAULT_SEARCH`); None keeps the model's.
DEFAULT_CONTACT_CONSTRAINT: str | None = None
#: Whether a plan's first CEM round starts from the last plan's elites (`Planner`'s
#: ``warm_start``).
DEFAULT_WARM_START = False
#: How the first CEM round draws its candidates: "uniform" (independent uniform draws) or "lhs"
#: (a Latin hypercube: every parameter's range, the contact angle's included, covered evenly).
DEFAULT_INIT = "uniform"
INITS = ("uniform", "lhs")
#: Defaults of the `Planner`'s closed-loop settings (docs/plan.md: what they were chosen on).
DEFAULT_ROLLOUT_SETTLE = 0.1
DEFAULT_LENGTH_SCALE: float | None = 1.5
DEFAULT_LENGTH_MARGIN = 0.02
DEFAULT_MOTION_WEIGHT = 0.3
DEFAULT_EARLY_STOP: float | None = None
#: "max" since 2026-12-24 (docs/plan.md, "Learning trials for planning"): over 120 validation
#: tasks each, box 110 -> 113, polyflap 108 -> 117, novel 109 -> 108 with 48 samples.
DEFAULT_COST = "max"
#: docs/plan.md (Results, 2026-12-16 21:40-22:27 UTC): with twice the goal's heading weight the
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


def _check_pose(name: str, pose: Any) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (7,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: expected 7 finite numbers [x, y, z, qw, qx, qy, qz], got "
                         f"shape {p.shape}")
    n = float(np.linalg.norm(p[3:]))
    if abs(n - 1.0) > 1e-3:
        raise ValueError(f"{name}: expected a unit quaternion, got norm {n:.6g}")
    p = p.copy()
    p[3:] /= n
    return p


#: Ceilings of the planner's sizes (each multiplies the predictions one plan makes: samples x
#: iterations x horizon x rollout_seeds rollouts; the defaults are 48 x 3 x 1 x 1).
MAX_SAMPLES = 10_000
MAX_ITERATIONS = 1_000
MAX_HORIZON = 20
MAX_ROLLOUT_SEEDS = 100


def _positive_int(name: str, v: Any, maximum: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 or (
            maximum is not None and v > maximum):
        limit = "" if maximum is None else f" <= {maximum}"
        raise ValueError(f"{name}: expected a positive integer{limit}, got {v!r}")
    return int(v)


class Planner:
    """Cross-entropy-method push planner over a forward model (see the module's docstring).

    Args:
        model: a fitted model with `predict_trajectory` (e.g. `pushrs.PushPredictor`, the
            baselines of `pushrs.baselines`).
        shape: the object (or a preset name).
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
        length_turn: see ``length_scale``.
        length_margin: see ``length_scale``.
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
        contact_constraint: for a model with ``with_config`` and a
            ``config.contact_constraint`` (`PushPredictor`), the hard contact constraint its
            rollouts use here ("off", "correct", "rescore"; a copy sharing the samples, as
            ``search``); None: the model's own.
        warm_start: the first CEM round of a plan re-scores the elites of this planner's last
            plan (their lengths clipped to the bound now; with ``horizon`` > 1 shifted by the
            push executed since, a uniform draw appended) in place of as many fresh draws, so a
            replan starts from what was best a push ago. The same number of rollouts.
        init: how the first round (and a round redrawn for want of valid elites) draws:
            "uniform" or "lhs" (a Latin hypercube over the push parameters).

    Raises:
        ValueError: naming the bad argument; TypeError for a model without `predict_trajectory`.
    """

    def __init__(self, model: Any, shape: Shape | str, *, horizon: int = 1,
                 samples: int = DEFAULT_SAMPLES, iterations: int = DEFAULT_ITERATIONS,
                 elite: float = ELITE_FRACTION, dt: float = DEFAULT_DT,
                 finger_radius: float = FINGER_RADIUS, seed: int = 0,
                 search: str | None = DEFAULT_SEARCH, threads: int | None = DEFAULT_THREADS,
                 rollout_settle: float = DEFAULT_ROLLOUT_SETTLE,
                 length_scale: float | None = DEFAULT_LENGTH_SCALE,
                 length_margin: float = DEFAULT_LENGTH_MARGIN, length_turn: bool = False,
                 motion_weight: float = DEFAULT_MOTION_WEIGHT,
                 early_stop: float | None = DEFAULT_EARLY_STOP, cost: str = DEFAULT_COST,
                 rotation_weight: float = DEFAULT_ROTATION_WEIGHT,
                 rollout_seeds: int = DEFAULT_ROLLOUT_SEEDS,
                 contact_constraint: str | None = DEFAULT_CONTACT_CONSTRAINT,
                 warm_start: bool = DEFAULT_WARM_START, init: str = DEFAULT_INIT) -> None:
        if not callable(getattr(model, "predict_trajectory", None)):
            raise TypeError(f"model: expected an object with predict_trajectory, got "
                            f"{type(model).__name__}")
        self.shape = as_shape(shape)
        self.horizon = _positive_int("horizon", horizon, MAX_HORIZON)
        self.samples = _positive_int("samples", samples, MAX_SAMPLES)
        self.iterations = _positive_int("iterations", iterations, MAX_ITERATIONS)
        if not (isinstance(elite, float) and 0 < elite <= 1):
            raise ValueError(f"elite: expected a fraction in (0, 1], got {elite!r}")
        self.n_elite = max(2, min(self.samples, round(elite * self.samples)))
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be positive, got {dt!r}")
        self.dt = float(dt)
        self.finger_radius = float(finger_radius)
        if not (isinstance(rollout_settle, (int, float)) and 0 <= rollout_settle <= SETTLE_TIME):
            raise ValueError(f"rollout_settle: expected seconds in [0, {SETTLE_TIME}], got "
                             f"{rollout_settle!r}")
        self.rollout_settle = float(rollout_settle)
        for name, v in (("length_scale", length_scale), ("early_stop", early_stop)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive number or None, got {v!r}")
        for name, v in (("length_margin", length_margin), ("motion_weight", motion_weight),
                        ("rotation_weight", rotation_weight)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a non-negative number, got {v!r}")
        self.length_scale = None if length_scale is None else float(length_scale)
        self.length_margin = float(length_margin)
        if length_turn is not True and length_turn is not False:
            raise ValueError(f"length_turn: expected True or False, got {length_turn!r}")
        self.length_turn = length_turn
        self.motion_weight = float(motion_weight)
        self.rotation_weight = float(rotation_weight)
        self.rollout_seeds = _positive_int("rollout_seeds", rollout_seeds, MAX_ROLLOUT_SEEDS)
        self.early_stop = None if early_stop is None else float(early_stop)
        if cost not in COSTS:
            raise ValueError(f"cost: expected one of {COSTS}, got {cost!r}")
        self.cost = cost
        if threads is not None:
            threads = _positive_int("threads", threads)
        if contact_constraint is not None and contact_constraint not in CONTACT_CONSTRAINTS:
            raise ValueError(f"contact_constraint: expected one of {CONTACT_CONSTRAINTS} or "
                             f"None, got {contact_constraint!r}")
        if warm_start is not True and warm_start is not False:
            raise ValueError(f"warm_start: expected True or False, got {warm_start!r}")
        self.warm_start = warm_start
        if init not in INITS:
            raise ValueError(f"init: expected one of {INITS}, got {init!r}")
        self.init = init
        self._warm: np.ndarray | None = None
        self._search, self._threads = search, threads
        self._contact_constraint = contact_constraint
        self.set_model(model)
        self._hi = BOUNDS_HI.copy()
        self._turn_radius = 0.5 * float(np.max(np.asarray(self.shape.extent)[:2]))
        self.rng = np.random.default_rng(seed)

    def set_model(self, model: Any) -> None:
        """Plan with ``model`` from now on (the same settings; e.g. a model refitted online)."""
        if not callable(getattr(model, "predict_trajectory", None)):
            raise TypeError(f"model: expected an object with predict_trajectory, got "
                            f"{type(model).__name__}")
        self.model = model = _with_config(model, search=self._search,
                                          contact_constraint=self._contact_constraint)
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
        self._batch_kw = {"threads": self._threads} \
            if self._threads is not None and "threads" in params else {}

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
            if self.init == "lhs":
                # Per parameter and push, one draw in each of n equal strata, in a random order.
                u = (np.argsort(self.rng.random(size=shape), axis=0)
                     + self.rng.random(size=shape)) / n
                return BOUNDS_LO + u * (hi - BOUNDS_LO)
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

    def _warm_candidates(self) -> np.ndarray | None:
        """The last plan's valid elites for this plan's first round (`warm_start`): shifted by
        the push executed since (horizon > 1: a uniform draw appended), lengths within the
        current bound; at most ``samples`` - 1 of them, so at least one fresh draw."""
        if self._warm is None:
            return None
        w = self._warm[: self.samples - 1].copy()
        if len(w) == 0:
            return None
        if self.horizon > 1:
            w[:, :-1] = w[:, 1:]
            w[:, -1] = self.rng.uniform(BOUNDS_LO, self._hi, size=(len(w), len(BOUNDS_LO)))
        w[..., 2] = np.clip(w[..., 2], BOUNDS_LO[2], self._hi[2])
        return w

    def reset(self) -> None:
        """Forget the last plan (`warm_start`): the next plan starts from fresh draws only."""
        self._warm = None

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
        pose = _check_pose("object_pose", object_pose)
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
        warm = self._warm_candidates() if self.warm_start else None
        for it in range(self.iterations):
            x = self._draw(mean, std, self.samples)
            if it == 0 and warm is not None:
                # The last plan's elites in place of the first fresh draws.
                x[:len(warm)] = warm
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
        self._warm = elite_x[elite_c < INVALID_COST].copy()
        preds, fingers = keep[best_x.tobytes()]
        return Plan([Push.from_vector(v) for v in best_x], best_c, list(preds), list(fingers),
                    rollouts, time.perf_counter() - t0, time.process_time() - c0)


class RandomPlanner:
    """Random pushes, the lower bound: each plan is one push drawn uniformly within `BOUNDS`
    among those that touch the object within the arm's reach (no model, no prediction).

    Args:
        shape: the object (or a preset name).
        dt: sampling interval of the finger paths (s).
        seed: seeds the draws.
    """

    #: Draws tried before giving up on finding a push that touches the object in reach.
    MAX_DRAWS = 200

    def __init__(self, shape: Shape | str, *, dt: float = DEFAULT_DT,
                 finger_radius: float = FINGER_RADIUS, seed: int = 0,
                 search: str | None = DEFAULT_SEARCH, threads: int | None = DEFAULT_THREADS,
                 rollout_settle: float = DEFAULT_ROLLOUT_SETTLE,
                 length_scale: float | None = DEFAULT_LENGTH_SCALE,
                 length_margin: float = DEFAULT_LENGTH_MARGIN, length_turn: bool = False,
                 motion_weight: float = DEFAULT_MOTION_WEIGHT,
                 early_stop: float | None = DEFAULT_EARLY_STOP, cost: str = DEFAULT_COST,
                 rotation_weight: float = DEFAULT_ROTATION_WEIGHT,
                 rollout_seeds: int = DEFAULT_ROLLOUT_SEEDS,
                 contact_constraint: str | None = DEFAULT_CONTACT_CONSTRAINT,
                 warm_start: bool = DEFAULT_WARM_START, init: str = DEFAULT_INIT) -> None:
        self.shape = as_shape(shape)
        self.dt = float(dt)
        self.finger_radius = float(finger_radius)
        self.horizon = 1
        self.rng = np.random.default_rng(seed)

    def plan(self, object_pose: Any, goal: Any) -> Plan:
        """One random push valid at `object_pose` (see the class); `goal` is only checked."""
        t0, c0 = time.perf_counter(), time.process_time()
        pose = _check_pose("object_pose", object_pose)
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
    product-of-experts search, ``contact_constraint``: its hard contact constraint; a copy that
    shares its samples, `with_config`), or ``model`` itself when it has no such settings or
    they are already so. A setting given as None keeps the model's."""
    cfg = getattr(model, "config", None)
    if cfg is None or not callable(getattr(model, "with_config", None)):
        return model
    changes = {k: v for k, v in settings.items()
               if v is not None and hasattr(cfg, k) and getattr(cfg, k) != v}
    return model.with_config(**changes) if changes else model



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
