//! The errors of the product of experts.

use de_opt::DeError;
use kde::KdeError;

/// Errors of the product of experts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoeError {
    #[error("experts: expected at least one expert, got none")]
    NoExperts,
    #[error("cond_dims[{expert}]: {msg}")]
    BadCondDims { expert: usize, msg: String },
    #[error("{what}: expected {expected} entries (one per expert), got {got}")]
    CountMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("expert {expert}: {source}")]
    Kde { expert: usize, source: KdeError },
    #[error("expert {expert} has an empty conditional (no sample within d_max) and fallback is \"error\"")]
    EmptyConditional { expert: usize },
    #[error(
        "every expert has an empty conditional (no sample within d_max) and fallback is \"skip\""
    )]
    AllExpertsEmpty,
    #[error("{0}")]
    Option(String),
    #[error(transparent)]
    De(#[from] DeError),
}
