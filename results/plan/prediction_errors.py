"""Prediction error of planner-style pushes (final pose) for the suites' models, on the start
poses of box-planar tasks 0-9 (seed 0), 2 random pushes each (seed 7)."""
import math

import numpy as np

from pushrs import plan, shapes, sim
from pushrs.plan import push as P
from pushrs.plan import suites
from pushrs.plan.loop import EXECUTE_SETTLE

rng = np.random.default_rng(7)
models = {n: suites.build_model(n, "box", cache_dir="out/plan/models") for n in ["learnt", "oracle", "follow"]}
w = sim.World(shapes.preset("box"))
errs = {n: [] for n in models}
moved = []
for task in plan.suite("box-planar", 10, 0):
    pose = np.asarray(task.start_pose)
    for _ in range(2):
        while True:
            p = plan.Push.from_vector(rng.uniform([b[0] for b in P.BOUNDS.values()], [b[1] for b in P.BOUNDS.values()]))
            line = p.finger_line("box", pose)
            if line is not None and P.reachable(line):
                break
        fp = p.to_finger_path("box", pose, 0.1)
        n = math.ceil(((P.APPROACH + p.length) / p.speed + EXECUTE_SETTLE) / 0.1 - 1e-9)
        tr = sim.simulate_push("box", pose, line, config=sim.TrialConfig(duration=round(n * 0.1, 9), sample_dt=0.1), world=w)
        true = tr.object_pose[-1]
        moved.append(np.linalg.norm(true[:2] - pose[:2]))
        for name, m in models.items():
            pr = m.predict_trajectory("box", pose, fp, seed=0)[-1]
            dyaw = abs((plan.yaw_of(pr) - plan.yaw_of(true) + math.pi) % (2 * math.pi) - math.pi)
            errs[name].append((np.linalg.norm(pr[:2] - true[:2]), math.degrees(dyaw)))
print(f"pushes: {len(moved)}, mean executed motion {100 * np.mean(moved):.1f} cm")
for name, e in errs.items():
    e = np.array(e)
    print(f"{name}: final-pose error translation median {100 * np.median(e[:, 0]):.1f} cm (mean {100 * e[:, 0].mean():.1f}), heading median {np.median(e[:, 1]):.1f} deg (mean {e[:, 1].mean():.1f})")
