"""What a fitted predictor has learnt, in one place: :class:`ModelState`, and the statistics of the
learning trials it keeps beside the samples."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pushrs import features, pushers
from pushrs._core import KernelDensity
from pushrs.model.config import REST_ROTATION, REST_TRANSLATION


@dataclass
class ModelState:
    """The learned state of a push predictor (what a model file holds besides its config).

    Attributes:
        global_expert: the global expert's joint samples and bandwidths.
        local_expert: the local expert's (as many samples).
        pusher: the pusher of every learning trial.
        rest_distance: largest finger distance at which a resting object started to move in the
            learning trials (:func:`rest_distance`).
        contact_depth: deepest finger-object interpenetration of the learning trials.
        training_shapes: the learning trials' shapes (``Shape.to_dict()``), each once.
        symmetries: (G, 3, 3) the rotations of the object frame under which the ``"heading"``
            representation describes states alike (:func:`common_symmetries` of the first
            fitted trials' shapes); None for the other representations.
    """

    global_expert: KernelDensity
    local_expert: KernelDensity
    pusher: pushers.Pusher
    rest_distance: float = 0.0
    contact_depth: float = 0.0
    training_shapes: list = None
    symmetries: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.training_shapes is None:
            self.training_shapes = []

    @property
    def n_samples(self) -> int:
        """Number of stored learning samples (the same for both experts)."""
        return int(self.global_expert.n_samples)

    @property
    def global_cond_dim(self) -> int:
        """Conditioning numbers of the global expert."""
        return int(self.global_expert.dim) - features.MOTION_DIM


def common_symmetries(shapes) -> np.ndarray:
    """(G, 3, 3) the rotations that are symmetries of every shape in ``shapes``
    (:meth:`pushrs.shapes.Shape.symmetries`), the identity first."""
    out = None
    for shape in dict.fromkeys(shapes):  # each shape once (Shape compares by its description)
        g = shape.symmetries()
        if out is None:
            out = g
        else:
            keep = [m for m in out if np.any(np.all(np.abs(g - m) < 1e-9, axis=(1, 2)))]
            out = np.array(keep)
    return out


def rest_rows(motion: np.ndarray) -> np.ndarray:
    """Boolean mask of the (N, 6) object motions that count as at rest."""
    return (np.linalg.norm(motion[:, :3], axis=1) < REST_TRANSLATION) & (
        np.linalg.norm(motion[:, 3:], axis=1) < REST_ROTATION
    )


def contact_depth(trials) -> float:
    """Deepest finger-object interpenetration in ``trials`` (metres, >= 0)."""
    return max(0.0, max(float(-np.min(t.proximity.distance)) for t in trials))


def rest_distance(trials) -> float:
    """Largest finger distance at which a resting object started to move in ``trials``.

    A step ``t -> t+1`` counts when the object was at rest in step ``t-1 -> t`` (or ``t = 0``) and
    moves in ``t -> t+1``. Returns 0 when no resting object ever started moving.
    """
    worst = 0.0
    for trial in trials:
        motion = features.object_motion(trial.object_pose[:-1], trial.object_pose[1:])
        rest = rest_rows(motion)
        starts = ~rest & np.concatenate([[True], rest[:-1]])
        if np.any(starts):
            worst = max(worst, float(np.max(trial.proximity.distance[:-1][starts])))
    return worst
