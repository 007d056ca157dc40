"""Learning trials for a model that will plan: the planner's own random pushes, and a mix.

The paper's random trials (`pushrs.sim.run_trial`) drop the object anywhere, in any pose, and push
it once, about 25 cm, from 10-15 cm away, towards a random point of its volume. A planner asks
its model about other pushes: from 3 cm away (`APPROACH`), at any point of the outline and up to
60 degrees off its normal, 1-15 cm past contact, on an object standing upright anywhere in the
goals' region. A model learnt only from the paper's trials has few samples near many of those
queries: for the polyflap, the pushes that turn it most have no learning sample within 30
squared bandwidths (docs/plan.md).

- `planner_trial(shape, seed, ...)`: one trial of the planner's push space. The object settles
  upright at a random place and heading of the planar goals' region; one push is drawn as
  `RandomPlanner` draws it (`random_push`) and executed with the arm, as `run` executes a plan.
- `learning_trials(shape, n, seed=, pushes=)`: n learning trials, "random" (the paper's),
  "planner" or "mixed" (the first half the paper's, the rest the planner's; the suites' default,
  `LEARN_PUSHES`, chosen on validation seeds: docs/plan.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pushrs import pushers as _pushers
from pushrs._check import check_seed
from pushrs.data import Dataset, Trial
from pushrs.plan.push import APPROACH, random_push, yaw_quat
from pushrs.shapes import Shape, as_shape
from pushrs.sim.params import PhysicsParams
from pushrs.sim.trials import TrialConfig, check_trial_settings, settle_object, simulate_push
from pushrs.sim.world import World

__all__ = [
    "LEARN_PUSHES",
    "PLACE_AZIMUTH_DEG",
    "PLACE_DISTANCE",
    "PLACE_SETTLE_TIME",
    "PLANNER_SETTLE",
    "PUSH_KINDS",
    "learning_trials",
    "planner_trial",
]

#: Kinds of learning trials: the paper's random trials, the planner's random pushes, or half each.
PUSH_KINDS = ("random", "planner", "mixed")
#: The kind the plan suites' learnt models learn from (docs/plan.md, "Learning trials for planning").
LEARN_PUSHES = "mixed"
#: Where a planner trial places the object: this far (m) from the arm's base, within
#: `PLACE_AZIMUTH_DEG` of straight ahead (the planar suites' goal region), at any heading.
PLACE_DISTANCE = (0.24, 0.46)
PLACE_AZIMUTH_DEG = 35.0
#: Seconds recorded after a planner trial's push ends, as `pushrs.plan.run` executes a push.
PLANNER_SETTLE = 1.5
#: Settling time range (s) of an object set on the table (the suites' start poses use it too).
PLACE_SETTLE_TIME = (0.5, 2.0)
#: Keeps the planner trials' random stream apart from `run_trial`'s for the same seed.
_STREAM = 0x706C616E


def planner_trial(
    shape: Shape | str,
    seed: int,
    config: TrialConfig | None = None,
    physics: PhysicsParams | None = None,
    pusher: _pushers.Pusher | None = None,
) -> Trial:
    """One trial of the planner's push space, fully determined by `seed`.

    The object is set upright (its body z axis up) at a uniformly random heading and place in
    `PLACE_DISTANCE` x `PLACE_AZIMUTH_DEG` and settles; a push is drawn uniformly from
    `pushrs.plan.BOUNDS` among those that touch it within the arm's reach (`random_push`) and
    executed with the arm from `APPROACH` before contact, then `PLANNER_SETTLE` seconds more are
    recorded. Where no push is found, the object is placed again, up to `config.max_attempts`
    times. The signature is `pushrs.sim.run_trial`'s, so `pushrs.sim.collect(..., trial=
    planner_trial)` collects these in parallel, sharded and resumable.

    Args:
        shape: the object or a preset name.
        seed: an int seeding the draws (a stream apart from `run_trial`'s for the same seed).
        config: only its `sample_dt`, `settle_speed` and `max_attempts` are used (default
            `TrialConfig()`); the push ranges are the planner's.
        physics: physics parameters (default `PhysicsParams()`).
        pusher: None or a sphere (the planner's pushes are a sphere finger's).

    Returns:
        A `Trial` whose meta holds "protocol": "planner", the "push" (`Push.to_dict`), "seed",
        "attempts", "initial_object_pose" and `simulate_push`'s.

    Raises:
        ValueError: for a bad seed, a config, physics or pusher of the wrong kind, a pusher that
            is not a sphere, or when no reachable push is found.
        SimulationError: if the simulation diverges.
    """
    shape = as_shape(shape)
    seed = check_seed(seed)
    check_trial_settings(config, physics)
    config = config or TrialConfig()
    if pusher is not None and not isinstance(pusher, _pushers.Pusher):
        raise ValueError(f"pusher: expected a pushrs.pushers.Pusher, got {pusher!r}")
    if pusher is not None and pusher.kind != "sphere":
        raise ValueError(f"pusher: planner trials push with a sphere finger, got a "
                         f"{pusher.kind!r}")
    world = World(shape, physics, pusher=pusher)
    radius = world.pusher.radius
    rng = np.random.default_rng([_STREAM, seed])
    dt = config.sample_dt
    settle = config.replace(settle_time=PLACE_SETTLE_TIME)
    last: str = "no push touches the object within reach"
    for attempt in range(1, config.max_attempts + 1):
        r = rng.uniform(*PLACE_DISTANCE)
        az = math.radians(rng.uniform(-PLACE_AZIMUTH_DEG, PLACE_AZIMUTH_DEG))
        yaw = rng.uniform(-math.pi, math.pi)
        pose, info = settle_object(world, (r * math.cos(az), r * math.sin(az)), yaw_quat(yaw),
                                   settle, seed=seed)
        drawn = random_push(shape, pose, rng, finger_radius=radius)
        if drawn is None:
            continue
        push, line = drawn
        n = math.ceil(((APPROACH + push.length) / push.speed + PLANNER_SETTLE) / dt - 1e-9)
        try:
            trial = simulate_push(shape, pose, line, world=world, seed=seed,
                                  config=config.replace(duration=round(n * dt, 9)))
        except ValueError as exc:  # the IK left the arm's reach on this path
            last = str(exc)
            continue
        trial.meta.update(info, protocol="planner", push=push.to_dict(), attempts=attempt,
                          initial_object_pose=pose.tolist())
        return trial
    raise ValueError(f"no reachable planner push in {config.max_attempts} placements for seed "
                     f"{seed}: {last}")


def learning_trials(shape: Shape | str, n: int, *, seed: int, pushes: str = LEARN_PUSHES,
                    **collect_options: Any) -> Dataset:
    """`n` learning trials of `shape` collected with `pushrs.sim.collect` (seed `seed`).

    Args:
        shape: the object or a preset name.
        n: trials (>= 0).
        seed: the collection's seed.
        pushes: "random": the paper's trials (`pushrs.sim.run_trial`); "planner": the planner's
            pushes (`planner_trial`); "mixed": the first n - n // 2 the paper's, the other n // 2
            the planner's (each kind a collection of `seed`, so the paper's half is the first
            trials of `collect(shape, n, seed=seed)`).
        **collect_options: `pushrs.sim.collect`'s workers, progress, physics, pusher (a sphere
            for planner pushes), backend, address; not `out` (a mixed set is two collections;
            collect each into its own folder for shards).

    Raises:
        ValueError: for an unknown `pushes`, a negative `n`, `out` among the options, or a
            pusher that is not a sphere for planner pushes.
    """
    from pushrs import sim

    if pushes not in PUSH_KINDS:
        raise ValueError(f"pushes: expected one of {PUSH_KINDS}, got {pushes!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n: expected a count >= 0, got {n!r}")
    if "out" in collect_options or "resume" in collect_options:
        raise ValueError("out: learning_trials keeps its trials in memory; call "
                         "pushrs.sim.collect(..., out=, trial=) per kind for a sharded folder")
    pusher = collect_options.get("pusher")
    if pushes != "random" and pusher is not None and getattr(pusher, "kind", None) != "sphere":
        raise ValueError(f"pusher: planner pushes are a sphere finger's, got {pusher!r}")
    shape = as_shape(shape)
    n_planner = {"random": 0, "planner": n, "mixed": n // 2}[pushes]
    parts = []
    if n - n_planner:
        parts.append(sim.collect(shape, n - n_planner, seed=seed, **collect_options))
    if n_planner:
        parts.append(sim.collect(shape, n_planner, seed=seed, trial=planner_trial,
                                 **collect_options))
    if len(parts) == 1:
        return parts[0]
    if not parts:
        return Dataset([], shape=shape, seed=seed)
    a, b = parts
    return Dataset([*a, *b], shape=shape, physics=a.physics, seed=seed,
                   failures=[*a.failures, *({**f, "protocol": "planner"} for f in b.failures)])

