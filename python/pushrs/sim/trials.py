"""Random push trials: settle an object in a random stable pose, push it along a straight line.

`run_trial(shape, seed)` draws everything from `seed` (see `TrialConfig` for the variability and
docs/world.md for the protocol); `simulate_push(shape, object_pose, path)` runs a *given* finger
path from a given initial object pose (test trials, replays, the renderer).

Each trial records T = duration / sample_dt + 1 poses (101 for the paper's 10 s sampled every
0.1 s, i.e. 100 motions), t = 0 included.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from pushrs import pushers as _pushers
from pushrs._check import check_seed
from pushrs.data import Trial
from pushrs.geometry import ProximityQuery, proximity_query, transform_points
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import DictFields, PhysicsParams
from pushrs.sim.world import World

__all__ = ["CONTROL_DT", "MAX_DURATION", "MAX_SAMPLES", "FingerPath", "TrialConfig",
           "check_trial_settings", "run_trial", "settle_object", "simulate_push"]

#: Spacing of the IK knots of a finger path in seconds; joint references are interpolated
#: linearly between them (chord error well under 0.1 mm at the push speeds used).
CONTROL_DT = 0.01
#: Touch force above this (N) counts as finger/object contact.
CONTACT_FORCE = 1e-6
_PROFILES = ("minimum-jerk", "constant")
#: Volume points drawn to find an aim point near the finger's height.
AIM_CANDIDATES = 256
#: Resolution (m) of the search for the push's start point along the approach line.
START_STEP = 0.0025
#: The start point is searched at most this far (m) back from the aim point (larger than any
#: object's size plus the largest start distance).
MAX_START_BACK = 0.6
#: Longest trial (s) a `TrialConfig` accepts: the simulation steps and the control knots grow
#: with it (an hour is 1.8 million physics steps; the paper's trials last 10 s).
MAX_DURATION = 3600.0
#: Most samples a trial records (duration / sample_dt).
MAX_SAMPLES = 1_000_000


@dataclass(frozen=True)
class FingerPath:
    """A straight-line fingertip path: rest at `start`, move to `end`, rest there.

    Attributes:
        start: (3,) fingertip sphere centre at the start (world, metres).
        end: (3,) fingertip sphere centre at the end.
        t_start: time the motion begins (s).
        duration: time the motion takes (s, > 0).
        profile: "minimum-jerk" (smooth quintic timing, zero velocity and acceleration at both
            ends) or "constant" (constant speed).
    """

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    t_start: float = 0.0
    duration: float = 3.0
    profile: str = "minimum-jerk"

    def __post_init__(self) -> None:
        for name in ("start", "end"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration: must be positive, got {self.duration!r}")
        if not (math.isfinite(self.t_start) and self.t_start >= 0):
            raise ValueError(f"t_start: must be >= 0, got {self.t_start!r}")
        if self.profile not in _PROFILES:
            raise ValueError(f"profile: expected one of {_PROFILES}, got {self.profile!r}")

    @property
    def length(self) -> float:
        """Path length in metres."""
        return float(np.linalg.norm(np.subtract(self.end, self.start)))

    def progress(self, t: np.ndarray) -> np.ndarray:
        """(N,) fraction of the path done at times t (N,), in [0, 1]."""
        s = np.clip((np.asarray(t, dtype=np.float64) - self.t_start) / self.duration, 0.0, 1.0)
        if self.profile == "minimum-jerk":
            return s**3 * (10 - 15 * s + 6 * s * s)
        return s

    def position(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) commanded fingertip positions at times t (N,)."""
        a = np.asarray(self.start)
        b = np.asarray(self.end)
        return a + self.progress(t)[:, None] * (b - a)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict; `FingerPath(**d)` rebuilds it."""
        d = dataclasses.asdict(self)
        d["start"] = list(self.start)
        d["end"] = list(self.end)
        return d


@dataclass(frozen=True)
class TrialConfig(DictFields):
    """Variability of the random push trials (defaults: the paper's protocol, docs/world.md).

    Ranges `(lo, hi)` are sampled uniformly. Learning and test trials use the same config unless a
    caller passes another one.

    Attributes:
        duration: trial length in seconds (paper: 10 s).
        sample_dt: recording interval in seconds (paper: 0.1 s); a multiple of the timestep.
        object_distance: distance of the object's drop point from the arm's base axis (m).
        object_azimuth_deg: azimuth of the drop point around the base (degrees, 0 = straight ahead).
        drop_height: height of the object's lowest point above the table when dropped (m).
        settle_time: (min, max) simulated seconds for the dropped object to come to rest.
        settle_speed: the object is at rest when slower than this (m/s; rad/s over 10 for turns).
        aim_noise: s.d. (m) of the horizontal offset of the aim point from a point drawn uniformly
            in the object's volume within one finger radius of the finger's height ("a random
            point on or near the object").
        approach_deg: half range (degrees) of the approach azimuth around the line from the base to
            the aim point (the pushes go forwards, away from the arm).
        direction_noise_deg: s.d. (degrees) of the yaw noise added to the push direction after the
            start point is chosen, so the finger does not always head for the aim point exactly.
        height_margin: the finger's height is drawn in [radius + margin, object top - margin] (m).
        start_distance: gap (m) between the finger sphere's surface and the object at the start:
            the start is the first point back along the approach line from the aim point whose
            gap reaches the drawn value.
        push_length: length of the straight push (m; paper: ~25 cm).
        push_duration: time the push takes (s; paper: 2-5 s), setting its speed.
        push_start: time the finger starts moving (s).
        profile: timing profile of the push ("minimum-jerk" or "constant").
        max_attempts: pushes are redrawn (from the same random stream) when out of reach; this many
            tries before giving up with ValueError.
    """

    duration: float = 10.0
    sample_dt: float = 0.1
    object_distance: tuple[float, float] = (0.33, 0.38)
    object_azimuth_deg: tuple[float, float] = (-20.0, 20.0)
    drop_height: float = 0.01
    settle_time: tuple[float, float] = (0.5, 4.0)
    settle_speed: float = 2e-3
    aim_noise: float = 0.01
    approach_deg: float = 25.0
    direction_noise_deg: float = 5.0
    height_margin: float = 0.005
    start_distance: tuple[float, float] = (0.10, 0.15)
    push_length: tuple[float, float] = (0.23, 0.27)
    push_duration: tuple[float, float] = (2.0, 5.0)
    push_start: tuple[float, float] = (0.0, 0.5)
    profile: str = "minimum-jerk"
    max_attempts: int = 50

    def __post_init__(self) -> None:
        for name in ("duration", "sample_dt"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        if self.duration > MAX_DURATION:
            raise ValueError(f"duration: expected at most MAX_DURATION = {MAX_DURATION} s, got "
                             f"{self.duration!r}")
        if self.duration / self.sample_dt > MAX_SAMPLES:
            raise ValueError(f"sample_dt: {self.sample_dt!r} s gives more than MAX_SAMPLES = "
                             f"{MAX_SAMPLES} samples in {self.duration} s")
        for name in ("object_distance", "object_azimuth_deg", "settle_time", "start_distance",
                     "push_length", "push_duration", "push_start"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name}: expected a range (lo, hi) with lo <= hi, got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, (float(lo), float(hi)))
        if self.push_duration[0] <= 0:
            raise ValueError(f"push_duration: must be positive, got {self.push_duration!r}")
        if self.profile not in _PROFILES:
            raise ValueError(f"profile: expected one of {_PROFILES}, got {self.profile!r}")
        if (isinstance(self.max_attempts, bool) or not isinstance(self.max_attempts, int)
                or self.max_attempts < 1):
            raise ValueError(f"max_attempts: must be >= 1, got {self.max_attempts!r}")


def check_trial_settings(config: Any, physics: Any) -> None:
    """Raises ValueError naming `config` or `physics` when it is given (not None) and is not a
    `TrialConfig` or a `PhysicsParams`: what a collection checks before its workers start."""
    if config is not None and not isinstance(config, TrialConfig):
        raise ValueError(f"config: expected a pushrs.sim.TrialConfig, got {config!r}")
    if physics is not None and not isinstance(physics, PhysicsParams):
        raise ValueError(f"physics: expected a pushrs.sim.PhysicsParams, got {physics!r}")


def _uniform(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _steps(duration: float, timestep: float, name: str) -> int:
    n = round(duration / timestep)
    if n < 1 or abs(n * timestep - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"{name}: {duration} s is not a multiple of the timestep {timestep} s")
    return int(n)


def settle_object(
    world: World,
    xy: tuple[float, float],
    quat: np.ndarray,
    config: TrialConfig,
    *,
    seed: int | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Drop the object at `xy` with orientation `quat` and simulate until it rests.

    The arm is parked straight up (HOME_QPOS), far from the object, while it falls.

    Returns:
        (pose (7,), info): the resting pose and {"settle_time": s, "settled": bool}.

    Raises:
        SimulationError: if the simulation diverges.
    """
    m, d = world.model, world.data
    mujoco.mj_resetData(m, d)
    world.set_arm(np.zeros(5))
    quat = np.asarray(quat, dtype=np.float64)
    low = transform_points(np.r_[0, 0, 0, quat], world.shape.hull_points)[:, 2].min()
    world.set_object_pose(np.r_[xy[0], xy[1], config.drop_height - low, quat])
    chunk = max(1, round(0.02 / m.opt.timestep))
    t_min, t_max = config.settle_time
    calm_needed = 0.2  # seconds the object must stay slow to count as resting
    calm = 0.0
    settled = False
    while d.time < t_max:
        mujoco.mj_step(m, d, nstep=chunk)
        world.check(seed)
        lin, ang = world.object_speed()
        calm = calm + chunk * m.opt.timestep if (lin < config.settle_speed
                                                 and ang < 10 * config.settle_speed) else 0.0
        if d.time >= t_min and calm >= calm_needed:
            settled = True
            break
    return world.object_pose(), {"settle_time": float(d.time), "settled": settled}


def simulate_push(
    shape: Shape | str,
    object_pose: np.ndarray,
    path: FingerPath,
    *,
    config: TrialConfig | None = None,
    physics: PhysicsParams | None = None,
    seed: int | None = None,
    world: World | None = None,
    pusher: _pushers.Pusher | None = None,
    step_times: list | None = None,
) -> Trial:
    """Simulate one trial: the object starts at rest at `object_pose`, the finger follows `path`.

    The joint references come from IK on the commanded path (knots every CONTROL_DT), fed to the
    arm's position servos with the servos' lag fed forward. The trial lasts `config.duration`
    seconds and records the finger and object poses every `config.sample_dt` seconds.

    Args:
        shape: the object or a preset name.
        object_pose: (7,) initial object pose [x, y, z, qw, qx, qy, qz] (resting on the table for
            a meaningful trial).
        path: the fingertip path; its start should be clear of the object.
        config: recording settings (duration, sample_dt; default `TrialConfig()`).
        physics: physics parameters (default `PhysicsParams()`).
        seed: recorded in the trial's meta and in a SimulationError.
        world: a `World` of the same shape and physics to reuse (saves building the model); its
            physics and pusher are the trial's.
        pusher: what the arm pushes with (default: a sphere of `physics.finger_radius`); the
            path is that of its working point (pushrs.pushers).
        step_times: a list to which every physics step appends `(seconds, touching)`: the wall
            time of its `mj_step` and whether the fingertip touched the object after it (what
            `pushrs.bench` times MuJoCo pushing with). The trial is the same either way.

    Returns:
        A `Trial` with T = duration / sample_dt + 1 samples and meta holding the path, the
        tracking errors ("tracking_error_max"/"_mean": fingertip distance from the commanded
        point, "line_error_max": from the commanded segment, all in metres over every physics
        step), "contact" (any fingertip touch), "contact_time" (s) and "max_contact_force" (N).

    Raises:
        ValueError: if the path leaves the arm's reach, durations do not fit the timestep, or
            both `physics` (or `pusher`) and a `world` with other physics (or pusher) are given.
        SimulationError: if the simulation diverges.
    """
    shape = as_shape(shape)
    config = config or TrialConfig()
    if world is None:
        world = World(shape, physics, pusher=pusher)
    elif physics is not None and physics != world.physics:
        raise ValueError("physics: differs from the physics of the given world; pass one of them")
    elif pusher is not None and pusher != world.pusher:
        raise ValueError("pusher: differs from the pusher of the given world; pass one of them")
    physics = world.physics
    m, d = world.model, world.data
    h = m.opt.timestep
    n_steps = _steps(config.duration, h, "duration")
    per_sample = _steps(config.sample_dt, h, "sample_dt")
    if n_steps % per_sample:
        raise ValueError(f"duration: {config.duration} s is not a multiple of sample_dt "
                         f"{config.sample_dt} s")
    op = np.asarray(object_pose, dtype=np.float64)
    if op.shape != (7,) or not np.all(np.isfinite(op)):
        raise ValueError(f"object_pose: expected 7 finite numbers, got shape {op.shape}")

    # Joint references along the path (IK), then per physics step with the servo lag fed forward.
    t_end = path.t_start + path.duration
    n_knots = max(2, math.ceil(path.duration / CONTROL_DT) + 1)
    knot_t = np.linspace(path.t_start, t_end, n_knots)
    q_knots = world.solve_path(path.position(knot_t))
    qd_knots = np.gradient(q_knots, knot_t, axis=0)
    t_steps = np.arange(n_steps) * h
    ctrl = np.empty((n_steps, 5))
    for j in range(5):
        ctrl[:, j] = np.interp(t_steps, knot_t, q_knots[:, j])
        ctrl[:, j] += world.servo_lead[j] * np.interp(t_steps, knot_t, qd_knots[:, j], 0.0, 0.0)

    mujoco.mj_resetData(m, d)
    world.set_arm(q_knots[0])
    world.set_object_pose(op)
    n_samples = n_steps // per_sample + 1
    finger = np.empty((n_samples, 7))
    obj = np.empty((n_samples, 7))
    finger[0] = world.fingertip_pose()
    obj[0] = world.object_pose()
    tip = np.empty((n_steps, 3))
    touch = np.empty(n_steps)
    site_xpos = d.site_xpos[world.tip_site]
    sensordata = d.sensordata
    k = 1
    clock = time.perf_counter
    for i in range(n_steps):
        d.ctrl[:] = ctrl[i]
        if step_times is None:
            mujoco.mj_step(m, d)
        else:
            t0 = clock()
            mujoco.mj_step(m, d)
            step_times.append((clock() - t0, bool(sensordata[0] > 0)))
        tip[i] = site_xpos  # positions of the state at t_i (computed before integrating)
        touch[i] = sensordata[0]
        if (i + 1) % per_sample == 0:
            world.check(seed)
            mujoco.mj_kinematics(m, d)
            finger[k] = world.fingertip_pose()
            obj[k] = world.object_pose()
            k += 1

    cmd = path.position(t_steps)
    err = np.linalg.norm(tip - cmd, axis=1)
    a, b = np.asarray(path.start), np.asarray(path.end)
    ab = b - a
    s = np.clip((tip - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
    line_err = np.linalg.norm(tip - (a + s[:, None] * ab), axis=1)
    in_contact = touch > CONTACT_FORCE
    meta = {
        "seed": seed,
        "path": path.to_dict(),
        "tracking_error_max": float(err.max()),
        "tracking_error_mean": float(err.mean()),
        "line_error_max": float(line_err.max()),
        "contact": bool(in_contact.any()),
        "contact_time": float(in_contact.sum() * h),
        "max_contact_force": float(touch.max()),
    }
    return Trial(shape, finger, obj, config.sample_dt, meta=meta, pusher=world.pusher)


def _sample_path(
    world: World, pose: np.ndarray, config: TrialConfig, rng: np.random.Generator,
    prox: ProximityQuery,
) -> FingerPath:
    shape = world.shape
    below, above = world.pusher.below, world.pusher.above
    top = transform_points(pose, shape.hull_points)[:, 2].max()
    z_lo = below + config.height_margin
    z_hi = max(z_lo, top - config.height_margin)
    z = float(rng.uniform(z_lo, z_hi))
    # The aim point: a point of the object's volume within the pusher's height band (so the
    # pusher heads for material it can touch), then offset horizontally by the aim noise.
    pts = transform_points(pose, shape.sample_points(AIM_CANDIDATES, rng))
    dz = pts[:, 2] - z
    near = np.nonzero((dz >= -below) & (dz <= above))[0]
    pick = near[rng.integers(len(near))] if len(near) else int(np.argmin(np.abs(pts[:, 2] - z)))
    aim = pts[pick, :2]
    aim = aim + rng.normal(scale=config.aim_noise, size=2)
    az = math.atan2(aim[1], aim[0]) + math.radians(rng.uniform(-config.approach_deg,
                                                               config.approach_deg))
    u = np.array([math.cos(az), math.sin(az)])
    gap_wanted = _uniform(rng, config.start_distance)
    ident = np.array([1.0, 0, 0, 0])
    # The start: the first point back along the approach line (from the aim point, in steps of
    # START_STEP) whose gap to the object is at least the drawn start distance.
    cand = np.arange(0.0, MAX_START_BACK, START_STEP)
    pts = np.c_[aim[None, :] - cand[:, None] * u[None, :], np.full(len(cand), z)]
    # (A sphere has no orientation; a rod's or plate's is the one the arm will hold there.)
    quats = (np.tile(ident, (len(cand), 1)) if world.pusher.kind == "sphere"
             else world.pusher_quat_for(pts))
    gap = prox.query(np.c_[pts, quats], np.tile(pose, (len(cand), 1))).distance
    ok = np.nonzero(gap >= gap_wanted)[0]
    start = pts[ok[0]] if len(ok) else pts[-1]
    yaw = az + math.radians(rng.normal(scale=config.direction_noise_deg))
    length = _uniform(rng, config.push_length)
    end = start + length * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return FingerPath(tuple(start), tuple(end), t_start=_uniform(rng, config.push_start),
                      duration=_uniform(rng, config.push_duration), profile=config.profile)


def run_trial(
    shape: Shape | str,
    seed: int | np.random.SeedSequence,
    config: TrialConfig | None = None,
    physics: PhysicsParams | None = None,
    pusher: _pushers.Pusher | None = None,
    step_times: list | None = None,
) -> Trial:
    """One random push trial, fully determined by `seed`.

    The object is dropped from a uniformly random orientation at a random place in front of the
    arm and settles into a random stable pose; a push is drawn (start 10-15 cm from a random aim
    point on or near the object at a random height within the object's height, ~25 cm straight
    towards it with direction noise, lasting 2-5 s; `TrialConfig`); pushes out of the arm's reach
    are redrawn.

    Args:
        shape: the object or a preset name.
        seed: an int (or SeedSequence) seeding `numpy.random.default_rng`.
        config: the variability (default `TrialConfig()`).
        physics: physics parameters (default `PhysicsParams()`).
        pusher: what the arm pushes with (default: a sphere of `physics.finger_radius`). The
            push height is drawn for the pusher's working point, `pusher.below` + margin above
            the table at least, and the aim point within its height band.
        step_times: as `simulate_push`'s, for the push (not the settling).

    Returns:
        A `Trial` (see `simulate_push`), meta also holding "seed", "settle_time", "settled",
        "attempts" and "initial_object_pose".

    Raises:
        ValueError: if no reachable push is found in `config.max_attempts` draws.
        SimulationError: if the simulation diverges (carrying the seed).
    """
    shape = as_shape(shape)
    config = config or TrialConfig()
    if not isinstance(seed, np.random.SeedSequence):
        seed = check_seed(seed)
    rng = np.random.default_rng(seed)
    seed_val = int(seed) if isinstance(seed, (int, np.integer)) else None
    world = World(shape, physics, pusher=pusher)
    dist = _uniform(rng, config.object_distance)
    az = math.radians(_uniform(rng, config.object_azimuth_deg))
    pose, info = settle_object(world, (dist * math.cos(az), dist * math.sin(az)),
                               _random_quat(rng), config, seed=seed_val)
    prox = proximity_query(shape, world.pusher)
    last_error: ValueError | None = None
    for attempt in range(1, config.max_attempts + 1):
        path = _sample_path(world, pose, config, rng, prox)
        try:
            trial = simulate_push(shape, pose, path, config=config, seed=seed_val, world=world,
                                  step_times=step_times)
        except ValueError as exc:  # out of reach: draw another push
            last_error = exc
            continue
        trial.meta.update(info, attempts=attempt, initial_object_pose=pose.tolist())
        return trial
    raise ValueError(f"no reachable push in {config.max_attempts} attempts for seed {seed_val}: "
                     f"{last_error}")
