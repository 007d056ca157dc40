"""Argument checks shared by the Python front end: seeds, counts, worker counts and poses.

The ceilings on the sizes that reach the Rust core (population, generations, modes, nearest
neighbours) are the extension's own (`pushrs._core.MAX_POPSIZE`, ...), so Python and the bindings
refuse the same values with a ValueError naming the argument.
"""

from __future__ import annotations

import numbers
import os
from typing import Any

import numpy as np

__all__ = [
    "MAX_SEED",
    "check_count",
    "check_pose",
    "check_positive_int",
    "check_seed",
    "check_workers",
]

#: Seeds are ints in [0, MAX_SEED]: what `numpy.random.SeedSequence` and the core both take.
MAX_SEED = 2**64 - 1


def check_seed(value: Any, name: str = "seed") -> int:
    """`value` as an int seed, else a ValueError naming `name`.

    An int (or NumPy integer) in [0, MAX_SEED] is accepted; a bool, a float such as 1.5 (which
    would otherwise be truncated silently) or a negative int is refused.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not (
        0 <= int(value) <= MAX_SEED
    ):
        raise ValueError(f"{name}: expected an int in [0, 2**64), got {value!r}")
    return int(value)


def check_count(name: str, value: Any, maximum: int, minimum: int = 1) -> int:
    """`value` as an int in [minimum, maximum], else a ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not (
        minimum <= int(value) <= maximum
    ):
        raise ValueError(f"{name}: expected an int in [{minimum}, {maximum}], got {value!r}")
    return int(value)


def check_workers(workers: Any, *, allow_none: bool = False) -> int:
    """The number of worker processes `workers` asks for (None, where allowed: one per CPU).

    Raises:
        ValueError: naming `workers` when it is not a positive integer (or None, if allowed).
    """
    if allow_none and workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        what = "a positive integer or None" if allow_none else "a positive integer"
        raise ValueError(f"workers: expected {what}, got {workers!r}")
    return workers


def check_positive_int(name: str, value: Any) -> int:
    """`value` as an int >= 1 (a Python or NumPy integer, not a bool), else a ValueError naming
    `name`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def check_pose(name: str, pose: Any) -> np.ndarray:
    """One pose (7,) `[x, y, z, qw, qx, qy, qz]` as a new float64 array, its quaternion
    normalised, else a ValueError naming `name` (a shape other than (7,), a non-finite number,
    or a quaternion norm off 1 by more than 1e-3)."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (7,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: expected 7 finite numbers [x, y, z, qw, qx, qy, qz], got "
                         f"shape {p.shape}")
    n = float(np.linalg.norm(p[3:]))
    if abs(n - 1.0) > 1e-3:
        raise ValueError(f"{name}: expected a unit quaternion, got norm {n:.6g}")
    p = p.copy()
    p[3:] /= n
    return p
