"""The predictor's settings: :class:`PredictorConfig`, each setting's constraint declared as data,
and the constants of the step (the rest shortcut, the contact rule).

The bottom of :mod:`pushrs.model`: it imports nothing of the package above it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pushrs import _core, features
from pushrs._check import check_count, check_seed

METHODS = ("poe", "global", "local", "regression", "static")
"""What a predictor maximises: ``"poe"`` (default), the product of both experts (the paper's
predictor); ``"global"`` / ``"local"``, one expert alone, maximised the same way. ``"regression"``
(the kernel-weighted mean of the global expert's neighbours' motions) and ``"static"`` (the object
never moves) are the baselines :class:`pushrs.baselines.RegressionPredictor` and
:class:`pushrs.baselines.StaticPredictor`, kept as methods for the callers that ask for them so
(``PushPredictor(method="regression")``, ``model.with_config(method="static")``)."""

SEARCHES = ("de", "newton")
"""How the product of experts is maximised: ``"newton"`` (default), coarse-to-fine multi-start
Newton ascent, or ``"de"``, differential evolution (the paper's). With the contact constraint
Newton is at least as accurate as DE on all four validation pairs at a tenth of the time
(docs/predictor.md, "The Newton search")."""

BANDWIDTH_RULES = ("silverman", "scott", "lcv")
"""Bandwidth rules: ``"silverman"`` (the paper) / ``"scott"`` apply the rule of thumb to
every dimension; ``"lcv"`` (the default) fits every dimension's bandwidth of each expert by
likelihood cross-validation of its conditional on the learning samples
(:func:`pushrs.model.bandwidth.cv_bandwidth`): better than ``"silverman"`` on all four
validation pairs (docs/predictor.md, "Cross-validated bandwidths")."""

LOCAL_LINEAR_PRIOR = 1.0
"""Default weight of the prior on the slopes of the global expert's local linear conditional
(``PredictorConfig.local_linear``), in effective samples per coefficient: the ridge is
``local_linear (k + 1) / n_eff``; chosen among 0.5-2 (and fixed ridges) on the validation seeds
(docs/predictor.md, "Local linear conditionals")."""

PAPER_CONFIG = {"representation": "paper", "search": "de", "bandwidth": "silverman",
                "contact_constraint": "off", "max_samples": 1024, "local_linear": None}
"""Settings that make :class:`pushrs.model.PushPredictor` the paper's predictor, without this
library's improvements (see docs/predictor.md). ``max_samples`` stays at 1024, the cap the paper
rows were measured with (the paper itself has no cap; ``None``)."""

REST_TRANSLATION: float = _core.REST_TRANSLATION
"""An object whose step moves it less than 0.5 mm ..."""
REST_ROTATION: float = _core.REST_ROTATION
"""... and turns it less than 0.25 deg counts as at rest in that step (simulation noise is far
below both; the core's local linear conditionals use the same thresholds)."""

PENETRATION_MARGIN = 0.002
"""Metres of interpenetration allowed beyond the deepest seen in the learning data before the
``"least"`` contact rule passes over a predicted mode."""

CONTACT_CONSTRAINTS = ("off", "least", "rescore")
"""Contact rules (``PredictorConfig.contact_constraint``): ``"off"`` (the paper's: the best
mode); ``"rescore"`` (default), every candidate mode is pushed out of the finger's next position
to the learned contact depth (:func:`pushrs.model.contact.push_out`), rescored under the
product, and the best corrected mode taken; ``"least"``, the first candidate mode that does not
push the object into the finger deeper than :data:`PENETRATION_MARGIN` beyond the learned depth,
else the least penetrating one: the rule that model files of format 1 predict with. With
``bandwidth="lcv"`` ``"rescore"`` is as accurate as ``"off"`` on the validation pairs, with the
finger at most 1.5 mm inside the predicted object against 3.5-8.6 mm (docs/predictor.md)."""

CONTACT_TOLERANCE = 1e-6
"""Metres of penetration beyond the learned contact depth that the contact constraint tolerates
(the iteration stops there)."""

CONTACT_MAX_ITERATIONS = 8
"""First-order push-out steps at most (a corner between two pieces can need several)."""

CONTACT_MIN_HORIZONTAL = 0.1
"""Below this horizontal part of the contact normal (within ~84 deg of vertical) the finger presses
(almost) straight down, the table holds the object, and the contact constraint leaves the pose as
it is. A horizontal push-out moves ``e / |n_h|`` for a penetration ``e``: with ``follow``'s 1e-3 a
polyflap-learnt model predicting the box threw one validation trial's box metres away (E 12.9
against 2.3 cm with 0.1; docs/predictor.md)."""

REST_DISTANCE_MARGIN = 0.01
"""Metres added to the largest finger distance at which a resting object was seen to start moving
in the learning data, before the rest shortcut trusts that the finger is out of reach."""

CONFIG_CEILINGS = {
    "popsize": _core.MAX_POPSIZE,
    "max_generations": _core.MAX_GENERATIONS,
    "n_modes": _core.MAX_MODES,
    "candidate_modes": _core.MAX_MODES,
    "k_nearest": _core.MAX_K_NEAREST,
}
"""Largest value of each size setting of :class:`PredictorConfig` (the core's own ceilings)."""


def _positive_int(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= 1


def _positive_number(v) -> bool:
    return (not isinstance(v, bool) and isinstance(v, (int, float, np.number))
            and bool(np.isfinite(v)) and v > 0)


def _non_negative_number(v) -> bool:
    return (not isinstance(v, bool) and isinstance(v, (int, float, np.number))
            and bool(np.isfinite(v)) and v >= 0)


def _bandwidth(v) -> bool:
    return v in BANDWIDTH_RULES if isinstance(v, str) else True  # arrays: checked when fitting


CONSTRAINTS = {
    "method": (lambda v: v in METHODS, f"one of {METHODS}"),
    "representation": (lambda v: v in features.REPRESENTATIONS,
                       f"one of {features.REPRESENTATIONS}"),
    "bandwidth": (_bandwidth, f"one of {BANDWIDTH_RULES} or an array"),
    "d_max": (_positive_number, "a positive number"),
    "k_nearest": (_positive_int, "a positive integer"),
    "max_samples": (lambda v: v is None or _positive_int(v), "a positive integer or None"),
    "popsize": (_positive_int, "a positive integer"),
    "max_generations": (_positive_int, "a positive integer"),
    "tol": (_non_negative_number, "a non-negative number"),
    "n_modes": (_positive_int, "a positive integer"),
    "rest_shortcut": (lambda v: v in (True, False), "True or False"),
    "candidate_modes": (_positive_int, "a positive integer"),
    "contact_constraint": (lambda v: v in CONTACT_CONSTRAINTS, f"one of {CONTACT_CONSTRAINTS}"),
    "seed": (lambda v: True, "a seed"),  # check_seed names it
    "search": (lambda v: v in SEARCHES, f"one of {SEARCHES}"),
    "local_linear": (lambda v: v is None or _positive_number(v), "a positive prior weight or None"),
}
"""Each setting of :class:`PredictorConfig`: ``(accepts(value), what it expects)``; sizes are
also capped by :data:`CONFIG_CEILINGS`."""


@dataclass
class PredictorConfig:
    """Settings of a :class:`pushrs.model.PushPredictor`.

    Attributes:
        method: one of :data:`METHODS`.
        representation: the global expert's representation: ``"heading"`` (default: the
            object's symmetries pooled, in a frame whose z axis is world up;
            :mod:`pushrs.features`), ``"gravity"`` or ``"paper"``.
        bandwidth: one of :data:`BANDWIDTH_RULES`, or a list of per-dimension kernel standard
            deviations for the global expert followed by those of the local expert.
        d_max: largest squared Mahalanobis distance of a sample in a conditional (eq. 11), as a
            multiple of the number of conditioning dimensions (so one value suits both experts).
        k_nearest: samples used when none lies within ``d_max`` (the ``"nearest"`` fallback).
        max_samples: at most this many samples (the nearest) in each expert's conditional, or
            None for all within ``d_max`` (the paper); see docs/core.md and docs/predictor.md,
            "The conditional's cap".
        popsize: differential evolution population.
        max_generations: differential evolution generations.
        tol: absolute tolerance on the spread of the population's scores that stops DE early.
        n_modes: distinct modes returned by :meth:`pushrs.model.PushPredictor.predict_step`.
        rest_shortcut: skip the optimisation while the object is at rest and the finger is
            farther away than any distance at which the learning data saw a resting object start
            to move; the step is then the identity, as those data say.
        candidate_modes: distinct modes the contact rule examines (``"rescore"``, ``"least"``).
        contact_constraint: one of :data:`CONTACT_CONSTRAINTS`: ``"rescore"`` is a hard
            constraint that the chosen motion never leaves the finger's next position deeper
            inside the object than the learning data saw, by the smallest horizontal translation
            of each candidate pose (:func:`pushrs.model.contact.push_out`), the best under the
            product taken.
            Applies to the methods the product maximises (``poe``, ``global``, ``local``).
        seed: default seed of predictions.
        search: one of :data:`SEARCHES`; ``popsize``, ``max_generations`` and ``tol`` apply to
            ``"de"`` only.
        local_linear: the global expert's conditional is local linear: its selected samples of
            a moving object are moved along their weighted linear trend to the step's
            conditioning vector (``kde::Conditional::shift_local_linear`` in the core;
            docs/predictor.md, "Local linear conditionals"), with a prior on the trend's slopes
            worth this many effective samples per coefficient (a sparse neighbourhood keeps
            little of its trend); None: the paper's local constant conditional. The local
            expert's stays local constant (measured worse local linear).
    """

    method: str = "poe"
    representation: str = "heading"
    bandwidth: str | list = "lcv"
    d_max: float = 4.0
    k_nearest: int = 32
    max_samples: int | None = _core.DEFAULT_MAX_SAMPLES
    popsize: int = 90
    max_generations: int = 100
    tol: float = 1e-4
    n_modes: int = 1
    rest_shortcut: bool = True
    candidate_modes: int = 8
    contact_constraint: str = "rescore"
    seed: int = 0
    search: str = "newton"
    local_linear: float | None = LOCAL_LINEAR_PRIOR

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting (:data:`CONSTRAINTS`)."""
        for name, (accepts, expected) in CONSTRAINTS.items():
            value = getattr(self, name)
            try:
                ok = bool(accepts(value))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"{name}: expected {expected}, got {value!r}")
            if name in CONFIG_CEILINGS:
                check_count(name, value, CONFIG_CEILINGS[name])
        check_seed(self.seed)


def make_config(settings: dict) -> PredictorConfig:
    """A validated :class:`PredictorConfig` of ``settings`` (field name -> value).

    Raises:
        ValueError: naming an unknown setting, or the first bad one.
    """
    names = {f.name for f in dataclasses.fields(PredictorConfig)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown setting; expected one of {sorted(names)}")
    config = PredictorConfig(**settings)
    config.validate()
    return config
