"""Python-side exceptions of pushrs, all subclasses of the extension's `pushrs.PushrsError`."""

from __future__ import annotations

from pushrs._core import PushrsError

__all__ = ["DatasetFormatError", "ModelFormatError", "PushrsError", "SimulationError"]


class SimulationError(PushrsError):
    """A MuJoCo simulation diverged (warnings after a step, a non-finite or runaway state).

    Attributes:
        seed: the seed of the trial that failed (None when the simulation was not seeded), so that
            `pushrs.sim.run_trial(shape, seed, config, physics)` with the collection's config and
            physics reproduces the failure. The message ends with "(trial seed N)".
    """

    def __init__(self, message: str, *, seed: int | None = None) -> None:
        super().__init__(message if seed is None else f"{message} (trial seed {seed})")
        self.seed = seed


class DatasetFormatError(PushrsError, ValueError):
    """A file is not a pushrs dataset, is damaged, or was written by a newer format version.

    It is both a `PushrsError` and a `ValueError`, so either `except` catches it.
    """


class ModelFormatError(PushrsError, ValueError):
    """A file is not a pushrs model, is damaged, or was written by a newer format version.

    It is both a `PushrsError` and a `ValueError`, so either `except` catches it.
    """
