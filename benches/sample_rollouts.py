"""32 sampled rollouts of 100 steps (``PushPredictor.sample_trajectories``) against one
``predict_trajectory`` of the same push, on a model of 30 box trials::

    MUJOCO_GL=osmesa python benches/sample_rollouts.py [DRAWS] [REPEATS]

Prints the median seconds of each and their ratio (the issue's target: at most 10x).
"""

from __future__ import annotations

import statistics
import sys
import time

import pushrs


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    draws = int(argv[0]) if argv else 32
    repeats = int(argv[1]) if len(argv) > 1 else 3
    learn = pushrs.sim.collect("box", 30, seed=1, workers=1, progress=False)
    trial = pushrs.sim.collect("box", 1, seed=2, workers=1, progress=False)[0]
    fingers = trial.finger_pose[:101]
    model = pushrs.PushPredictor().fit(learn)
    model.predict_trajectory("box", trial.object_pose[0], fingers)  # warm the caches

    def timed(fn):
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return statistics.median(out)

    one = timed(lambda: model.predict_trajectory("box", trial.object_pose[0], fingers))
    many = timed(lambda: model.sample_trajectories("box", trial.object_pose[0], fingers, draws,
                                                   seed=0))
    print(f"steps {len(fingers) - 1}  predict_trajectory {one * 1e3:.1f} ms  "
          f"sample_trajectories(n={draws}) {many * 1e3:.0f} ms  ratio {many / one:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
