"""The push predictor, in layers (each imports only those below it):

- :mod:`~pushrs.model.predictor`: :class:`PushPredictor`, thin calls into the layers below;
- :mod:`~pushrs.model.rollout`: steps chained along a path, in the core or the Python loop;
- :mod:`~pushrs.model.step`: one step (plan, ask the product, apply the contact rule);
- :mod:`~pushrs.model.contact`: the horizontal push-out and the contact rules;
- :mod:`~pushrs.model.format`: the model file (and :mod:`~pushrs.model.legacy`, older files);
- :mod:`~pushrs.model.bandwidth`: the kernels' bandwidth rules;
- :mod:`~pushrs.model.state`: the learned state, :class:`~pushrs.model.state.ModelState`;
- :mod:`~pushrs.model.config`: :class:`PredictorConfig`, its declared constraints, the constants.
"""

from pushrs.model.config import PAPER_CONFIG, PredictorConfig
from pushrs.model.predictor import PushPredictor
from pushrs.model.step import StepPrediction

__all__ = ["PAPER_CONFIG", "PredictorConfig", "PushPredictor", "StepPrediction"]
