"""The Newton step at N = 100,000 (1 thread) and MuJoCo's 0.1 s at rest timed in turn for a while,
the pairs binned by MuJoCo's time: how the step compares with the physics in the machine's fast
and slow states (docs/benchmarks.md, 2026-12-24 afternoon).

    MUJOCO_GL=osmesa python benches/in_turn.py [SECONDS] [--generator synthetic|switch]

Prints, for the pairs in the fastest and the slowest quarter of MuJoCo's times, the medians of
MuJoCo's time, the step's, its conditioning's and its search's, and of their ratios to MuJoCo's.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pushrs import _core
from pushrs import bench as B


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seconds", type=float, nargs="?", default=60.0)
    parser.add_argument("--generator", default="synthetic", choices=sorted(B.GENERATORS))
    parser.add_argument("--n", type=int, default=100_000)
    args = parser.parse_args(argv)
    physics = B.mujoco_at_rest()[0]
    synth = B.GENERATORS[args.generator]()
    g, lo = synth.samples(args.n, 1)
    kg, kl = _core.KernelDensity(g), _core.KernelDensity(lo)
    kg.build_index(list(range(B.KG)))
    kl.build_index(list(range(B.KL)))
    poe = _core.ProductOfExperts([kg, kl], [list(range(B.KG)), list(range(B.KL))])
    queries = 256
    yg, yl, frames, _ = synth.queries(queries, 2)
    cond, newton = B.core_options(B._step_settings(_core.DEFAULT_MAX_SAMPLES), "newton")
    offsets = [np.array([B.IDENTITY, frames[i]]) for i in range(queries)]
    parts = []  # (conditioning, search) seconds of each timed step

    def step(i: int) -> None:
        s = poe.condition([yg[i], yl[i]], offsets[i], cond, threads=1)
        p = s.search(newton, i, threads=1)
        # The step's conditioning and the search's own setup, then the search.
        parts.append((s.time_conditional + p.time_conditional, p.time_optimise))

    # Rounds of the queries enough for about `seconds` (one pair timed first for the estimate).
    t0 = time.perf_counter()
    step(0)
    physics()
    rounds = max(1, round(args.seconds / ((time.perf_counter() - t0) * queries)))
    turn = B.time_in_turn(step, physics, queries, rounds)
    parts = parts[-turn["pairs"]:]  # the timed steps (after the estimate and the warm-up)
    r = np.column_stack([turn["mujoco_each_s"], turn["step_each_s"], np.array(parts)])
    lo_q, hi_q = np.quantile(r[:, 0], [0.25, 0.75])
    for name, sel in (("fastest quarter", r[:, 0] <= lo_q), ("slowest quarter", r[:, 0] >= hi_q)):
        x = r[sel]
        med = np.median(x, axis=0) * 1e3
        ratio = [np.median(x[:, j] / x[:, 0]) for j in (1, 2, 3)]
        print(f"{name} of MuJoCo's times ({len(x)} pairs): MuJoCo {med[0]:.3f} ms, step "
              f"{med[1]:.3f} (conditioning {med[2]:.3f}, search {med[3]:.3f}); step / MuJoCo "
              f"{ratio[0]:.2f} (conditioning {ratio[1]:.2f}, search {ratio[2]:.2f})")


if __name__ == "__main__":
    main()
