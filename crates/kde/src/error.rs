//! The errors of the kernel-density crate, and the checks of finite input.

/// Errors of the kernel-density crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KdeError {
    #[error("expected at least one sample, got none")]
    EmptySamples,
    #[error("expected dimension >= 1, got 0")]
    ZeroDim,
    #[error("{what}: expected {expected} values, got {got}")]
    LenMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{what}: expected finite values, got {value} at flat index {index}")]
    NonFinite {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error("bandwidth: expected positive finite values, got {value} at index {index}")]
    BadBandwidth { index: usize, value: f64 },
    #[error("dims: expected indices in 0..{dim}, got {got}")]
    DimOutOfRange { dim: usize, got: usize },
    #[error("dims: expected distinct indices, got {got} twice")]
    DuplicateDim { got: usize },
    #[error("dims: expected fewer than {dim} conditioning dimensions, got {got}")]
    NoFreeDims { dim: usize, got: usize },
    #[error("d_max: expected a positive finite number, got {0}")]
    BadDMax(f64),
    #[error("k_nearest: expected at least 1, got 0")]
    BadKNearest,
    #[error("max_samples: expected at least 1, got 0")]
    BadMaxSamples,
    #[error("the conditional is empty: no sample within d_max of the conditioning vector")]
    EmptyConditional,
    #[error("local_linear: expected a positive finite prior weight, got {0}")]
    BadPrior(f64),
}

/// How the bandwidth is chosen.
#[derive(Debug, Clone, PartialEq)]
pub enum BandwidthRule {
    /// Silverman's multivariate rule of thumb: `h_j = sigma_j (4 / ((D + 2) N))^(1 / (D + 4))`.
    Silverman,
    /// Scott's rule: `h_j = sigma_j N^(-1 / (D + 4))`.
    Scott,
    /// Fixed user bandwidths (kernel standard deviations), one per dimension.
    Fixed(Vec<f64>),
}

/// What a conditional does when no sample lies within `d_max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fallback {
    /// Return an empty conditional (flagged; its log density is `-inf`, sampling is an error).
    Empty,
    /// Use the `k` samples with the smallest distances, weights `exp(-d_i / 2)` renormalised.
    Nearest(usize),
}

pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<(), KdeError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(KdeError::NonFinite {
            what,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}
