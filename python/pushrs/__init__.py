"""pushrs: learn from pushes to predict how a rigid object moves (Kopicki et al.), with a Rust core."""

from pushrs import features, geometry, io, metrics, outcomes, pushers, se3, shapes, sim
from pushrs._core import (
    DE,
    Conditional,
    CondOptions,
    KernelDensity,
    Newton,
    ProductOfExperts,
    PushrsError,
    RolloutConfig,
    Step,
    __version__,
    differential_evolution,
)
from pushrs.data import Dataset, Trial
from pushrs.errors import SimulationError
from pushrs.predictor import PredictorConfig, PushPredictor, StepPrediction

__all__ = [
    "DE",
    "CondOptions",
    "Conditional",
    "Dataset",
    "KernelDensity",
    "Newton",
    "PredictorConfig",
    "ProductOfExperts",
    "PushPredictor",
    "PushrsError",
    "RolloutConfig",
    "SimulationError",
    "Step",
    "StepPrediction",
    "Trial",
    "__version__",
    "differential_evolution",
    "features",
    "geometry",
    "io",
    "metrics",
    "outcomes",
    "pushers",
    "se3",
    "shapes",
    "sim",
]
