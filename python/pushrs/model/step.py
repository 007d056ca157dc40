"""One prediction step ``t -> t+1``: plan it (decide it without the product, or say what to ask of
the product), ask the core, and apply the contact rule to the product's modes.

A step needs the shape only through its proximity query, and the learned state and settings
(:class:`pushrs.model.state.ModelState`, :class:`pushrs.model.config.PredictorConfig`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pushrs import features, se3
from pushrs._core import DE, CondOptions, Newton
from pushrs.data import QUAT_NORM_TOLERANCE
from pushrs.model import contact
from pushrs.model.config import REST_DISTANCE_MARGIN, REST_ROTATION, REST_TRANSLATION

_IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


@dataclass
class StepPrediction:
    """One predicted step.

    Attributes:
        object_pose: (7,) predicted pose ``B_{t+1}``.
        motion: (6,) predicted motion in the object frame, ``log(B_t^-1 B_{t+1})``.
        log_score: log of the experts' product at ``motion`` (nan for static/regression/skips).
        modes: (k, 6) distinct modes, best first.
        mode_scores: (k,) their log scores.
        nfev: objective evaluations spent.
        skipped: True when the rest shortcut decided the step without optimisation.
        distance: finger-object distance at ``t`` in metres.
        empty: per expert, whether its conditional held no sample within ``d_max``.
    """

    object_pose: np.ndarray
    motion: np.ndarray
    log_score: float
    modes: np.ndarray
    mode_scores: np.ndarray
    nfev: int
    skipped: bool
    distance: float
    empty: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


@dataclass
class Pending:
    """A step that needs the product of experts: its inputs and what finishing it needs."""

    b: np.ndarray
    a1: np.ndarray
    distance: float
    ys: list
    offsets: np.ndarray
    d_max: np.ndarray
    n_modes: int
    a: np.ndarray | None = None


def as_pose(value, name: str) -> np.ndarray:
    """A (7,) pose with its quaternion normalised.

    Raises:
        ValueError: naming ``name`` for a wrong shape, non-finite values or a quaternion whose
            norm is off 1 by more than ``pushrs.data.QUAT_NORM_TOLERANCE``.
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (7,):
        raise ValueError(f"{name}: expected shape (7,) [x, y, z, qw, qx, qy, qz], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    norm = np.linalg.norm(arr[3:])
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"{name}: expected a unit quaternion, got norm {norm:.6g}")
    out = arr.copy()
    out[3:] /= norm
    return out


def motion_at_rest(motion: np.ndarray) -> bool:
    """:func:`pushrs.model.state.rest_rows` of one motion, in scalar arithmetic (the same sums
    in the same order)."""
    m = [float(v) for v in motion]
    return (math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]) < REST_TRANSLATION
            and math.sqrt(m[3] * m[3] + m[4] * m[4] + m[5] * m[5]) < REST_ROTATION)


def wrap_motion(motion: np.ndarray) -> np.ndarray:
    """Bring the rotation vector of a motion into the ball of radius pi."""
    return se3.log(se3.exp(np.asarray(motion, dtype=np.float64)))


def done(b, distance, motion, score=np.nan, modes=None, scores=None, nfev=0, skipped=False,
         empty=None) -> StepPrediction:
    """The step of motion ``motion`` from the object pose ``b``."""
    modes = motion[None] if modes is None else modes
    scores = np.array([score]) if scores is None else scores
    return StepPrediction(
        object_pose=se3.compose(b, se3.exp(motion)),
        motion=motion,
        log_score=float(score),
        modes=modes,
        mode_scores=scores,
        nfev=nfev,
        skipped=skipped,
        distance=distance,
        empty=np.zeros(0, dtype=bool) if empty is None else empty,
    )


def plan(cfg, state, b, a, a1, at_rest: bool, prox, row: int, inputs=None):
    """Row ``row`` of the proximity ``prox`` (finger ``a``, object ``b``): the step decided
    without the product (a :class:`StepPrediction`), or what to ask of it (:class:`Pending`).
    ``inputs``: the step's features when the caller computed them (in a batch)."""
    distance = float(prox.distance[row])
    identity = np.zeros(6)
    if cfg.method == "static":
        return done(b, distance, identity)
    if cfg.rest_shortcut and at_rest and distance > state.rest_distance + REST_DISTANCE_MARGIN:
        return done(b, distance, identity, skipped=True)
    if inputs is None:
        inputs = features.step_inputs_batch(a[None], a1[None], b[None],
                                            prox if len(prox) == 1 else prox.row(row),
                                            cfg.representation, state.pusher,
                                            state.symmetries)[0]
    kg = state.global_cond_dim
    gy = inputs.global_y
    if cfg.method == "regression":
        cond = state.global_expert.conditional(
            gy, list(range(kg)), d_max=cfg.d_max * kg,
            fallback="nearest", k_nearest=cfg.k_nearest,
        )
        # The neighbours' mean motion is in the global expert's frame, offset L from the
        # object frame (the identity but for "heading"): seen from the object, L m L^-1.
        mean, offset = cond.mean(), inputs.global_offset
        if not np.array_equal(offset, _IDENTITY_POSE):
            mean = se3.log(se3.express(se3.exp(mean), se3.inverse(offset)))
        return done(b, distance, wrap_motion(mean), empty=np.array([cond.empty]))
    if cfg.method == "poe":
        ys = [gy, inputs.local_y]
        offsets = [inputs.global_offset, inputs.local_offset]
    elif cfg.method == "global":
        ys, offsets = [gy], [inputs.global_offset]
    else:  # local
        ys, offsets = [inputs.local_y], [inputs.local_offset]
    # One d_max for both experts, scaled by each one's conditioning dimension: the mean
    # squared Mahalanobis distance grows linearly with it.
    d_max = cfg.d_max * np.array([len(y) for y in ys], dtype=np.float64)
    wide = cfg.contact_constraint != "off"
    n_modes = max(cfg.n_modes, cfg.candidate_modes) if wide else cfg.n_modes
    return Pending(b=b, a1=a1, a=a, distance=distance, ys=ys, offsets=np.asarray(offsets),
                   d_max=d_max, n_modes=n_modes)


def cond_options(cfg, d_max) -> CondOptions:
    """How the product conditions a step: ``d_max`` per expert, and an expert with no sample
    within it takes its nearest ``cfg.k_nearest``."""
    return CondOptions(d_max=[float(d) for d in d_max], fallback="nearest",
                       k_nearest=cfg.k_nearest, max_samples=cfg.max_samples)


def search_of(cfg) -> Newton | DE:
    """The product's search: ``Newton()``, or ``DE`` with the config's settings."""
    if cfg.search == "de":
        return DE(popsize=cfg.popsize, max_generations=cfg.max_generations, tol=cfg.tol)
    return Newton()


def finish(cfg, state, query, pending: Pending, conditioned, res):
    """The step from the product's answer ``res`` for the conditioned step ``conditioned`` (a
    ``pushrs._core.Step``, which scores the contact rule's push-outs with the same
    conditionals), the modes ordered by the contact rule; and the proximity of the finger
    ``pending.a1`` and the predicted pose when it was queried on the way (else None)."""
    modes, scores = np.asarray(res.modes), np.asarray(res.mode_scores)
    after = None
    if cfg.contact_constraint == "rescore":
        modes, scores, after = contact.rescore(
            query, pending.b, pending.a1, modes, state.contact_depth,
            # One thread: a step's few motions gain nothing from the pool.
            lambda motions: np.asarray(conditioned.log_score(motions, threads=1)))
    elif cfg.contact_constraint == "least" and len(modes) > 1:
        best, after = contact.least_penetrating(query, pending.b, pending.a1, modes,
                                                state.contact_depth)
        if best:
            order = np.r_[best, np.delete(np.arange(len(modes)), best)]
            modes, scores = modes[order], scores[order]
    modes, scores = modes[: cfg.n_modes].copy(), scores[: cfg.n_modes].copy()
    step = done(pending.b, pending.distance, modes[0].copy(), float(scores[0]), modes, scores,
                int(res.nfev), empty=np.asarray(res.empty))
    return step, after


def predict(cfg, state, product, query, b, a, a1, seed: int, at_rest: bool, prox=None):
    """One step from the object pose ``b`` as the finger moves from ``a`` to ``a1``; ``prox``:
    the proximity of ``a`` and ``b`` when the caller has it. Returns the step and, when it is
    known, the proximity of ``a1`` and the predicted pose (the next step's ``prox``)."""
    if prox is None:
        prox = query.query(a[None], b[None])
    pending = plan(cfg, state, b, a, a1, at_rest, prox, 0)
    if not isinstance(pending, Pending):
        return pending, None
    # One thread: a single step gains nothing from the pool (the answer is the same whatever
    # the thread count) and handing it over costs more than it saves.
    conditioned = product.condition(pending.ys, pending.offsets, cond_options(cfg, pending.d_max),
                                    threads=1)
    res = conditioned.search(search_of(cfg), seed, n_modes=pending.n_modes, threads=1)
    return finish(cfg, state, query, pending, conditioned, res)
