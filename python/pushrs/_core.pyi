"""Type stubs for the Rust extension ``pushrs._core``."""

from collections.abc import Callable, Sequence
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

__version__: str
MIN_BANDWIDTH: float
DEFAULT_D_MAX: float
DEFAULT_K_NEAREST: int
DEFAULT_TOL: float
DEFAULT_MAX_SAMPLES: int
REST_TRANSLATION: float
REST_ROTATION: float
QUAT_NORM_TOL: float
MAX_ROTATION_NORM: float
"""Largest rotation-vector norm (rad) ``se3_exp`` accepts (beyond it: ValueError)."""
MAX_POPSIZE: int
"""Largest differential-evolution population (``popsize``)."""
MAX_GENERATIONS: int
"""Largest ``max_generations``."""
MAX_MODES: int
"""Largest ``n_modes`` of a search (``Step.search``, ``search_batch``)."""
MAX_K_NEAREST: int
"""Largest ``k_nearest`` of the "nearest" fallback."""
MAX_THREADS: int
"""Largest ``threads`` of a prediction's thread pool."""
MAX_OUTPUT_BYTES: int
"""Largest array one call returns (``Conditional.sample``: n * dim * 8 bytes)."""

Seed: TypeAlias = int | np.random.Generator | None

class PushrsError(Exception): ...

def se3_exp(v: ArrayLike) -> NDArray[np.float64]: ...
def se3_log(p: ArrayLike) -> NDArray[np.float64]: ...
def se3_compose(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]: ...
def se3_inverse(a: ArrayLike) -> NDArray[np.float64]: ...
def se3_relative(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]: ...
def se3_express(m: ArrayLike, l: ArrayLike) -> NDArray[np.float64]: ...
def se3_transform_points(pose: ArrayLike, pts: ArrayLike) -> NDArray[np.float64]: ...
def step_features(
    a: ArrayLike,
    a1: ArrayLike,
    b: ArrayLike,
    finger_point: ArrayLike,
    object_point: ArrayLike,
    normal: ArrayLike,
    representation: str,
    axes: Sequence[int] = ...,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The experts' inputs of K steps (pushrs.features.step_inputs_batch): poses (K, 7),
    closest points and normal (K, 3); returns (global_y (K, K_g), local_y (K, 12),
    local_offset (K, 7))."""

def rollouts(
    poe: ProductOfExperts,
    pieces: ArrayLike,
    radius: float,
    initial: ArrayLike,
    fingers: ArrayLike,
    seeds: Sequence[Sequence[int]],
    config: RolloutConfig,
    *,
    threads: int | None = None,
    symmetries: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """K rollouts whole in the core (the rollout crate; pushrs.predictor.CORE_ROLLOUTS): a
    sphere of `radius` pushing the object of box `pieces` (P, 15: half sizes, centre, row-major
    rotation), from `initial` (K, 7) along `fingers` (K, T, 7), step t of trial k seeded by
    `seeds[k][t]`, every step as `config` says. Returns the (K, T, 7) poses, the same whatever
    `threads`."""

def box_proximity(
    pieces: ArrayLike, radius: float, finger: ArrayLike, object: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Closest points of a sphere at `finger` (N, 7) and the box `pieces` (P, 15) at `object`
    (N, 7), in closed form: (distance (N,), finger_point, object_point, normal (N, 3))."""

class Conditional:
    """Weighted samples representing p(z | y) (eqs. 11-14)."""

    @property
    def weights(self) -> NDArray[np.float64]:
        """(M,) normalised weights."""
    @property
    def log_weights(self) -> NDArray[np.float64]: ...
    @property
    def samples(self) -> NDArray[np.float64]:
        """(M, D-K) selected samples of the free dims."""
    @property
    def bandwidth(self) -> NDArray[np.float64]:
        """(D-K,) kernel standard deviations of the free dims."""
    @property
    def dims(self) -> list[int]:
        """The free columns of the joint, increasing."""
    @property
    def indices(self) -> NDArray[np.int64]: ...
    @property
    def sq_distances(self) -> NDArray[np.float64]: ...
    @property
    def empty(self) -> bool:
        """True when no sample lay within d_max (even if the "nearest" fallback filled it)."""
    @property
    def fallback_used(self) -> bool: ...
    @property
    def n_within(self) -> int:
        """Samples within d_max before a max_samples cap."""
    @property
    def dropped_mass(self) -> float:
        """Fraction of the uncapped weight that a max_samples cap left out (0 if none)."""
    @property
    def stats_exact(self) -> bool:
        """False when the index skipped samples within d_max that could not make the cap:
        then n_within and dropped_mass are lower bounds (samples and weights are exact)."""
    @property
    def n_samples(self) -> int: ...
    def log_density(self, z: ArrayLike) -> NDArray[np.float64]:
        """(M', D-K) -> (M',) normalised log density; -inf when there are no samples."""
    def sample(self, n: int, seed: Seed = None) -> NDArray[np.float64]:
        """(n, D-K) draws; raises PushrsError when there are no samples."""
    def mean(self) -> NDArray[np.float64]:
        """(D-K,) weighted mean; raises PushrsError when there are no samples."""
    def __len__(self) -> int: ...

class KernelDensity:
    """Joint samples (N, D) with diagonal Gaussian kernels of std ``bandwidth``."""

    def __init__(
        self, samples: ArrayLike, bandwidth: str | ArrayLike | None = "silverman"
    ) -> None: ...
    @property
    def bandwidth(self) -> NDArray[np.float64]: ...
    @property
    def n_samples(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def samples(self) -> NDArray[np.float64]: ...
    def add(self, samples: ArrayLike) -> None: ...
    def log_density(self, x: ArrayLike) -> NDArray[np.float64]: ...
    def conditional(
        self,
        y: ArrayLike,
        dims: Sequence[int],
        d_max: float = 50.0,
        fallback: str = "empty",
        k_nearest: int = 32,
        max_samples: int | None = None,
        use_index: bool = False,
    ) -> Conditional:
        """use_index: choose the samples through a k-d index of ``dims`` (built on first use,
        kept until ``add``): the same samples and weights, without scanning all N when
        ``max_samples`` is set."""
    def build_index(self, dims: Sequence[int]) -> int:
        """Builds the k-d index of ``dims`` now; returns its size in bytes."""

class DEResult:
    x: NDArray[np.float64]
    fun: float
    nfev: int
    nit: int
    converged: bool

def differential_evolution(
    func: Callable[[NDArray[np.float64]], float],
    bounds: ArrayLike,
    *,
    popsize: int | None = None,
    max_generations: int = 1000,
    tol: float = 1e-8,
    seed: Seed = None,
    strategy: str = "rand1bin",
    init: ArrayLike | None = None,
    mutation: float | tuple[float, float] | None = (0.5, 1.0),
    recombination: float = 0.7,
) -> DEResult: ...

class CondOptions:
    """How each expert's conditional is built for a step (frozen; checked when made).

    d_max: one float for every expert or a sequence of one per expert; fallback: "nearest"
    (its ``k_nearest`` nearest samples), "skip" or "error" for an expert with no sample within
    d_max; max_samples: cap on each conditional (its closest samples), None for no cap;
    use_index: select through the expert's k-d index (the scan's samples and weights).
    """

    def __init__(
        self,
        d_max: float | Sequence[float] | None = 50.0,
        fallback: str = "nearest",
        k_nearest: int = 32,
        max_samples: int | None = 256,
        use_index: bool = True,
    ) -> None: ...
    @property
    def d_max(self) -> float | list[float]: ...
    @property
    def fallback(self) -> str: ...
    @property
    def k_nearest(self) -> int: ...
    @property
    def max_samples(self) -> int | None: ...
    @property
    def use_index(self) -> bool: ...

class Newton:
    """The coarse-to-fine multi-start Newton search (the default); it takes no settings."""

    def __init__(self) -> None: ...

class DE:
    """Differential evolution over the box of the selected samples (the paper's search).

    precision: the arithmetic of its objective, "f32" (faster; log-score error ~1e-5 nats) or
    "f64"; the reported log_score and mode_scores are always f64.
    """

    def __init__(
        self,
        popsize: int = 90,
        max_generations: int = 100,
        tol: float = 0.01,
        strategy: str = "rand1bin",
        mutation: float | tuple[float, float] | None = (0.5, 1.0),
        recombination: float = 0.7,
        precision: str = "f32",
    ) -> None: ...
    @property
    def popsize(self) -> int: ...
    @property
    def max_generations(self) -> int: ...
    @property
    def tol(self) -> float: ...
    @property
    def strategy(self) -> str: ...
    @property
    def mutation(self) -> float | tuple[float, float]: ...
    @property
    def recombination(self) -> float: ...
    @property
    def precision(self) -> str: ...

SearchOptions: TypeAlias = Newton | DE

class Step:
    """A conditioned step (``ProductOfExperts.condition``): searched and scored without
    conditioning again."""

    def search(
        self,
        search: SearchOptions | None = None,
        seed: Seed = None,
        *,
        n_modes: int = 1,
        threads: int | None = None,
    ) -> Prediction:
        """The motion maximising the product of the step's conditionals, searched from
        ``seed``; results are identical whatever ``threads``."""
    def log_score(self, motions: ArrayLike, *, threads: int | None = None) -> NDArray[np.float64]:
        """Log scores (M,) of the motions (M, 6) under the step's conditionals."""
    def hessian(self, motions: ArrayLike) -> NDArray[np.float64]:
        """Hessians (M, 6, 6) of the log score at the motions (M, 6), as the Newton search
        computes them: at a mode, minus the precision of its Laplace approximation."""
    @property
    def empty(self) -> list[bool]: ...
    @property
    def n_selected(self) -> list[int]: ...
    @property
    def time_conditional(self) -> float: ...

class RolloutConfig:
    """The settings of every step of ``rollouts`` (``PushPredictor._step`` with the contact
    constraint "rescore"): cond's d_max has one value per expert (global, local)."""

    def __init__(
        self,
        *,
        cond: CondOptions,
        rest_threshold: float,
        contact_depth: float,
        contact_tolerance: float,
        contact_max_iterations: int,
        contact_min_horizontal: float,
        search: SearchOptions | None = None,
        n_modes: int = 1,
        representation: str = "paper",
        rest_shortcut: bool = True,
        rest_translation: float = ...,
        rest_rotation: float = ...,
    ) -> None: ...
    @property
    def n_modes(self) -> int: ...
    @property
    def representation(self) -> str: ...

class Prediction:
    motion: NDArray[np.float64]
    log_score: float
    nfev: int
    nit: int
    converged: bool
    modes: NDArray[np.float64]
    mode_scores: NDArray[np.float64]
    empty: NDArray[np.bool_]
    n_selected: NDArray[np.int64]
    n_within: NDArray[np.int64]
    dropped_mass: NDArray[np.float64]
    stats_exact: NDArray[np.bool_]
    """Per expert: False when n_within and dropped_mass are lower bounds (index pruning)."""
    bounds: NDArray[np.float64]
    time_conditional: float
    """Seconds spent building the conditionals, seeds and bounds."""
    time_optimise: float
    """Seconds spent in the search."""

class ProductOfExperts:
    def __init__(
        self,
        experts: Sequence[KernelDensity],
        cond_dims: Sequence[Sequence[int]],
        *,
        local_linear: float | Sequence[float | None] | None = None,
    ) -> None: ...
    @property
    def n_experts(self) -> int: ...
    @property
    def cond_dims(self) -> list[list[int]]: ...
    @property
    def local_linear(self) -> list[float | None]: ...
    def condition(
        self,
        ys: Sequence[ArrayLike],
        offsets: ArrayLike,
        cond: CondOptions | None = None,
        *,
        threads: int | None = None,
    ) -> Step:
        """Conditions one step: ys one (k_e,) per expert, offsets (n_experts, 7)."""
    def condition_batch(
        self,
        ys: Sequence[ArrayLike],
        offsets: ArrayLike,
        cond: CondOptions | None = None,
        *,
        threads: int | None = None,
    ) -> list[Step]:
        """K steps in parallel: ys[e] is (K, k_e), offsets (K, n_experts, 7)."""
    def search_batch(
        self,
        steps: Sequence[Step],
        search: SearchOptions | None = None,
        *,
        seeds: Sequence[Seed] | None = None,
        n_modes: int = 1,
        threads: int | None = None,
    ) -> list[Prediction]:
        """K steps searched in parallel, seeds (K,) (default 0..K-1); step k equals
        ``steps[k].search(search, seeds[k], n_modes=n_modes)`` whatever ``threads``."""
    def search_batch_start(
        self,
        steps: Sequence[Step],
        search: SearchOptions | None = None,
        *,
        seeds: Sequence[Seed] | None = None,
        n_modes: int = 1,
        threads: int | None = None,
    ) -> PendingBatch:
        """``search_batch`` started on a thread of its own: ``.wait()`` gives its Predictions."""

class PendingBatch:
    """A batch started by ``ProductOfExperts.search_batch_start``."""
    @property
    def done(self) -> bool:
        """Whether its thread has finished."""
    def wait(self) -> list[Prediction]:
        """Its Predictions (once; a second call raises PushrsError)."""
