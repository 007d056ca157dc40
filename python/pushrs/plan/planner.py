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

from pushrs.plan.goals import Goal, as_goal
from pushrs.plan.push import BOUNDS, FINGER_RADIUS, Push, reachable
from pushrs.shapes import Shape, as_shape

__all__ = ["DEFAULT_ITERATIONS", "DEFAULT_SAMPLES", "INVALID_COST", "Plan", "Planner",
           "RandomPlanner"]

#: Candidates per CEM round, and rounds, by default (docs/plan.md: the planning time they give).
DEFAULT_SAMPLES = 24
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

_LO = np.array([b[0] for b in BOUNDS.values()])
_HI = np.array([b[1] for b in BOUNDS.values()])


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


def _positive_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{name}: expected a positive integer, got {v!r}")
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

    Raises:
        ValueError: naming the bad argument; TypeError for a model without `predict_trajectory`.
    """

    def __init__(self, model: Any, shape: Shape | str, *, horizon: int = 1,
                 samples: int = DEFAULT_SAMPLES, iterations: int = DEFAULT_ITERATIONS,
                 elite: float = ELITE_FRACTION, dt: float = DEFAULT_DT,
                 finger_radius: float = FINGER_RADIUS, seed: int = 0) -> None:
        if not callable(getattr(model, "predict_trajectory", None)):
            raise TypeError(f"model: expected an object with predict_trajectory, got "
                            f"{type(model).__name__}")
        self.model = model
        self.shape = as_shape(shape)
        self.horizon = _positive_int("horizon", horizon)
        self.samples = _positive_int("samples", samples)
        self.iterations = _positive_int("iterations", iterations)
        if not (isinstance(elite, float) and 0 < elite <= 1):
            raise ValueError(f"elite: expected a fraction in (0, 1], got {elite!r}")
        self.n_elite = max(2, min(self.samples, round(elite * self.samples)))
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be positive, got {dt!r}")
        self.dt = float(dt)
        self.finger_radius = float(finger_radius)
        self.batched = callable(getattr(model, "predict_trajectories", None))
        # Every candidate of a plan is rolled out on the same seed; a batched call that takes
        # per-trial seeds (PushPredictor's) is given that seed for each.
        self._per_trial_seeds = self.batched and "seeds" in _parameters(model.predict_trajectories)
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ rollouts
    def _paths(self, poses: np.ndarray, vectors: np.ndarray) -> list[np.ndarray | None]:
        out: list[np.ndarray | None] = []
        for pose, v in zip(poses, vectors):
            push = Push.from_vector(v)
            line = push.finger_line(self.shape, pose, self.finger_radius)
            if line is None or not reachable(line):
                out.append(None)
            else:
                out.append(push.to_finger_path(self.shape, pose, self.dt, self.finger_radius))
        return out

    def _predict(self, poses: np.ndarray, paths: list[np.ndarray], seed: int) -> list[np.ndarray]:
        """Predicted (T_k, 7) object poses of each path from each pose."""
        if self.batched and len(paths) > 1:
            t_max = max(len(p) for p in paths)
            fingers = np.stack([np.concatenate([p, np.repeat(p[-1:], t_max - len(p), axis=0)])
                                for p in paths])
            kw = {"seeds": [seed] * len(paths)} if self._per_trial_seeds else {"seed": seed}
            out = np.asarray(self.model.predict_trajectories(self.shape, poses, fingers, **kw))
            return [out[k, :len(p)] for k, p in enumerate(paths)]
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
            costs[valid] = goal.cost(poses[valid])
        return costs, preds, fingers, n

    # ------------------------------------------------------------------ CEM
    def _draw(self, mean: np.ndarray | None, std: np.ndarray | None, n: int) -> np.ndarray:
        shape = (n, self.horizon, len(_LO))
        if mean is None:
            return self.rng.uniform(_LO, _HI, size=shape)
        x = mean + std * self.rng.standard_normal(size=shape)
        x[..., 0] = (x[..., 0] + math.pi) % (2 * math.pi) - math.pi
        x[..., 1:] = np.clip(x[..., 1:], _LO[1:], _HI[1:])
        return x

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
        mean = std = None
        span = _HI - _LO
        best_x = best_c = None
        elite_x = np.zeros((0, self.horizon, len(_LO)))
        elite_c = np.zeros(0)
        keep: dict[bytes, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        rollouts = 0
        for _ in range(self.iterations):
            x = self._draw(mean, std, self.samples)
            c, preds, fingers, n = self.rollout(pose, x, seed, goal)
            rollouts += n
            for xi, pi, fi in zip(x, preds, fingers):
                keep[xi.tobytes()] = (pi, fi)
            all_x = np.concatenate([elite_x, x])
            all_c = np.concatenate([elite_c, c])
            order = np.argsort(all_c, kind="stable")[: self.n_elite]
            elite_x, elite_c = all_x[order], all_c[order]
            best_x, best_c = elite_x[0], float(elite_c[0])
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
        dt: sampling interval of the finger paths (s).
        seed: seeds the draws.
    """

    #: Draws tried before giving up on finding a push that touches the object in reach.
    MAX_DRAWS = 200

    def __init__(self, shape: Shape | str, *, dt: float = DEFAULT_DT,
                 finger_radius: float = FINGER_RADIUS, seed: int = 0) -> None:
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
        for _ in range(self.MAX_DRAWS):
            push = Push.from_vector(self.rng.uniform(_LO, _HI))
            line = push.finger_line(self.shape, pose, self.finger_radius)
            if line is not None and reachable(line):
                path = push.to_finger_path(self.shape, pose, self.dt, self.finger_radius)
                return Plan([push], float("nan"), [], [path], 0, time.perf_counter() - t0,
                            time.process_time() - c0)
        return Plan([], INVALID_COST, [], [], 0, time.perf_counter() - t0,
                    time.process_time() - c0)


def _parameters(fn) -> set[str]:
    """Names of the parameters of ``fn`` (empty when it has no signature)."""
    try:
        return set(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        return set()
