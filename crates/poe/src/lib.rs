//! Product of experts over rigid-body motions (Kopicki et al., eq. 5).
//!
//! An [`Expert`] is a kernel density over joint vectors `[y, z]`: `y` its conditioning vector and
//! `z` the object's motion `[tx, ty, tz, rx, ry, rz]` expressed in the expert's own frame. Given
//! every expert's `y_e` and the frame offset `L_e`, [`ProductOfExperts::predict`] finds the motion
//! `x` in the common frame that maximises
//!
//! `score(x) = sum_e log p_e(log(L_e^-1 exp(x) L_e) | y_e)`
//!
//! with differential evolution. The population is seeded by sampling each expert's conditional
//! and mapping the draws back to the common frame (`x = log(L_e exp(z) L_e^-1)`), and the box
//! bounds come from the selected samples (mapped the same way) plus a margin of a few bandwidths.
//!
//! The score is the hot loop (popsize x generations x experts x selected samples), so each
//! expert's selected samples are stored as contiguous columns pre-divided by the bandwidth,
//! sorted by decreasing weight, and summed in vectorisable blocks with a libm-free `exp`; once
//! the weights alone fall [`KERNEL_CUTOFF`] nats below the running maximum the scan stops. The
//! cost of a step is then proportional to the selected samples, which
//! [`PredictOptions::max_samples`] bounds (the closest samples in the conditioning space).

use de_opt::{DeError, DeOptions, Mutation, Strategy};
pub use kde::exp_nonpositive;
use kde::{lanes_exp_sum, LANES};
use kde::{Conditional, Fallback, KdeError, KernelDensity};
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use se3::{FrameOffset, Motion};
use std::f64::consts::PI;
use std::sync::Arc;
use std::time::Instant;

/// Dimension of a motion.
pub const MOTION_DIM: usize = 6;

/// Log-space cutoff of the kernel sum: once the largest remaining weight is more than 36 nats
/// below the largest term so far, every remaining term is below `exp(-36) ~ 2e-16` of it, under
/// f64 resolution, so stopping changes the log score by at most `M * 2e-16` (`M` selected
/// samples).
pub const KERNEL_CUTOFF: f64 = 36.0;

/// Default absolute tolerance on the standard deviation of the population's log scores: 0.01 nats
/// is a 1% density difference, a fraction of a bandwidth from the mode.
pub const DEFAULT_TOL: f64 = 1e-2;

/// Default cap on each expert's conditional ([`PredictOptions::max_samples`]): the 1024 samples
/// closest to `y_e` in Mahalanobis distance. The bandwidth of a 24-D rule of thumb shrinks only as
/// `N^(-1/28)`, so without a cap the selected set, and the cost of every score, grows linearly
/// with N. On the benchmark's synthetic data (docs/benchmarks.md) the capped prediction is as
/// accurate as the uncapped one at N = 10,000 and more accurate at 100,000 (its conditional is
/// more local), at a bounded cost.
pub const DEFAULT_MAX_SAMPLES: usize = 1024;

/// Default margin of the search box beyond the selected samples, in bandwidths.
pub const DEFAULT_BOUNDS_MARGIN: f64 = 3.0;

/// Default separation of distinct modes, in bandwidths (scaled Euclidean distance).
pub const DEFAULT_MODE_SEPARATION: f64 = 3.0;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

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

/// Arithmetic of the scores inside differential evolution ([`PredictOptions::precision`]).
/// Reported scores ([`Prediction::log_score`], [`Prediction::mode_scores`],
/// [`ProductOfExperts::log_score`]) are always f64.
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

/// Options of [`ProductOfExperts::predict`].
#[derive(Debug, Clone, PartialEq)]
pub struct PredictOptions {
    pub seed: u64,
    pub popsize: usize,
    pub max_generations: usize,
    /// Absolute tolerance on the std of the population's log scores.
    pub tol: f64,
    pub n_modes: usize,
    pub d_max: DMax,
    pub fallback: EmptyPolicy,
    /// See [`CondOptions::max_samples`].
    pub max_samples: Option<usize>,
    /// See [`CondOptions::use_index`].
    pub use_index: bool,
    pub strategy: Strategy,
    pub mutation: Mutation,
    pub recombination: f64,
    /// Margin of the search box beyond the selected samples, in bandwidths.
    pub bounds_margin: f64,
    /// Minimum scaled distance between reported modes, in bandwidths.
    pub mode_separation: f64,
    /// Arithmetic of the DE objective; the reported scores are recomputed in f64.
    pub precision: Precision,
}

impl PredictOptions {
    /// The conditional part of the options.
    pub fn cond(&self) -> CondOptions {
        CondOptions {
            d_max: self.d_max.clone(),
            fallback: self.fallback,
            max_samples: self.max_samples,
            use_index: self.use_index,
        }
    }
}

impl Default for PredictOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            popsize: 90,
            max_generations: 100,
            tol: DEFAULT_TOL,
            n_modes: 1,
            d_max: DMax::All(kde::DEFAULT_D_MAX),
            fallback: EmptyPolicy::Nearest(kde::DEFAULT_K_NEAREST),
            max_samples: Some(DEFAULT_MAX_SAMPLES),
            use_index: true,
            strategy: Strategy::Rand1Bin,
            mutation: Mutation::Dither(0.5, 1.0),
            recombination: 0.7,
            bounds_margin: DEFAULT_BOUNDS_MARGIN,
            mode_separation: DEFAULT_MODE_SEPARATION,
            precision: DEFAULT_PRECISION,
        }
    }
}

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

/// Kernels per block of the score's inner loop: their terms (4 KiB per f64 query, 16 KiB for a
/// group) stay in L1, the block's loops vectorise, and the per-block reductions are amortised.
const SCORE_BLOCK: usize = 512;

/// Candidates scored together by [`Prepared::score_batch`]: each block of kernel columns is
/// loaded once for the group. A candidate's arithmetic does not depend on its group (each keeps
/// its own maximum, sum and cutoff), so a batch gives the same bits as [`Prepared::score`].
pub const SCORE_GROUP: usize = 4;

/// Largest value of `t` (`lowest` for an empty slice), in `L` fixed lanes (a power of two)
/// with a tree reduction: no loop-carried branch, and the loop vectorises for f64 and f32.
#[inline(always)]
fn lanes_max<T: Copy + PartialOrd, const L: usize>(t: &[T], lowest: T) -> T {
    let mut mx = [lowest; L];
    let mut chunks = t.chunks_exact(L);
    for c in &mut chunks {
        for k in 0..L {
            mx[k] = if c[k] > mx[k] { c[k] } else { mx[k] };
        }
    }
    let mut w = L / 2;
    while w > 0 {
        for k in 0..w {
            mx[k] = if mx[k + w] > mx[k] { mx[k + w] } else { mx[k] };
        }
        w /= 2;
    }
    let mut out = mx[0];
    for &v in chunks.remainder() {
        out = if v > out { v } else { out };
    }
    out
}

/// `exp(x)` in f32 for `x <= 0` (clamped below at -87, where f32 `exp` leaves the normal range):
/// `x = k ln 2 + r`, `|r| <= ln2 / 2`, degree-7 Taylor polynomial (truncation `|r|^8 / 8! < 5e-9`)
/// in fused multiply-adds; relative error below 3e-7 (tested).
#[inline(always)]
pub fn exp_nonpositive_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two (cephes): LN2_HI has 9 significant bits, so k * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 0.0);
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let n = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x));
    let mut p: f32 = 1.0 / 5_040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(r, c);
    }
    p * f32::from_bits(((n + 127) as u32) << 23)
}

/// Lanes of the f32 reductions.
const LANES32: usize = 16;

/// `sum_k exp(t_k - m)` for `t_k <= m`, in f32 lanes (a block is at most [`SCORE_BLOCK`] terms).
#[inline(always)]
fn lanes_exp_sum_f32(t: &[f32], m: f32) -> f64 {
    let mut acc = [0.0f32; LANES32];
    let mut chunks = t.chunks_exact(LANES32);
    for c in &mut chunks {
        for k in 0..LANES32 {
            acc[k] += exp_nonpositive_f32(c[k] - m);
        }
    }
    let mut tail = 0.0f64;
    for &v in chunks.remainder() {
        tail += f64::from(exp_nonpositive_f32(v - m));
    }
    acc.iter().map(|v| f64::from(*v)).sum::<f64>() + tail
}

/// `a + u . y` in f32 as three short chains (`a + u0 y0 + u1 y1`, `u2 y2 + u3 y3`,
/// `u4 y4 + u5 y5`) instead of one of six dependent FMAs: the one-pass sum is bound by latency,
/// and the split made it 8% faster.
#[inline(always)]
fn term32(a: f32, u: &[f32; MOTION_DIM], y: &[f32; MOTION_DIM]) -> f32 {
    let c1 = u[1].mul_add(y[1], u[0].mul_add(y[0], a));
    let c2 = u[3].mul_add(y[3], u[2] * y[2]);
    let c3 = u[5].mul_add(y[5], u[4] * y[4]);
    c1 + (c2 + c3)
}

/// Below this (relative to the largest weight, in nats) the one-pass f32 sum hands a query to
/// the two-pass one: its terms would come near the floor of [`exp_f32_one_pass`].
const ONE_PASS_FLOOR: f64 = -50.0;

/// `exp(x)` in f32 for the one-pass kernel sum, `x <= 0` up to rounding (a slightly positive
/// `x` is fine), clamped below at -80 (every term there is negligible; the clamp keeps `2^n`
/// normal): `x = n ln 2 + r`, `|r| <= ln2 / 2` (one fused multiply-add: the error of `ln 2` in
/// f32 costs at most 2e-7 relative at the clamp), a degree-4 minimax polynomial (relative error
/// 2.6e-6, fitted with Lawson's algorithm; a log score then errs by at most ~3e-6 nats, far
/// below any DE tolerance used here, and degree 5 cost 5% more time) and `2^n` added to the
/// exponent bits: with `t = x log2(e) + 1.5 * 2^23`, the low bits of `t` are `n`, so
/// `bits(t) << 23` is `n << 23`. Relative error below 3e-6 over `[-80, 0]` (tested).
#[inline(always)]
pub fn exp_f32_one_pass(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2: f32 = std::f32::consts::LN_2;
    let x = if x < -80.0 { -80.0 } else { x };
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let r = (-k).mul_add(LN2, x);
    let p = 0.041_458_607_f32
        .mul_add(r, 0.167_909_07)
        .mul_add(r, 0.500_043_6)
        .mul_add(r, 0.999_963_4)
        .mul_add(r, 0.999_999_3);
    f32::from_bits(p.to_bits().wrapping_add(t.to_bits() << 23))
}

/// Precomputed per-expert data for the score's inner loop.
///
/// With `Z_i` a selected motion divided by the bandwidth, `c` the mean of the `Z_i`, `u = zs - c`
/// the scaled, centred query and `Y_i = Z_i - c`, the kernel term is
/// `log w_i - |u - Y_i|^2 / 2 = a_i + u . Y_i - |u|^2 / 2` with `a_i = log w_i - |Y_i|^2 / 2`
/// precomputed: six fused multiply-adds per kernel (instead of 18 operations), and the
/// `-|u|^2 / 2` leaves the sum. Centring keeps `|Y_i|` and `|u|` at the scale of the distances,
/// so the cancellation costs at most a decimal digit (the scorer agrees with the direct formula
/// to 1e-12, tested).
#[derive(Debug, Clone)]
struct ExpertScorer {
    offset: FrameOffset,
    /// Centred scaled samples `Y_i`, one column per motion dimension (struct of arrays), sorted
    /// by decreasing log weight.
    cols: [Vec<f64>; MOTION_DIM],
    /// `a_i = log w_i - |Y_i|^2 / 2`, same order.
    a: Vec<f64>,
    /// `log w_i`, same order (for the cutoff).
    log_w: Vec<f64>,
    /// `cols` and `a` rounded to f32 (the [`Precision::F32`] path).
    cols32: [Vec<f32>; MOTION_DIM],
    a32: Vec<f32>,
    /// `a_i - log w_0` in f32 (the one-pass f32 path).
    a32s: Vec<f32>,
    inv_h: [f64; MOTION_DIM],
    /// Mean of the scaled samples.
    center: [f64; MOTION_DIM],
    norm: f64,
}

impl ExpertScorer {
    fn new(cond: &Conditional, l: &Isometry3<f64>) -> Self {
        let mut order: Vec<usize> = (0..cond.len()).collect();
        let lw = cond.log_weights();
        // A total order (ties by index), so the unstable sort gives the stable sort's result.
        order.sort_unstable_by(|a, b| lw[*b].total_cmp(&lw[*a]).then(a.cmp(b)));
        let s = cond.samples();
        let h = cond.bandwidth();
        let mut inv_h = [0.0; MOTION_DIM];
        for (a, b) in inv_h.iter_mut().zip(h) {
            *a = 1.0 / b;
        }
        let n = order.len().max(1) as f64;
        let center: [f64; MOTION_DIM] = std::array::from_fn(|j| {
            order
                .iter()
                .map(|&i| s[i * MOTION_DIM + j] * inv_h[j])
                .sum::<f64>()
                / n
        });
        let cols: [Vec<f64>; MOTION_DIM] = std::array::from_fn(|j| {
            order
                .iter()
                .map(|&i| s[i * MOTION_DIM + j] * inv_h[j] - center[j])
                .collect()
        });
        let log_w: Vec<f64> = order.iter().map(|&i| lw[i]).collect();
        let a: Vec<f64> = (0..order.len())
            .map(|k| {
                let q: f64 = cols.iter().map(|c| c[k] * c[k]).sum();
                log_w[k] - 0.5 * q
            })
            .collect();
        Self {
            offset: FrameOffset::new(l),
            cols32: std::array::from_fn(|j| cols[j].iter().map(|&v| v as f32).collect()),
            a32: a.iter().map(|&v| v as f32).collect(),
            a32s: a.iter().map(|&v| (v - log_w[0]) as f32).collect(),
            cols,
            a,
            log_w,
            inv_h,
            center,
            norm: -h.iter().map(|v| v.ln()).sum::<f64>() - 0.5 * MOTION_DIM as f64 * LN_2PI,
        }
    }

    /// The centred scaled query `u` of `x` (common frame) and `|u|^2 / 2`.
    #[inline]
    fn query(&self, x: &Motion) -> ([f64; MOTION_DIM], f64) {
        let z = self.offset.express_motion(x);
        let u: [f64; MOTION_DIM] = std::array::from_fn(|j| z[j] * self.inv_h[j] - self.center[j]);
        let half = 0.5 * u.iter().map(|v| v * v).sum::<f64>();
        (u, half)
    }

    /// `log p_e(log(L^-1 exp(x) L) | y_e)` for a group of `G` hypotheses.
    fn score_group<const G: usize>(&self, xs: &[Motion; G], precision: Precision) -> [f64; G] {
        let mut us = [[0.0; MOTION_DIM]; G];
        let mut half = [0.0; G];
        for g in 0..G {
            (us[g], half[g]) = self.query(&xs[g]);
        }
        let mut out = [0.0; G];
        match precision {
            Precision::F64 => {
                #[cfg(target_arch = "x86_64")]
                if simd::has_fast() {
                    simd::log_kernel_sums(self, &us, &half, &mut out);
                    return out.map(|v| v + self.norm);
                }
                self.log_kernel_sums(&us, &half, &mut out);
            }
            Precision::F32 => {
                #[cfg(target_arch = "x86_64")]
                if simd::has_fast() {
                    simd::log_kernel_sums_f32(self, &us, &half, &mut out);
                    return out.map(|v| v + self.norm);
                }
                self.log_kernel_sums_f32(&us, &half, &mut out);
            }
        }
        out.map(|v| v + self.norm)
    }

    /// `log p_e(log(L^-1 exp(x) L) | y_e)`.
    fn score(&self, x: &Motion) -> f64 {
        self.score_group::<1>(&[*x], Precision::F64)[0]
    }

    /// As [`ExpertScorer::log_kernel_sums`] in f32 (16 lanes per AVX-512 register instead of 8,
    /// a cheaper `exp`), in one pass: no buffer of terms and no search for their maximum.
    ///
    /// Every log kernel is at most `W0 = max_i log w_i` (the first weight), so with
    /// `x_i = log w_i - |u - Y_i|^2 / 2 - W0 = (a_i - W0) + u . Y_i - |u|^2 / 2 <= 0` the sum is
    /// `W0 + ln sum_i exp(x_i)` and each `exp(x_i)` is computed straight from the fused
    /// multiply-adds ([`exp_f32_one_pass`]). Block sums are accumulated in f64. A query whose
    /// kernels all lie more than [`ONE_PASS_FLOOR`] nats below `W0` (far from every sample,
    /// where `exp` would lose its precision) is recomputed with the two-pass algorithm
    /// ([`ExpertScorer::log_kernel_sums_f32_two_pass`]). The weight cutoff is that of the f64
    /// path, against the running sum. A query's arithmetic does not depend on its group.
    /// Absolute error of the log score below 1e-4 nats on the benchmark's data (tested against
    /// the f64 path: 1e-4 plus 1e-6 relative).
    #[inline(always)]
    fn log_kernel_sums_f32<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let us32: [[f32; MOTION_DIM]; G] = std::array::from_fn(|g| us[g].map(|v| v as f32));
        let h32: [f32; G] = half.map(|v| v as f32);
        let n = self.a32s.len();
        let w0 = self.log_w.first().copied().unwrap_or(f64::NEG_INFINITY);
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            // `ln s` is at least the largest term so far (relative to W0): stop once the block's
            // largest weight is KERNEL_CUTOFF below it, i.e. `s > exp(wb + cutoff)` (one `exp`
            // per block for the group instead of a `ln` per candidate).
            let thr = (self.log_w[start] - w0 + KERNEL_CUTOFF).exp();
            for g in 0..G {
                if !done[g] && s[g] > thr {
                    done[g] = true; // weights only decrease from here
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &self.a32s[start..end];
            let c: [&[f32]; MOTION_DIM] = std::array::from_fn(|j| &self.cols32[j][start..end]);
            let whole = len - len % LANES32;
            // Two queries at a time over the block (their coordinates stay in registers, and two
            // independent dependency chains per kernel keep the FMA pipes busy; the block's
            // columns, 14 KiB, stay in L1 for the group). A finished query of a pair is computed
            // along and discarded.
            for g0 in (0..G).step_by(2) {
                let g1 = (g0 + 1).min(G - 1);
                if done[g0] && done[g1] {
                    continue;
                }
                let (u0, u1) = (&us32[g0], &us32[g1]);
                let (h0, h1) = (h32[g0], h32[g1]);
                let mut acc0 = [0.0f32; LANES32];
                let mut acc1 = [0.0f32; LANES32];
                for b in (0..whole).step_by(LANES32) {
                    let a16 = &a[b..b + LANES32];
                    let y16: [&[f32]; MOTION_DIM] = c.map(|col| &col[b..b + LANES32]);
                    for l in 0..LANES32 {
                        let y = [
                            y16[0][l], y16[1][l], y16[2][l], y16[3][l], y16[4][l], y16[5][l],
                        ];
                        acc0[l] += exp_f32_one_pass(term32(a16[l] - h0, u0, &y));
                        acc1[l] += exp_f32_one_pass(term32(a16[l] - h1, u1, &y));
                    }
                }
                for (g, acc) in [(g0, acc0), (g1, acc1)] {
                    if done[g] || (g == g1 && g1 == g0) {
                        continue;
                    }
                    let mut tail = 0.0f64;
                    for k in whole..len {
                        let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                        tail += f64::from(exp_f32_one_pass(term32(a[k] - h32[g], &us32[g], &y)));
                    }
                    s[g] += acc.iter().map(|v| f64::from(*v)).sum::<f64>() + tail;
                }
            }
            start = end;
        }
        for g in 0..G {
            if s[g] > ONE_PASS_FLOOR.exp() {
                out[g] = w0 + s[g].ln();
            } else {
                let mut o = [0.0f64; 1];
                self.log_kernel_sums_f32_two_pass(&[us[g]], &[half[g]], &mut o);
                out[g] = o[0];
            }
        }
    }

    /// The two-pass f32 kernel sum: as [`ExpertScorer::log_kernel_sums`] with the terms, their
    /// maximum and the block sums in f32; the running sum and the result are f64. The centred
    /// query is rounded to f32 once. The fallback of [`ExpertScorer::log_kernel_sums_f32`].
    #[inline(always)]
    fn log_kernel_sums_f32_two_pass<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let us32: [[f32; MOTION_DIM]; G] = std::array::from_fn(|g| us[g].map(|v| v as f32));
        let mut m = [f32::NEG_INFINITY; G];
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut buf = [[0.0f32; SCORE_BLOCK]; G];
        let n = self.a32.len();
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            let w0 = self.log_w[start];
            for g in 0..G {
                if !done[g] && w0 < (f64::from(m[g]) - half[g]) - KERNEL_CUTOFF {
                    done[g] = true;
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &self.a32[start..end];
            let c: [&[f32]; MOTION_DIM] = std::array::from_fn(|j| &self.cols32[j][start..end]);
            // One pass over the block: each column value is loaded once for the G queries, the
            // terms stay in registers (the loop vectorises over the kernels).
            let c: [&[f32]; MOTION_DIM] = c.map(|col| &col[..len]);
            let mut rows = buf.each_mut().map(|r| &mut r[..len]);
            for k in 0..len {
                let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                for (row, u) in rows.iter_mut().zip(&us32) {
                    let mut t = a[k];
                    for j in 0..MOTION_DIM {
                        t = u[j].mul_add(y[j], t);
                    }
                    row[k] = t;
                }
            }
            for g in 0..G {
                if done[g] {
                    continue;
                }
                let t = &buf[g][..len];
                let bm = lanes_max::<f32, LANES32>(t, f32::NEG_INFINITY);
                if bm > m[g] {
                    if m[g] > f32::NEG_INFINITY {
                        s[g] *= exp_nonpositive(f64::from(m[g]) - f64::from(bm));
                    }
                    m[g] = bm;
                }
                s[g] += lanes_exp_sum_f32(t, m[g]);
            }
            start = end;
        }
        for g in 0..G {
            out[g] = (f64::from(m[g]) + s[g].ln()) - half[g];
        }
    }

    /// `log sum_i exp(log w_i - |u_g - Y_i|^2 / 2)` for each centred scaled query `u_g`.
    ///
    /// Blocks of [`SCORE_BLOCK`] kernels: the terms `a_i + u . Y_i` of a block are computed into
    /// a stack buffer (each column value loaded once for the `G` queries), each query's running
    /// maximum is updated once per block, and the block's `exp`s are summed with
    /// [`exp_nonpositive`]. Weights decrease along the samples, so once a block's largest weight
    /// is [`KERNEL_CUTOFF`] nats below a query's running maximum no later kernel can matter to it
    /// and it stops accumulating (the group stops when every query has). No allocation; the order
    /// of the sums is fixed per query, so the result depends neither on the thread nor on the
    /// other queries of the group.
    #[inline(always)]
    fn log_kernel_sums<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let mut m = [f64::NEG_INFINITY; G];
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut buf = [[0.0f64; SCORE_BLOCK]; G];
        let n = self.a.len();
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            let w0 = self.log_w[start];
            for g in 0..G {
                // `m - half` is the largest true term so far.
                if !done[g] && w0 < (m[g] - half[g]) - KERNEL_CUTOFF {
                    done[g] = true; // weights only decrease from here
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &self.a[start..end];
            let c: [&[f64]; MOTION_DIM] = std::array::from_fn(|j| &self.cols[j][start..end]);
            // One pass over the block: each column value is loaded once for the G queries, the
            // terms stay in registers (the loop vectorises over the kernels).
            let c: [&[f64]; MOTION_DIM] = c.map(|col| &col[..len]);
            let mut rows = buf.each_mut().map(|r| &mut r[..len]);
            for k in 0..len {
                let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                for (row, u) in rows.iter_mut().zip(us) {
                    let mut t = a[k];
                    for j in 0..MOTION_DIM {
                        t = u[j].mul_add(y[j], t);
                    }
                    row[k] = t;
                }
            }
            for g in 0..G {
                if done[g] {
                    continue;
                }
                let t = &buf[g][..len];
                let bm = lanes_max::<f64, LANES>(t, f64::NEG_INFINITY);
                if bm > m[g] {
                    if m[g] > f64::NEG_INFINITY {
                        s[g] *= exp_nonpositive(m[g] - bm);
                    }
                    m[g] = bm;
                }
                s[g] += lanes_exp_sum(t, m[g]);
            }
            start = end;
        }
        for g in 0..G {
            out[g] = (m[g] + s[g].ln()) - half[g];
        }
    }
}

/// The kernel sums compiled for AVX2+FMA / AVX-512F (4- / 8-wide f64) and chosen at run time. The
/// instructions are the same IEEE operations in the same order as the portable path (every
/// multiply-add is an explicit, exactly rounded `mul_add`; no other contraction), so every path
/// gives bit-identical scores; only the speed differs.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    use super::{ExpertScorer, MOTION_DIM};

    /// True when the CPU has AVX2 and FMA (the checks are cached by the standard library).
    #[inline]
    pub(super) fn has_fast() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    #[target_feature(enable = "avx2,fma")]
    fn sums_avx2<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums(us, half, out);
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn sums_avx512<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums(us, half, out);
    }

    #[target_feature(enable = "avx2,fma")]
    fn sums32_avx2<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums_f32(us, half, out);
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn sums32_avx512<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums_f32(us, half, out);
    }

    /// [`ExpertScorer::log_kernel_sums_f32`] with AVX-512F or AVX2 enabled; call only when
    /// [`has_fast`] is true.
    pub(super) fn log_kernel_sums_f32<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        debug_assert!(has_fast());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: as in `log_kernel_sums`.
            return unsafe { sums32_avx512(s, us, half, out) };
        }
        // SAFETY: as in `log_kernel_sums`.
        unsafe { sums32_avx2(s, us, half, out) }
    }

    /// [`ExpertScorer::log_kernel_sums`] with AVX-512F or AVX2 enabled; call only when
    /// [`has_fast`] is true.
    pub(super) fn log_kernel_sums<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        debug_assert!(has_fast());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 and FMA by every caller (`has_fast`).
            return unsafe { sums_avx512(s, us, half, out) };
        }
        // SAFETY: as above; every caller checks `has_fast()` first.
        unsafe { sums_avx2(s, us, half, out) }
    }
}

/// The experts' conditionals for one prediction step, ready to score hypotheses.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Every expert's conditional (without samples for an expert that abstains).
    conds: Vec<Conditional>,
    offsets: Vec<Isometry3<f64>>,
    /// The scorers of the experts whose conditional has samples, in expert order.
    scorers: Vec<ExpertScorer>,
}

impl Prepared {
    /// Sum of the contributing experts' conditional log densities at `x` (common frame).
    pub fn score(&self, x: &Motion) -> f64 {
        self.scorers.iter().fold(0.0, |acc, s| acc + s.score(x))
    }

    /// Scores of the hypotheses `xs` (row-major, `n x 6`, common frame) into `out` (`n`), in
    /// parallel over groups of [`SCORE_GROUP`]; bit-identical to [`Prepared::score`] for each
    /// row, whatever the thread count.
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_batch(&self, xs: &[f64], out: &mut [f64]) {
        self.score_batch_with(xs, out, Precision::F64);
    }

    /// As [`Prepared::score_batch`] in the given precision ([`Precision::F32`]: within 1e-4
    /// nats plus 1e-6 relative of the f64 scores; still the same bits for every thread count).
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_batch_with(&self, xs: &[f64], out: &mut [f64], precision: Precision) {
        assert_eq!(xs.len(), MOTION_DIM * out.len(), "score_batch: xs is n x 6");
        xs.par_chunks(MOTION_DIM * SCORE_GROUP)
            .zip(out.par_chunks_mut(SCORE_GROUP))
            .for_each(|(x, o)| self.score_serial(x, o, precision));
    }

    /// As [`Prepared::score_batch_with`] on the calling thread (groups of [`SCORE_GROUP`]).
    ///
    /// # Panics
    /// If `xs.len() != 6 * out.len()`.
    pub fn score_serial(&self, xs: &[f64], out: &mut [f64], precision: Precision) {
        assert_eq!(
            xs.len(),
            MOTION_DIM * out.len(),
            "score_serial: xs is n x 6"
        );
        for (x, o) in xs
            .chunks(MOTION_DIM * SCORE_GROUP)
            .zip(out.chunks_mut(SCORE_GROUP))
        {
            // A short last group is padded with its last row (the padding is discarded).
            let k = o.len();
            let group: [Motion; SCORE_GROUP] = std::array::from_fn(|g| {
                let r = g.min(k - 1) * MOTION_DIM;
                std::array::from_fn(|j| x[r + j])
            });
            let mut acc = [0.0f64; SCORE_GROUP];
            for s in &self.scorers {
                let v = s.score_group(&group, precision);
                for g in 0..SCORE_GROUP {
                    acc[g] += v[g];
                }
            }
            o.copy_from_slice(&acc[..k]);
        }
    }

    /// Which experts had no sample within `d_max`.
    pub fn empty(&self) -> Vec<bool> {
        self.conds.iter().map(Conditional::is_empty_match).collect()
    }

    /// How many samples each expert's conditional holds (0 for a skipped expert).
    pub fn n_selected(&self) -> Vec<usize> {
        self.conds.iter().map(Conditional::len).collect()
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
    /// Differential evolution.
    pub optimise_s: f64,
}

/// Candidates per parallel DE task: two tasks per thread of the current pool (whole groups of
/// [`SCORE_GROUP`]). Fewer, larger tasks cut rayon's per-generation scheduling (a generation is
/// only ~20 us of work); two per thread still let a thread that ran late hand one over. The
/// results do not depend on it.
fn de_chunk(popsize: usize) -> usize {
    let tasks = 2 * rayon::current_num_threads().max(1);
    popsize.div_ceil(tasks).div_ceil(SCORE_GROUP).max(1) * SCORE_GROUP
}

/// Largest difference between an f32 and the f64 log score that [`modes_rescored`] allows for:
/// ten times the f32 objective's tested error bound (`1e-4 + 1e-6 |score|` nats, for scores up
/// to 100 nats in size), so the modes it picks are those that rescoring every candidate would
/// pick. It must stay small: a converged population lies within a few hundredths of a nat.
const F32_SCORE_SLACK: f64 = 2e-3;

/// Up to `n_modes` distinct modes among the candidates `idx` (rows of `all`, scores `score`):
/// by decreasing score (ties by row), each at least `mode_separation` bandwidths from those
/// already taken.
fn pick_modes(
    all: &[f64],
    score: &[f64],
    idx: &[usize],
    scale: &[f64; MOTION_DIM],
    opts: &PredictOptions,
) -> (Vec<Motion>, Vec<f64>) {
    let mut order = idx.to_vec();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
    let sep2 = opts.mode_separation * opts.mode_separation;
    let mut modes: Vec<Motion> = Vec::new();
    let mut mode_scores = Vec::new();
    for i in order {
        if modes.len() == opts.n_modes {
            break;
        }
        let m: Motion = std::array::from_fn(|j| all[i * MOTION_DIM + j]);
        let distinct = modes.iter().all(|o| {
            let d2: f64 = (0..MOTION_DIM)
                .map(|j| ((m[j] - o[j]) / scale[j]).powi(2))
                .sum();
            d2 > sep2
        });
        if distinct {
            modes.push(m);
            mode_scores.push(score[i]);
        }
    }
    (modes, mode_scores)
}

/// [`pick_modes`] with f64 scores, rescoring only the candidates that can matter: the best by
/// their f32 score, doubling the number until every candidate left out scores (f32, plus
/// [`F32_SCORE_SLACK`]) below the last mode taken. The result is that of rescoring all of them;
/// a step rescores ~16 of its 180 candidates instead of all (0.2 ms at 2 x 1024 kernels).
fn modes_rescored(
    prep: &Prepared,
    all: &[f64],
    fun32: &[f64],
    scale: &[f64; MOTION_DIM],
    opts: &PredictOptions,
) -> (Vec<Motion>, Vec<f64>) {
    let n = fun32.len();
    let mut by32: Vec<usize> = (0..n).collect();
    by32.sort_by(|&a, &b| fun32[b].total_cmp(&fun32[a]).then(a.cmp(&b)));
    let mut exact = vec![f64::NEG_INFINITY; n];
    let mut done = 0;
    let mut k = (2 * opts.n_modes).max(16).min(n);
    loop {
        let todo: Vec<usize> = by32[done..k]
            .iter()
            .copied()
            .filter(|&i| fun32[i] > f64::NEG_INFINITY)
            .collect();
        let xs: Vec<f64> = todo
            .iter()
            .flat_map(|&i| all[i * MOTION_DIM..(i + 1) * MOTION_DIM].iter().copied())
            .collect();
        let mut out = vec![0.0; todo.len()];
        prep.score_batch(&xs, &mut out);
        for (&i, v) in todo.iter().zip(out) {
            exact[i] = v; // DE's NaNs (+inf) stay -inf
        }
        done = k;
        let picked = pick_modes(all, &exact, &by32[..k], scale, opts);
        let last = picked.1.last().copied().unwrap_or(f64::NEG_INFINITY);
        let rest_best = by32.get(k).map_or(f64::NEG_INFINITY, |&i| fun32[i]);
        if k == n || (picked.0.len() == opts.n_modes && rest_best + F32_SCORE_SLACK < last) {
            return picked;
        }
        k = (2 * k).min(n);
    }
}

/// A product of experts.
#[derive(Debug, Clone)]
pub struct ProductOfExperts {
    experts: Vec<Expert>,
}

impl ProductOfExperts {
    /// # Errors
    /// [`PoeError::NoExperts`].
    pub fn new(experts: Vec<Expert>) -> Result<Self, PoeError> {
        if experts.is_empty() {
            return Err(PoeError::NoExperts);
        }
        Ok(Self { experts })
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

    /// Computes every expert's conditional for one step.
    ///
    /// # Errors
    /// [`PoeError::CountMismatch`], [`PoeError::Kde`], [`PoeError::EmptyConditional`] (policy
    /// `Error`), [`PoeError::AllExpertsEmpty`] (policy `Skip`, every expert empty).
    pub fn prepare(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        cond: &CondOptions,
    ) -> Result<Prepared, PoeError> {
        let fallback = cond.fallback;
        let e = self.experts.len();
        for (what, got) in [("ys", ys.len()), ("offsets", offsets.len())] {
            if got != e {
                return Err(PoeError::CountMismatch {
                    what,
                    expected: e,
                    got,
                });
            }
        }
        cond.d_max.check(e)?;
        if cond.max_samples == Some(0) {
            return Err(PoeError::Option(
                "max_samples: expected at least 1, got 0".into(),
            ));
        }
        let kfb = match fallback {
            EmptyPolicy::Nearest(k) => Fallback::Nearest(k),
            EmptyPolicy::Skip | EmptyPolicy::Error => Fallback::Empty,
        };
        // The experts' conditionals and scorers, in parallel (one task each).
        let built: Vec<Result<(Conditional, Option<ExpertScorer>), PoeError>> = self
            .experts
            .par_iter()
            .zip(ys)
            .zip(offsets)
            .enumerate()
            .map(|(i, ((ex, y), l))| {
                let (d_max, cap) = (cond.d_max.get(i), cond.max_samples);
                let c = if cond.use_index {
                    ex.kde
                        .conditional_indexed(y, &ex.cond_dims, d_max, kfb, cap)
                } else {
                    ex.kde.conditional_capped(y, &ex.cond_dims, d_max, kfb, cap)
                }
                .map_err(|source| PoeError::Kde { expert: i, source })?;
                let scorer = (!c.is_empty()).then(|| ExpertScorer::new(&c, l));
                Ok((c, scorer))
            })
            .collect();
        let mut conds = Vec::with_capacity(e);
        let mut scorers = Vec::new();
        for (i, b) in built.into_iter().enumerate() {
            let (c, scorer) = b?;
            match scorer {
                None if fallback == EmptyPolicy::Error => {
                    return Err(PoeError::EmptyConditional { expert: i });
                }
                None => {}
                Some(sc) => scorers.push(sc),
            }
            conds.push(c);
        }
        if scorers.is_empty() {
            return Err(PoeError::AllExpertsEmpty);
        }
        Ok(Prepared {
            conds,
            offsets: offsets.to_vec(),
            scorers,
        })
    }

    /// Log scores of the hypotheses `xs` (common frame), one per motion.
    ///
    /// # Errors
    /// As [`ProductOfExperts::prepare`].
    pub fn log_score(
        &self,
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        xs: &[Motion],
        cond: &CondOptions,
    ) -> Result<Vec<f64>, PoeError> {
        let p = self.prepare(ys, offsets, cond)?;
        let flat: Vec<f64> = xs.iter().flatten().copied().collect();
        let mut out = vec![0.0; xs.len()];
        p.score_batch(&flat, &mut out);
        Ok(out)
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
        let t0 = Instant::now();
        if opts.n_modes == 0 {
            return Err(PoeError::Option(
                "n_modes: expected at least 1, got 0".into(),
            ));
        }
        for (name, v) in [
            ("bounds_margin", opts.bounds_margin),
            ("mode_separation", opts.mode_separation),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(PoeError::Option(format!(
                    "{name}: expected a finite number >= 0, got {v}"
                )));
            }
        }
        let prep = self.prepare(ys, offsets, &opts.cond())?;

        // Per-group scale: the largest bandwidth over contributing experts, translation and
        // rotation separately (frames rotate the axes within a group, never across).
        let mut scale = [0.0f64; MOTION_DIM];
        for c in prep.conds.iter().filter(|c| !c.is_empty()) {
            let h = c.bandwidth();
            let ht = h[..3].iter().copied().fold(0.0, f64::max);
            let hr = h[3..].iter().copied().fold(0.0, f64::max);
            for j in 0..3 {
                scale[j] = scale[j].max(ht);
                scale[j + 3] = scale[j + 3].max(hr);
            }
        }

        // Seeds and bounds from the selected samples, mapped to the common frame.
        let active: Vec<usize> = (0..prep.conds.len())
            .filter(|&i| !prep.conds[i].is_empty())
            .collect();
        let per = opts.popsize / active.len();
        let extra = opts.popsize % active.len();
        // Per expert, in parallel: the box of its selected samples in the common frame (itself
        // in parallel over blocks; min / max merge in any order) and its seeds (the heaviest
        // sample, then draws from its own ChaCha stream, so the seeds do not depend on the
        // thread count).
        const BOX_BLOCK: usize = 256;
        type Box6 = ([f64; MOTION_DIM], [f64; MOTION_DIM]);
        let merge = |a: Box6, b: Box6| -> Box6 {
            (
                std::array::from_fn(|j| a.0[j].min(b.0[j])),
                std::array::from_fn(|j| a.1[j].max(b.1[j])),
            )
        };
        let empty_box: Box6 = ([f64::INFINITY; MOTION_DIM], [f64::NEG_INFINITY; MOTION_DIM]);
        let parts: Vec<Result<(Box6, Vec<f64>), PoeError>> = active
            .par_iter()
            .enumerate()
            .map(|(k, &i)| {
                let c = &prep.conds[i];
                let back = FrameOffset::new(&prep.offsets[i].inverse());
                let to_common = |z: &[f64]| back.express_motion(&std::array::from_fn(|j| z[j]));
                let n = per + usize::from(k < extra);
                let (bx, seeds) = rayon::join(
                    || {
                        c.samples()
                            .par_chunks(BOX_BLOCK * MOTION_DIM)
                            .map(|rows| {
                                rows.chunks_exact(MOTION_DIM)
                                    .fold(empty_box, |(lo, hi), z| {
                                        let x = to_common(z);
                                        merge((lo, hi), (x, x))
                                    })
                            })
                            .reduce(|| empty_box, merge)
                    },
                    || -> Result<Vec<f64>, PoeError> {
                        let mut seeds = Vec::with_capacity(n * MOTION_DIM);
                        if n == 0 {
                            return Ok(seeds);
                        }
                        let lw = c.log_weights();
                        let best = (0..c.len()).fold(0, |b, t| if lw[t] > lw[b] { t } else { b });
                        seeds.extend(to_common(
                            &c.samples()[best * MOTION_DIM..(best + 1) * MOTION_DIM],
                        ));
                        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
                        rng.set_stream(k as u64);
                        let draws = c
                            .sample_with(n - 1, &mut rng)
                            .map_err(|source| PoeError::Kde { expert: i, source })?;
                        for z in draws.chunks_exact(MOTION_DIM) {
                            seeds.extend(to_common(z));
                        }
                        Ok(seeds)
                    },
                );
                Ok((bx, seeds?))
            })
            .collect();
        let mut bx = empty_box;
        let mut seeds: Vec<f64> = Vec::with_capacity(opts.popsize * MOTION_DIM);
        for part in parts {
            let (b, s) = part?;
            bx = merge(bx, b);
            seeds.extend(s);
        }
        let (lo, hi) = bx;
        let bounds: Vec<(f64, f64)> = (0..MOTION_DIM)
            .map(|j| {
                let m = opts.bounds_margin * scale[j];
                let (mut a, mut b) = (lo[j] - m, hi[j] + m);
                if j >= 3 {
                    a = a.max(-PI);
                    b = b.min(PI);
                }
                (a, b.max(a))
            })
            .collect();

        let t1 = Instant::now();
        let de_opts = DeOptions {
            popsize: opts.popsize,
            max_generations: opts.max_generations,
            tol: opts.tol,
            seed: opts.seed ^ 0x9E37_79B9_7F4A_7C15,
            strategy: opts.strategy,
            mutation: opts.mutation,
            recombination: opts.recombination,
            init: Some(seeds),
        };
        // Trials are built and scored in parallel, a group of candidates per task.
        let res = de_opt::minimize_par(
            |xs: &[f64], out: &mut [f64]| {
                prep.score_serial(xs, out, opts.precision);
                for v in out.iter_mut() {
                    *v = -*v;
                }
                Ok(())
            },
            &bounds,
            &de_opts,
            de_chunk(opts.popsize),
        )?;

        let t2 = Instant::now();
        // Distinct modes from the final population and the seeds, best first.
        let all: Vec<f64> = res
            .population
            .iter()
            .chain(&res.init_population)
            .copied()
            .collect();
        let fun: Vec<f64> = res
            .population_fun
            .iter()
            .chain(&res.init_fun)
            .map(|f| -f)
            .collect();
        let (modes, mode_scores) = if opts.precision == Precision::F64 {
            pick_modes(
                &all,
                &fun,
                &(0..fun.len()).collect::<Vec<_>>(),
                &scale,
                opts,
            )
        } else {
            modes_rescored(&prep, &all, &fun, &scale, opts)
        };
        let prediction = Prediction {
            motion: modes[0],
            log_score: mode_scores[0],
            nfev: res.nfev,
            nit: res.nit,
            converged: res.converged,
            modes,
            mode_scores,
            empty: prep.empty(),
            n_selected: prep.n_selected(),
            n_within: prep.conds.iter().map(Conditional::n_within).collect(),
            dropped_mass: prep.conds.iter().map(Conditional::dropped_mass).collect(),
            stats_exact: prep.conds.iter().map(Conditional::stats_exact).collect(),
            bounds,
        };
        let timings = Timings {
            conditional_s: (t1 - t0).as_secs_f64(),
            optimise_s: (t2 - t1).as_secs_f64(),
        };
        Ok((prediction, timings))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kde_from(rows: &[f64], dim: usize) -> Arc<KernelDensity> {
        Arc::new(KernelDensity::new(rows, dim, kde::BandwidthRule::Silverman).expect("kde"))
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

    #[test]
    fn lazy_rescoring_picks_what_full_rescoring_picks() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let rows: Vec<f64> = (0..8 * 4000)
            .map(|_| 0.3 * kde::standard_normal(&mut rng))
            .collect();
        let k = kde_from(&rows, 8);
        let poe = ProductOfExperts::from_parts(vec![k.clone(), k], vec![vec![0, 1], vec![1, 0]])
            .expect("poe");
        let offsets = [
            Isometry3::identity(),
            se3::exp(&[0.1, 0.0, 0.2, 0.3, -0.2, 0.4]),
        ];
        let prep = poe
            .prepare(
                &[vec![0.1, 0.0], vec![0.0, 0.1]],
                &offsets,
                &CondOptions::default(),
            )
            .expect("prepare");
        for trial in 0..20u64 {
            // Clustered candidates (many near-ties), some of them invalid (-inf).
            let n = 180;
            let all: Vec<f64> = (0..n * MOTION_DIM)
                .map(|i| {
                    0.05 * ((i as u64 * 7 + trial) % 11) as f64
                        + 0.01 * kde::standard_normal(&mut rng)
                })
                .collect();
            let mut f32s = vec![0.0; n];
            prep.score_batch_with(&all, &mut f32s, Precision::F32);
            let mut f64s = vec![0.0; n];
            prep.score_batch(&all, &mut f64s);
            for i in (0..n).step_by(17) {
                f32s[i] = f64::NEG_INFINITY;
                f64s[i] = f64::NEG_INFINITY;
            }
            let scale = [0.05, 0.05, 0.05, 0.1, 0.1, 0.1];
            for n_modes in [1, 3, 8, 200] {
                let opts = PredictOptions {
                    n_modes,
                    mode_separation: (trial % 3) as f64,
                    ..PredictOptions::default()
                };
                let idx: Vec<usize> = (0..n).collect();
                let want = pick_modes(&all, &f64s, &idx, &scale, &opts);
                let got = modes_rescored(&prep, &all, &f32s, &scale, &opts);
                assert_eq!(want, got, "trial {trial}, {n_modes} modes");
            }
        }
    }

    #[test]
    fn one_pass_exp_is_accurate() {
        for i in 0..=400_000 {
            let x = -80.0 * (i as f32 / 400_000.0);
            let want = f64::from(x).exp();
            let got = f64::from(exp_f32_one_pass(x));
            assert!((got - want).abs() <= 3e-6 * want, "{x}: {got} vs {want}");
        }
        assert!((exp_f32_one_pass(1e-4) - 1.0001).abs() < 1e-6);
        assert_eq!(exp_f32_one_pass(-1e3), exp_f32_one_pass(-80.0));
        assert_eq!(exp_f32_one_pass(f32::NEG_INFINITY), exp_f32_one_pass(-80.0));
    }

    #[test]
    fn fast_exp_is_accurate() {
        for i in 0..=200_000 {
            let x = -745.0 * (i as f64 / 200_000.0).powi(3);
            let want = x.max(-708.0).exp();
            let got = exp_nonpositive(x);
            assert!((got - want).abs() <= 1e-14 * want, "{x}: {got} vs {want}");
        }
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_path_is_bit_identical() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let rows: Vec<f64> = (0..7 * 3000)
            .map(|_| kde::standard_normal(&mut rng))
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.2], &[0], 20.0, Fallback::Empty)
            .expect("cond");
        let s = ExpertScorer::new(&c, &Isometry3::identity());
        if !simd::has_fast() {
            return;
        }
        for t in 0..50 {
            let x: Motion = std::array::from_fn(|j| 0.1 * (t as f64 - 25.0) * (j as f64 - 2.0));
            let (u, half) = s.query(&x);
            let mut a = [0.0; 1];
            let mut b = [0.0; 1];
            s.log_kernel_sums(&[u], &[half], &mut a);
            simd::log_kernel_sums(&s, &[u], &[half], &mut b);
            assert_eq!(a[0].to_bits(), b[0].to_bits(), "{} vs {}", a[0], b[0]);
        }
    }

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

    #[test]
    fn scorer_matches_conditional_density() {
        // 7-D joint with varied data; the fast scorer (cutoff, frame offset) must agree with the
        // plain conditional log density of the re-expressed motion.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let rows: Vec<f64> = (0..7 * 300)
            .map(|_| kde::standard_normal(&mut rng) * 0.3)
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.1], &[0], 50.0, Fallback::Empty)
            .expect("cond");
        let l = se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]);
        let s = ExpertScorer::new(&c, &l);
        for t in 0..20 {
            let x: Motion = std::array::from_fn(|j| 0.05 * (t as f64) * ((j as f64) - 2.5) / 3.0);
            let z = se3::express_motion(&x, &l);
            let want = c.log_density_one(&z);
            let got = s.score(&x);
            assert!(
                (got - want).abs() < 1e-10 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
    }
    #[test]
    fn fast_exp_f32_is_accurate() {
        for i in 0..=200_000 {
            let x = -90.0 * (i as f64 / 200_000.0).powi(2);
            let want = x.max(-87.0).exp();
            let got = f64::from(exp_nonpositive_f32(x as f32));
            let want32 = f64::from((x as f32).max(-87.0)).exp();
            assert!(
                (got - want32).abs() <= 3e-7 * want32,
                "{x}: {got} vs {want32} ({want})"
            );
        }
        assert_eq!(exp_nonpositive_f32(0.0), 1.0);
    }

    /// A conditional over varied 7-D data and its scorer in a rotated, shifted frame.
    fn varied_scorer(n: usize, seed: u64) -> (Conditional, Isometry3<f64>, ExpertScorer) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<f64> = (0..7 * n)
            .map(|i| kde::standard_normal(&mut rng) * (0.05 + 0.1 * (i % 7) as f64))
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.05], &[0], 50.0, Fallback::Empty)
            .expect("cond");
        let l = se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]);
        let s = ExpertScorer::new(&c, &l);
        (c, l, s)
    }

    #[test]
    fn groups_and_precisions_agree() {
        let (c, l, s) = varied_scorer(2000, 11);
        let xs: Vec<Motion> = (0..37)
            .map(|t| std::array::from_fn(|j| 0.03 * (t as f64 - 18.0) * ((j as f64) - 2.5) / 3.0))
            .collect();
        for chunk in xs.chunks(SCORE_GROUP) {
            if chunk.len() < SCORE_GROUP {
                break;
            }
            let group: [Motion; SCORE_GROUP] = std::array::from_fn(|g| chunk[g]);
            let g64 = s.score_group(&group, Precision::F64);
            let g32 = s.score_group(&group, Precision::F32);
            for (g, x) in chunk.iter().enumerate() {
                // A query's bits do not depend on its group.
                assert_eq!(g64[g].to_bits(), s.score(x).to_bits());
                let want = c.log_density_one(&se3::express_motion(x, &l));
                assert!(
                    (g64[g] - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "{} vs {want}",
                    g64[g]
                );
                assert!(
                    (g32[g] - want).abs() <= 1e-4 + 1e-6 * want.abs(),
                    "{} vs {want}",
                    g32[g]
                );
            }
        }
    }
}
