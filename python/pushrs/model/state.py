"""What a fitted predictor has learnt, in one place (:class:`ModelState`), and how it learns it
from trials (:func:`learn`): the two experts' joint samples, and the statistics of the learning
trials it keeps beside them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pushrs import features, pushers
from pushrs._core import KernelDensity
from pushrs.data import Trial
from pushrs.model.bandwidth import bandwidths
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


def check_trials(dataset, pusher=None) -> list:
    """The trials of ``dataset`` (a :class:`pushrs.Dataset` or a sequence of
    :class:`pushrs.Trial`), checked to be trials of one pusher, ``pusher`` when given.

    Raises:
        ValueError: naming ``dataset`` if it is not trials, the trials are empty, pushed with
            several pushers, or with a pusher (kind or size; a sphere's is its finger radius)
            other than ``pusher``.
    """
    try:
        trials = list(dataset)
    except TypeError:
        raise ValueError(f"dataset: expected a pushrs.Dataset or a sequence of Trials, got "
                         f"{type(dataset).__name__}") from None
    if not trials:
        raise ValueError("dataset: expected at least one trial, got none")
    bad = [i for i, t in enumerate(trials) if not isinstance(t, Trial)]
    if bad:
        i, t = bad[0], trials[bad[0]]
        raise ValueError(f"dataset: item {i} is a {type(t).__name__}, expected a Trial "
                         "(or pass a pushrs.Dataset)")
    first = trials[0].pusher
    other = next((t.pusher for t in trials if t.pusher != first), None)
    if other is not None:
        raise ValueError(f"dataset: expected one pusher for all trials, got {first} and {other}")
    if pusher is not None and first != pusher:
        raise ValueError(f"dataset: pushed with {first}, but the model was learnt with {pusher}")
    return trials


def learn(cfg, state: ModelState | None, trials: list) -> ModelState:
    """``state`` (None: nothing learnt yet) grown by the samples of ``trials`` (checked by
    :func:`check_trials`) under the settings ``cfg``; an existing state is changed in place.

    The bandwidth rule ``"lcv"`` depends on all samples, so it is fitted again on the grown
    memory; a rule of thumb's bandwidths follow the samples in the core. With a cap on the
    conditionals (``max_samples``) the k-d indexes of the conditioning columns are built now
    rather than in the first prediction (an index grown by ``add`` is rebuilt once a quarter of
    it is new).
    """
    symmetries = state.symmetries if state is not None else None
    if cfg.representation == "heading" and symmetries is None:
        symmetries = common_symmetries([t.shape for t in trials])
    g, lo = features.dataset_features(trials, cfg.representation, symmetries)
    if state is None or (isinstance(cfg.bandwidth, str) and cfg.bandwidth == "lcv"):
        if state is not None:
            g = np.vstack([np.asarray(state.global_expert.samples), g])
            lo = np.vstack([np.asarray(state.local_expert.samples), lo])
        bw_g, bw_l = bandwidths(cfg.bandwidth, g, lo)
        experts = (KernelDensity(g, bandwidth=bw_g), KernelDensity(lo, bandwidth=bw_l))
        if state is None:
            state = ModelState(*experts, trials[0].pusher, symmetries=symmetries)
        else:
            state.global_expert, state.local_expert = experts
    else:
        state.global_expert.add(g)
        state.local_expert.add(lo)
    if cfg.max_samples is not None:
        for kde in (state.global_expert, state.local_expert):
            kde.build_index(list(range(kde.dim - features.MOTION_DIM)))
    state.rest_distance = max(state.rest_distance, rest_distance(trials))
    state.contact_depth = max(state.contact_depth, contact_depth(trials))
    for t in trials:
        d = t.shape.to_dict()
        if d not in state.training_shapes:
            state.training_shapes.append(d)
    return state

