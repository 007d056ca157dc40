"""A physics engine inside the product: ``PushPredictor(physics=engine, physics_mode=...)``.

At every step the engine predicts the object's pose one step ahead from the *current predicted*
pose and the finger's next pose (:meth:`PhysicsExpert.predict_steps`: an engine's own
``predict_steps`` where it has one, else its ``predict_trajectory`` over the two finger poses),
and the learnt experts work with that prediction in one of two ways (:data:`PHYSICS_MODES`):

- ``"residual"``: the experts learn the engine's correction. Every learning step ``t -> t+1``
  becomes one learning sample whose motion is ``log(p_{t+1}^-1 B_{t+1})``, the truth seen from
  the engine's prediction ``p_{t+1}`` (made from the true pose ``B_t``), conditioned on the same
  finger and object poses as the step itself (:func:`residual_trials`); a prediction is the
  engine's pose moved by the product's motion, ``p exp(m)``. The product maximises over the
  residual, so the contact rule (which pushes the *predicted body* out of the finger) does not
  apply: ``contact_constraint`` must be ``"off"``, and the rest shortcut is off by default
  (:data:`RESIDUAL_DEFAULTS`).
- ``"expert"``: a third expert, a Gaussian in motion space centred on the engine's one-step
  motion ``log(B_t^-1 p_{t+1})`` (object frame) with the second moment of the engine's one-step
  residuals on the learning steps as its covariance (fixed: not kernel-weighted), multiplied into
  the product of the global and local experts. The product's own modes and the engine's motion
  seed a local ascent of the three-expert log score (diagonal Newton steps from batched central
  differences of the core's ``Step.log_score``, :func:`_ascend`); the contact rule then applies
  as without an engine, scoring with all three experts.

Where the engine's motion at a step comes from (:data:`PHYSICS_STEPS`, ``physics_steps``):

- ``"replay"`` (default): the engine's one-step prediction from the current predicted pose
  (:meth:`PhysicsExpert.predict_steps`), for MuJoCo a kinematic world reset at every step.
- ``"path"``: the increments of the engine's own whole-path rollout, open loop with its full
  dynamics (:meth:`PhysicsExpert.paths`, one ``predict_trajectory`` per trial): at step ``t``
  the engine's motion is ``E_t^-1 E_{t+1}`` of its poses ``E``, and its "prediction" from the
  current pose ``b`` is ``b E_t^-1 E_{t+1}`` (:func:`path_steps`). The learning trials'
  residuals are taken against each learning trial's own whole-path rollout the same way. With
  zero residuals the product reproduces the engine's whole-path prediction, so a good engine
  cannot be spoilt by the chaining of its one-step predictions (lost velocity, a kinematic
  pusher that does not yield).

A whole push (a trial of two poses, the MIT records) is one step in both modes; the residual
mode is then exactly a learner on the engine's end-pose correction.
"""

from __future__ import annotations

import copy
import inspect
from dataclasses import dataclass, replace

import numpy as np

from pushrs import features, se3
from pushrs.data import Trial
from pushrs.model import step as step_mod

__all__ = ["PHYSICS_MODES", "PHYSICS_STEPS", "RESIDUAL_DEFAULTS", "PhysicsExpert", "path_steps",
           "physics_config", "residual_trials", "rollouts"]

PHYSICS_MODES = ("residual", "expert")
"""How ``PushPredictor(physics=...)`` uses the engine (module doc)."""

PHYSICS_STEPS = ("replay", "path")
"""Where the engine's motion at a step comes from (module doc)."""

RESIDUAL_DEFAULTS = {"contact_constraint": "off", "rest_shortcut": False}
"""Settings of the residual mode that differ from :class:`pushrs.model.config.PredictorConfig`'s
defaults: the product's "object" is the engine prediction's correction, not a body the finger
touches, so the switches that keep the predicted body out of the finger (and the shortcut that
keeps a resting body still) would undo the correction."""

CACHE_SIZE = 65536
"""One-step engine queries kept (:class:`PhysicsExpert`), so that a planner asking the same step
twice pays for it once; the cache is emptied when full and by every ``fit``."""

#: Floor of the engine expert's standard deviations: 0.1 mm of translation, 1 mrad of rotation
#: (an engine that never misses on the learning steps still gets a finite density).
_SIGMA_FLOOR = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])


def check_mode(mode) -> str:
    if mode not in PHYSICS_MODES:
        raise ValueError(f"physics_mode: expected one of {PHYSICS_MODES}, got {mode!r}")
    return mode


def check_steps(steps) -> str:
    if steps not in PHYSICS_STEPS:
        raise ValueError(f"physics_steps: expected one of {PHYSICS_STEPS}, got {steps!r}")
    return steps


def path_steps(b: np.ndarray, paths: np.ndarray, t: int) -> np.ndarray:
    """(K, 7) the engine's step ``t`` of its whole paths ``paths`` (K, T, 7) applied to the
    poses ``b`` (K, 7): ``b E_t^-1 E_{t+1}``, the increment in the object's frame."""
    return se3.compose(b, se3.relative(paths[:, t], paths[:, t + 1]))


def check_engine(engine):
    if not (callable(getattr(engine, "predict_steps", None))
            or callable(getattr(engine, "predict_trajectory", None))):
        raise ValueError(  # noqa: TRY004 (the package's bad arguments raise ValueError)
            f"physics: expected an engine with predict_steps or "
                         f"predict_trajectory (e.g. a PhysicsPredictor or a "
                         f"LimitSurfacePredictor), got {type(engine).__name__}")
    return engine


def physics_config(mode: str, config: dict) -> dict:
    """The predictor settings of ``config`` for an engine used in ``mode``: the residual mode's
    :data:`RESIDUAL_DEFAULTS` where not given, and a method with a product.

    Raises:
        ValueError: naming ``physics_mode``, ``contact_constraint`` or ``method``.
    """
    check_mode(mode)
    if mode == "residual":
        config = {**RESIDUAL_DEFAULTS, **config}
        if config["contact_constraint"] != "off":
            raise ValueError(f"contact_constraint: the residual mode needs 'off' (the product "
                             f"predicts the engine's correction, not a body the finger touches),"
                             f" got {config['contact_constraint']!r}")
    method = config.get("method", "poe")
    if method not in ("poe", "global", "local"):
        raise ValueError(f"method: a physics engine joins a product of experts ('poe', "
                         f"'global' or 'local'), got {method!r}")
    return config


def check_jumps(jumps, shape: tuple, name: str = "jumps") -> np.ndarray | None:
    """``jumps`` as boolean flags of ``shape`` (None stays None).

    Raises:
        ValueError: naming ``name`` for another shape.
    """
    if jumps is None:
        return None
    flags = np.asarray(jumps, dtype=bool)
    if flags.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {flags.shape}")
    return flags if flags.ndim == 2 else flags[None]


def residual_trials(trials, predicted) -> list[Trial]:
    """One trial of two poses per learning step, ``[B_t, B_t (p_{t+1}^-1 B_{t+1})]`` with the
    finger's ``[A_t, A_{t+1}]``: its motion ``B_t^-1 end`` is the truth's correction of the
    engine's one-step prediction ``p_{t+1}`` (``predicted[i]``: (T_i - 1, 7) of trial i), in the
    prediction's frame, and its conditioning is the step's own (a step's features depend on its
    poses only). A whole push gives one trial."""
    out = []
    for t, p in zip(trials, predicted):
        b, a = t.object_pose, t.finger_pose
        ends = se3.compose(b[:-1], se3.relative(p, b[1:]))
        for i in range(len(b) - 1):
            out.append(Trial(t.shape, a[i:i + 2], np.stack([b[i], ends[i]]), t.dt, meta=t.meta,
                             pusher=t.pusher))
    return out


def _jump_steps(trial) -> np.ndarray:
    """(T - 1,) flags of a trial's steps into a sample where its pusher repositions (meta
    "action_starts" past the first)."""
    flags = np.zeros(trial.n_steps - 1, dtype=bool)
    for s in trial.meta.get("action_starts", [])[1:] if isinstance(trial.meta, dict) else []:
        if 0 < s < trial.n_steps:
            flags[s - 1] = True
    return flags


@dataclass
class _Spread:
    """The engine expert's Gaussian: the inverse covariance and log normaliser."""

    precision: np.ndarray
    log_norm: float

    @classmethod
    def of(cls, residuals: np.ndarray, weight: float = 1.0) -> _Spread:
        """The spread of ``residuals`` (N, 6), its density raised to ``weight``."""
        r = np.asarray(residuals, dtype=np.float64).reshape(-1, 6)
        cov = (r.T @ r / max(len(r), 1) + np.diag(_SIGMA_FLOOR ** 2)) / weight
        _, logdet = np.linalg.slogdet(cov)
        return cls(np.linalg.inv(cov), float(-0.5 * (logdet + 6 * np.log(2 * np.pi))))

    def log_density(self, motions: np.ndarray, centre: np.ndarray) -> np.ndarray:
        d = np.atleast_2d(motions) - centre
        return self.log_norm - 0.5 * np.einsum("ni,ij,nj->n", d, self.precision, d)


class PhysicsExpert:
    """An engine, how the product uses it (``mode``), and what it learnt of the engine's errors.

    Args:
        engine: any predictor with ``predict_steps(shape, object_poses, finger_poses,
            next_finger_poses)`` or ``predict_trajectory(shape, pose, finger_pose)``.
        mode: one of :data:`PHYSICS_MODES`.
        steps: one of :data:`PHYSICS_STEPS` (``"path"`` needs ``predict_trajectory``).
        fit_engine: whether :meth:`fit` calls the engine's ``fit`` on the learning trials (when
            it has one); False keeps an engine fitted by the caller as it is.
        weight: the engine expert's exponent in the product (``"expert"`` mode): its log density
            is multiplied by it, i.e. its covariance divided by it (1: the learnt residuals'
            spread as it is).

    Attributes:
        spread: the engine expert's Gaussian (``"expert"`` mode, after :meth:`fit`).
        n_residuals: learning steps the engine's residuals were measured on.
    """

    def __init__(self, engine, mode: str = "residual", *, fit_engine: bool = True,
                 weight: float = 1.0, steps: str = "replay") -> None:
        self.engine = check_engine(engine)
        self.mode = check_mode(mode)
        self.steps = check_steps(steps)
        if steps == "path" and not (callable(getattr(engine, "predict_trajectory", None))
                                    or callable(getattr(engine, "predict_trajectories", None))):
            raise ValueError("physics_steps: 'path' needs an engine with predict_trajectory")
        if (isinstance(weight, bool) or not isinstance(weight, (int, float, np.number))
                or not np.isfinite(weight) or weight <= 0):
            raise ValueError(f"physics_weight: expected a positive number, got {weight!r}")
        self.weight = float(weight)
        if fit_engine not in (True, False):
            raise ValueError(f"fit_physics: expected True or False, got {fit_engine!r}")
        self.fit_engine = bool(fit_engine)
        self.spread: _Spread | None = None
        self.n_residuals = 0
        self._cache: dict[tuple, np.ndarray] = {}
        steps = getattr(engine, "predict_steps", None)
        self._jumps = callable(steps) and "jumps" in inspect.signature(steps).parameters

    def __repr__(self) -> str:
        return f"PhysicsExpert({self.engine!r}, mode={self.mode!r}, steps={self.steps!r})"

    def copy(self) -> PhysicsExpert:
        """The same engine and what was learnt of its errors, with a cache and residuals of its
        own: fitting or growing the copy leaves this one as it is (the engine object itself is
        shared; with ``fit_engine`` a refit of the copy refits it for both)."""
        other = copy.copy(self)
        other._cache = {}
        if hasattr(self, "_residuals"):
            other._residuals = np.array(self._residuals, copy=True)
        return other

    # ------------------------------------------------------------------ the engine's steps
    def predict_steps(self, shape, b: np.ndarray, a: np.ndarray, a1: np.ndarray,
                      jumps: np.ndarray | None = None) -> np.ndarray:
        """(K, 7) the engine's poses one step ahead of the (K, 7) object poses ``b`` as the
        finger moves from ``a`` to ``a1``; repeated queries come from the cache."""
        key0 = str(shape.to_dict())
        flags = np.zeros(len(b), dtype=bool) if jumps is None else np.asarray(jumps, dtype=bool)
        keys = [(key0, b[k].tobytes(), a[k].tobytes(), a1[k].tobytes(), bool(flags[k]))
                for k in range(len(b))]
        out = np.empty((len(b), 7))
        missing = [k for k, key in enumerate(keys) if key not in self._cache]
        if missing:
            new = self._engine_steps(shape, b[missing], a[missing], a1[missing], flags[missing])
            if len(self._cache) + len(missing) > CACHE_SIZE:
                self._cache.clear()
            for j, k in enumerate(missing):
                self._cache[keys[k]] = new[j]
        for k, key in enumerate(keys):
            out[k] = self._cache[key]
        return out

    def _engine_steps(self, shape, b, a, a1, flags) -> np.ndarray:
        steps = getattr(self.engine, "predict_steps", None)
        if callable(steps):
            if self._jumps and flags.any():
                return np.asarray(steps(shape, b, a, a1, jumps=flags), dtype=np.float64)
            out = np.asarray(steps(shape, b, a, a1), dtype=np.float64)
            return np.where(flags[:, None], b, out) if flags.any() else out
        out = np.stack([np.asarray(self.engine.predict_trajectory(shape, b[k],
                                                                  np.stack([a[k], a1[k]])))[-1]
                        for k in range(len(b))])
        return np.where(flags[:, None], b, out)

    def paths(self, shape, init: np.ndarray, fing: np.ndarray,
              jumps: np.ndarray | None = None) -> np.ndarray:
        """(K, T, 7) the engine's whole-path rollouts from the (K, 7) poses ``init`` along the
        (K, T, 7) finger poses ``fing``, open loop (``predict_trajectories`` where the engine has
        it, else ``predict_trajectory`` per trial).

        Raises:
            ValueError: naming ``physics_steps`` for jumps (K, T) that the engine's whole
                rollout cannot take (a pusher jumping through the object would push it).
        """
        many = getattr(self.engine, "predict_trajectories", None)
        if jumps is not None and np.any(jumps):
            if not (callable(many) and "jumps" in inspect.signature(many).parameters):
                raise ValueError("physics_steps: 'path' with pusher jumps needs an engine whose "
                                 "predict_trajectories takes jumps")
            return np.asarray(many(shape, init, fing, jumps=np.asarray(jumps, dtype=bool)),
                              dtype=np.float64)
        if callable(many):
            return np.asarray(many(shape, init, fing), dtype=np.float64)
        return np.stack([np.asarray(self.engine.predict_trajectory(shape, init[k], fing[k]),
                                    dtype=np.float64) for k in range(len(init))])

    def trial_steps(self, trials) -> list[np.ndarray]:
        """Each trial's (T_i - 1, 7) engine predictions of its steps from its true poses,
        batched over the trials of one shape (with ``steps="path"``: the increments of the
        trial's own whole-path rollout applied to its true poses, :func:`path_steps`)."""
        if self.steps == "path":
            out_path = []
            for t in trials:
                flags = np.concatenate([[False], _jump_steps(t)])
                e = self.paths(t.shape, t.object_pose[:1], t.finger_pose[None],
                               flags[None] if flags.any() else None)[0]
                out_path.append(se3.compose(t.object_pose[:-1], se3.relative(e[:-1], e[1:])))
            return out_path
        out: list[np.ndarray | None] = [None] * len(trials)
        groups: dict[str, list[int]] = {}
        for i, t in enumerate(trials):
            groups.setdefault(str(t.shape.to_dict()), []).append(i)
        for idx in groups.values():
            ts = [trials[i] for i in idx]
            b = np.concatenate([t.object_pose[:-1] for t in ts])
            a = np.concatenate([t.finger_pose[:-1] for t in ts])
            a1 = np.concatenate([t.finger_pose[1:] for t in ts])
            flags = np.concatenate([_jump_steps(t) for t in ts])
            p = self._engine_steps(ts[0].shape, b, a, a1, flags)
            ends = np.cumsum([t.n_steps - 1 for t in ts])[:-1]
            for i, part in zip(idx, np.split(p, ends)):
                out[i] = part
        return out

    # ------------------------------------------------------------------ learning
    def fit(self, trials, *, refit: bool = True) -> list[Trial]:
        """Fit the engine on ``trials`` (when ``refit``, ``fit_engine`` and it has a ``fit``),
        measure its one-step residuals there, and return the trials the product learns from:
        the residual trials (``"residual"``) or ``trials`` themselves (``"expert"``)."""
        if refit:  # a caller may have changed the engine since the last fit
            self._cache = {}
            if self.fit_engine and callable(getattr(self.engine, "fit", None)):
                self.engine.fit(trials)
        predicted = self.trial_steps(trials)
        res = np.concatenate([features.object_motion(p, t.object_pose[1:])
                              for t, p in zip(trials, predicted)])
        if self.mode == "expert":
            prev = getattr(self, "_residuals", None)
            self._residuals = res if refit or prev is None else np.concatenate([prev, res])
            self.spread = _Spread.of(self._residuals, self.weight)
        self.n_residuals = (0 if refit else self.n_residuals) + len(res)
        return residual_trials(trials, predicted) if self.mode == "residual" else list(trials)


# ---------------------------------------------------------------------------- the rollout
class _ThreeExperts:
    """A conditioned step's score with the engine expert multiplied in (``log_score`` as a core
    ``Step``'s), for the search and the contact rule."""

    def __init__(self, conditioned, spread: _Spread, centre: np.ndarray) -> None:
        self.conditioned, self.spread, self.centre = conditioned, spread, centre

    def log_score(self, motions, threads: int = 1) -> np.ndarray:
        m = np.atleast_2d(np.asarray(motions, dtype=np.float64))
        return (np.asarray(self.conditioned.log_score(m, threads=threads))
                + self.spread.log_density(m, self.centre))


@dataclass
class _Result:
    modes: np.ndarray
    mode_scores: np.ndarray
    nfev: int
    empty: np.ndarray


#: Finite-difference steps of the expert mode's ascent: 10 um of translation, 0.1 mrad of turn.
_H = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4])
#: Iterations at most of the ascent, and the step fractions its line search tries at once.
_ASCENT_ITERATIONS = 12
_ALPHAS = np.array([1.0, 0.5, 0.25, 0.125, 0.0625])


def _ascend(scorer: _ThreeExperts, x: np.ndarray, fx: float) -> tuple[np.ndarray, float, int]:
    """A local ascent of the three-expert log score from ``x``: per iteration one batched call
    for the central differences (a diagonal Newton step) and one for a line search over
    `_ALPHAS`."""
    nfev = 0
    eye = np.diag(_H)
    for _ in range(_ASCENT_ITERATIONS):
        f = scorer.log_score(np.vstack([x + eye, x - eye]))
        nfev += 12
        g = (f[:6] - f[6:]) / (2 * _H)
        curv = (f[:6] + f[6:] - 2 * fx) / _H**2
        # Where the score is not concave along a dimension, the engine expert's own curvature
        # (its precision) scales the gradient step.
        step = g / np.where(curv < 0, -curv, np.diag(scorer.spread.precision))
        if not np.all(np.isfinite(step)) or not np.any(step):
            break
        trial = x + _ALPHAS[:, None] * step
        ft = scorer.log_score(trial)
        nfev += len(_ALPHAS)
        best = int(np.argmax(ft))
        if not ft[best] > fx:
            break
        x, fx = trial[best], float(ft[best])
    return x, fx, nfev


def _expert_search(scorer: _ThreeExperts, res, n_modes: int) -> _Result:
    """The three experts' modes: the product's modes and the engine's motion rescored, the best
    refined by :func:`_ascend`; ``n_modes`` distinct ones, best first."""
    starts = np.vstack([np.asarray(res.modes), scorer.centre[None]])
    scores = scorer.log_score(starts)
    best = int(np.argmax(scores))
    x, fx, nfev = _ascend(scorer, starts[best], float(scores[best]))
    nfev += int(res.nfev) + len(starts)
    if fx > scores[best]:
        starts = np.vstack([x[None], starts])
        scores = np.concatenate([[fx], scores])
    order = np.argsort(-scores, kind="stable")[:max(n_modes, 1)]
    return _Result(starts[order], scores[order], nfev, np.asarray(res.empty))


def rollouts(cfg, state, product, query, expert: PhysicsExpert, shape, init, fing, seeds,
             threads, jumps=None, return_steps: bool = False, at_rest: bool = True):
    """K rollouts with the engine in the product (module doc), the steps of all trials at one
    time conditioned and searched in one batch, the engine's steps in one call.

    Args:
        init: (K, 7) initial poses; fing: (K, T, 7) finger poses; seeds: (K, T) step seeds (the
            step seeds of :func:`pushrs.model.rollout.step_seeds`); jumps: (K, T) flags of the
            samples the pusher jumps to without touching (None: none).

    Returns:
        (K, T, 7) poses, and with ``return_steps`` each trial's list of
        :class:`pushrs.model.step.StepPrediction` (the final poses and motions; in residual mode
        ``modes``, ``log_score`` and ``mode_scores`` are the residual's, in the frame of the
        engine's prediction).
    """
    k, t_len = fing.shape[:2]
    poses = np.empty((k, t_len, 7))
    poses[:, 0] = init
    at_rest = np.full(k, bool(at_rest))
    steps: list[list] = [[] for _ in range(k)]
    paths = (expert.paths(shape, init, fing, jumps) if expert.steps == "path" and t_len > 1
             else None)
    for t in range(t_len - 1):
        b, a, a1 = poses[:, t], fing[:, t], fing[:, t + 1]
        if paths is not None:
            eng = path_steps(b, paths, t)
        else:
            eng = expert.predict_steps(shape, b, a, a1,
                                       None if jumps is None else jumps[:, t + 1])
        prox = query.query(a, b)
        batch = features.step_inputs_batch(a, a1, b, prox, cfg.representation, state.pusher,
                                           state.symmetries)
        plans = [step_mod.plan(cfg, state, b[i], a[i], a1[i], bool(at_rest[i]), prox, i,
                               batch[i]) for i in range(k)]
        pending = [i for i, p in enumerate(plans) if isinstance(p, step_mod.Pending)]
        if pending:
            first = plans[pending[0]]
            ys = [np.array([plans[i].ys[e] for i in pending]) for e in range(len(first.ys))]
            offsets = np.array([plans[i].offsets for i in pending])
            conditioned = product.condition_batch(ys, offsets,
                                                  step_mod.cond_options(cfg, first.d_max),
                                                  threads=threads)
            results = product.search_batch(conditioned, step_mod.search_of(cfg),
                                           seeds=[int(seeds[i, t]) for i in pending],
                                           n_modes=first.n_modes, threads=threads)
            for i, c, res in zip(pending, conditioned, results):
                if expert.mode == "expert":
                    centre = step_mod.wrap_motion(se3.log(se3.relative(b[i], eng[i])))
                    c = _ThreeExperts(c, expert.spread, centre)
                    res = _expert_search(c, res, plans[i].n_modes)
                plans[i], _ = step_mod.finish(cfg, state, query, plans[i], c, res)
        for i in range(k):
            st = plans[i]
            if expert.mode == "residual":
                # The residual's pose B_t exp(m) put back on the engine's: p exp(m).
                final = se3.compose(eng[i], se3.relative(b[i], st.object_pose))
                st = replace(st, object_pose=final,
                             motion=step_mod.wrap_motion(se3.log(se3.relative(b[i], final))))
            poses[i, t + 1] = st.object_pose
            at_rest[i] = step_mod.motion_at_rest(st.motion)
            if return_steps:
                steps[i].append(st)
    return (poses, steps) if return_steps else poses
