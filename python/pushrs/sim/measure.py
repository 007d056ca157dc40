"""Measure the push world: `python -m pushrs.sim.measure [N_TRIALS] [WORKERS]`.

For every preset, collects N_TRIALS random trials (default 50) with WORKERS processes (default 2)
and prints a Markdown table of throughput, contact fraction, outcome mix and finger tracking error
(the figures quoted in docs/world.md), then the one-worker throughput on the polyflap.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pushrs.outcomes import OUTCOMES, outcome_counts
from pushrs.shapes import PRESET_NAMES
from pushrs.sim.collect import collect

__all__ = ["main", "measure"]

#: Seed of the measured collections.
MEASURE_SEED = 2024


def measure(name: str, n_trials: int, workers: int,
            pusher=None) -> dict[str, float | int | str]:
    """Collect `n_trials` of preset `name` (pushed with `pusher`, default the sphere) and
    summarise them (see the module docstring)."""
    t0 = time.perf_counter()
    data = collect(name, n_trials, seed=MEASURE_SEED, workers=workers, progress=False,
                   pusher=pusher)
    wall = time.perf_counter() - t0
    counts = outcome_counts(data)
    track = np.array([t.meta["tracking_error_max"] for t in data])
    line = np.array([t.meta["line_error_max"] for t in data])
    return {
        "shape": name,
        "trials": len(data),
        "failed": len(data.failures),
        "trials_per_s": n_trials / wall,
        "contact": float(np.mean([t.meta["contact"] for t in data])),
        **{k: counts[k] for k in OUTCOMES},
        "track_median_mm": float(np.median(track) * 1000),
        "track_max_mm": float(track.max() * 1000),
        "line_max_mm": float(line.max() * 1000),
        "redraws": float(np.mean([t.meta["attempts"] - 1 for t in data])),
    }


def main(n_trials: int = 50, workers: int = 2) -> None:
    """Print the table for all presets, then the one-worker throughput."""
    print(f"| shape | trials/s ({workers} workers) | contact | none | slide | tilt | topple "
          "| tracking error median / max (mm) | off-line max (mm) | redraws/trial |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in PRESET_NAMES:
        r = measure(name, n_trials, workers)
        n = r["trials"]
        mix = " | ".join(f"{r[k]} ({100 * r[k] / max(n, 1):.0f}%)" for k in OUTCOMES)
        print(f"| {name} | {r['trials_per_s']:.1f} | {100 * r['contact']:.0f}% | {mix} | "
              f"{r['track_median_mm']:.2f} / {r['track_max_mm']:.2f} | {r['line_max_mm']:.2f} | "
              f"{r['redraws']:.2f} |" + (f" ({r['failed']} failed)" if r["failed"] else ""),
              flush=True)
    for name in ("polyflap", "box"):
        r = measure(name, n_trials, 1)
        print(f"{name}: {r['trials_per_s']:.1f} trials/s with 1 worker")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
