"""Baselines that need no learning: "follow the finger" and MuJoCo with mis-specified parameters.

- `FollowPredictor`: the geometric guess. When the finger's next pose would penetrate the object
  at its current pose, the object takes the smallest horizontal translation that removes the
  penetration (pushed along, no rotation); otherwise it stays (docs/predictor.md, Baselines).
- `PhysicsPredictor`: the physics engine as the predictor. The recorded finger path is replayed
  (`pushrs.sim.replay`: by default with the arm itself, `replay="arm"`, or with a kinematic
  pusher, `replay="kinematic"`) against the object with given `PhysicsParams`.
- `identify_friction`: fits the sliding frictions of the engine by minimising E on learning
  trials (`scipy.optimize`).
- `PHYSICS_BASELINES` and `physics_baseline`: the named mis-specifications the experiments use.

Both predictors have the `fit(dataset) -> self` and
`predict_trajectory(shape, initial_object_pose (7,), finger_pose (T, 7), *, seed=None) -> (T, 7)`
of `pushrs.PushPredictor`, so the experiments score them the same way.
"""

from __future__ import annotations

import copy
import math
import os
import pickle
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

import numpy as np
from scipy import optimize

from pushrs import metrics, pushers, shapes
from pushrs.data import validate_poses
from pushrs.geometry import proximity_query
from pushrs.model.contact import push_out_pose
from pushrs.sim.params import PhysicsParams
from pushrs.sim.replay import REPLAYS, ReplayWorld, arm_can_follow, arm_replay, replay
from pushrs.sim.world import World

__all__ = [
    "FOLLOW_MAX_ITERATIONS",
    "FOLLOW_SUBSTEP_FRACTION",
    "FOLLOW_TOLERANCE",
    "PHYSICS_BASELINES",
    "FollowPredictor",
    "PhysicsPredictor",
    "follow_half_width",
    "identify_friction",
    "longest_axis",
    "physics_baseline",
]

#: Penetration (m) that `FollowPredictor` leaves: below a micron, far below any error reported.
FOLLOW_TOLERANCE = 1e-6
#: Translations per step at most; a convex piece needs one, a corner between two pieces (the
#: polyflap's hinge) a few more, since each translation is the first-order one along the normal.
FOLLOW_MAX_ITERATIONS = 8
#: Below this horizontal length of the contact normal the finger presses (nearly) straight down
#: on the object: the table holds the object up and no horizontal translation removes it.
FOLLOW_MIN_HORIZONTAL = 1e-3
#: With ``sweep=True`` the finger moves from one pose to the next in sub-steps of at most this
#: fraction of its half-width (`follow_half_width`), so that it never sinks past its own centre
#: (a sphere's) or axis (a rod's) into the object, where the proximity query's contact normal,
#: taken from the object's closest point to that centre, turns over.
FOLLOW_SUBSTEP_FRACTION = 0.5


def follow_half_width(pusher: pushers.Pusher) -> float:
    """The pusher's half-width across a push (m): a sphere's or rod's radius, half a plate's
    thickness."""
    if pusher.kind == "plate":
        return 0.5 * pusher.params["thickness"]
    return float(pusher.radius)


def _trials(dataset) -> list:
    trials = list(dataset)
    if not trials:
        raise ValueError("dataset: expected at least one trial, got none")
    return trials


def _pusher(trials) -> pushers.Pusher:
    """The one pusher of ``trials`` (a sphere of ``finger_radius`` for format-1 data)."""
    pusher = trials[0].pusher
    if any(t.pusher != pusher for t in trials):
        raise ValueError("dataset: expected one pusher for all trials")
    return pusher


def _with_pusher(physics: PhysicsParams, pusher: pushers.Pusher) -> PhysicsParams:
    """``physics`` with its finger radius set from a sphere pusher (left alone otherwise)."""
    return physics.replace(finger_radius=pusher.radius) if pusher.kind == "sphere" else physics


def _dt(trials) -> float:
    dt = float(trials[0].dt)
    if any(not math.isclose(float(t.dt), dt) for t in trials):
        raise ValueError("dataset: expected one sampling interval dt for all trials")
    return dt


def _check_replay(replay: str) -> str:
    if replay not in REPLAYS:
        raise ValueError(f"replay: expected one of {REPLAYS}, got {replay!r}")
    return replay


def _check_passes(passes) -> int:
    if isinstance(passes, bool) or passes not in (1, 2):
        raise ValueError(f"passes: expected 1 or 2, got {passes!r}")
    return int(passes)


def _check_inputs(initial_object_pose, finger_pose) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(initial_object_pose, dtype=np.float64)
    if b.shape != (7,) or not np.all(np.isfinite(b)):
        raise ValueError(f"initial_object_pose: expected 7 finite numbers, got shape {b.shape}")
    fingers = validate_poses("finger_pose", finger_pose, min_rows=1)
    return b, fingers


class FollowPredictor:
    """"Follow the finger": the object is pushed along by the finger, translating, never turning.

    At each step t -> t+1, with the object at its pose P_t and the finger at its next pose
    A_{t+1}: if the finger would penetrate the object (signed distance d < 0, from the proximity
    query the predictor uses), the object is translated horizontally by the smallest amount that
    removes the penetration, -d / |n_h|^2 * n_h, where n_h is the horizontal part of the contact
    normal n (object -> finger); this is repeated (at most `FOLLOW_MAX_ITERATIONS` times) until
    d >= -`FOLLOW_TOLERANCE`. Otherwise P_{t+1} = P_t. The orientation and height never change:
    the table holds the object, and the guess has no notion of torque.

    With ``sweep=True`` (the default) the finger goes from A_t to A_{t+1} in equal sub-steps of
    at most `FOLLOW_SUBSTEP_FRACTION` times its half-width (`follow_half_width`; positions
    linear, orientations slerped), the object pushed out at each, so that a thin pusher moving
    further than its radius in one sample (a 5 mm rod at 1.2 cm per 0.1 s) pushes the object
    along instead of jumping through it. ``sweep=False`` is the one-step rule above.

    Args:
        sweep: sub-step the finger's motion between samples (see above).

    Attributes:
        pusher: the learning trials' pusher, from `fit` (None before); `finger_radius` is a
            sphere's radius.
        n_samples: learning samples seen by `fit` (it learns nothing from them).
    """

    def __init__(self, *, sweep: bool = True) -> None:
        if not isinstance(sweep, bool):
            raise TypeError(f"sweep: expected True or False, got {sweep!r}")
        self.sweep = sweep
        self.pusher: pushers.Pusher | None = None
        self.n_samples = 0

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Predictors pickled before the sweep existed took one step per sample.
        self.__dict__.update({"sweep": False, **state})

    @property
    def finger_radius(self) -> float | None:
        """The sphere pusher's radius (None before `fit`, or for a rod or plate)."""
        return None if self.pusher is None else self.pusher.radius

    def fit(self, dataset) -> FollowPredictor:
        """Record the finger geometry of ``dataset`` (a `pushrs.Dataset` or trials); returns self.

        Raises:
            ValueError: if ``dataset`` is empty or mixes finger radii.
        """
        trials = _trials(dataset)
        self.pusher = _pusher(trials)
        self.n_samples = sum(t.n_steps - 1 for t in trials)
        return self

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           ) -> np.ndarray:
        """Object poses (T, 7) along ``finger_pose`` (T, 7); row 0 is ``initial_object_pose``.

        ``seed`` is accepted for the common interface; the prediction is deterministic.

        Raises:
            RuntimeError: if not fitted.
            ValueError: on malformed poses.
        """
        if self.pusher is None:
            raise RuntimeError("FollowPredictor is not fitted: call fit(dataset) first")
        shape = shapes.as_shape(shape)
        b, fingers = _check_inputs(initial_object_pose, finger_pose)
        query = proximity_query(shape, self.pusher)
        poses = np.empty((len(fingers), 7))
        poses[0] = b
        pose = b.copy()
        step = FOLLOW_SUBSTEP_FRACTION * follow_half_width(self.pusher)
        for t in range(len(fingers) - 1):
            for a1 in _sweep(fingers[t], fingers[t + 1], step if self.sweep else np.inf):
                _push_out(query, a1, pose)
            poses[t + 1] = pose
        return poses


def _sweep(a0: np.ndarray, a1: np.ndarray, step: float) -> np.ndarray:
    """(K, 7) finger poses from a0 (excluded) to a1 (included), at most ``step`` apart."""
    k = max(1, math.ceil(float(np.linalg.norm(a1[:3] - a0[:3])) / step))
    if k == 1:
        return a1[None]
    s = np.arange(1, k + 1) / k
    out = np.empty((k, 7))
    out[:, :3] = a0[:3] + s[:, None] * (a1[:3] - a0[:3])
    q0 = a0[3:] / np.linalg.norm(a0[3:])
    q1 = a1[3:] / np.linalg.norm(a1[3:])
    if q0 @ q1 < 0:
        q1 = -q1
    angle = math.acos(min(1.0, float(q0 @ q1)))
    if angle < 1e-9:
        out[:, 3:] = q1
    else:
        out[:, 3:] = (np.sin((1 - s) * angle)[:, None] * q0
                      + np.sin(s * angle)[:, None] * q1) / math.sin(angle)
    out[-1] = a1
    return out


def _push_out(query, finger: np.ndarray, pose: np.ndarray) -> None:
    """Translate ``pose`` (in place) horizontally out of the finger at ``finger`` (7,): the
    predictor's push-out with ``follow``'s tolerance, iterations and threshold."""
    push_out_pose(query, finger, pose, 0.0, FOLLOW_TOLERANCE, FOLLOW_MAX_ITERATIONS,
                  FOLLOW_MIN_HORIZONTAL)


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
        self.replay = _check_replay(replay)
        self.passes = _check_passes(passes)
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
        trials = _trials(dataset)
        self.pusher = _pusher(trials)
        self.physics = _with_pusher(self.physics, self.pusher)
        self.dt = _dt(trials)
        self.n_samples = sum(t.n_steps - 1 for t in trials)
        self._worlds = {}
        self._arm_worlds = {}
        return self

    def __getstate__(self) -> dict[str, Any]:
        # The cached MuJoCo worlds are rebuilt where the predictor is unpickled (a Ray task).
        return {**self.__dict__, "_worlds": {}, "_arm_worlds": {}}

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Predictors pickled before the arm replay existed replayed kinematically.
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
        b, fingers = _check_inputs(initial_object_pose, finger_pose)
        if len(fingers) == 1:
            return b[None].copy()
        if self.replay == "arm":
            world = self.arm_world(shape)
            if arm_can_follow(world, fingers):
                return arm_replay(shape, b, fingers, self.dt, world=world, passes=self.passes)
            self.kinematic_fallbacks += 1
        return replay(shape, b, fingers, self.dt, world=self.world(shape))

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
        n = _check_workers(workers)
        for k in range(len(b)):  # every input checked before any replay
            _check_inputs(b[k], f[k])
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


def _check_workers(workers, *, allow_none: bool = False) -> int:
    """The number of worker processes ``workers`` asks for (None, where allowed: one per CPU).

    Raises:
        ValueError: naming ``workers`` when it is not a positive integer (or None, if allowed).
    """
    if allow_none and workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        what = "a positive integer or None" if allow_none else "a positive integer"
        raise ValueError(f"workers: expected {what}, got {workers!r}")
    return workers


def replay_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes for :meth:`PhysicsPredictor.predict_trajectories`'
    ``executor``. Each worker keeps the predictors it was sent, with their MuJoCo worlds, for
    the next trials of the same predictor (a replay resets its world: the same numbers as a new
    one). The caller shuts it down (``with replay_pool(2) as pool: ...``)."""
    from pushrs.sim.engines import _context, _worker_setup

    return ProcessPoolExecutor(_check_workers(workers), mp_context=_context(),
                               initializer=_worker_setup)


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


def _scale_friction(physics: PhysicsParams, factor: float) -> PhysicsParams:
    return physics.replace(table_friction=physics.table_friction * factor,
                           finger_friction=physics.finger_friction * factor)


def _scale_mass(physics: PhysicsParams, factor: float) -> PhysicsParams:
    if physics.object_mass is not None:
        return physics.replace(object_mass=physics.object_mass * factor)
    return physics.replace(object_density=physics.object_density * factor)


#: The experiments' physics baselines: method name -> what is wrong with the engine. Sliding
#: friction scales both sliding coefficients of the object's contacts (table and finger); mass
#: scales the density; the centre of mass moves 1 cm along the predicted shape's longest axis;
#: "identified" fits the frictions on the learning trials (`identify_friction`).
PHYSICS_BASELINES: dict[str, str] = {
    "physics-friction-x0.5": "sliding friction x 0.5",
    "physics-friction-x2": "sliding friction x 2",
    "physics-mass-x2": "mass x 2",
    "physics-com-1cm": "centre of mass 1 cm along the longest axis",
    "physics-identified": "friction identified on the learning trials",
}

#: Centre-of-mass shift of "physics-com-1cm" (m).
COM_SHIFT = 0.01


def physics_baseline(method: str, learn, *, physics: PhysicsParams | None = None,
                     replay: str = "arm", **identify: Any) -> PhysicsPredictor:
    """The fitted `PhysicsPredictor` of one of `PHYSICS_BASELINES`.

    Args:
        method: a key of `PHYSICS_BASELINES`.
        learn: the learning trials (finger geometry; the identification data).
        physics: the true parameters that the mis-specifications start from (default
            `PhysicsParams()`, the experiments' world).
        replay: the predictor's replay, "arm" (default) or "kinematic" (`PhysicsPredictor`);
            "physics-identified" is also fitted with it.
        **identify: passed to `identify_friction` for "physics-identified".

    Raises:
        ValueError: for an unknown method.
    """
    base = physics or PhysicsParams()
    _check_replay(replay)
    if method == "physics-friction-x0.5":
        model = PhysicsPredictor(_scale_friction(base, 0.5), name=method, replay=replay)
    elif method == "physics-friction-x2":
        model = PhysicsPredictor(_scale_friction(base, 2.0), name=method, replay=replay)
    elif method == "physics-mass-x2":
        model = PhysicsPredictor(_scale_mass(base, 2.0), name=method, replay=replay)
    elif method == "physics-com-1cm":
        model = PhysicsPredictor(base, com_shift=COM_SHIFT, name=method, replay=replay)
    elif method == "physics-identified":
        fitted, record = identify_friction(learn, physics=base, return_record=True,
                                           replay=replay, **identify)
        model = PhysicsPredictor(fitted, name=method, replay=replay)
        model.identification = record
    else:
        raise ValueError(f"method: unknown physics baseline {method!r}; expected one of "
                         f"{sorted(PHYSICS_BASELINES)}")
    return model.fit(learn)


#: Grid (per coefficient) of `identify_friction`'s coarse search: 0.1 to 1.6 in factors of sqrt(2),
#: not containing the world's true values (0.5 table, 0.3 finger), so the fit has to find them.
#: E is sharp in the frictions (on 10 box trials: 0.75 mm at the truth, 5.5 mm at a table friction
#: of 0.6), so a coarser grid (factors of 2) let Nelder-Mead settle in a wrong basin.
FRICTION_GRID = tuple(round(0.1 * 2 ** (k / 2), 4) for k in range(9))


_IDENTIFY: dict[str, Any] = {}
"""A worker process's share of `identify_friction`: the trials, the other parameters, the replay."""


def _identify_init(trials, base: PhysicsParams, replay: str) -> None:
    from pushrs.sim.engines import _worker_setup

    _worker_setup()
    _IDENTIFY.update(trials=trials, base=base, replay=replay)


def _replay_error(trials, base: PhysicsParams, replay: str, table: float, finger: float,
                  k: int, last: dict | None = None) -> float:
    """E of learning trial ``k`` replayed with the frictions ``(table, finger)``; ``last`` keeps
    the predictor of the last frictions asked, whose MuJoCo worlds the next trials reuse (a
    replay resets its world, and `PhysicsPredictor.set_friction` changes the frictions in place:
    the same numbers as new worlds, tested)."""
    if last is not None and "model" in last:
        model = last["model"]
        if last["key"] != (table, finger):
            model.set_friction(table, finger)
            last["key"] = (table, finger)
    else:
        p = base.replace(table_friction=table, finger_friction=finger)
        model = PhysicsPredictor(p, replay=replay).fit(trials)
        if last is not None:
            last.update(key=(table, finger), model=model)
    t = trials[k]
    pred = model.predict_trajectory(t.shape, t.object_pose[0], t.finger_pose)
    return metrics.trajectory_error(t.shape, t.object_pose, pred, seed=k)


def _identify_task(table: float, finger: float, ks: list[int]) -> list[float]:
    """E of the learning trials ``ks`` replayed with ``(table, finger)`` (one world for them)."""
    s = _IDENTIFY
    last = s.setdefault("last", {})
    return [_replay_error(s["trials"], s["base"], s["replay"], table, finger, k, last)
            for k in ks]


#: Learning trials that every grid cell of `identify_friction` is first replayed on, and how
#: many more each surviving cell gets per round of the race.
RACE_FIRST, RACE_STEP = 2, 2


def identify_friction(dataset, *, physics: PhysicsParams | None = None, max_trials: int = 10,
                      grid=FRICTION_GRID, bounds=(0.02, 3.0), maxfev: int = 40,
                      return_record: bool = False, replay: str = "arm",
                      workers: int | None = 1):
    """Fit the engine's sliding frictions to learning trials by minimising E (eq. 15).

    Two coefficients are fitted: ``table_friction`` (object on table) and ``finger_friction``
    (finger on object); the fingertip and the table geoms have MuJoCo priority over the object's,
    so each contact takes its coefficient from them, and both shape a push (whether the finger
    slides along the object or turns it). Mass and centre of mass stay at ``physics``'s. The
    mean E of the replays (``replay``, as `PhysicsPredictor`'s) of the first ``max_trials``
    learning trials is minimised: a
    grid search over ``grid`` x ``grid``, then Nelder-Mead in log coordinates from the best cell
    (`scipy.optimize.minimize`, at most ``maxfev`` evaluations), within ``bounds``.

    Args:
        dataset: the learning trials (`pushrs.Dataset` or a sequence of `pushrs.Trial`).
        physics: the other parameters (default `PhysicsParams()`).
        max_trials: learning trials used (the first ones); bounds the cost.
        grid: candidate values of each coefficient for the coarse search.
        bounds: (lo, hi) range of both coefficients.
        maxfev: Nelder-Mead's evaluation limit.

        return_record: also return the fit's record.
        replay: "arm" (default) or "kinematic": how the trials are replayed (`PhysicsPredictor`).
        workers: processes that replay the trials (1: this process; None: one per CPU). The
            grid's cells are replayed all at once, and each Nelder-Mead evaluation's trials side
            by side; every replay is the same whatever the count (so is the fit, tested).

    Returns:
        ``physics`` with the fitted ``table_friction`` and ``finger_friction``; with
        ``return_record``, ``(params, record)``, the record a JSON-able dict of the fitted values,
        the fitted E ("error_m"), E at ``physics``'s own values ("error_at_given_m"), the best
        grid cell and the number of distinct evaluations.

    Raises:
        ValueError: on an empty dataset or bad settings.
    """
    trials = _trials(dataset)
    if isinstance(max_trials, bool) or not isinstance(max_trials, int) or max_trials < 1:
        raise ValueError(f"max_trials: expected a positive integer, got {max_trials!r}")
    lo, hi = (float(b) for b in bounds)
    if not (0 < lo < hi):
        raise ValueError(f"bounds: expected 0 < lo < hi, got {bounds!r}")
    grid = [float(g) for g in grid]
    if not grid or any(not (lo <= g <= hi) for g in grid):
        raise ValueError(f"grid: expected values within bounds {bounds!r}, got {grid!r}")
    _check_replay(replay)
    n_workers = _check_workers(workers, allow_none=True)
    pusher = _pusher(trials)
    base = _with_pusher(physics or PhysicsParams(), pusher)
    _dt(trials)  # one sampling interval
    used = trials[:max_trials]
    n = len(used)
    # Per (table, finger): the E of its first trials, in trial order; and the mean E of the
    # pairs replayed on all of them (the same np.mean of the same list as a full evaluation).
    errs: dict[tuple[float, float], list[float]] = {}
    cache: dict[tuple[float, float], float] = {}
    pool = None
    if n_workers > 1:
        from pushrs.sim.engines import _context

        # No more workers than replays at once (the grid's first round, the given values').
        pool = ProcessPoolExecutor(min(n_workers, (len(grid) ** 2 + 1) * n),
                                   mp_context=_context(), initializer=_identify_init,
                                   initargs=(used, base, replay))

    def key_of(a: float, b: float) -> tuple[float, float]:
        return (round(a, 6), round(b, 6))

    # This process's world, its frictions changed for each pair (as a worker's).
    last: dict = {}

    def advance(wants: dict[tuple[float, float], int]) -> None:
        """Replays every key's next trials up to ``wants[key]`` of them, all at once (a key's
        trials in contiguous chunks, one world each, as many chunks as workers when the keys
        are fewer than the workers)."""
        parts = n_workers if (pool is not None and len(wants) < n_workers) else 1
        tasks = []
        for key, upto in wants.items():
            ks = list(range(len(errs.setdefault(key, [])), min(upto, n)))
            if ks:
                size = -(-len(ks) // parts)
                tasks += [(key, ks[i:i + size]) for i in range(0, len(ks), size)]
        if pool is None:
            results = [[_replay_error(used, base, replay, *key, k, last) for k in ks]
                       for key, ks in tasks]
        else:
            results = [f.result() for f in
                       [pool.submit(_identify_task, *key, ks) for key, ks in tasks]]
        for (key, _), r in zip(tasks, results):
            errs[key].extend(r)  # the chunks of a key are in trial order
        for key in wants:
            if len(errs[key]) == n and key not in cache:
                cache[key] = float(np.mean(errs[key]))

    def mean_error(table: float, finger: float) -> float:
        key = key_of(table, finger)
        if key not in cache:
            advance({key: n})
        return cache[key]

    def objective(x: np.ndarray) -> float:
        table, finger = np.clip(np.exp(x), lo, hi)
        return mean_error(float(table), float(finger))

    def race() -> list[tuple[float, float, float]]:
        """``(mean E, table, finger)`` of the grid's cells that can be its best: every cell is
        replayed on the first trials, then the most promising one on all of them, and the
        rest a few trials more per round while their partial sum / n, a lower bound of their
        mean E (each trial's E is >= 0), is within the best complete cell's mean E. A cell
        beyond it cannot be the best, so the best cell, and the fit, are those of the full
        grid (tested) at a fraction of its replays."""
        cells = {key_of(a, b): (a, b) for a in grid for b in grid}
        advance({key: RACE_FIRST for key in cells if key not in cache}
                | {key_of(base.table_friction, base.finger_friction): n})
        while True:
            done = [cache[key] for key in cells if key in cache]
            best = min(done, default=math.inf)
            # Beyond the best complete mean by more than the sums' rounding: not the best.
            live = [key for key in cells if key not in cache
                    and sum(errs[key]) / n <= best * (1 + 1e-9) + 1e-300]
            if not live:
                break
            lead = min(live, key=lambda key: (sum(errs[key]) / len(errs[key]), key))
            advance({key: n if key == lead else len(errs[key]) + RACE_STEP for key in live})
        return [(cache[key], a, b) for key, (a, b) in cells.items() if key in cache]

    try:
        cells = race()
        start_error = mean_error(base.table_friction, base.finger_friction)
        _, a0, b0 = min(cells)
        res = optimize.minimize(objective, np.log([a0, b0]), method="Nelder-Mead",
                                options={"maxfev": maxfev, "xatol": 0.02, "fatol": 1e-5})
        table, finger = (float(v) for v in np.clip(np.exp(res.x), lo, hi))
        final_error = mean_error(table, finger)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    fitted = base.replace(table_friction=table, finger_friction=finger)
    record = {
        "table_friction": table,
        "finger_friction": finger,
        "error_m": final_error,
        "error_at_given_m": start_error,
        "grid_best": [a0, b0],
        # Distinct pairs looked at (the grid's cells whether the race finished them or not).
        "evaluations": len(set(cache) | {key_of(a, b) for a in grid for b in grid}),
        "replays": sum(len(v) for v in errs.values()),
        "trials": len(used),
        "replay": replay,
    }
    return (fitted, record) if return_record else fitted
