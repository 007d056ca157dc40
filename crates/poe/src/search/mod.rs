//! The search strategies, side by side behind one small interface: a [`ModeSearch`] takes a
//! [`Prepared`] step (every expert's conditional and scorer) and returns the distinct modes of
//! the product, best first ([`Found`]).
//!
//! - [`de::DifferentialEvolution`]: a population search over the box of the selected samples
//!   (the paper's; about 10^7 kernel terms a step);
//! - [`newton::MultiStartNewton`]: coarse-to-fine multi-start Newton ascent that uses the
//!   structure of the objective, a sum of logs of Gaussian mixtures (about 10^5 terms a step).
//!
//! [`crate::Search`] names them in [`crate::PredictOptions`]; a third strategy is a new module
//! here and a new variant there, without touching the others.

pub mod de;
pub mod newton;

use crate::conditioning::Prepared;
use crate::{PoeError, PredictOptions};
use se3::Motion;

/// What a search found.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    /// Up to `n_modes` distinct modes, best first, and their f64 log scores.
    pub modes: Vec<Motion>,
    pub mode_scores: Vec<f64>,
    /// Evaluations of the product (DE: scores; Newton: passes and scores).
    pub nfev: usize,
    /// Iterations (DE: generations; Newton: the most iterations of a coarse seed plus those of a
    /// refined mode).
    pub nit: usize,
    pub converged: bool,
    /// The search box, (low, high) per motion dimension (empty for a search without one).
    pub bounds: Vec<(f64, f64)>,
    /// Seconds of the search spent on its own setup (DE: seeds and box), reported as part of
    /// the conditioning time.
    pub setup_s: f64,
}

/// A strategy that finds the modes of a prepared product of experts.
pub trait ModeSearch {
    /// The distinct modes of `prep`'s product under `opts` (seed, `n_modes`,
    /// `mode_separation`, and the strategy's own settings).
    ///
    /// # Errors
    /// A strategy's own failures ([`PoeError::De`], [`PoeError::Option`]).
    fn find(&self, prep: &Prepared, opts: &PredictOptions) -> Result<Found, PoeError>;
}
