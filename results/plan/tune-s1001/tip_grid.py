"""Can a push tip the polyflap of polyflap-tip? 36 pushes in MuJoCo (the arm, as the closed loop
executes them) on task 0 of seed 1001: both flaps and 20 degrees either side of them, the
finger at 70%, 90% and 100% of the heights that touch it, straight in and 23 degrees off, 15 cm
long at 12 cm/s. Prints the smallest angle each push ever brought either flap to from lying flat
(135 degrees: still standing on its two edges) and how far the polyflap slid."""
import math

import numpy as np

from pushrs import plan
from pushrs.plan.loop import APPROACH, EXECUTE_SETTLE
from pushrs.plan.push import Push
from pushrs.shapes import as_shape
from pushrs.sim.trials import TrialConfig, simulate_push
from pushrs.sim.world import World

task = plan.suite("polyflap-tip", 1, seed=1001)[0]
shape = as_shape("polyflap")
world = World(shape)
pose = np.asarray(task.start_pose)
other = plan.FaceGoal((-task.goal.down[0], 0, task.goal.down[2]))
for angle in np.radians([0, 180, 20, 160, -20, -160]):
    for h in (1.0, 0.9, 0.7):
        for d in (0.0, 0.4):
            length = 0.15
            push = Push(angle, d, length, 0.12, h)
            line = push.finger_line(shape, pose)
            if line is None:
                continue
            n = math.ceil(((APPROACH + length) / 0.12 + EXECUTE_SETTLE) / 0.1)
            try:
                tr = simulate_push(shape, pose, line, world=world, seed=0,
                                   config=TrialConfig(duration=round(n * 0.1, 9), sample_dt=0.1))
            except ValueError:
                continue
            e1 = [task.goal.errors(p)[1][0] for p in tr.object_pose]
            e2 = [other.errors(p)[1][0] for p in tr.object_pose]
            print(f"angle {math.degrees(angle):4.0f} h {h:.1f} dir {d:.1f}  min angle to goal "
                  f"face {math.degrees(min(e1)):.0f} / other face {math.degrees(min(e2)):.0f} "
                  f"deg, final {math.degrees(e1[-1]):.0f}/{math.degrees(e2[-1]):.0f} moved "
                  f"{np.linalg.norm(tr.object_pose[-1, :2] - pose[:2]):.3f}", flush=True)
