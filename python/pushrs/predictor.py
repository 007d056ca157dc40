"""The push predictor: learn from trials, predict an object's motion step by step (Section III-IV).

A :class:`PushPredictor` stores every learning sample of two joint sets (see
:mod:`pushrs.features`), and predicts one step ``t -> t+1`` by maximising the product of the
global and the local expert's conditional densities over the object's motion with differential
evolution (eq. 5). A trajectory is predicted by chaining steps along the finger's path; the contact
frames are recomputed at every step between the finger and the *predicted* object pose, from the
shape's geometry.

Methods, all in one class so that baselines run through the same code path:

- ``"poe"``: the product of both experts (the paper's predictor);
- ``"global"`` / ``"local"``: one expert alone, maximised the same way;
- ``"regression"``: the kernel-weighted mean of the global expert's neighbours' motions;
- ``"static"``: the object never moves.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

import pushrs
from pushrs import _core, features, pushers, se3, shapes
from pushrs._check import check_count, check_seed
from pushrs._core import KernelDensity, ProductOfExperts, PushrsError
from pushrs._io import atomic_savez
from pushrs._load import Archive, check_format
from pushrs.errors import ModelFormatError
from pushrs.geometry import Proximity, as_pusher, proximity_query

METHODS = ("poe", "global", "local", "regression", "static")

SEARCHES = ("de", "newton")
"""How the product of experts is maximised: ``"newton"`` (default), coarse-to-fine multi-start
Newton ascent, or ``"de"``, differential evolution (the paper's). With the contact constraint
Newton is at least as accurate as DE on all four validation pairs at a tenth of the time
(docs/predictor.md, "Newton and non-penetration")."""

BANDWIDTH_RULES = ("silverman", "scott", "lcv")
"""Bandwidth rules: ``"silverman"`` (the paper) / ``"scott"`` apply the rule of thumb to
every dimension; ``"lcv"`` fits every dimension's bandwidth of each expert by likelihood
cross-validation of its conditional on the learning samples (:func:`cv_bandwidth`), the default:
better than ``"silverman"`` on all four validation pairs (docs/predictor.md, "Cross-validated
bandwidths")."""

LOCAL_LINEAR_PRIOR = 1.0
"""Default weight of the prior on the slopes of the global expert's local linear conditional
(``PredictorConfig.local_linear``), in effective samples per coefficient: the ridge is
``local_linear (k + 1) / n_eff``; chosen among 0.5-2 (and fixed ridges) on the validation seeds
(docs/predictor.md, "Local linear conditionals")."""

PAPER_CONFIG = {"representation": "paper", "search": "de", "bandwidth": "silverman",
                "contact_constraint": "off", "max_samples": 1024, "local_linear": None}
"""Settings that make :class:`PushPredictor` the paper's predictor, without this library's
improvements (see docs/predictor.md). ``max_samples`` stays at 1024, the cap the paper rows were
measured with (the paper itself has no cap; ``None``)."""

MODEL_FORMAT = "pushrs-model"
MODEL_FORMAT_VERSION = 6
"""The version :meth:`PushPredictor.save` writes; older versions load through
:func:`legacy_config` (the versions' differences: docs/data-format.md)."""

_IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])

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
to the learned contact depth (:func:`push_out`), rescored under the product, and the best
corrected mode taken; ``"least"``, the first candidate mode that does not push the object into
the finger deeper than :data:`PENETRATION_MARGIN` beyond the learned depth, else the least
penetrating one: the rule that model files of format 1 predict with. With ``bandwidth="lcv"``
``"rescore"`` is as accurate as ``"off"`` on the validation pairs, with the finger at most 1.5 mm
inside the predicted object against 3.5-8.6 mm (docs/predictor.md)."""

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

CORE_ROLLOUTS = True
"""Whether rollouts run whole in the core (``_core.rollouts``, the ``rollout`` crate) where it
applies: ``method="poe"`` with the ``"rescore"`` contact constraint, a sphere pusher, and an
object made of boxes (the box and polyflap presets and their resized variants). Every step is the
Python loop's, operation for operation, except the closest points: a closed form there instead
of MuJoCo's ``mj_geomDistance``, equal to rounding (docs/benchmarks.md, "Rollouts in the core").
False runs the Python loop everywhere (the reference that ``tests/test_rollout_golden.py`` pins
bit for bit)."""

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
    """Settings of a :class:`PushPredictor`.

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
            "The caps of 256 and 192".
        popsize: differential evolution population.
        max_generations: differential evolution generations.
        tol: absolute tolerance on the spread of the population's scores that stops DE early.
        n_modes: distinct modes returned by :meth:`PushPredictor.predict_step`.
        rest_shortcut: skip the optimisation while the object is at rest and the finger is
            farther away than any distance at which the learning data saw a resting object start
            to move; the step is then the identity, as those data say.
        candidate_modes: distinct modes the contact rule examines (``"rescore"``, ``"least"``).
        contact_constraint: one of :data:`CONTACT_CONSTRAINTS`: ``"rescore"`` is a hard
            constraint that the chosen motion never leaves the finger's next position deeper
            inside the object than the learning data saw, by the smallest horizontal translation
            of each candidate pose (:func:`push_out`), the best under the product taken.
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


def _as_pose(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (7,):
        raise ValueError(f"{name}: expected shape (7,) [x, y, z, qw, qx, qy, qz], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    norm = np.linalg.norm(arr[3:])
    if abs(norm - 1.0) > pushrs.data.QUAT_NORM_TOLERANCE:
        raise ValueError(f"{name}: expected a unit quaternion, got norm {norm:.6g}")
    out = arr.copy()
    out[3:] /= norm
    return out


def _motion_at_rest(motion: np.ndarray) -> bool:
    """:func:`_rest_rows` of one motion, in scalar arithmetic (the same sums in the same order)."""
    m = [float(v) for v in motion]
    return (math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]) < REST_TRANSLATION
            and math.sqrt(m[3] * m[3] + m[4] * m[4] + m[5] * m[5]) < REST_ROTATION)


class PushPredictor:
    """Memory-based push predictor (Kopicki et al.): fit on trials, predict steps and trajectories.

    Args:
        **config: fields of :class:`PredictorConfig`.

    Example:
        >>> model = pushrs.PushPredictor(method="poe").fit(dataset)        # doctest: +SKIP
        >>> poses = model.predict_trajectory(shape, trial.object_pose[0], trial.finger_pose)
    """

    def __init__(self, **config):
        names = {f.name for f in dataclasses.fields(PredictorConfig)}
        unknown = sorted(set(config) - names)
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown setting; expected one of {sorted(names)}")
        self.config = PredictorConfig(**config)
        self.config.validate()
        self._global: KernelDensity | None = None
        self._local: KernelDensity | None = None
        self._poe: dict[str, ProductOfExperts] = {}
        self.pusher: pushers.Pusher | None = None
        self.rest_distance: float = 0.0
        self.contact_depth: float = 0.0
        self.training_shapes: list[dict] = []
        self.symmetries: np.ndarray | None = None
        """(G, 3, 3) the rotations of the object frame under which the ``"heading"``
        representation describes states alike (:func:`pushrs.features.canonical_symmetry`):
        those of every shape of the first fitted trials (:meth:`pushrs.shapes.Shape.symmetries`,
        intersected); None for the other representations."""

    # ------------------------------------------------------------------ learning
    @property
    def finger_radius(self) -> float | None:
        """The radius of the model's sphere pusher; None before fitting or for another pusher
        (see ``pusher``). Setting it makes the pusher a sphere of that radius."""
        p = self.pusher
        return p.radius if p is not None and p.kind == "sphere" else None

    @finger_radius.setter
    def finger_radius(self, radius: float | None) -> None:
        self.pusher = None if radius is None else as_pusher(radius)

    @property
    def fitted(self) -> bool:
        """Whether the predictor holds learning samples."""
        return self._global is not None

    @property
    def n_samples(self) -> int:
        """Number of stored learning samples (the same for both experts)."""
        return 0 if self._global is None else int(self._global.n_samples)

    def _bandwidths(self, g: np.ndarray, lo: np.ndarray) -> tuple:
        """Bandwidths of both experts for the joint samples ``g`` and ``lo``."""
        bw = self.config.bandwidth
        if isinstance(bw, str):
            if bw == "lcv":
                return (cv_bandwidth(g, g.shape[1] - features.MOTION_DIM),
                        cv_bandwidth(lo, features.LOCAL_COND_DIM))
            return bw, bw
        arr = np.asarray(bw, dtype=np.float64)
        want = g.shape[1] + lo.shape[1]
        if arr.shape != (want,):
            raise ValueError(f"bandwidth: expected {want} values, got shape {arr.shape}")
        return arr[: g.shape[1]], arr[g.shape[1] :]

    def fit(self, dataset) -> PushPredictor:
        """Forget everything and learn from ``dataset`` (a :class:`pushrs.Dataset` or trials)."""
        self._global = self._local = None
        self._poe = {}
        self.training_shapes = []
        self.symmetries = None
        self.rest_distance = 0.0
        self.contact_depth = 0.0
        return self.add(dataset)

    def add(self, dataset) -> PushPredictor:
        """Store the samples of more trials (memory-based learning grows online).

        Args:
            dataset: a :class:`pushrs.Dataset` or a sequence of :class:`pushrs.Trial`.

        Returns:
            self.

        Raises:
            ValueError: if ``dataset`` is not trials, the trials are empty, pushed with several
                pushers, or with a pusher (kind or size; a sphere's is its finger radius) other
                than the model's.
        """
        try:
            trials = list(dataset)
        except TypeError:
            raise ValueError(f"dataset: expected a pushrs.Dataset or a sequence of Trials, got "
                             f"{type(dataset).__name__}") from None
        if not trials:
            raise ValueError("dataset: expected at least one trial, got none")
        bad = [i for i, t in enumerate(trials) if not isinstance(t, pushrs.data.Trial)]
        if bad:
            i, t = bad[0], trials[bad[0]]
            raise ValueError(f"dataset: item {i} is a {type(t).__name__}, expected a Trial "
                             "(or pass a pushrs.Dataset)")
        pusher = trials[0].pusher
        other = next((t.pusher for t in trials if t.pusher != pusher), None)
        if other is not None:
            raise ValueError(f"dataset: expected one pusher for all trials, got {pusher} and "
                             f"{other}")
        if self.pusher is not None and pusher != self.pusher:
            raise ValueError(f"dataset: pushed with {pusher}, but the model was learnt with "
                             f"{self.pusher}")
        rep = self.config.representation
        if rep == "heading" and self.symmetries is None:
            self.symmetries = common_symmetries([t.shape for t in trials])
        g, lo = features.dataset_features(trials, rep, self.symmetries)
        if self._global is None:
            bw_g, bw_l = self._bandwidths(g, lo)
            self._global = KernelDensity(g, bandwidth=bw_g)
            self._local = KernelDensity(lo, bandwidth=bw_l)
        elif self.config.bandwidth == "lcv":
            # The rule depends on all samples (the fit): recompute it on the grown memory.
            g = np.vstack([np.asarray(self._global.samples), g])
            lo = np.vstack([np.asarray(self._local.samples), lo])
            bw_g, bw_l = self._bandwidths(g, lo)
            self._global = KernelDensity(g, bandwidth=bw_g)
            self._local = KernelDensity(lo, bandwidth=bw_l)
        else:
            self._global.add(g)
            self._local.add(lo)
        if self.config.max_samples is not None:
            # The k-d indexes of the conditioning columns, now rather than in the first
            # prediction (an index grown by add is rebuilt once a quarter of it is new).
            for kde in self._experts():
                kde.build_index(list(range(kde.dim - features.MOTION_DIM)))
        self._poe = {}
        self.pusher = pusher
        self.rest_distance = max(self.rest_distance, _rest_distance(trials))
        self.contact_depth = max(self.contact_depth, _contact_depth(trials))
        for t in trials:
            d = t.shape.to_dict()
            if d not in self.training_shapes:
                self.training_shapes.append(d)
        return self

    def _experts(self) -> list:
        """The fitted experts of the product: global, local."""
        return [self._global, self._local]

    def _require_fitted(self) -> None:
        if self._global is None:
            raise PushrsError("PushPredictor is not fitted: call fit(dataset) first")

    def _product(self, method: str) -> ProductOfExperts:
        if method not in self._poe:
            kg = self._global.dim - 6
            experts = {"poe": [0, 1], "global": [0], "local": [1]}[method]
            dims = [list(range(kg)), list(range(features.LOCAL_COND_DIM))]
            # The global expert's conditional is local linear (``local_linear``), the local
            # expert's not (docs/predictor.md).
            ll = self.config.local_linear
            self._poe[method] = ProductOfExperts(
                [self._experts()[e] for e in experts], [dims[e] for e in experts],
                local_linear=[None if ll is None or e != 0 else float(ll) for e in experts])
        return self._poe[method]

    # ------------------------------------------------------------------ prediction
    def predict_step(
        self,
        shape,
        object_pose,
        finger_pose,
        next_finger_pose,
        *,
        seed=None,
        at_rest: bool = False,
    ) -> StepPrediction:
        """Predict the object's pose after the finger moves from ``finger_pose`` to the next.

        Args:
            shape: the object's shape (a :class:`pushrs.shapes.Shape` or a preset name).
            object_pose: (7,) object pose ``B_t``.
            finger_pose: (7,) finger pose ``A_t``.
            next_finger_pose: (7,) finger pose ``A_{t+1}``.
            seed: seed of the optimisation (default: the config's).
            at_rest: whether the object was at rest in the previous step (enables the rest
                shortcut, see :class:`PredictorConfig`).

        Returns:
            A :class:`StepPrediction`.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses.
        """
        self._require_fitted()
        shape = shapes.as_shape(shape)
        b = _as_pose(object_pose, "object_pose")
        a = _as_pose(finger_pose, "finger_pose")
        a1 = _as_pose(next_finger_pose, "next_finger_pose")
        seed = self.config.seed if seed is None else check_seed(seed)
        return self._step(shape, b, a, a1, int(seed), at_rest)[0]

    def _step(self, shape, b, a, a1, seed: int, at_rest: bool, query=None, prox=None):
        """One step; ``query``: the shape's proximity query (default: looked up), ``prox``: its
        answer for ``a`` and ``b`` when the caller has it. Returns the step and, when it is
        known, the proximity of ``a1`` and the predicted pose (the next step's ``prox``)."""
        if query is None:
            query = proximity_query(shape, self.pusher)
        if prox is None:
            prox = query.query(a[None], b[None])
        plan = self._step_plan(b, a, a1, at_rest, prox, 0)
        if not isinstance(plan, _Pending):
            return plan, None
        # One thread: a single step gains nothing from the pool (the answer is the same
        # whatever the thread count) and handing it over costs more than it saves.
        res = self._product(self.config.method).predict(
            plan.ys, plan.offsets, seed=seed, threads=1, **self._predict_kwargs(plan))
        return self._step_finish(shape, plan, res, query)

    def _core_pieces(self, shape) -> np.ndarray | None:
        """The (P, 15) boxes of ``shape`` when its rollouts can run whole in the core
        (:data:`CORE_ROLLOUTS`), else None."""
        cfg = self.config
        if not (CORE_ROLLOUTS and cfg.method == "poe" and cfg.contact_constraint == "rescore"
                and self.pusher.kind == "sphere"):
            return None
        return shape.box_pieces()

    def _core_rollouts(self, pieces, init, fingers, step_seeds, threads):
        """:meth:`predict_trajectories`' poses (K, T, 7) from ``_core.rollouts``: every step as
        :meth:`_step` takes it (the same settings, ``_step_plan``'s ``d_max`` and modes)."""
        cfg = self.config
        kg = self._global.dim - 6
        return _core.rollouts(
            self._product("poe"), pieces, float(self.pusher.radius), init, fingers,
            [[int(v) for v in row] for row in step_seeds],
            d_max=[cfg.d_max * float(kg), cfg.d_max * float(features.LOCAL_COND_DIM)],
            n_modes=max(cfg.n_modes, cfg.candidate_modes), popsize=cfg.popsize,
            max_generations=cfg.max_generations, tol=cfg.tol, k_nearest=cfg.k_nearest,
            max_samples=cfg.max_samples, search=cfg.search, representation=cfg.representation,
            rest_shortcut=bool(cfg.rest_shortcut),
            rest_threshold=self.rest_distance + REST_DISTANCE_MARGIN,
            rest_translation=REST_TRANSLATION, rest_rotation=float(REST_ROTATION),
            contact_depth=float(self.contact_depth), contact_tolerance=CONTACT_TOLERANCE,
            contact_max_iterations=CONTACT_MAX_ITERATIONS,
            contact_min_horizontal=CONTACT_MIN_HORIZONTAL, threads=threads,
            symmetries=self.symmetries)

    def _predict_kwargs(self, plan) -> dict:
        cfg = self.config
        # Keep the step's conditionals where _score may score more motions of it (the contact
        # constraint's push-out): log_score then reuses them (the same numbers).
        return {"popsize": cfg.popsize, "max_generations": cfg.max_generations, "tol": cfg.tol,
                "n_modes": plan.n_modes, "d_max": list(plan.d_max), "fallback": "nearest",
                "k_nearest": cfg.k_nearest, "max_samples": cfg.max_samples,
                "search": cfg.search, "keep": cfg.contact_constraint == "rescore"}

    def _step_plan(self, b, a, a1, at_rest: bool, prox, row: int, inputs=None):
        """Row ``row`` of the proximity ``prox`` (finger ``a``, object ``b``): the step decided
        without the product (a :class:`StepPrediction`), or what to ask of it (``_Pending``).
        ``inputs``: the step's features when the caller computed them (in a batch)."""
        cfg = self.config
        distance = float(prox.distance[row])
        identity = np.zeros(6)
        if cfg.method == "static":
            return _done(b, distance, identity)
        if cfg.rest_shortcut and at_rest and distance > self.rest_distance + REST_DISTANCE_MARGIN:
            return _done(b, distance, identity, skipped=True)
        if inputs is None:
            inputs = features.step_inputs_batch(a[None], a1[None], b[None],
                                                prox if len(prox) == 1 else _row(prox, row),
                                                cfg.representation, self.pusher,
                                                self.symmetries)[0]
        kg = self._global.dim - 6
        gy = inputs.global_y
        if cfg.method == "regression":
            cond = self._global.conditional(
                gy, list(range(kg)), d_max=cfg.d_max * kg,
                fallback="nearest", k_nearest=cfg.k_nearest,
            )
            # The neighbours' mean motion is in the global expert's frame, offset L from the
            # object frame (the identity but for "heading"): seen from the object, L m L^-1.
            mean, offset = cond.mean(), inputs.global_offset
            if not np.array_equal(offset, _IDENTITY_POSE):
                mean = se3.log(se3.express(se3.exp(mean), se3.inverse(offset)))
            return _done(b, distance, _wrap_motion(mean), empty=np.array([cond.empty]))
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
        return _Pending(b=b, a1=a1, a=a, distance=distance, ys=ys, offsets=np.asarray(offsets),
                        d_max=d_max, n_modes=n_modes)

    def _step_finish(self, shape, plan, res, query=None):
        """The step from the product's answer ``res``, the modes ordered by the contact rule;
        and the proximity of the finger ``plan.a1`` and the predicted pose when it was queried
        on the way (else None)."""
        cfg = self.config
        modes, scores = np.asarray(res.modes), np.asarray(res.mode_scores)
        if query is None:
            query = proximity_query(shape, self.pusher)
        after = None
        if cfg.contact_constraint == "rescore":
            modes, scores, after = self._rescored(query, plan, modes)
        elif cfg.contact_constraint == "least" and len(modes) > 1:
            best, after = self._least_penetrating(query, plan.b, plan.a1, modes)
            if best:
                order = np.r_[best, np.delete(np.arange(len(modes)), best)]
                modes, scores = modes[order], scores[order]
        modes, scores = modes[: cfg.n_modes].copy(), scores[: cfg.n_modes].copy()
        step = _done(plan.b, plan.distance, modes[0].copy(), float(scores[0]), modes, scores,
                     int(res.nfev), empty=np.asarray(res.empty))
        return step, after

    def _push_out_motions(self, query, b, a1, modes: np.ndarray, distances: bool = False):
        """The motions ``modes`` (k, 6) from ``b`` corrected by :func:`push_out` against the
        finger at ``a1`` to the learned contact depth (``contact_constraint``), and which of
        them changed; with ``distances``, also the proximity of ``a1`` and the modes' poses
        as push-out first queried it (all k rows; those of the modes that moved are not at
        their corrected pose)."""
        poses = se3.compose(np.repeat(b[None], len(modes), axis=0), se3.exp(modes))
        fixed, moved, first = _push_out(query, a1, poses, self.contact_depth, True)
        out = modes.copy()
        if moved.any():
            out[moved] = se3.log(se3.relative(np.repeat(b[None], int(moved.sum()), axis=0),
                                              fixed[moved]))
        return (out, moved, first) if distances else (out, moved)

    def _score(self, plan, motions: np.ndarray) -> np.ndarray:
        """Log scores of the product at ``motions`` (k, 6) for the step ``plan`` (one thread: a
        step's few motions gain nothing from the pool)."""
        cfg = self.config
        return np.asarray(self._product(cfg.method).log_score(
            plan.ys, plan.offsets, motions, d_max=list(plan.d_max), fallback="nearest",
            k_nearest=cfg.k_nearest, max_samples=cfg.max_samples, threads=1))

    def _rescored(self, query, plan, modes: np.ndarray):
        """``contact_constraint="rescore"``: every mode pushed out (:func:`push_out`) and
        rescored, best first; modes the push-out could not bring within the learned depth (a
        finger pressing straight down) come after those it could, least penetrating first.
        Also returns the proximity of ``plan.a1`` and the best mode's pose (one row), which
        the next step of a rollout needs: every mode's pose is queried here anyway."""
        fixed, moved, first = self._push_out_motions(query, plan.b, plan.a1, modes, True)
        scores = self._score(plan, fixed)
        if len(fixed) == 1:  # nothing to order: the proximity of its final pose
            if not moved[0]:
                return fixed, scores, first
            pose = se3.compose(plan.b, se3.exp(fixed[0]))
            return fixed, scores, query.query(plan.a1[None], pose[None])
        # The modes that did not move are at the poses push-out queried (the same numbers):
        # only the moved ones are queried again.
        dist = first.distance.copy()
        again = None
        if moved.any():
            poses = se3.compose(np.repeat(plan.b[None], int(moved.sum()), axis=0),
                                se3.exp(fixed[moved]))
            fingers = np.repeat(plan.a1[None], len(poses), axis=0)
            again = query.query(fingers, poses)
            dist[moved] = again.distance
        ok = dist >= -(self.contact_depth + CONTACT_TOLERANCE + 1e-9)
        order = np.lexsort((-np.where(ok, scores, dist), ~ok))
        # The best mode's proximity: the row queried at its final pose, which is the pose the
        # step predicts (se3.compose of the same motion, row for row the same numbers).
        best = int(order[0])
        if moved[best]:
            after = _row(again, int(np.count_nonzero(moved[:best])))
        else:
            after = _row(first, best)
        return fixed[order], scores[order], after

    def _least_penetrating(self, query, b, a1, modes: np.ndarray, first=None):
        """Index of the first mode (best first) whose pose keeps the finger ``a1`` outside the
        object within the learned contact depth, else of the one that penetrates least; and the
        proximity of ``a1`` and that mode's pose (one row). The best mode is queried first and
        the others only when it penetrates (the same answer as querying all)."""
        if first is None:
            first = query.query(a1[None], se3.compose(b[None], se3.exp(modes[:1])))
        limit = -(self.contact_depth + PENETRATION_MARGIN)
        if first.distance[0] >= limit:
            return 0, first
        poses = se3.compose(np.repeat(b[None], len(modes), axis=0), se3.exp(modes))
        fingers = np.repeat(a1[None], len(modes), axis=0)
        rest = query.query(fingers[1:], poses[1:])
        dist = np.r_[first.distance, rest.distance]
        ok = np.flatnonzero(dist >= limit)
        best = int(ok[0]) if len(ok) else int(np.argmax(dist))
        return best, (first if best == 0 else _row(rest, best - 1))

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           return_steps: bool = False, pusher=None):
        """Predict the object's poses along a finger trajectory by chaining steps.

        Without ``return_steps`` the whole rollout runs in the core where
        :data:`CORE_ROLLOUTS` applies (the default predictor, a sphere, an object of boxes):
        the same steps, the closest points in closed form.

        Args:
            shape: the object's shape (or a preset name); may differ from the learned ones.
            initial_object_pose: (7,) object pose at ``t = 0`` (at rest).
            finger_pose: (T, 7) the finger's poses ``A_0 .. A_{T-1}``.
            seed: seed of the whole rollout (step t uses a seed derived from it and t).
            return_steps: also return the list of :class:`StepPrediction`.
            pusher: the :class:`pushrs.pushers.Pusher` that moves along ``finger_pose`` (e.g. a
                test trial's ``trial.pusher``), checked against the model's; default: the
                model's.

        Returns:
            (T, 7) predicted object poses, the first equal to ``initial_object_pose``; with
            ``return_steps``, a tuple ``(poses, steps)``.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses, or a ``pusher`` other than the model's.
        """
        self._require_fitted()
        if pusher is not None and pusher != self.pusher:
            raise ValueError(f"pusher: {pusher} differs from the model's {self.pusher}; a model "
                             f"predicts pushes of the pusher it was learnt with")
        shape = shapes.as_shape(shape)
        b = _as_pose(initial_object_pose, "initial_object_pose")
        fingers = pushrs.data.validate_poses("finger_pose", finger_pose, min_rows=1)
        seed = self.config.seed if seed is None else check_seed(seed)
        step_seeds = (np.random.SeedSequence(int(seed)).generate_state(len(fingers), np.uint64)
                      >> np.uint64(1)).tolist()
        if not return_steps:
            pieces = self._core_pieces(shape)
            if pieces is not None:
                return self._core_rollouts(pieces, b[None], fingers[None], [step_seeds], 1)[0]
        poses = np.empty((len(fingers), 7))
        poses[0] = b
        steps = []
        at_rest = True
        query = proximity_query(shape, self.pusher)
        prox = None
        for t in range(len(fingers) - 1):
            step, prox = self._step(shape, poses[t], fingers[t], fingers[t + 1],
                                    step_seeds[t], at_rest, query, prox)
            poses[t + 1] = step.object_pose
            at_rest = _motion_at_rest(step.motion)
            steps.append(step)
        return (poses, steps) if return_steps else poses

    def predict_trajectories(self, shape, initial_poses, finger_poses, *, seed=None,
                             seeds=None, threads=None):
        """Roll out K trials side by side: where :data:`CORE_ROLLOUTS` applies, every trial
        whole in the core, the trials in parallel (``_core.rollouts``, the GIL released);
        otherwise the steps of all trials at one time are predicted in one parallel batch
        (``ProductOfExperts.predict_batch``), and their proximity queries in one call.

        Trial ``k`` gives exactly ``predict_trajectory(shape, initial_poses[k], finger_poses[k],
        seed=s_k)``, with ``s_k = trial_seeds(seed, K)[k]`` (see :func:`trial_seeds`) or
        ``seeds[k]`` when given, whatever the thread count.

        Args:
            shape: the object's shape (or a preset name), the same for every trial.
            initial_poses: (K, 7) object poses at ``t = 0``.
            finger_poses: (K, T, 7) the fingers' poses.
            seed: seed of the whole batch (default: the config's).
            seeds: (K,) per-trial seeds instead of ``seed``.
            threads: rayon threads of the batch (default: all).

        Returns:
            (K, T, 7) predicted object poses.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses or mismatched counts.
        """
        self._require_fitted()
        shape = shapes.as_shape(shape)
        init = np.asarray(initial_poses, dtype=np.float64)
        fing = np.asarray(finger_poses, dtype=np.float64)
        if init.ndim != 2 or init.shape[1] != 7:
            raise ValueError(f"initial_poses: expected shape (K, 7), got {init.shape}")
        k = len(init)
        if fing.ndim != 3 or fing.shape[0] != k or fing.shape[2] != 7 or fing.shape[1] < 1:
            raise ValueError(f"finger_poses: expected shape ({k}, T, 7) with T >= 1, "
                             f"got {fing.shape}")
        init = np.array([_as_pose(p, f"initial_poses[{i}]") for i, p in enumerate(init)])
        fing = np.array([pushrs.data.validate_poses(f"finger_poses[{i}]", f, min_rows=1)
                         for i, f in enumerate(fing)]).reshape(fing.shape)
        if seeds is None:
            seeds = trial_seeds(self.config.seed if seed is None else check_seed(seed), k)
        seeds = [check_seed(s, "seeds") for s in seeds]
        if len(seeds) != k:
            raise ValueError(f"seeds: expected {k} seeds (one per trial), got {len(seeds)}")
        t_len = fing.shape[1]
        step_seeds = np.array([np.random.SeedSequence(s).generate_state(t_len, np.uint64)
                               for s in seeds]).reshape(k, t_len) >> np.uint64(1)
        pieces = self._core_pieces(shape)
        if pieces is not None:
            return self._core_rollouts(pieces, init, fing, step_seeds.tolist(), threads)
        poses = np.empty((k, t_len, 7))
        poses[:, 0] = init
        at_rest = np.ones(k, dtype=bool)
        query = proximity_query(shape, self.pusher)
        known = [None] * k  # each trial's proximity for its next step, when already queried
        cfg = self.config
        # static and regression never reach the product (their steps need no batch).
        product = self._product(cfg.method) if cfg.method in ("poe", "global", "local") else None

        def plan(idx, t):
            """The steps ``t`` of the trials ``idx``: their plans and which need the product."""
            prox = _gather_proximity(query, fing[idx, t], poses[idx, t], [known[i] for i in idx])
            for i in idx:
                known[i] = None
            batch = features.step_inputs_batch(fing[idx, t], fing[idx, t + 1], poses[idx, t],
                                               prox, cfg.representation, self.pusher,
                                               self.symmetries)
            plans = [self._step_plan(poses[i, t], fing[i, t], fing[i, t + 1], bool(at_rest[i]),
                                     prox, r, batch[r]) for r, i in enumerate(idx)]
            return plans, [r for r, p in enumerate(plans) if isinstance(p, _Pending)]

        def start(idx, t, plans, pending, background):
            """The product's batch of the pending steps: a thunk, or a started PendingBatch."""
            if not pending:
                return list
            first = plans[pending[0]]
            ys = [np.array([plans[r].ys[e] for r in pending]) for e in range(len(first.ys))]
            offsets = np.array([plans[r].offsets for r in pending])
            kw = {"seeds": [int(step_seeds[idx[r], t]) for r in pending], "threads": threads,
                  **self._predict_kwargs(first)}
            if background:
                return product.predict_batch_start(ys, offsets, **kw).wait
            return lambda: product.predict_batch(ys, offsets, **kw)

        def finish(idx, t, plans, pending, results):
            """The steps ``t`` of the trials ``idx`` from the product's results."""
            for r, res in zip(pending, results):
                plans[r], known[idx[r]] = self._step_finish(shape, plans[r], res, query)
            for r, i in enumerate(idx):
                poses[i, t + 1] = plans[r].object_pose
                at_rest[i] = _motion_at_rest(plans[r].motion)

        # With more than one thread the trials form two groups, and one group's batch runs
        # (predict_batch_start, no GIL) while the other group's steps are finished and its next
        # steps planned: the Python work of a step overlaps the product's. Each trial's steps
        # are its own, so the poses are those of one group (and of one trial at a time). One
        # thread keeps everything on the calling thread, one group.
        two = threads != 1 and k > 1
        groups = [np.arange(0, k, 2), np.arange(1, k, 2)] if two else [np.arange(k)]
        n_steps = t_len - 1
        if n_steps == 0:
            return poses
        plans = [plan(groups[0], 0)] + ([plan(groups[1], 0)] if two else [])
        jobs = [start(groups[0], 0, *plans[0], two), None]
        for t in range(n_steps):
            for g, idx in enumerate(groups):
                results = jobs[g]()
                # Start the other group's next batch before finishing this one.
                h, th = (1, t) if g == 0 else (0, t + 1)
                if two and th < n_steps:
                    jobs[h] = start(groups[h], th, *plans[h], True)
                finish(idx, t, *plans[g], results)
                if t + 1 < n_steps:
                    plans[g] = plan(idx, t + 1)
                    if not two:
                        jobs[g] = start(idx, t + 1, *plans[g], False)
        return poses

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> None:
        """Write the fitted model to ``path`` (npz container, atomic; see docs/data-format.md)."""
        self._require_fitted()
        config = dataclasses.asdict(self.config)
        meta = {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "pushrs_version": pushrs.__version__,
            "config": config,
            "finger_radius": self.finger_radius,
            "pusher": self.pusher.to_dict(),
            "rest_distance": self.rest_distance,
            "contact_depth": self.contact_depth,
            "training_shapes": self.training_shapes,
            "global_bandwidth": np.asarray(self._global.bandwidth).tolist(),
            "local_bandwidth": np.asarray(self._local.bandwidth).tolist(),
        }
        if self.symmetries is not None:
            meta["symmetries"] = np.asarray(self.symmetries).tolist()
        atomic_savez(
            path,
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            global_samples=np.asarray(self._global.samples),
            local_samples=np.asarray(self._local.samples),
        )

    @classmethod
    def load(cls, path) -> PushPredictor:
        """Read a model written by :meth:`save`.

        The file is read under the checks of :class:`pushrs._load.Archive` (a regular file only,
        every array's size and shape checked before it is read); the config is validated as the
        constructor does, and both experts must hold the same number of samples of the widths
        their bandwidths and the representation give.

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            ModelFormatError: (a ``PushrsError`` and a ``ValueError``) naming the file, if it is
                not a regular file or not a pushrs model, is damaged or inconsistent, holds an
                invalid config, or comes from a newer format.
        """
        with Archive(path, ModelFormatError, "pushrs model file") as ar:
            meta = ar.json("meta")
            version = check_format(ar, meta, MODEL_FORMAT, MODEL_FORMAT_VERSION,
                                   pushrs.__version__)
            config = meta.get("config")
            if not isinstance(config, dict):
                ar.damaged("metadata 'config' is not an object")
            if version < MODEL_FORMAT_VERSION:
                try:
                    config = legacy_config(config)
                except RetiredSetting as exc:
                    raise ModelFormatError(f"{ar.path!r} was written with {exc}; refit") from None
            try:
                model = cls(**config)
            except (TypeError, ValueError) as exc:
                raise ModelFormatError(f"{ar.path!r} holds an invalid config: {exc}") from exc
            bws = []
            for name in ("global_bandwidth", "local_bandwidth"):
                bw = meta.get(name)
                if not (isinstance(bw, list) and bw and all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) for v in bw)):
                    ar.damaged(f"metadata {name!r} is not a list of numbers")
                bws.append(np.asarray(bw, dtype=np.float64))
            if "pusher" in meta:
                try:
                    pusher = pushers.from_dict(meta["pusher"])
                except (TypeError, ValueError) as exc:
                    ar.damaged(f"metadata 'pusher' is invalid: {exc}")
            else:  # format version 1: a sphere of finger_radius
                radius = meta.get("finger_radius")
                if not (isinstance(radius, (int, float)) and not isinstance(radius, bool)
                        and np.isfinite(radius) and radius > 0):
                    ar.damaged(f"metadata 'finger_radius' is {radius!r}, expected a positive "
                               "number")
                pusher = as_pusher(float(radius))
            dims = (features.global_cond_dim(model.config.representation, pusher)
                    + features.MOTION_DIM, features.LOCAL_COND_DIM + features.MOTION_DIM)
            for name, bw, dim in zip(("global_bandwidth", "local_bandwidth"), bws, dims):
                if len(bw) != dim:
                    ar.damaged(f"{name} has {len(bw)} values, expected "
                               f"{dim} for representation {model.config.representation!r}")
            g = ar.array("global_samples", "<f8", (None, dims[0]))
            lo = ar.array("local_samples", "<f8", (len(g), dims[1]))
            scalars = {}
            for name, default in (("rest_distance", None), ("contact_depth", 0.0)):
                v = meta.get(name, default)
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
                if not ok or v < 0:
                    ar.damaged(f"metadata {name!r} is {v!r}, expected a non-negative number")
                scalars[name] = float(v)
            symmetries = None
            if model.config.representation == "heading":
                symmetries = _read_symmetries(ar, meta.get("symmetries"))
            shapes_seen = meta.get("training_shapes")
            if not isinstance(shapes_seen, list) or not all(
                    isinstance(d, dict) for d in shapes_seen):
                ar.damaged("metadata 'training_shapes' is not a list of objects")
        if len(g) == 0:
            raise ModelFormatError(f"{ar.path!r} is a damaged pushrs model file: no samples")
        try:
            model._global = KernelDensity(g, bandwidth=bws[0])
            model._local = KernelDensity(lo, bandwidth=bws[1])
        except ValueError as exc:
            raise ModelFormatError(f"{ar.path!r} is a damaged pushrs model file: {exc}") from exc
        model.pusher = pusher
        model.rest_distance = scalars["rest_distance"]
        model.contact_depth = scalars["contact_depth"]
        model.training_shapes = shapes_seen
        model.symmetries = symmetries
        return model

    def with_config(self, **changes) -> PushPredictor:
        """A predictor with some settings changed that shares this one's learning samples.

        Useful to compare methods on one memory: ``model.with_config(method="regression")``.
        """
        if ("representation" in changes and changes["representation"] != self.config.representation
                and self.fitted):
            raise ValueError("representation: changes what the experts store; fit a new predictor "
                             "with it instead")
        other = PushPredictor(**{**dataclasses.asdict(self.config), **changes})
        other._global, other._local = self._global, self._local
        other.pusher, other.rest_distance = self.pusher, self.rest_distance
        other.contact_depth = self.contact_depth
        other.training_shapes = self.training_shapes
        other.symmetries = self.symmetries
        return other

    def __repr__(self) -> str:
        return f"PushPredictor(method={self.config.method!r}, n_samples={self.n_samples})"


class RetiredSetting(ValueError):
    """A model file's setting that this version no longer has (its message names it)."""


RETIRED = (
    (lambda c: c.get("memory") is not None, "the retired 'memory' expert"),
    (lambda c: bool(c.get("table_expert", False)), "the retired table-contact expert"),
    (lambda c: c.get("balloon") is not None, "the retired balloon bandwidths"),
    (lambda c: c.get("warm_start", "off") != "off" and c.get("search", "de") == "newton",
     "the retired Newton warm start"),
    (lambda c: c.get("bandwidth") == "silverman-moving",
     "the retired 'silverman-moving' bandwidth rule"),
    (lambda c: c.get("contact_constraint") == "correct",
     "the retired 'correct' contact constraint"),
    (lambda c: (c.get("contact_constraint", "off") == "off" and c.get("non_penetration", True)
                and c.get("penetration_fallback", "least") == "push-out"),
     "the retired 'push-out' non-penetration fallback"),
)
"""The settings of model files of formats 1-5 that no longer exist: ``(used(config), what)``
(their measurements: docs/predictor-retired.md)."""

LEGACY_CONFIG = {"contact_constraint": "off", "search": "de", "local_linear": None}
"""Values of the settings added since model format 1, for files that do not record them: the
values those files predicted with (DE was the only search of format 1, the conditionals local
constant), so an old file predicts as it did whatever today's defaults are."""


def legacy_config(config: dict) -> dict:
    """The config of a model file of format 1-5 in today's settings.

    A file's ``non_penetration`` (on unless recorded off) with the ``"off"`` contact
    constraint and the ``"least"`` fallback is the ``"least"`` contact rule; under
    ``"rescore"`` non-penetration had no effect. Settings added since the file was written take
    :data:`LEGACY_CONFIG`'s values.

    Raises:
        RetiredSetting: naming the first of :data:`RETIRED` that the file used.
    """
    for used, what in RETIRED:
        if used(config):
            raise RetiredSetting(what)
    out = {**LEGACY_CONFIG, **config}
    if out["contact_constraint"] == "off" and out.pop("non_penetration", True):
        out["contact_constraint"] = "least"
    for name in ("non_penetration", "penetration_fallback", "memory", "table_expert",
                 "warm_start", "balloon"):
        out.pop(name, None)
    return out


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


def _read_symmetries(ar, value) -> np.ndarray:
    """A heading model's metadata ``symmetries``: (G, 3, 3) rotation matrices, the identity
    first."""
    try:
        g = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        g = None
    if g is None or g.ndim != 3 or g.shape[1:] != (3, 3) or len(g) == 0 \
            or not np.all(np.isfinite(g)):
        ar.damaged(f"metadata 'symmetries' is {str(value)[:60]!r}, expected a list of 3 x 3 "
                   "rotation matrices")
    eye = np.eye(3)
    if not (np.allclose(g @ np.transpose(g, (0, 2, 1)), eye, atol=1e-9)
            and np.allclose(np.linalg.det(g), 1.0, atol=1e-9) and np.allclose(g[0], eye)):
        ar.damaged("metadata 'symmetries' are not rotation matrices with the identity first")
    return g


def _rest_rows(motion: np.ndarray) -> np.ndarray:
    """Boolean mask of the (N, 6) object motions that count as at rest."""
    return (np.linalg.norm(motion[:, :3], axis=1) < REST_TRANSLATION) & (
        np.linalg.norm(motion[:, 3:], axis=1) < REST_ROTATION
    )


LCV_HELD_OUT = 400
"""Held-out samples of :func:`cv_bandwidth`'s likelihood (a fixed random subset)."""

LCV_BLOCK = 50
"""Samples on either side of a held-out one (in the order stored, i.e. time within a trial) that
:func:`cv_bandwidth` leaves out with it (h-block cross-validation)."""

LCV_NEIGHBOURS = 1024
"""Samples, nearest in the conditioning columns under Silverman's bandwidths, that make each
held-out sample's conditional in :func:`cv_bandwidth` (the predictor's own cap,
``max_samples``)."""

LCV_RANGE = 10.0
""":func:`cv_bandwidth` keeps every bandwidth within this factor of Silverman's."""


def cv_bandwidth(samples: np.ndarray, n_cond: int, *, held_out: int = LCV_HELD_OUT,
                 block: int = LCV_BLOCK, neighbours: int = LCV_NEIGHBOURS,
                 seed: int = 0) -> np.ndarray:
    """Per-dimension bandwidths that maximise the cross-validated likelihood of the conditional.

    The predictor uses each expert through its conditional ``p(z | y)`` (eqs. 11-14): weights
    ``exp(-d_i / 2)`` from the conditioning bandwidths, Gaussian kernels of the motion
    bandwidths. This fits all ``D`` bandwidths (one per dimension) to maximise
    ``sum_m log p(z_m | y_m)`` over ``held_out`` learning samples ``m`` (a fixed random subset),
    each predicted from the other samples without the ``block`` samples stored on either side of
    it: consecutive samples of a trial are near-duplicates, and plain leave-one-out would shrink
    the kernels onto them (h-block cross-validation, Burman, Chow and Nolan 1994). Each
    conditional keeps the ``neighbours`` samples nearest in the conditioning columns under
    Silverman's bandwidths (as the predictor caps its conditionals), chosen once. L-BFGS-B over
    log bandwidths from Silverman's rule, within a factor :data:`LCV_RANGE` of it; a constant
    column keeps its floor.

    Args:
        samples: (N, D) joint samples, the ``n_cond`` conditioning columns first.
        n_cond: number of conditioning columns.
        held_out: held-out samples in the likelihood (all when N is smaller).
        block: samples left out on either side of each held-out one.
        neighbours: samples in each held-out sample's conditional.
        seed: seed of the held-out subset.

    Returns:
        (D,) kernel standard deviations.
    """
    from scipy.optimize import minimize

    x = np.asarray(samples, dtype=np.float64)
    n, d = x.shape
    h0 = np.asarray(KernelDensity(x, bandwidth="silverman").bandwidth, dtype=np.float64)
    free = x.std(axis=0) > 0
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.choice(n, size=min(held_out, n), replace=False))
    far = np.abs(rows[:, None] - np.arange(n)[None]) > block
    k = min(neighbours, int(far.sum(axis=1).min()))
    if k < 2:
        return h0
    scaled = x[:, :n_cond] / h0[:n_cond]
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: (held_out, N) memory, not (held_out, N, n_cond).
    sq_norm = np.einsum("ij,ij->i", scaled, scaled)
    dist = sq_norm[rows, None] + sq_norm[None, :] - 2.0 * (scaled[rows] @ scaled.T)
    dist[~far] = np.inf
    near = np.argpartition(dist, k - 1, axis=1)[:, :k]  # (m, k)
    diff2 = ((x[rows][:, None, :] - x[near]) ** 2).astype(np.float32)  # (m, k, D)
    cond = np.arange(d) < n_cond
    m = len(rows)
    # Squared differences dimension-major, (D_part, m * k): each evaluation is then four
    # matrix-vector products over them (the weighted distances, and the gradient), as einsum's
    # plain loops (a multithreaded BLAS was 20x slower on a loaded 2-core machine).
    d2_cond = np.ascontiguousarray(diff2[:, :, cond].reshape(m * k, -1).T)
    d2_motion = np.ascontiguousarray(diff2[:, :, ~cond].reshape(m * k, -1).T)
    del diff2

    def objective(u: np.ndarray):
        h = h0.copy()
        h[free] = np.exp(u)
        w = (1.0 / (h * h)).astype(np.float32)
        dy = np.einsum("j,jn->n", w[cond], d2_cond).reshape(m, k)
        la = -0.5 * (dy + np.einsum("j,jn->n", w[~cond], d2_motion).reshape(m, k))
        lb = -0.5 * dy
        ma, mb = la.max(axis=1, keepdims=True), lb.max(axis=1, keepdims=True)
        ea, eb = np.exp(la - ma), np.exp(lb - mb)
        sa, sb = ea.sum(axis=1, keepdims=True), eb.sum(axis=1, keepdims=True)
        total = float(np.sum(np.log(sa) + ma - np.log(sb) - mb))
        total -= m * float(np.sum(np.log(h[~cond])))
        a, b = ea / sa, eb / sb
        grad = np.zeros(d)
        grad[cond] = np.einsum("jn,n->j", d2_cond, (a - b).ravel()) * w[cond]
        grad[~cond] = np.einsum("jn,n->j", d2_motion, a.ravel()) * w[~cond] - m
        return -total / m, -grad[free] / m

    u0 = np.log(h0[free])
    span = np.log(LCV_RANGE)
    res = minimize(objective, u0, jac=True, method="L-BFGS-B",
                   bounds=list(zip(u0 - span, u0 + span)), options={"maxiter": 100})
    h = h0.copy()
    h[free] = np.exp(res.x)
    return h


def push_out(query, finger_pose, object_poses, depth: float = 0.0):
    """Translate object poses horizontally, by the smallest amount, until the finger at
    ``finger_pose`` is at most ``depth`` metres inside each (the hard contact constraint).

    For each pose: with the signed distance ``d`` and normal ``n`` (object -> finger) of
    ``query`` (a :class:`pushrs.geometry.ProximityQuery`), while the excess ``e = -d - depth`` is
    above :data:`CONTACT_TOLERANCE`, translate the object by ``-e / |n_h|^2 * n_h`` with
    ``n_h = (n_x, n_y, 0)``: the smallest horizontal translation whose component along ``n`` is
    ``e`` (the object stays on the table; orientation and height are kept). It stops after
    :data:`CONTACT_MAX_ITERATIONS` steps, or when ``|n_h|`` is below
    :data:`CONTACT_MIN_HORIZONTAL` (the finger presses down and the table holds the object), as
    :class:`pushrs.baselines.FollowPredictor` does.

    Args:
        query: the shape's and pusher's proximity query.
        finger_pose: (7,) the finger's pose.
        object_poses: (k, 7) object poses.
        depth: penetration allowed, metres (the learned contact depth).

    Returns:
        ``(poses, moved)``: the (k, 7) corrected poses and a (k,) mask of those that changed.
    """
    poses, moved, _ = _push_out(query, finger_pose, object_poses, depth)
    return poses, moved


def _push_out(query, finger_pose, object_poses, depth: float = 0.0, first: bool = False):
    """:func:`push_out`, also returning the (k,) signed distances of the poses that did not
    move (queried at their pose; nan for those that moved, whose final pose was not queried);
    with ``first``, instead the proximity of all k poses as given (the first query)."""
    poses = np.array(object_poses, dtype=np.float64, copy=True)
    if poses.ndim == 2 and len(poses) == 1:
        return _push_out_one(query, finger_pose, poses, depth, first)
    known = np.full(len(poses), np.nan)
    fingers = np.repeat(np.asarray(finger_pose, dtype=np.float64)[None], len(poses), axis=0)
    moved = np.zeros(len(poses), dtype=bool)
    active = np.ones(len(poses), dtype=bool)
    asked = None
    for it in range(CONTACT_MAX_ITERATIONS):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        prox = query.query(fingers[idx], poses[idx])
        if it == 0:
            known[idx] = prox.distance
            asked = prox
        excess = -prox.distance - depth
        n_h = prox.normal.copy()
        n_h[:, 2] = 0.0
        h2 = np.einsum("ij,ij->i", n_h, n_h)
        go = (excess > CONTACT_TOLERANCE) & (h2 >= CONTACT_MIN_HORIZONTAL**2)
        active[idx[~go]] = False
        sel = idx[go]
        poses[sel, :3] -= (excess[go] / h2[go])[:, None] * n_h[go]
        moved[sel] = True
    if first:
        return poses, moved, asked
    known[moved] = np.nan
    return poses, moved, known


def _push_out_one(query, finger_pose, poses, depth: float, first: bool):
    """:func:`_push_out` of one pose ((1, 7), a copy it may change) in scalar arithmetic: the
    array code's operations in the same order (bit for bit, golden rollouts), without its
    per-row array overhead; most steps of a rollout push out one mode."""
    finger = np.asarray(finger_pose, dtype=np.float64)[None]
    moved = False
    asked = None
    min_h2 = CONTACT_MIN_HORIZONTAL**2
    for it in range(CONTACT_MAX_ITERATIONS):
        prox = query.query(finger, poses)
        if it == 0:
            asked = prox
        d = float(prox.distance[0])
        nx, ny = prox.normal[0, :2].tolist()
        excess = -d - depth
        h2 = nx * nx + ny * ny + 0.0 * 0.0  # einsum over (n_x, n_y, 0), as the array code
        if not (excess > CONTACT_TOLERANCE and h2 >= min_h2):
            break
        c = excess / h2
        x, y, z = poses[0, :3].tolist()
        poses[0, :3] = (x - c * nx, y - c * ny, z - c * 0.0)
        moved = True
    mask = np.array([moved])
    if first:
        return poses, mask, asked
    return poses, mask, np.array([np.nan if moved else float(asked.distance[0])])


def _wrap_motion(motion: np.ndarray) -> np.ndarray:
    """Bring the rotation vector of a motion into the ball of radius pi."""
    return se3.log(se3.exp(np.asarray(motion, dtype=np.float64)))


def _contact_depth(trials) -> float:
    """Deepest finger-object interpenetration in ``trials`` (metres, >= 0)."""
    return max(0.0, max(float(-np.min(t.proximity.distance)) for t in trials))


def _rest_distance(trials) -> float:
    """Largest finger distance at which a resting object started to move in ``trials``.

    A step ``t -> t+1`` counts when the object was at rest in step ``t-1 -> t`` (or ``t = 0``) and
    moves in ``t -> t+1``. Returns 0 when no resting object ever started moving.
    """
    worst = 0.0
    for trial in trials:
        motion = features.object_motion(trial.object_pose[:-1], trial.object_pose[1:])
        rest = _rest_rows(motion)
        starts = ~rest & np.concatenate([[True], rest[:-1]])
        if np.any(starts):
            worst = max(worst, float(np.max(trial.proximity.distance[:-1][starts])))
    return worst


def trial_seeds(seed: int, n: int) -> list[int]:
    """The per-trial seeds of :meth:`PushPredictor.predict_trajectories` for a batch seed:
    ``SeedSequence(seed).generate_state(n, uint64) >> 1`` (63-bit ints)."""
    state = np.random.SeedSequence(int(seed)).generate_state(n, np.uint64) >> np.uint64(1)
    return [int(v) for v in state]


@dataclass
class _Pending:
    """A step that needs the product of experts: its inputs and what finishing it needs."""

    b: np.ndarray
    a1: np.ndarray
    distance: float
    ys: list
    offsets: np.ndarray
    d_max: np.ndarray
    n_modes: int
    a: np.ndarray | None = None


def _gather_proximity(query, a, b, known):
    """The proximity of K steps (finger ``a``, object ``b``, (K, 7)): ``known[i]`` (one row)
    where given, the others queried in one call."""
    missing = [i for i, p in enumerate(known) if p is None]
    if len(missing) == len(known):
        return query.query(a, b)
    asked = query.query(a[missing], b[missing]) if missing else None
    rows = {i: _row(asked, j) for j, i in enumerate(missing)}
    return _concat_proximity([known[i] if known[i] is not None else rows[i]
                              for i in range(len(known))])


def _concat_proximity(parts):
    """One proximity of the rows of ``parts`` in order."""
    return Proximity(*(np.concatenate([getattr(p, name) for p in parts])
                       for name in _PROXIMITY_FIELDS))


def _row(prox, row: int):
    """Row ``row`` of a proximity result, as a result of one row."""
    return Proximity(prox.distance[row:row + 1], prox.finger_point[row:row + 1],
                     prox.object_point[row:row + 1], prox.normal[row:row + 1])


_PROXIMITY_FIELDS = ("distance", "finger_point", "object_point", "normal")
"""The fields of :class:`pushrs.geometry.Proximity`, in order."""


def _done(b, distance, motion, score=np.nan, modes=None, scores=None, nfev=0, skipped=False,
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
