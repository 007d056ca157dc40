"""Argument checks shared by the Python front end: seeds and bounded counts.

The ceilings on the sizes that reach the Rust core (population, generations, modes, nearest
neighbours) are the extension's own (`pushrs._core.MAX_POPSIZE`, ...), so Python and the bindings
refuse the same values with a ValueError naming the argument.
"""

from __future__ import annotations

import numbers
from typing import Any

__all__ = ["MAX_SEED", "check_count", "check_seed"]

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
