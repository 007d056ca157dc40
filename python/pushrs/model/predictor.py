""":class:`PushPredictor`: learn from trials, predict an object's motion step by step (Section
III-IV of the paper).

The predictor stores every learning sample of two joint sets (:mod:`pushrs.features`) and predicts
one step ``t -> t+1`` by maximising the product of the global and the local expert's conditional
densities over the object's motion (eq. 5). A trajectory chains steps along the finger's path;
the contact frames are recomputed at every step between the finger and the *predicted* object
pose. The work is in the modules below this one: :mod:`~pushrs.model.config` (settings),
:mod:`~pushrs.model.bandwidth`, :mod:`~pushrs.model.step`, :mod:`~pushrs.model.contact`,
:mod:`~pushrs.model.rollout` and :mod:`~pushrs.model.format`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pushrs import features, shapes
from pushrs._check import check_count, check_seed
from pushrs._core import KernelDensity, ProductOfExperts, PushrsError
from pushrs.data import validate_poses
from pushrs.geometry import proximity_query
from pushrs.model import format as model_format
from pushrs.model import physics as physics_mod
from pushrs.model import rollout, sample, step
from pushrs.model.config import PredictorConfig, make_config
from pushrs.model.state import ModelState, check_trials, learn
from pushrs.model.step import StepPrediction

MAX_DRAWS = 1_000_000
"""Most trajectories one :meth:`PushPredictor.sample_trajectories` call draws."""


class PushPredictor:
    """Memory-based push predictor (Kopicki et al.): fit on trials, predict steps and trajectories.

    Args:
        physics: None (default), or a physics engine in the product (any predictor with
            ``predict_steps`` or ``predict_trajectory``, e.g. a
            :class:`pushrs.baselines.PhysicsPredictor` or
            :class:`pushrs.baselines.LimitSurfacePredictor`): every step asks it for its
            one-step prediction from the current predicted pose (:mod:`pushrs.model.physics`).
        physics_mode: how: ``"residual"`` (default; the experts learn the engine's correction;
            its settings default to :data:`pushrs.model.physics.RESIDUAL_DEFAULTS`) or
            ``"expert"`` (the engine's prediction a third expert of the product).
        fit_physics: whether :meth:`fit` fits the engine too on the learning trials (default
            True, when it has a ``fit``). With False, do not change the engine after
            :meth:`fit`: its one-step answers are cached until the next ``fit``.
        physics_weight: the engine expert's exponent in the product (``"expert"`` mode; default
            1, its learnt spread as it is).
        physics_steps: where the engine's motion at a step comes from: ``"replay"`` (default;
            its one-step prediction from the current predicted pose) or ``"path"`` (the
            increments of its own whole-path rollout; :data:`pushrs.model.physics.PHYSICS_STEPS`).
        **config: fields of :class:`pushrs.model.config.PredictorConfig`.

    Attributes:
        config: the settings.
        state: the learned :class:`pushrs.model.state.ModelState` (None before fitting).
        physics: the engine (None without one).

    Example:
        >>> model = pushrs.PushPredictor().fit(dataset)                    # doctest: +SKIP
        >>> poses = model.predict_trajectory(shape, trial.object_pose[0], trial.finger_pose)
    """

    def __init__(self, *, physics=None, physics_mode: str = "residual", fit_physics=True,
                 physics_weight: float = 1.0, physics_steps: str = "replay", **config):
        self._physics = None
        if physics is not None:
            self._physics = physics_mod.PhysicsExpert(physics, physics_mode,
                                                      fit_engine=fit_physics,
                                                      weight=physics_weight, steps=physics_steps)
            config = physics_mod.physics_config(physics_mode, config)
        else:
            physics_mod.check_mode(physics_mode)
            physics_mod.check_steps(physics_steps)
        self.config: PredictorConfig = make_config(config)
        self.state: ModelState | None = None
        self._poe: dict[str, ProductOfExperts] = {}

    @property
    def physics(self):
        """The physics engine in the product (None without one)."""
        return None if self._physics is None else self._physics.engine

    @property
    def physics_mode(self) -> str | None:
        """How the product uses :attr:`physics` (None without an engine)."""
        return None if self._physics is None else self._physics.mode

    # ------------------------------------------------------------------ the learned state
    @property
    def fitted(self) -> bool:
        """Whether the predictor holds learning samples."""
        return self.state is not None

    @property
    def n_samples(self) -> int:
        """Number of stored learning samples (the same for both experts)."""
        return 0 if self.state is None else self.state.n_samples

    @property
    def pusher(self):
        """The :class:`pushrs.pushers.Pusher` the model learnt (None before fitting)."""
        return None if self.state is None else self.state.pusher

    @pusher.setter
    def pusher(self, pusher) -> None:
        self._require_fitted()
        self.state.pusher = pusher

    @property
    def finger_radius(self) -> float | None:
        """The radius of the model's sphere pusher; None before fitting or for another pusher."""
        p = self.pusher
        return p.radius if p is not None and p.kind == "sphere" else None

    @property
    def rest_distance(self) -> float:
        """See :attr:`pushrs.model.state.ModelState.rest_distance` (0 before fitting)."""
        return 0.0 if self.state is None else self.state.rest_distance

    @property
    def contact_depth(self) -> float:
        """See :attr:`pushrs.model.state.ModelState.contact_depth` (0 before fitting)."""
        return 0.0 if self.state is None else self.state.contact_depth

    @property
    def training_shapes(self) -> list[dict]:
        """The learning trials' shapes (``Shape.to_dict()``), each once."""
        return [] if self.state is None else self.state.training_shapes

    @property
    def symmetries(self) -> np.ndarray | None:
        """(G, 3, 3) the rotations under which the ``"heading"`` representation describes states
        alike (:attr:`pushrs.model.state.ModelState.symmetries`)."""
        return None if self.state is None else self.state.symmetries

    @property
    def _global(self) -> KernelDensity | None:
        return None if self.state is None else self.state.global_expert

    @property
    def _local(self) -> KernelDensity | None:
        return None if self.state is None else self.state.local_expert

    def _require_fitted(self) -> None:
        if self.state is None:
            raise PushrsError("PushPredictor is not fitted: call fit(dataset) first")

    def _require_physics(self):
        if self._physics is None:
            raise ValueError("jumps: only for a predictor with a physics engine (physics=...)")
        return self._physics

    def _experts(self) -> list:
        """The fitted experts of the product: global, local."""
        return [self.state.global_expert, self.state.local_expert]

    def _product(self, method: str) -> ProductOfExperts:
        """The product of experts of ``method`` (built once per fit)."""
        if method not in self._poe:
            experts = {"poe": [0, 1], "global": [0], "local": [1]}[method]
            dims = [list(range(self.state.global_cond_dim)),
                    list(range(features.LOCAL_COND_DIM))]
            # The global expert's conditional is local linear (``local_linear``), the local
            # expert's not (docs/predictor.md).
            ll = self.config.local_linear
            self._poe[method] = ProductOfExperts(
                [self._experts()[e] for e in experts], [dims[e] for e in experts],
                local_linear=[None if ll is None or e != 0 else float(ll) for e in experts])
        return self._poe[method]

    def _method_product(self) -> ProductOfExperts | None:
        """The config's product (None for the methods that never reach one)."""
        method = self.config.method
        return self._product(method) if method in ("poe", "global", "local") else None

    # ------------------------------------------------------------------ learning
    def fit(self, dataset) -> PushPredictor:
        """Forget everything and learn from ``dataset`` (a :class:`pushrs.Dataset` or trials)."""
        self.state = None
        self._poe = {}
        if self._physics is not None:
            trials = self._physics.fit(check_trials(dataset))
            self.state = learn(self.config, None, check_trials(trials))
            return self
        return self.add(dataset)

    def add(self, dataset) -> PushPredictor:
        """Store the samples of more trials (memory-based learning grows online).

        Args:
            dataset: a :class:`pushrs.Dataset` or a sequence of :class:`pushrs.Trial`.

        With a physics engine, the new trials' residuals are those of the engine as
        :meth:`fit` fitted it (it is not fitted again).

        Returns:
            self.

        Raises:
            ValueError: if ``dataset`` is not trials, the trials are empty, pushed with several
                pushers, or with a pusher (kind or size; a sphere's is its finger radius) other
                than the model's.
        """
        trials = check_trials(dataset, self.pusher)
        if self._physics is not None:
            trials = self._physics.fit(trials, refit=self.state is None)
        self.state = learn(self.config, self.state, trials)
        self._poe = {}
        return self

    # ------------------------------------------------------------------ prediction
    def predict_step(self, shape, object_pose, finger_pose, next_finger_pose, *, seed=None,
                     at_rest: bool = False) -> StepPrediction:
        """Predict the object's pose after the finger moves from ``finger_pose`` to the next.

        Args:
            shape: the object's shape (a :class:`pushrs.shapes.Shape` or a preset name).
            object_pose: (7,) object pose ``B_t``.
            finger_pose: (7,) finger pose ``A_t``.
            next_finger_pose: (7,) finger pose ``A_{t+1}``.
            seed: seed of the optimisation (default: the config's).
            at_rest: whether the object was at rest in the previous step (enables the rest
                shortcut, see :class:`pushrs.model.config.PredictorConfig`).

        Returns:
            A :class:`pushrs.model.step.StepPrediction`.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses.
        """
        self._require_fitted()
        shape = shapes.as_shape(shape)
        b = step.as_pose(object_pose, "object_pose")
        a = step.as_pose(finger_pose, "finger_pose")
        a1 = step.as_pose(next_finger_pose, "next_finger_pose")
        seed = self.config.seed if seed is None else check_seed(seed)
        query = proximity_query(shape, self.state.pusher)
        if self._physics is not None:
            return physics_mod.rollouts(
                self.config, self.state, self._method_product(), query, self._physics, shape,
                b[None], np.stack([a, a1])[None], np.array([[int(seed), 0]]), 1,
                return_steps=True, at_rest=at_rest)[1][0][0]
        return step.predict(self.config, self.state, self._method_product(), query, b, a, a1,
                            int(seed), at_rest)[0]

    def _core_pieces(self, shape, backend: str = "core") -> np.ndarray | None:
        """The (P, 15) boxes of ``shape`` when its rollouts run whole in the core, else None."""
        return rollout.core_pieces(self.config, self.state, shape, backend)

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           return_steps: bool = False, pusher=None, backend: str = "core",
                           jumps=None):
        """Predict the object's poses along a finger trajectory by chaining steps.

        Args:
            shape: the object's shape (or a preset name); may differ from the learned ones.
            initial_object_pose: (7,) object pose at ``t = 0`` (at rest).
            finger_pose: (T, 7) the finger's poses ``A_0 .. A_{T-1}``.
            seed: seed of the whole rollout (step t uses a seed derived from it and t).
            return_steps: also return the list of :class:`pushrs.model.step.StepPrediction`
                (the Python loop: the core returns poses only).
            pusher: the :class:`pushrs.pushers.Pusher` that moves along ``finger_pose`` (e.g. a
                test trial's ``trial.pusher``), checked against the model's; default: the
                model's.
            backend: ``"core"`` (default: the whole rollout in the core where it applies, the
                same steps with the closest points in closed form) or ``"python"``
                (:data:`pushrs.model.rollout.BACKENDS`).
            jumps: (T,) flags of the samples the pusher moves to without touching (a
                repositioning), for the physics engine's steps; only with ``physics``.

        Returns:
            (T, 7) predicted object poses, the first equal to ``initial_object_pose``; with
            ``return_steps``, a tuple ``(poses, steps)``.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses, a ``pusher`` other than the model's, or an unknown
                ``backend``.
        """
        self._require_fitted()
        rollout.check_backend(backend)
        if pusher is not None and pusher != self.state.pusher:
            raise ValueError(f"pusher: {pusher} differs from the model's {self.state.pusher}; a "
                             f"model predicts pushes of the pusher it was learnt with")
        shape = shapes.as_shape(shape)
        b = step.as_pose(initial_object_pose, "initial_object_pose")
        fingers = validate_poses("finger_pose", finger_pose, min_rows=1)
        seed = self.config.seed if seed is None else check_seed(seed)
        seeds = rollout.step_seeds([seed], len(fingers))
        if self._physics is not None or jumps is not None:
            out = physics_mod.rollouts(
                self.config, self.state, self._method_product(),
                proximity_query(shape, self.state.pusher), self._require_physics(), shape,
                b[None], fingers[None], seeds, 1, return_steps=return_steps,
                jumps=physics_mod.check_jumps(jumps, fingers.shape[:1], "jumps"))
            return (out[0][0], out[1][0]) if return_steps else out[0]
        if not return_steps:
            pieces = self._core_pieces(shape, backend)
            if pieces is not None:
                return rollout.core_rollouts(self.config, self.state, self._product("poe"),
                                             pieces, b[None], fingers[None], seeds, 1)[0]
        poses, steps = rollout.python_rollout(
            self.config, self.state, self._method_product(),
            proximity_query(shape, self.state.pusher), b, fingers, seeds[0].tolist())
        return (poses, steps) if return_steps else poses

    def predict_trajectories(self, shape, initial_poses, finger_poses, *, seed=None,
                             seeds=None, threads=None, backend: str = "core", jumps=None):
        """Roll out K trials side by side: with the ``"core"`` backend where it applies, every
        trial whole in the core, the trials in parallel (the GIL released); otherwise the steps
        of all trials at one time are predicted in one parallel batch, and their proximity
        queries in one call (:func:`pushrs.model.rollout.python_rollouts`).

        Trial ``k`` gives exactly ``predict_trajectory(shape, initial_poses[k], finger_poses[k],
        seed=s_k)``, with ``s_k = trial_seeds(seed, K)[k]`` (see
        :func:`pushrs.model.rollout.trial_seeds`) or ``seeds[k]`` when given, whatever the
        thread count.

        Args:
            shape: the object's shape (or a preset name), the same for every trial.
            initial_poses: (K, 7) object poses at ``t = 0``.
            finger_poses: (K, T, 7) the fingers' poses.
            seed: seed of the whole batch (default: the config's).
            seeds: (K,) per-trial seeds instead of ``seed``.
            threads: rayon threads of the batch (default: all).
            backend: as :meth:`predict_trajectory`'s (with ``physics``, every rollout runs
                the Python loop, which calls the engine at every step).
            jumps: (K, T) as :meth:`predict_trajectory`'s.

        Returns:
            (K, T, 7) predicted object poses.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses, mismatched counts or an unknown ``backend``.
        """
        self._require_fitted()
        rollout.check_backend(backend)
        shape = shapes.as_shape(shape)
        init = np.asarray(initial_poses, dtype=np.float64)
        fing = np.asarray(finger_poses, dtype=np.float64)
        if init.ndim != 2 or init.shape[1] != 7:
            raise ValueError(f"initial_poses: expected shape (K, 7), got {init.shape}")
        k = len(init)
        if fing.ndim != 3 or fing.shape[0] != k or fing.shape[2] != 7 or fing.shape[1] < 1:
            raise ValueError(f"finger_poses: expected shape ({k}, T, 7) with T >= 1, "
                             f"got {fing.shape}")
        if k == 0:
            return np.empty((0, fing.shape[1], 7))
        init = np.array([step.as_pose(p, f"initial_poses[{i}]") for i, p in enumerate(init)])
        fing = np.array([validate_poses(f"finger_poses[{i}]", f, min_rows=1)
                         for i, f in enumerate(fing)]).reshape(fing.shape)
        if seeds is None:
            seeds = rollout.trial_seeds(self.config.seed if seed is None else check_seed(seed),
                                        k)
        seeds = [check_seed(s, "seeds") for s in seeds]
        if len(seeds) != k:
            raise ValueError(f"seeds: expected {k} seeds (one per trial), got {len(seeds)}")
        all_seeds = rollout.step_seeds(seeds, fing.shape[1])
        if self._physics is not None or jumps is not None:
            return physics_mod.rollouts(
                self.config, self.state, self._method_product(),
                proximity_query(shape, self.state.pusher), self._require_physics(), shape, init,
                fing, all_seeds, threads, jumps=physics_mod.check_jumps(jumps, fing.shape[:2]))
        pieces = self._core_pieces(shape, backend)
        if pieces is not None:
            return rollout.core_rollouts(self.config, self.state, self._product("poe"), pieces,
                                         init, fing, all_seeds, threads)
        return rollout.python_rollouts(self.config, self.state, self._method_product(),
                                       proximity_query(shape, self.state.pusher), init, fing,
                                       all_seeds, threads)

    def sample_trajectories(self, shape, initial_pose, finger_pose, n: int, *, seed=None,
                            threads=None, inflation=None, defensive=None) -> np.ndarray:
        """Draw ``n`` trajectories from the model's predictive distribution along one finger
        path: each step's motion from the Laplace mixture of the product's modes, given the
        drawn pose (:mod:`pushrs.model.sample`, docs/uncertainty.md).

        Args:
            shape: the object's shape (or a preset name).
            initial_pose: (7,) object pose at ``t = 0``.
            finger_pose: (T, 7) the finger's poses.
            n: number of draws.
            seed: seed of the draws (default: the config's); the same seed gives the same
                draws whatever ``threads``.
            threads: rayon threads of each step's batch (default: all).
            inflation: factor on the Laplace standard deviations, one or six (per motion
                coordinate; default: :data:`pushrs.model.sample.DEFAULT_INFLATION`).
            defensive: None, or ``(weight, covariance)``: each step's mixture mixed with
                ``N(point prediction, covariance)`` of that weight
                (:func:`pushrs.model.sample.with_defensive`).

        Returns:
            (n, T, 7) drawn object poses, each starting at ``initial_pose``.

        Raises:
            PushrsError: if the predictor is not fitted.
            ValueError: on malformed poses, a bad ``n``, ``inflation`` or ``defensive``, a method without a
                product of experts, or a predictor with a physics engine.
        """
        self._require_fitted()
        if self._physics is not None:
            raise ValueError("physics: sampling a predictor with a physics engine in the product "
                             "is not built (its draws would miss the engine's motion)")
        n = check_count("n", n, MAX_DRAWS, minimum=0)
        if self.config.method not in ("poe", "global", "local"):
            raise ValueError(f"method: sampling needs a product of experts, got "
                             f"{self.config.method!r}")
        inflation = sample.check_inflation(inflation)
        defensive = sample.check_defensive(defensive)
        shape = shapes.as_shape(shape)
        b = step.as_pose(initial_pose, "initial_pose")
        fingers = validate_poses("finger_pose", finger_pose, min_rows=1)
        seed = self.config.seed if seed is None else check_seed(seed)
        return sample.sample_rollouts(self.config, self.state, self._method_product(),
                                      proximity_query(shape, self.state.pusher), b, fingers,
                                      n, int(seed), threads, inflation, defensive)

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> None:
        """Write the fitted model to ``path`` (npz container, atomic; see docs/data-format.md).

        Raises:
            ValueError: for a model with a physics engine (the file format holds no engine:
                refit it from the data instead).
        """
        self._require_fitted()
        if self._physics is not None:
            raise ValueError(f"physics: a model with a physics engine ({self._physics.engine!r})"
                             f" cannot be saved: the model file holds no engine; fit it again "
                             f"from its learning data instead")
        model_format.write(path, self.config, self.state)

    @classmethod
    def load(cls, path) -> PushPredictor:
        """Read a model written by :meth:`save` (any format version; see
        :func:`pushrs.model.format.read`, which raises ``ModelFormatError`` naming the file)."""
        config, state = model_format.read(path)
        model = cls(**dataclasses.asdict(config))
        model.state = state
        return model

    def with_config(self, **changes) -> PushPredictor:
        """A predictor with some settings changed that shares this one's learning samples.

        Useful to compare methods on one memory: ``model.with_config(method="regression")``.

        Raises:
            ValueError: for a change of ``representation`` of a fitted model (it changes what
                the experts store), or a bad setting.
        """
        if ("representation" in changes and changes["representation"] != self.config.representation
                and self.fitted):
            raise ValueError("representation: changes what the experts store; fit a new predictor "
                             "with it instead")
        settings = {**dataclasses.asdict(self.config), **changes}
        if self._physics is None:
            other = PushPredictor(**settings)
        else:  # the same engine and its learnt spread
            other = PushPredictor(physics=self.physics, physics_mode=self.physics_mode,
                                  physics_steps=self._physics.steps, **settings)
            other._physics = self._physics.copy()
        if self.state is not None:
            other.state = dataclasses.replace(self.state)
        return other

    def __repr__(self) -> str:
        return f"PushPredictor(method={self.config.method!r}, n_samples={self.n_samples})"
