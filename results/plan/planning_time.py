"""Planning time of one push with the default settings: the learnt box model (100 trials) and the
oracle, the first push of box-planar tasks 0-5 (seed 0). Prints median wall and CPU seconds."""
import time

import numpy as np

from pushrs import plan
from pushrs.plan import suites

for name in ("learnt", "oracle"):
    model = suites.build_model(name, "box", cache_dir="out/plan/models")
    wall, cpu = [], []
    for task in plan.suite("box-planar", 6, 0):
        planner = plan.Planner(model, "box", seed=task.index)
        t0, c0 = time.perf_counter(), time.process_time()
        planner.plan(np.asarray(task.start_pose), task.goal)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    print(f"{name}: {len(wall)} plans, wall median {np.median(wall):.2f} s (min {min(wall):.2f}, "
          f"max {max(wall):.2f}), CPU median {np.median(cpu):.2f} s")
