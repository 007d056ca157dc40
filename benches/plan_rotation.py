"""How much of a planner-style push's turn the learnt model predicts (docs/plan.md, "Results").

Draws random pushes from the planner's search box (`pushrs.plan.push.BOUNDS`) against an object
at rest, rolls each out with a learnt model and with MuJoCo at the true parameters (the oracle
the closed loop executes), and compares the heading change and the displacement of the two:

    MUJOCO_GL=osmesa python benches/plan_rotation.py MODEL.npz DATA.npz --shape polyflap \
        [--pushes 40] [--seed 5] [--json out.json]

``DATA.npz`` is a dataset of the model's pusher (the oracle takes its finger geometry and
sampling interval); pushes whose finger misses the object are skipped.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import pushrs
from pushrs import baselines, shapes
from pushrs.plan import push as plan_push
from pushrs.plan import yaw_of
from pushrs.predictor import PushPredictor


def heading_change_deg(poses: np.ndarray) -> float:
    """The heading's change (degrees, wrapped to [-180, 180)) from the first pose to the last."""
    return float(np.degrees(np.angle(np.exp(1j * (yaw_of(poses[-1]) - yaw_of(poses[0]))))))


def compare(model, oracle, shape, pose, pushes: int, seed: int) -> list[dict]:
    """Per valid push: its parameters, and the predicted and true heading change and shift."""
    rng = np.random.default_rng(seed)
    lo = np.array([b[0] for b in plan_push.BOUNDS.values()])
    hi = np.array([b[1] for b in plan_push.BOUNDS.values()])
    rows = []
    for i in range(pushes):
        push = plan_push.Push.from_vector(lo + (hi - lo) * rng.random(len(lo)))
        try:
            path = push.to_finger_path(shape, pose, 0.1)
        except ValueError:  # the finger misses the object
            continue
        pred = model.predict_trajectory(shape, pose, path, seed=i)
        true = oracle.predict_trajectory(shape, pose, path)
        rows.append({"push": push.to_vector().tolist(),
                     "pred_dyaw_deg": heading_change_deg(pred),
                     "true_dyaw_deg": heading_change_deg(true),
                     "pred_shift_cm": float(np.linalg.norm(pred[-1, :2] - pred[0, :2]) * 100),
                     "true_shift_cm": float(np.linalg.norm(true[-1, :2] - true[0, :2]) * 100)})
    return rows


def summary(rows: list[dict]) -> dict:
    p = np.array([r["pred_dyaw_deg"] for r in rows])
    t = np.array([r["true_dyaw_deg"] for r in rows])
    big = np.abs(t) > 15
    return {"pushes": len(rows),
            "corr_dyaw": float(np.corrcoef(p, t)[0, 1]) if len(rows) > 1 else float("nan"),
            "mean_abs_pred_dyaw_deg": float(np.abs(p).mean()),
            "mean_abs_true_dyaw_deg": float(np.abs(t).mean()),
            "mean_abs_dyaw_error_deg": float(np.abs(p - t).mean()),
            "turning_pushes": int(big.sum()),
            "turning_mean_abs_pred_deg": float(np.abs(p[big]).mean()) if big.any() else None,
            "turning_mean_abs_true_deg": float(np.abs(t[big]).mean()) if big.any() else None,
            "mean_pred_shift_cm": float(np.mean([r["pred_shift_cm"] for r in rows])),
            "mean_true_shift_cm": float(np.mean([r["true_shift_cm"] for r in rows]))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("data")
    parser.add_argument("--shape", default="polyflap")
    parser.add_argument("--pushes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    model = PushPredictor.load(args.model)
    data = pushrs.Dataset.load(args.data)
    oracle = baselines.PhysicsPredictor().fit(data)
    shape = shapes.preset(args.shape)
    pose = np.array(data[0].object_pose[0], dtype=float)
    pose[:2] = [0.33, 0.0]  # at rest in front of the arm, as the suites start
    rows = compare(model, oracle, shape, pose, args.pushes, args.seed)
    out = summary(rows)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": out, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
