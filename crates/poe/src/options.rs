//! The options of a prediction step: how the conditionals are built ([`CondOptions`]) and how
//! their product is maximised ([`SearchOptions`]), together a step's [`PredictOptions`].

use crate::PoeError;
use de_opt::{Mutation, Strategy};

/// Default absolute tolerance on the standard deviation of the population's log scores: 0.01 nats
/// is a 1% density difference, a fraction of a bandwidth from the mode.
pub const DEFAULT_TOL: f64 = 1e-2;

/// Default cap on each expert's conditional ([`CondOptions::max_samples`]): the 256 samples
/// closest to `y_e` in Mahalanobis distance. The bandwidth of a 24-D rule of thumb shrinks only as
/// `N^(-1/28)`, so without a cap the selected set, and the cost of every score, grows linearly
/// with N. 256 predicted better than larger caps on the validation pushes at a fraction of the
/// step's cost, and smaller caps no better (the figures: docs/predictor.md, "The conditional's
/// cap", and docs/benchmarks.md).
pub const DEFAULT_MAX_SAMPLES: usize = 256;

/// Default margin of the search box beyond the selected samples, in bandwidths.
pub const DEFAULT_BOUNDS_MARGIN: f64 = 3.0;

/// Default separation of distinct modes, in bandwidths (scaled Euclidean distance).
pub const DEFAULT_MODE_SEPARATION: f64 = 3.0;

/// Arithmetic of the scores inside differential evolution ([`DeSettings::precision`]).
/// Reported scores ([`crate::Prediction::log_score`], [`crate::Prediction::mode_scores`],
/// [`crate::ProductOfExperts::log_score`]) are always f64.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// Terms and exponentials in f64 (relative error of a score ~1e-14).
    #[default]
    F64,
    /// Terms, their maximum and block sums in f32, the running sum in f64: about 1.9x the
    /// throughput, absolute error of a log score ~1e-5 nats, far below the DE tolerance.
    F32,
}

impl Precision {
    /// `"f64"` or `"f32"`.
    ///
    /// # Errors
    /// [`PoeError::Option`] naming `precision`.
    pub fn parse(name: &str) -> Result<Self, PoeError> {
        match name {
            "f64" => Ok(Self::F64),
            "f32" => Ok(Self::F32),
            other => Err(PoeError::Option(format!(
                "precision: expected \"f64\" or \"f32\", got {other:?}"
            ))),
        }
    }
}

/// Default arithmetic of the DE objective in [`PredictOptions`]: f32 is about 1.9x faster per
/// kernel and, on the benchmark's data, gave the same predictions as f64 (the DE's selections
/// did not change); the reported scores are recomputed in f64 either way.
pub const DEFAULT_PRECISION: Precision = Precision::F32;

/// How [`crate::ProductOfExperts::predict`] maximises the product ([`crate::search`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Search {
    /// Differential evolution over the box of the selected samples (the paper's search).
    De,
    /// Coarse-to-fine multi-start Newton ascent ([`crate::search::newton`]).
    Newton,
}

impl Search {
    /// `"de"` or `"newton"`.
    ///
    /// # Errors
    /// [`PoeError::Option`] naming `search`.
    pub fn parse(name: &str) -> Result<Self, PoeError> {
        match name {
            "de" => Ok(Self::De),
            "newton" => Ok(Self::Newton),
            other => Err(PoeError::Option(format!(
                "search: expected \"newton\" or \"de\", got {other:?}"
            ))),
        }
    }

    /// The strategy's name, as [`Search::parse`] reads it.
    pub fn name(self) -> &'static str {
        match self {
            Self::De => "de",
            Self::Newton => "newton",
        }
    }
}

/// Default search of [`PredictOptions`]: Newton reached DE's log score or better on the
/// benchmark's queries at a fraction of the cost (docs/benchmarks.md).
pub const DEFAULT_SEARCH: Search = Search::Newton;

/// What an expert does when no sample lies within `d_max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmptyPolicy {
    /// Use its `k` nearest samples (see [`kde::Fallback::Nearest`]).
    Nearest(usize),
    /// The expert contributes nothing to the score.
    Skip,
    /// Fail with [`PoeError::EmptyConditional`].
    Error,
}

/// The conditionals' `d_max` (eq. 11): one value for every expert, or one per expert (experts
/// with more conditioning dimensions have larger typical distances, so callers often scale it by
/// each expert's dimension).
#[derive(Debug, Clone, PartialEq)]
pub enum DMax {
    All(f64),
    PerExpert(Vec<f64>),
}

impl DMax {
    /// The value for expert `e` (the last value for out-of-range `e`; [`DMax::check`] first).
    pub fn get(&self, e: usize) -> f64 {
        match self {
            Self::All(v) => *v,
            Self::PerExpert(v) => v.get(e).or(v.last()).copied().unwrap_or(f64::NAN),
        }
    }

    /// Checks the count (`n_experts` values for `PerExpert`) and that every value is positive
    /// and finite.
    ///
    /// # Errors
    /// [`PoeError::CountMismatch`] or [`PoeError::Option`] naming `d_max`.
    pub fn check(&self, n_experts: usize) -> Result<(), PoeError> {
        let vals: &[f64] = match self {
            Self::All(v) => std::slice::from_ref(v),
            Self::PerExpert(v) => {
                if v.len() != n_experts {
                    return Err(PoeError::CountMismatch {
                        what: "d_max",
                        expected: n_experts,
                        got: v.len(),
                    });
                }
                v
            }
        };
        match vals.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            Some(i) => Err(PoeError::Option(format!(
                "d_max: expected positive finite numbers, got {} for expert {i}",
                vals[i]
            ))),
            None => Ok(()),
        }
    }
}

impl From<f64> for DMax {
    fn from(v: f64) -> Self {
        Self::All(v)
    }
}

/// How each expert's conditional is built for one step.
#[derive(Debug, Clone, PartialEq)]
pub struct CondOptions {
    pub d_max: DMax,
    pub fallback: EmptyPolicy,
    /// Keep at most this many samples per conditional, the closest ones
    /// (see [`kde::KernelDensity::conditional_capped`]); `None` keeps all within `d_max`.
    pub max_samples: Option<usize>,
    /// Select through each expert's [`kde::CondIndex`]
    /// ([`kde::KernelDensity::conditional_indexed`]: the same samples and weights without
    /// scanning all N) instead of the full scan.
    pub use_index: bool,
}

impl Default for CondOptions {
    fn default() -> Self {
        Self {
            d_max: DMax::All(kde::DEFAULT_D_MAX),
            fallback: EmptyPolicy::Nearest(kde::DEFAULT_K_NEAREST),
            max_samples: Some(DEFAULT_MAX_SAMPLES),
            use_index: true,
        }
    }
}

/// Settings of differential evolution ([`SearchOptions::De`]).
#[derive(Debug, Clone, PartialEq)]
pub struct DeSettings {
    pub popsize: usize,
    pub max_generations: usize,
    /// Absolute tolerance on the std of the population's log scores.
    pub tol: f64,
    pub strategy: Strategy,
    pub mutation: Mutation,
    pub recombination: f64,
    /// Margin of the search box beyond the selected samples, in bandwidths.
    pub bounds_margin: f64,
    /// Arithmetic of the DE objective; the reported scores are recomputed in f64.
    pub precision: Precision,
}

impl Default for DeSettings {
    fn default() -> Self {
        Self {
            popsize: 90,
            max_generations: 100,
            tol: DEFAULT_TOL,
            strategy: Strategy::Rand1Bin,
            mutation: Mutation::Dither(0.5, 1.0),
            recombination: 0.7,
            bounds_margin: DEFAULT_BOUNDS_MARGIN,
            precision: DEFAULT_PRECISION,
        }
    }
}

/// Settings of the multi-start Newton search ([`SearchOptions::Newton`]): none to choose, its
/// constants are [`crate::search::newton`]'s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NewtonSettings;

/// How [`crate::ProductOfExperts::predict`] maximises the product, with that search's own
/// settings.
#[derive(Debug, Clone, PartialEq)]
pub enum SearchOptions {
    De(DeSettings),
    Newton(NewtonSettings),
}

impl SearchOptions {
    /// Which search these are the settings of.
    pub fn kind(&self) -> Search {
        match self {
            Self::De(_) => Search::De,
            Self::Newton(_) => Search::Newton,
        }
    }
}

impl From<Search> for SearchOptions {
    /// That search with its default settings.
    fn from(search: Search) -> Self {
        match search {
            Search::De => Self::De(DeSettings::default()),
            Search::Newton => Self::Newton(NewtonSettings),
        }
    }
}

impl Default for SearchOptions {
    /// [`DEFAULT_SEARCH`] with its default settings.
    fn default() -> Self {
        DEFAULT_SEARCH.into()
    }
}

/// Options of [`crate::ProductOfExperts::predict`]: the step's seed and modes, how its conditionals
/// are built and how their product is maximised.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictOptions {
    pub seed: u64,
    /// Modes asked for, at least 1.
    pub n_modes: usize,
    /// Minimum scaled distance between reported modes, in bandwidths.
    pub mode_separation: f64,
    pub cond: CondOptions,
    pub search: SearchOptions,
}

impl Default for PredictOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            n_modes: 1,
            mode_separation: DEFAULT_MODE_SEPARATION,
            cond: CondOptions::default(),
            search: SearchOptions::default(),
        }
    }
}

impl PredictOptions {
    /// The default options with `search`.
    pub fn with_search(search: SearchOptions) -> Self {
        Self {
            search,
            ..Self::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn d_max_checks() {
        assert!(DMax::All(1.0).check(3).is_ok());
        assert!(DMax::PerExpert(vec![1.0, 2.0]).check(2).is_ok());
        assert!(matches!(
            DMax::PerExpert(vec![1.0]).check(2),
            Err(PoeError::CountMismatch { what: "d_max", .. })
        ));
        for bad in [DMax::All(0.0), DMax::PerExpert(vec![1.0, f64::NAN])] {
            let e = bad.check(2).expect_err("bad d_max");
            assert!(e.to_string().starts_with("d_max"), "{e}");
        }
        assert_eq!(DMax::PerExpert(vec![1.0, 2.0]).get(1), 2.0);
        assert_eq!(DMax::from(3.0).get(7), 3.0);
    }
}
