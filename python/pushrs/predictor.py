"""The push predictor's public names, from :mod:`pushrs.model` (where they live), so that code
importing ``pushrs.predictor`` keeps working."""

from pushrs.model.bandwidth import (
    LCV_BLOCK,
    LCV_HELD_OUT,
    LCV_NEIGHBOURS,
    LCV_RANGE,
    cv_bandwidth,
)
from pushrs.model.config import (
    BANDWIDTH_RULES,
    CONFIG_CEILINGS,
    CONSTRAINTS,
    CONTACT_CONSTRAINTS,
    CONTACT_MAX_ITERATIONS,
    CONTACT_MIN_HORIZONTAL,
    CONTACT_TOLERANCE,
    LOCAL_LINEAR_PRIOR,
    METHODS,
    PAPER_CONFIG,
    PENETRATION_MARGIN,
    REST_DISTANCE_MARGIN,
    REST_ROTATION,
    REST_TRANSLATION,
    SEARCHES,
    PredictorConfig,
)
from pushrs.model.contact import push_out
from pushrs.model.format import MODEL_FORMAT, MODEL_FORMAT_VERSION
from pushrs.model.legacy import LEGACY_CONFIG, RETIRED, RetiredSetting, legacy_config
from pushrs.model.predictor import PushPredictor
from pushrs.model.rollout import BACKENDS, trial_seeds
from pushrs.model.state import ModelState, common_symmetries
from pushrs.model.step import StepPrediction

__all__ = [
    "BACKENDS", "BANDWIDTH_RULES", "CONFIG_CEILINGS", "CONSTRAINTS", "CONTACT_CONSTRAINTS",
    "CONTACT_MAX_ITERATIONS", "CONTACT_MIN_HORIZONTAL", "CONTACT_TOLERANCE", "LCV_BLOCK",
    "LCV_HELD_OUT", "LCV_NEIGHBOURS", "LCV_RANGE", "LEGACY_CONFIG", "LOCAL_LINEAR_PRIOR",
    "METHODS", "MODEL_FORMAT", "MODEL_FORMAT_VERSION", "PAPER_CONFIG", "PENETRATION_MARGIN",
    "REST_DISTANCE_MARGIN", "REST_ROTATION", "REST_TRANSLATION", "RETIRED", "SEARCHES",
    "ModelState", "PredictorConfig", "PushPredictor", "RetiredSetting", "StepPrediction",
    "common_symmetries", "cv_bandwidth", "legacy_config", "push_out", "trial_seeds",
]
