"""SHA-256 of the modes the core's search returns on the bench's generators.

A refactor that must not change predictions prints the same lines before and after::

    python benches/mode_hashes.py

Each line hashes, for one generator, size and search, every query's modes, their log scores and
the best motion as float64 bytes.
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np

from pushrs import _core
from pushrs.bench import GENERATORS, IDENTITY, KG, KL, _step_settings, core_options


def mode_hash(generator: str, n: int, search: str, queries: int = 48) -> str:
    synth = GENERATORS[generator]()
    g, lo = synth.samples(n, 1)
    kg, kl = _core.KernelDensity(g), _core.KernelDensity(lo)
    kg.build_index(list(range(KG)))
    kl.build_index(list(range(KL)))
    poe = _core.ProductOfExperts([kg, kl], [list(range(KG)), list(range(KL))])
    yg, yl, frames, _ = synth.queries(queries, 2)
    cond, found = core_options(_step_settings(256), search)
    h = hashlib.sha256()
    for i in range(queries):
        step = poe.condition([yg[i], yl[i]], np.array([IDENTITY, frames[i]]), cond, threads=1)
        p = step.search(found, i, threads=1)
        for a in (p.motion, p.modes, p.mode_scores, p.log_score):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def main() -> int:
    for generator in sorted(GENERATORS):
        for n in (10_000, 100_000):
            for search in ("newton", "de"):
                print(f"{generator:10s} N={n:<7d} {search:7s} {mode_hash(generator, n, search)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
