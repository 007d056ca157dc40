"""Where a learnt model meets data, paths or an arm: the pusher is part of the model's contract.

A model learns how an object moves under one pusher (a sphere of some radius, a rod, a plate);
its predictions for another pusher's pushes are not predictions of anything. Scoring, prediction
and planning call `check_pusher` before any work, so a mismatch is one error naming both.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = ["check_pusher", "check_trials_pusher"]


def check_pusher(model: Any, pusher: Any, where: str) -> None:
    """A ValueError naming both when `model` (anything with a `pusher`) was learnt with another
    pusher than `pusher` (what `where` pushes with). Models without a recorded pusher (random
    pushes, baselines that ignore it) pass."""
    have = getattr(model, "pusher", None)
    if have is None or pusher is None or have == pusher:
        return
    raise ValueError(f"{where}: pushed with {pusher}, but the model was learnt with {have}; "
                     "use a model learnt with that pusher")


def check_trials_pusher(model: Any, trials: Iterable[Any], where: str) -> None:
    """`check_pusher` for every distinct pusher of `trials` (each with a `pusher`)."""
    seen = set()
    for t in trials:
        p = getattr(t, "pusher", None)
        if p not in seen:
            seen.add(p)
            check_pusher(model, p, where)
