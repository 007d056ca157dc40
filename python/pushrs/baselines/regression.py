"""The learnt predictor's two baselines without a product of experts: ``regression`` (the
kernel-weighted mean of the global expert's neighbours' motions, each step) and ``static`` (the
object never moves). Each is a predictor of its own with the common interface; both run the
model's step code (`pushrs.model.step`) with ``method`` set, so their rollouts are those of
``PushPredictor(method=...)`` bit for bit."""

from __future__ import annotations

from pushrs.model.predictor import PushPredictor


class _MethodPredictor:
    """A `pushrs.PushPredictor` of one ``method``, behind the baselines' interface."""

    method = ""

    def __init__(self, **config) -> None:
        self.model = PushPredictor(**{**config, "method": self.method})

    @classmethod
    def sharing(cls, model: PushPredictor):
        """The baseline on the learning samples of a fitted ``model`` (shared, not copied)."""
        out = cls.__new__(cls)
        out.model = model.with_config(method=cls.method)
        return out

    @property
    def n_samples(self) -> int:
        return self.model.n_samples

    @property
    def pusher(self):
        return self.model.pusher

    def fit(self, dataset):
        """Learn from ``dataset`` (a `pushrs.Dataset` or trials); returns self."""
        self.model.fit(dataset)
        return self

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None,
                           pusher=None):
        """Object poses (T, 7) along ``finger_pose`` (T, 7); row 0 is ``initial_object_pose``."""
        return self.model.predict_trajectory(shape, initial_object_pose, finger_pose, seed=seed,
                                             pusher=pusher)

    def predict_trajectories(self, shape, initial_poses, finger_poses, *, seed=None, seeds=None,
                             threads=None):
        """Object poses (K, T, 7) of K trials, as `pushrs.PushPredictor.predict_trajectories`."""
        return self.model.predict_trajectories(shape, initial_poses, finger_poses, seed=seed,
                                               seeds=seeds, threads=threads)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_samples={self.n_samples})"


class RegressionPredictor(_MethodPredictor):
    """Each step the kernel-weighted mean motion of the global expert's learning samples near
    the step's conditioning vector (within ``d_max``, else the ``k_nearest``).

    Args:
        **config: settings of `pushrs.model.config.PredictorConfig` (``method`` is set).
    """

    method = "regression"


class StaticPredictor(_MethodPredictor):
    """The object never moves: every pose is the initial one.

    Args:
        **config: settings of `pushrs.model.config.PredictorConfig` (``method`` is set).
    """

    method = "static"
