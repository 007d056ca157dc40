"""Feed the predictor your own trials: plain arrays of finger and object poses, no simulator.

A `pushrs.Trial` is a shape plus two (T, 7) pose arrays [x, y, z, qw, qx, qy, qz] (MuJoCo's
order) sampled every `dt` seconds: the finger tip's centre and the object's frame. Here the
pushes are made up: a finger sweeps along +y into an upright box, which then slides ahead of it,
turning in proportion to how far off-centre it was hit. Run: ``python examples/own_trials.py``.
"""

import numpy as np

import pushrs
from pushrs import metrics
from pushrs.predictor import PushPredictor

DT = 0.1
STEPS = 41
RADIUS = 0.015          # finger tip radius (m)
TURN_PER_METRE = 8.0    # yaw (rad) per metre pushed and per metre of off-centre contact


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    return np.column_stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw),
                            np.sin(yaw / 2)])


def make_trial(shape: pushrs.shapes.Shape, offset: float, speed: float) -> pushrs.Trial:
    """The finger moves along +y at `speed` (m/s), `offset` (m) along x off the box's centre."""
    half_y = shape.extent[1] / 2
    t = np.arange(STEPS) * DT
    finger_y = -0.12 + speed * t
    finger = np.zeros((STEPS, 7))
    finger[:, 0] = 0.35 + offset
    finger[:, 1] = finger_y
    finger[:, 2] = 0.03
    finger[:, 3] = 1.0
    pushed = np.maximum(0.0, finger_y + RADIUS - (-half_y))  # how far the box has been pushed
    obj = np.zeros((STEPS, 7))
    obj[:, 0] = 0.35
    obj[:, 1] = pushed
    obj[:, 2] = shape.extent[2] / 2
    obj[:, 3:] = yaw_quat(-TURN_PER_METRE * offset * pushed)
    return pushrs.Trial(shape, finger, obj, DT, finger_radius=RADIUS,
                        meta={"offset": offset, "speed": speed})


def main() -> None:
    box = pushrs.shapes.preset("box")
    rng = np.random.default_rng(0)
    trials = [make_trial(box, rng.uniform(-0.06, 0.06), rng.uniform(0.04, 0.07))
              for _ in range(12)]
    data = pushrs.Dataset(trials)
    model = PushPredictor(popsize=30, max_generations=30).fit(data)
    print(f"{data}: {model.n_samples} learning samples")

    test = make_trial(box, offset=0.03, speed=0.055)
    pred = model.predict_trajectory(box, test.object_pose[0], test.finger_pose, seed=0)
    e = metrics.trajectory_error(box, test.object_pose, pred)
    still = model.with_config(method="static").predict_trajectory(
        box, test.object_pose[0], test.finger_pose)
    e0 = metrics.trajectory_error(box, test.object_pose, still)
    moved = np.linalg.norm(test.object_pose[-1, :3] - test.object_pose[0, :3])
    print(f"held-out push: the box moved {moved * 100:.1f} cm; predicted with E = "
          f"{e * 100:.2f} cm (an object that never moves: {e0 * 100:.2f} cm)")


if __name__ == "__main__":
    main()
