"""The physics engine as the predictor: the recorded finger path replayed against the object with
given `PhysicsParams` (`pushrs.sim.replay`: by default with the arm itself, or kinematically)."""

from __future__ import annotations

import copy
import math
import pickle
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

import numpy as np

from pushrs import pushers, shapes
from pushrs._check import check_workers
from pushrs.baselines.common import check_inputs, learning_trials, one_dt, one_pusher
from pushrs.sim.params import PhysicsParams
from pushrs.sim.replay import REPLAYS, ReplayWorld, arm_can_follow, arm_replay, replay
from pushrs.sim.world import World


def with_pusher(physics: PhysicsParams, pusher: pushers.Pusher) -> PhysicsParams:
    """``physics`` with its finger radius set from a sphere pusher (left alone otherwise)."""
    return physics.replace(finger_radius=pusher.radius) if pusher.kind == "sphere" else physics


def check_replay(replay: str) -> str:
    if replay not in REPLAYS:
        raise ValueError(f"replay: expected one of {REPLAYS}, got {replay!r}")
    return replay


def check_passes(passes) -> int:
    if isinstance(passes, bool) or passes not in (1, 2):
        raise ValueError(f"passes: expected 1 or 2, got {passes!r}")
    return int(passes)


def longest_axis(shape) -> np.ndarray:
    """(3,) unit vector, object frame: the axis along which the shape's extent is largest."""
    axis = np.zeros(3)
    axis[int(np.argmax(shapes.as_shape(shape).extent))] = 1.0
    return axis


class PhysicsPredictor:
    """MuJoCo as the predictor: the recorded finger path replayed against the object.

    The finger path is replayed in the push world built with ``physics``, with the learning
    data's pusher (``fit``): by default (``replay="arm"``) the arm itself is driven along it
    (`pushrs.sim.replay.arm_replay`), so that the fingertip yields at an impact as the arm's does;
    a path the arm cannot follow (`arm_can_follow`: out of reach, or a rod's or plate's
    orientation the arm does not hold) is replayed kinematically instead, and counted in
    ``kinematic_fallbacks``. ``replay="kinematic"`` moves a pusher body exactly along every path
    (`pushrs.sim.replay.replay`). With the world's true parameters the replay reproduces the
    recorded trials (E < 1 mm on average, tested); the baselines give it wrong ones.

    Args:
        physics: the engine's parameters (default `PhysicsParams()`, the world's true ones).
        com_shift: metres by which the centre of mass is moved along the predicted shape's
            `longest_axis` (set per shape, since the predicted shape may differ from the learned
            one); added to ``physics.object_com_offset``.
        name: a label for tables.
        replay: "arm" (default) or "kinematic" (`pushrs.sim.replay.REPLAYS`).
        passes: the arm replay's passes (1, or 2 to correct its references by the first pass's
            fingertip error: closer to the recording, twice the cost).

    Attributes:
        physics: as given (its finger radius replaced by the data's in `fit`).
        replay, passes: as given.
        dt: the learning trials' sampling interval, from `fit`.
        n_samples: learning samples seen by `fit`.
        kinematic_fallbacks: paths the arm could not follow, replayed kinematically.
    """

    causal_rollouts = False
    """A replay's poses near a path's end depend on the path after them (the arm's references
    are interpolated ahead), so a path padded with the finger at rest replays differently (by
    up to 1e-7 m): `pushrs.plan.Planner` rolls its candidates out one at a time, as before
    `predict_trajectories` existed."""

    def __init__(self, physics: PhysicsParams | None = None, *, com_shift: float = 0.0,
                 name: str = "physics", replay: str = "arm", passes: int = 1) -> None:
        if physics is not None and not isinstance(physics, PhysicsParams):
            raise ValueError(f"physics: expected a PhysicsParams or None, got {type(physics)}")
        if not math.isfinite(com_shift):
            raise ValueError(f"com_shift: expected a finite number, got {com_shift!r}")
        self.physics = physics or PhysicsParams()
        self.com_shift = float(com_shift)
        self.name = name
        self.replay = check_replay(replay)
        self.passes = check_passes(passes)
        self.kinematic_fallbacks = 0
        self._arm_worlds: dict[Any, World] = {}
        self.dt: float | None = None
        self.pusher: pushers.Pusher | None = None
        self.n_samples = 0
        self._worlds: dict[Any, ReplayWorld] = {}
        self.identification: dict[str, Any] = {}
        """How the parameters were fitted (`identify_friction`'s record), empty when given."""

    def fit(self, dataset) -> PhysicsPredictor:
        """Take the finger geometry and sampling interval of ``dataset``; returns self.

        Raises:
            ValueError: if ``dataset`` is empty or mixes finger radii or intervals.
        """
        trials = learning_trials(dataset)
        self.pusher = one_pusher(trials)
        self.physics = with_pusher(self.physics, self.pusher)
        self.dt = one_dt(trials)
        self.n_samples = sum(t.n_steps - 1 for t in trials)
        self._worlds = {}
        self._arm_worlds = {}
        return self

    def __getstate__(self) -> dict[str, Any]:
        # The cached MuJoCo worlds are rebuilt where the predictor is unpickled (a Ray task).
        return {**self.__dict__, "_worlds": {}, "_arm_worlds": {}}

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A pickle without these fields is of a kinematic replay.
        self.__dict__.update({"replay": "kinematic", "passes": 1, "kinematic_fallbacks": 0,
                              "_arm_worlds": {}, **state})

    def set_friction(self, table_friction: float, finger_friction: float) -> None:
        """Replay from now on with these sliding frictions: the arm worlds built so far are
        changed in place (`pushrs.sim.World.set_friction`, the same numbers as new ones), the
        kinematic ones are built anew when next needed.

        Raises:
            ValueError: on a friction `PhysicsParams` refuses.
        """
        self.physics = self.physics.replace(table_friction=float(table_friction),
                                            finger_friction=float(finger_friction))
        for world in self._arm_worlds.values():
            world.set_friction(table_friction, finger_friction)
        self._worlds = {}

    def physics_for(self, shape) -> PhysicsParams:
        """The parameters the engine uses for ``shape`` (with ``com_shift`` applied)."""
        shape = shapes.as_shape(shape)
        if self.com_shift == 0.0:
            return self.physics
        com = np.asarray(self.physics.object_com_offset) + self.com_shift * longest_axis(shape)
        return self.physics.replace(object_com_offset=tuple(com.tolist()))

    def world(self, shape) -> ReplayWorld:
        """The kinematic replay world of ``shape`` (built once per shape)."""
        shape = shapes.as_shape(shape)
        key = repr(shape.to_dict())
        if key not in self._worlds:
            self._worlds[key] = ReplayWorld(shape, self.physics_for(shape), pusher=self.pusher)
        return self._worlds[key]

    def arm_world(self, shape) -> World:
        """The arm world (`pushrs.sim.World`) of ``shape`` that the arm replay drives (built once
        per shape)."""
        shape = shapes.as_shape(shape)
        key = repr(shape.to_dict())
        if key not in self._arm_worlds:
            self._arm_worlds[key] = World(shape, self.physics_for(shape), pusher=self.pusher)
        return self._arm_worlds[key]

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           ) -> np.ndarray:
        """Object poses (T, 7) along ``finger_pose`` (T, 7), sampled every ``dt``.

        ``seed`` is accepted for the common interface; the simulation is deterministic.

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
            pushrs.SimulationError: if the simulation diverges.
        """
        if self.dt is None:
            raise RuntimeError("PhysicsPredictor is not fitted: call fit(dataset) first")
        shape = shapes.as_shape(shape)
        b, fingers = check_inputs(initial_object_pose, finger_pose)
        if len(fingers) == 1:
            return b[None].copy()
        if self.replay == "arm":
            world = self.arm_world(shape)
            if arm_can_follow(world, fingers):
                return arm_replay(shape, b, fingers, self.dt, world=world, passes=self.passes)
            self.kinematic_fallbacks += 1
        return replay(shape, b, fingers, self.dt, world=self.world(shape))

    def predict_steps(self, shape, object_poses, finger_poses, next_finger_poses
                      ) -> np.ndarray:
        """(K, 7) the object poses after one step ``dt`` of K pushes, each from its own
        (arbitrary) pose: the kinematic replay world reset with the object at rest at
        ``object_poses[k]`` and the pusher placed at ``finger_poses[k]``, then moved to
        ``next_finger_poses[k]`` (all (K, 7)). Kinematic whatever ``replay``: the arm cannot be
        put at an arbitrary pose without a settling of its own; the object's velocity is not
        carried from step to step (a learnt residual sees that bias). Raises as
        `predict_trajectory`.
        """
        if self.dt is None:
            raise RuntimeError("PhysicsPredictor is not fitted: call fit(dataset) first")
        shape = shapes.as_shape(shape)
        b = np.asarray(object_poses, dtype=np.float64)
        a = np.asarray(finger_poses, dtype=np.float64)
        a1 = np.asarray(next_finger_poses, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 7:
            raise ValueError(f"object_poses: expected shape (K, 7), got {b.shape}")
        for name, v in (("finger_poses", a), ("next_finger_poses", a1)):
            if v.shape != b.shape:
                raise ValueError(f"{name}: expected shape {b.shape}, got {v.shape}")
        world = self.world(shape)
        out = np.empty_like(b)
        for k in range(len(b)):
            b_k, fingers = check_inputs(b[k], np.stack([a[k], a1[k]]))
            out[k] = replay(shape, b_k, fingers, self.dt, world=world)[-1]
        return out

    def predict_trajectories(self, shape, initial_object_poses, finger_poses, *, seeds=None,
                             workers: int = 1, executor: Executor | None = None) -> np.ndarray:
        """Object poses (K, T, 7) of K trials: trial ``k`` is ``predict_trajectory(shape,
        initial_object_poses[k], finger_poses[k])`` to the last bit, whatever the workers.

        Args:
            shape: the object's shape (or a preset name).
            initial_object_poses: (K, 7) object poses at ``t = 0``.
            finger_poses: (K, T, 7) the finger's poses.
            seeds: accepted for the common interface (the simulation is deterministic).
            workers: processes that replay the trials (1: this process), when no ``executor``
                is given: a pool started for this call.
            executor: a process pool of :func:`replay_pool` to replay in (its start-up paid
                once for many calls, e.g. every physics baseline of one experiment row).

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses or ``workers``.
            pushrs.SimulationError: if a simulation diverges.
        """
        if self.dt is None:
            raise RuntimeError("PhysicsPredictor is not fitted: call fit(dataset) first")
        shape = shapes.as_shape(shape)
        b = np.asarray(initial_object_poses, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 7:
            raise ValueError(f"initial_object_poses: expected shape (K, 7), got {b.shape}")
        f = np.asarray(finger_poses, dtype=np.float64)
        if f.ndim != 3 or f.shape[0] != len(b) or f.shape[2] != 7:
            raise ValueError(f"finger_poses: expected shape ({len(b)}, T, 7), got {f.shape}")
        if seeds is not None and len(seeds) != len(b):
            raise ValueError(f"seeds: expected {len(b)} seeds, got {len(seeds)}")
        n = check_workers(workers)
        for k in range(len(b)):  # every input checked before any replay
            check_inputs(b[k], f[k])
        if executor is None and (n == 1 or len(b) < 2):
            return np.stack([self.predict_trajectory(shape, b[k], f[k]) for k in range(len(b))]
                            ) if len(b) else np.empty((0, f.shape[1], 7))
        own = executor is None
        pool = replay_pool(min(n, len(b))) if own else executor
        try:
            clone = copy.copy(self)  # without its worlds (__getstate__) or fallback count
            clone.kinematic_fallbacks = 0
            state = pickle.dumps(clone)
            futures = [pool.submit(_replay_task, state, shape, b[k], f[k]) for k in range(len(b))]
            try:
                out = [fut.result() for fut in futures]
            except BaseException:
                for fut in futures:  # a shared pool does not run the rest of a failed call
                    fut.cancel()
                raise
        finally:
            if own:
                pool.shutdown(cancel_futures=True)
        self.kinematic_fallbacks += sum(fallbacks for _, fallbacks in out)
        return np.stack([poses for poses, _ in out])

    def __repr__(self) -> str:
        return f"PhysicsPredictor({self.name!r}, replay={self.replay!r})"


def replay_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes for :meth:`PhysicsPredictor.predict_trajectories`'
    ``executor``. Each worker keeps the predictors it was sent, with their MuJoCo worlds, for
    the next trials of the same predictor (a replay resets its world: the same numbers as a new
    one). The caller shuts it down (``with replay_pool(2) as pool: ...``)."""
    from pushrs.sim.engines import context, worker_setup

    return ProcessPoolExecutor(check_workers(workers), mp_context=context(),
                               initializer=worker_setup)


_REPLAYERS: dict[bytes, PhysicsPredictor] = {}
"""A replay worker's predictors, by their pickled state (at most `_REPLAYERS_MAX`)."""

_REPLAYERS_MAX = 16


def _replay_task(state: bytes, shape, b: np.ndarray, fingers: np.ndarray):
    """One trial of `PhysicsPredictor.predict_trajectories` in a worker: its poses, and 1 if
    the arm could not follow the path (a kinematic fallback), else 0."""
    model = _REPLAYERS.get(state)
    if model is None:
        if len(_REPLAYERS) >= _REPLAYERS_MAX:
            _REPLAYERS.clear()
        model = _REPLAYERS[state] = pickle.loads(state)
    before = model.kinematic_fallbacks
    poses = model.predict_trajectory(shape, b, fingers)
    return poses, model.kinematic_fallbacks - before
