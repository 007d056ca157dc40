"""Time of one prediction step with a physics engine in the product (docs/physics-expert.md).

For one engine of each kind, MuJoCo (`PhysicsPredictor`, friction x 2, on polyflap pushes) and
the limit surface (`LimitSurfacePredictor`, on pushes of a rectangle that it made itself at
another friction), it prints the milliseconds per step of the engine's own one-step prediction
(`predict_steps`, cache off), of `poe` (the core's rollout and the Python loop) and of `poe` with
the engine in each mode (`physics_mode` "residual" and "expert"), rolling out the test trials
side by side (`predict_trajectories`) on one thread.

    python3 benches/physics_step.py [--trials N] [--tests N]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import pushrs
from pushrs import PushPredictor, Trial, pushers, shapes
from pushrs.baselines import LimitSurfacePredictor, physics_baseline
from pushrs.model import physics as physics_mod


def _rect_trials(n: int, steps: int, seed: int, truth) -> list[Trial]:
    r, h = 0.00475, 0.013
    rect = shapes.prism([[0.05, 0.03], [-0.05, 0.03], [-0.05, -0.03], [0.05, -0.03]], h,
                        name="rect")
    rng = np.random.default_rng(seed)
    b0 = np.zeros((n, 7))
    f = np.zeros((n, steps + 1, 7))
    for i in range(n):
        th, off = rng.uniform(-math.pi, math.pi), rng.uniform(-0.025, 0.025)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        b0[i] = [*rng.uniform(-0.1, 0.1, 2), h / 2, math.cos(th / 2), 0, 0, math.sin(th / 2)]
        local = np.array([[-0.05 - r, off]]) + 0.003 * np.arange(steps + 1)[:, None] * [1, 0]
        f[i, :, :2] = b0[i, :2] + local @ rot.T
        f[i, :, 2] = h / 2
        f[i, :, 3] = 1.0
    if truth.pusher is None:
        truth.fit([Trial(rect, f[0], np.stack([b0[0]] * (steps + 1)), 0.1,
                         pusher=pushers.sphere(r))])
    poses = truth.predict_trajectories(rect, b0, f)
    return [Trial(rect, f[i], poses[i], 0.1, pusher=pushers.sphere(r)) for i in range(n)]


def _per_step(fn, n_steps: int, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n_steps * 1e3


def bench(name: str, engine, learn, test) -> list[tuple[str, float]]:
    shape = test[0].shape
    b = np.stack([t.object_pose[0] for t in test])
    f = np.stack([t.finger_pose for t in test])
    n_steps = len(test) * (f.shape[1] - 1)
    rows = []
    bb = np.concatenate([t.object_pose[:-1] for t in test])
    aa = np.concatenate([t.finger_pose[:-1] for t in test])
    a1 = np.concatenate([t.finger_pose[1:] for t in test])
    rows.append((f"{name}: engine predict_steps", _per_step(
        lambda: engine.predict_steps(shape, bb, aa, a1), n_steps)))
    poe = PushPredictor().fit(learn)
    rows.append(("poe (core rollout)", _per_step(
        lambda: poe.predict_trajectories(shape, b, f, threads=1), n_steps)))
    rows.append(("poe (python loop)", _per_step(
        lambda: poe.predict_trajectories(shape, b, f, threads=1, backend="python"), n_steps)))
    for mode in physics_mod.PHYSICS_MODES:
        model = PushPredictor(physics=engine, physics_mode=mode, fit_physics=False).fit(learn)

        def run(model=model):
            model._physics._cache.clear()  # every step asks the engine
            model.predict_trajectories(shape, b, f, threads=1)

        rows.append((f"poe+{name} ({mode})", _per_step(run, n_steps)))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=20, help="learning trials (default 20)")
    p.add_argument("--tests", type=int, default=4, help="test trials (default 4)")
    args = p.parse_args()
    learn = pushrs.sim.collect("polyflap", args.trials, seed=11, progress=False)
    test = pushrs.sim.collect("polyflap", args.tests, seed=12, progress=False)
    rows = bench("MuJoCo friction x2", physics_baseline("physics-friction-x2", learn), learn,
                 test)
    truth = LimitSurfacePredictor(mu=0.5)
    ls_learn = _rect_trials(args.trials * 5, 20, 1, truth)
    ls_test = _rect_trials(args.tests * 5, 20, 2, truth)
    ls = LimitSurfacePredictor(mu=0.2).fit(ls_learn)
    rows += bench("limit surface", ls, ls_learn, ls_test)
    width = max(len(r[0]) for r in rows)
    print(f"{'ms per step (one thread)':<{width}}  ms")
    for label, ms in rows:
        print(f"{label:<{width}}  {ms:8.3f}")


if __name__ == "__main__":
    main()
