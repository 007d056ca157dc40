"""Baselines: predictors to score the learnt one against, with the ``fit(dataset) -> self`` and
``predict_trajectory(shape, initial_object_pose (7,), finger_pose (T, 7), *, seed=None) -> (T, 7)``
of `pushrs.PushPredictor`, so the experiments score them the same way. One module each:

- `follow`: `FollowPredictor`, the geometric guess (pushed along, never turning);
- `physics`: `PhysicsPredictor`, MuJoCo replaying the recorded finger path with given parameters;
- `identify`: `identify_friction`, the engine's frictions fitted to learning trials;
- `regression`, `static`: `RegressionPredictor` (the kernel-weighted mean of the global expert's
  neighbours' motions) and `StaticPredictor` (the object never moves);
- here: `PHYSICS_BASELINES` and `physics_baseline`, the named mis-specifications the experiments
  use.
"""

from __future__ import annotations

from typing import Any

from pushrs.baselines.follow import (
    FOLLOW_MAX_ITERATIONS,
    FOLLOW_MIN_HORIZONTAL,
    FOLLOW_SUBSTEP_FRACTION,
    FOLLOW_TOLERANCE,
    FollowPredictor,
    follow_half_width,
)
from pushrs.baselines.identify import FRICTION_GRID, RACE_FIRST, RACE_STEP, identify_friction
from pushrs.baselines.physics import (
    PhysicsPredictor,
    check_replay,
    check_workers,
    longest_axis,
    replay_pool,
)
from pushrs.baselines.regression import RegressionPredictor, StaticPredictor
from pushrs.sim.params import PhysicsParams

__all__ = [
    "COM_SHIFT",
    "FOLLOW_MAX_ITERATIONS",
    "FOLLOW_MIN_HORIZONTAL",
    "FOLLOW_SUBSTEP_FRACTION",
    "FOLLOW_TOLERANCE",
    "FRICTION_GRID",
    "PHYSICS_BASELINES",
    "RACE_FIRST",
    "RACE_STEP",
    "FollowPredictor",
    "PhysicsPredictor",
    "RegressionPredictor",
    "StaticPredictor",
    "check_workers",
    "follow_half_width",
    "identify_friction",
    "longest_axis",
    "physics_baseline",
    "replay_pool",
]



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
    check_replay(replay)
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
