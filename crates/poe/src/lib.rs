//! Product of experts over rigid-body motions (Kopicki et al., eq. 5).
//!
//! An [`Expert`] is a kernel density over joint vectors `[y, z]`: `y` its conditioning vector and
//! `z` the object's motion `[tx, ty, tz, rx, ry, rz]` expressed in the expert's own frame. Given
//! every expert's `y_e` and the frame offset `L_e`, [`ProductOfExperts::predict`] finds the motion
//! `x` in the common frame that maximises
//!
//! `score(x) = sum_e log p_e(log(L_e^-1 exp(x) L_e) | y_e)`
//!
//! How the parts fit, one idea per module:
//!
//! - [`options`]: what a step is asked to do ([`PredictOptions`]: a [`CondOptions`] and a
//!   [`SearchOptions`], each search with its own settings);
//! - [`conditioning`]: each expert's conditional `p_e(z | y_e)` for the step (k-d index, cap)
//!   and its scorer, gathered in a [`Prepared`] step;
//! - [`kernels`]: the hot loop, the log kernel sums of a scorer (struct-of-arrays columns
//!   pre-divided by the bandwidth, sorted by weight, f64 / f32, libm-free `exp`, AVX2 / AVX-512
//!   chosen at run time, a weight cutoff);
//! - [`search`]: the strategies that maximise the product behind one trait, [`ModeSearch`]:
//!   [`search::de`] (differential evolution, the paper's) and [`search::newton`] (coarse-to-fine
//!   multi-start Newton, the default);
//! - [`modes`]: distinct modes, best first, from a search's candidates;
//! - [`par`]: whether a step's parallel loops use rayon's pool or the calling thread.
//!
//! [`ProductOfExperts::predict`] = [`ProductOfExperts::prepare`] + the chosen search;
//! [`ProductOfExperts::predict_batch`] runs many independent steps in parallel.

pub mod conditioning;
mod error;
pub mod kernels;
pub mod modes;
pub mod options;
pub mod par;
pub mod search;

pub use conditioning::Prepared;
pub use error::PoeError;
pub use kernels::{
    exp_f32_one_pass, exp_nonpositive, exp_nonpositive_f32, KERNEL_CUTOFF, SCORE_GROUP,
};
pub use options::{
    CondOptions, DMax, DeSettings, EmptyPolicy, NewtonSettings, Precision, PredictOptions, Search,
    SearchOptions, DEFAULT_BOUNDS_MARGIN, DEFAULT_MAX_SAMPLES, DEFAULT_MODE_SEPARATION,
    DEFAULT_PRECISION, DEFAULT_SEARCH, DEFAULT_TOL,
};
pub use search::{de::DifferentialEvolution, newton::MultiStartNewton, Found, ModeSearch};

use kde::{Conditional, KernelDensity};
use nalgebra::Isometry3;
use rayon::prelude::*;
use se3::Motion;
use std::sync::Arc;
use std::time::Instant;

/// Dimension of a motion.
pub const MOTION_DIM: usize = 6;

/// One expert: a joint density and which of its columns are the conditioning vector `y`; the
/// other six, in increasing order, are the motion `z` in the expert's frame.
#[derive(Debug, Clone)]
pub struct Expert {
    kde: Arc<KernelDensity>,
    cond_dims: Vec<usize>,
}

impl Expert {
    /// # Errors
    /// [`PoeError::BadCondDims`] if the dims are out of range, repeated, or leave other than six
    /// free dimensions (`expert` is set to 0; [`ProductOfExperts::new`] sets the index).
    pub fn new(kde: Arc<KernelDensity>, cond_dims: Vec<usize>) -> Result<Self, PoeError> {
        let d = kde.dim();
        let bad = |msg: String| PoeError::BadCondDims { expert: 0, msg };
        let mut seen = vec![false; d];
        for &c in &cond_dims {
            if c >= d {
                return Err(bad(format!("expected indices in 0..{d}, got {c}")));
            }
            if seen[c] {
                return Err(bad(format!("expected distinct indices, got {c} twice")));
            }
            seen[c] = true;
        }
        if d - cond_dims.len() != MOTION_DIM {
            return Err(bad(format!(
                "expected {} conditioning dims so that 6 motion dims remain (KDE has {d} dims), got {}",
                d.saturating_sub(MOTION_DIM),
                cond_dims.len()
            )));
        }
        Ok(Self { kde, cond_dims })
    }

    pub fn kde(&self) -> &KernelDensity {
        &self.kde
    }

    pub fn cond_dims(&self) -> &[usize] {
        &self.cond_dims
    }
}

/// The result of [`ProductOfExperts::predict`].
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// The best motion in the common frame.
    pub motion: Motion,
    /// Its log score (sum of the experts' conditional log densities).
    pub log_score: f64,
    pub nfev: usize,
    pub nit: usize,
    pub converged: bool,
    /// Up to `n_modes` distinct local maxima, best first (`modes[0] == motion`).
    pub modes: Vec<Motion>,
    pub mode_scores: Vec<f64>,
    pub empty: Vec<bool>,
    pub n_selected: Vec<usize>,
    /// Per expert: samples within `d_max` before a `max_samples` cap (0 for a skipped expert).
    pub n_within: Vec<usize>,
    /// Per expert: fraction of the uncapped conditional weight a `max_samples` cap left out.
    pub dropped_mass: Vec<f64>,
    /// Per expert: whether `n_within` and `dropped_mass` counted every sample within `d_max`
    /// (false when the index skipped samples that could not make the cap; then they are lower
    /// bounds). See [`kde::Conditional::stats_exact`].
    pub stats_exact: Vec<bool>,
    /// The search box, (low, high) per motion dimension.
    pub bounds: Vec<(f64, f64)>,
}

/// Wall-clock time of the parts of one [`ProductOfExperts::predict_timed`] call, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timings {
    /// Building the conditionals, seeds and bounds.
    pub conditional_s: f64,
    /// The search (less its setup, counted in `conditional_s`).
    pub optimise_s: f64,
}

/// A step that moves an object less than this (metres) ...
pub const REST_TRANSLATION: f64 = 5e-4;
/// ... and turns it less than this (radians, 0.25 degrees) leaves it at rest (simulation noise
/// is far below both). The local linear conditionals fit and move only the samples of a motion
/// ([`is_moving`]); `pushrs.predictor` uses the same thresholds.
pub const REST_ROTATION: f64 = 0.25 * std::f64::consts::PI / 180.0;

/// Whether the motion `z` (`[t, r]`, in any frame: both norms are the same in every frame of
/// an object at rest, zero) moves the object: [`REST_TRANSLATION`] or [`REST_ROTATION`] or more.
pub fn is_moving(z: &[f64]) -> bool {
    let n = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    z.len() != MOTION_DIM || n(&z[..3]) >= REST_TRANSLATION || n(&z[3..]) >= REST_ROTATION
}

/// `v` if it is finite and at least 0.
///
/// # Errors
/// [`PoeError::Option`] naming `name`.
pub(crate) fn check_at_least_zero(name: &str, v: f64) -> Result<f64, PoeError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(PoeError::Option(format!(
            "{name}: expected a finite number >= 0, got {v}"
        )))
    }
}

/// A product of experts.
#[derive(Debug, Clone)]
pub struct ProductOfExperts {
    experts: Vec<Expert>,
    /// Per expert, the prior weight of its local linear conditionals
    /// ([`ProductOfExperts::with_local_linear`]); `None`: the paper's local constant one.
    local_linear: Vec<Option<f64>>,
}

impl ProductOfExperts {
    /// # Errors
    /// [`PoeError::NoExperts`].
    pub fn new(experts: Vec<Expert>) -> Result<Self, PoeError> {
        if experts.is_empty() {
            return Err(PoeError::NoExperts);
        }
        let local_linear = vec![None; experts.len()];
        Ok(Self {
            experts,
            local_linear,
        })
    }

    /// The same product with local linear conditionals: expert `e` with prior weight `lambdas[e]`
    /// ([`kde::Conditional::shift_local_linear`]: its selected samples of a moving object moved
    /// along their weighted linear trend to the step's conditioning vector), or the paper's
    /// local constant conditional (`None`).
    ///
    /// # Errors
    /// [`PoeError::CountMismatch`] unless there is one weight per expert; [`PoeError::Option`]
    /// for a weight that is not positive and finite.
    pub fn with_local_linear(mut self, lambdas: Vec<Option<f64>>) -> Result<Self, PoeError> {
        self.local_linear = self.per_expert(
            lambdas,
            "local_linear",
            |v| v > 0.0,
            "positive finite prior weights",
        )?;
        Ok(self)
    }

    /// Per expert, the prior weight of its local linear conditionals (`None`: local constant).
    pub fn local_linear(&self) -> &[Option<f64>] {
        &self.local_linear
    }

    /// `values` checked as one setting per expert, each `None` or finite and `ok`.
    fn per_expert(
        &self,
        values: Vec<Option<f64>>,
        what: &'static str,
        ok: impl Fn(f64) -> bool,
        expected: &str,
    ) -> Result<Vec<Option<f64>>, PoeError> {
        if values.len() != self.experts.len() {
            return Err(PoeError::CountMismatch {
                what,
                expected: self.experts.len(),
                got: values.len(),
            });
        }
        if let Some(v) = values
            .iter()
            .flatten()
            .find(|v| !(v.is_finite() && ok(**v)))
        {
            return Err(PoeError::Option(format!(
                "{what}: expected {expected} (or None), got {v}"
            )));
        }
        Ok(values)
    }

    /// Builds the experts from densities and conditioning dims.
    ///
    /// # Errors
    /// [`PoeError::NoExperts`], [`PoeError::CountMismatch`], [`PoeError::BadCondDims`].
    pub fn from_parts(
        kdes: Vec<Arc<KernelDensity>>,
        cond_dims: Vec<Vec<usize>>,
    ) -> Result<Self, PoeError> {
        if kdes.len() != cond_dims.len() {
            return Err(PoeError::CountMismatch {
                what: "cond_dims",
                expected: kdes.len(),
                got: cond_dims.len(),
            });
        }
        let experts = kdes
            .into_iter()
            .zip(cond_dims)
            .enumerate()
            .map(|(e, (k, c))| {
                Expert::new(k, c).map_err(|err| match err {
                    PoeError::BadCondDims { msg, .. } => PoeError::BadCondDims { expert: e, msg },
                    other => other,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::new(experts)
    }

    pub fn experts(&self) -> &[Expert] {
        &self.experts
    }

    /// Predicts the motion maximising the product of the experts' conditionals.
    ///
    /// # Errors
    /// As [`ProductOfExperts::prepare`]; [`PoeError::Option`] for bad options; [`PoeError::De`].
    pub fn predict(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        opts: &PredictOptions,
    ) -> Result<Prediction, PoeError> {
        self.predict_timed(ys, offsets, opts).map(|(p, _)| p)
    }

    /// As [`ProductOfExperts::predict`], also returning where the time went.
    ///
    /// # Errors
    /// As [`ProductOfExperts::predict`].
    pub fn predict_timed(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        opts: &PredictOptions,
    ) -> Result<(Prediction, Timings), PoeError> {
        self.predict_kept(ys, offsets, opts).map(|(p, t, _)| (p, t))
    }

    /// As [`ProductOfExperts::predict_timed`], also returning the step's conditionals, so that
    /// more motions of the same step are scored without conditioning again
    /// ([`Prepared::log_score`], the same numbers as [`ProductOfExperts::log_score`]).
    ///
    /// # Errors
    /// As [`ProductOfExperts::predict`].
    pub fn predict_kept(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        opts: &PredictOptions,
    ) -> Result<(Prediction, Timings, Prepared), PoeError> {
        let t0 = Instant::now();
        check_search(opts)?;
        let prep = self.prepare(ys, offsets, &opts.cond)?;
        let cond_s = t0.elapsed().as_secs_f64();
        let (prediction, timings) = search_checked(&prep, opts, cond_s)?;
        Ok((prediction, timings, prep))
    }

    /// Many independent steps in parallel (rayon over the steps): step `k` is
    /// `predict(&ys[k], &offsets[k], &opts[k])`, with the same result bit for bit whatever the
    /// thread count (each step's arithmetic is its own). `opts` holds one entry for every step,
    /// or a single one for all.
    ///
    /// # Errors
    /// [`PoeError::CountMismatch`] when the counts differ; otherwise each step's own result.
    #[allow(clippy::type_complexity)]
    pub fn predict_batch(
        &self,
        ys: &[Vec<Vec<f64>>],
        offsets: &[Vec<Isometry3<f64>>],
        opts: &[PredictOptions],
    ) -> Result<Vec<Result<(Prediction, Timings), PoeError>>, PoeError> {
        Ok(self
            .predict_batch_kept(ys, offsets, opts)?
            .into_iter()
            .map(|r| r.map(|(p, t, _)| (p, t)))
            .collect())
    }

    /// As [`ProductOfExperts::predict_batch`], each step with its conditionals (see
    /// [`ProductOfExperts::predict_kept`]).
    ///
    /// # Errors
    /// As [`ProductOfExperts::predict_batch`].
    #[allow(clippy::type_complexity)]
    pub fn predict_batch_kept(
        &self,
        ys: &[Vec<Vec<f64>>],
        offsets: &[Vec<Isometry3<f64>>],
        opts: &[PredictOptions],
    ) -> Result<Vec<Result<(Prediction, Timings, Prepared), PoeError>>, PoeError> {
        let k = ys.len();
        for (what, got) in [("offsets", offsets.len()), ("opts", opts.len())] {
            if got != k && !(what == "opts" && got == 1) {
                return Err(PoeError::CountMismatch {
                    what,
                    expected: k,
                    got,
                });
            }
        }
        Ok((0..k)
            .into_par_iter()
            .map(|i| {
                let o = if opts.len() == 1 { &opts[0] } else { &opts[i] };
                self.predict_kept(&ys[i], &offsets[i], o)
            })
            .collect())
    }
}

/// Checks the options a search reads: `n_modes`, `mode_separation` and the search's own.
///
/// # Errors
/// [`PoeError::Option`]; [`PoeError::De`] for DE's settings.
fn check_search(opts: &PredictOptions) -> Result<(), PoeError> {
    if opts.n_modes == 0 {
        return Err(PoeError::Option(
            "n_modes: expected at least 1, got 0".into(),
        ));
    }
    check_at_least_zero("mode_separation", opts.mode_separation)?;
    if let SearchOptions::De(de) = &opts.search {
        search::de::check_options(de)?;
    }
    Ok(())
}

/// The prediction of the prepared step `prep` under the checked `opts`, `cond_s` seconds having
/// gone into conditioning it.
fn search_checked(
    prep: &Prepared,
    opts: &PredictOptions,
    cond_s: f64,
) -> Result<(Prediction, Timings), PoeError> {
    let t1 = Instant::now();
    let found = match &opts.search {
        SearchOptions::De(_) => DifferentialEvolution.find(prep, opts),
        SearchOptions::Newton(_) => MultiStartNewton.find(prep, opts),
    }?;
    let search_s = t1.elapsed().as_secs_f64();
    let prediction = Prediction {
        motion: found.modes[0],
        log_score: found.mode_scores[0],
        nfev: found.nfev,
        nit: found.nit,
        converged: found.converged,
        modes: found.modes,
        mode_scores: found.mode_scores,
        empty: prep.empty(),
        n_selected: prep.n_selected(),
        n_within: prep.conds.iter().map(Conditional::n_within).collect(),
        dropped_mass: prep.conds.iter().map(Conditional::dropped_mass).collect(),
        stats_exact: prep.conds.iter().map(Conditional::stats_exact).collect(),
        bounds: found.bounds,
    };
    let timings = Timings {
        conditional_s: cond_s + found.setup_s,
        optimise_s: (search_s - found.setup_s).max(0.0),
    };
    Ok((prediction, timings))
}

impl Prepared {
    /// Searches this conditioned step ([`ProductOfExperts::prepare`]): the same prediction as
    /// [`ProductOfExperts::predict_timed`] of the step with `opts` (whose `cond` is not read:
    /// the step is already conditioned), so that one step can be searched, and scored, more
    /// than once without conditioning again. The timings' conditioning is the search's setup.
    ///
    /// # Errors
    /// [`PoeError::Option`] for bad options; [`PoeError::De`].
    pub fn search(&self, opts: &PredictOptions) -> Result<(Prediction, Timings), PoeError> {
        check_search(opts)?;
        search_checked(self, opts, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    fn kde_from(rows: &[f64], dim: usize) -> Arc<KernelDensity> {
        Arc::new(KernelDensity::new(rows, dim, kde::BandwidthRule::Silverman).expect("kde"))
    }

    #[test]
    fn local_linear_ridges_are_checked_and_rest_is_recognised() {
        let k = kde_from(&[0.0; 14], 7);
        let p = ProductOfExperts::from_parts(vec![k.clone(), k], vec![vec![0], vec![0]])
            .expect("product");
        assert_eq!(p.local_linear(), &[None, None]);
        assert!(matches!(
            p.clone().with_local_linear(vec![Some(0.1)]),
            Err(PoeError::CountMismatch { .. })
        ));
        for bad in [0.0, -0.1, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                p.clone().with_local_linear(vec![Some(bad), None]),
                Err(PoeError::Option(_))
            ));
        }
        let q = p
            .clone()
            .with_local_linear(vec![Some(0.05), None])
            .expect("ridges");
        assert_eq!(q.local_linear(), &[Some(0.05), None]);
        assert!(!is_moving(&[0.0; 6]));
        assert!(!is_moving(&[4e-4, 0.0, 0.0, 0.0, 0.0, 4e-3]));
        assert!(is_moving(&[0.0, 6e-4, 0.0, 0.0, 0.0, 0.0]));
        assert!(is_moving(&[0.0, 0.0, 0.0, 0.0, 5e-3, 0.0]));
    }

    #[test]
    fn cond_dims_must_leave_six() {
        let k = kde_from(&[0.0; 14], 7);
        assert!(Expert::new(k.clone(), vec![0]).is_ok());
        assert!(matches!(
            Expert::new(k.clone(), vec![0, 1]),
            Err(PoeError::BadCondDims { .. })
        ));
        assert!(matches!(
            ProductOfExperts::from_parts(vec![k.clone()], vec![vec![9]]),
            Err(PoeError::BadCondDims { expert: 0, .. })
        ));
        assert!(matches!(
            ProductOfExperts::from_parts(vec![], vec![]),
            Err(PoeError::NoExperts)
        ));
    }
}
