//! Memory-based kernel densities with diagonal Gaussian kernels and their conditionals
//! (Kopicki et al., eqs. 8-14).
//!
//! A [`KernelDensity`] stores its N x D joint samples column by column (struct of arrays), so the
//! scans that dominate the cost (distances over a subset of dimensions) run over contiguous memory,
//! and [`KernelDensity::add`] appends without rebuilding anything. Kernel `j` is a Gaussian whose
//! standard deviation is the bandwidth `h_j`.
//!
//! Every density is computed in log space with log-sum-exp: a product of 18 kernels underflows f64
//! long before it stops mattering.
//!
//! Note on eq. 10 of the paper: it writes the kernel as `exp(-(x)^2 / h^2) / (sqrt(2 pi) h)`, which
//! is not normalised. We use the real Gaussian `exp(-x^2 / (2 h^2)) / (sqrt(2 pi) h)`, consistent
//! with eqs. 8, 13 and 14.

mod index;

use std::sync::{Arc, Mutex};

pub use index::{CondIndex, LEAF as INDEX_LEAF, MIN_INDEXED};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Smallest bandwidth a rule of thumb may produce. Constant columns (planar motion: z, roll,
/// pitch all zero) have zero variance and would give h = 0 and an infinite density; a micrometre
/// / microradian is below any resolution the pushing data has, so it keeps such a column sharp
/// without dividing by zero. User-supplied bandwidths must be positive but are not floored.
pub const MIN_BANDWIDTH: f64 = 1e-6;

/// Default maximum squared Mahalanobis distance for the conditional (eq. 11). A sample at
/// `d = 50` has weight `exp(-25) ~ 1e-11` relative to an exact match, so samples beyond it are
/// negligible whenever a close sample exists.
pub const DEFAULT_D_MAX: f64 = 50.0;

/// Default number of samples the `Nearest` fallback keeps: enough for a smooth density over the
/// six motion dimensions (a handful per dimension), few enough to stay local. The NumPy
/// reference uses the same value.
pub const DEFAULT_K_NEAREST: usize = 32;

/// Chunk length for parallel scans over samples: large enough to amortise rayon's task overhead.
const SCAN_CHUNK: usize = 4096;

/// Samples per block of the conditional's scan: the partial distances (2 KiB) stay in L1.
const BLOCK: usize = 256;

/// Conditioning columns between two early-exit checks of a block: a check costs about as much as
/// one column, so checking every fourth keeps the overhead near 25% of a column.
const EXIT_STRIDE: usize = 4;

/// Blocks per parallel task (16 K samples): enough work to amortise rayon's scheduling.
const BLOCKS_PER_TASK: usize = 64;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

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

fn check_finite(what: &'static str, v: &[f64]) -> Result<(), KdeError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(KdeError::NonFinite {
            what,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

/// `log(sum(exp(v)))`, `-inf` for an empty slice; the sum through [`exp_nonpositive`]
/// (relative error below 1e-14), vectorised where the CPU allows (same bits everywhere).
pub fn logsumexp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + sum_exp_below(v, m).ln()
}

/// `sum_k exp(v_k - m)` for `v_k <= m` ([`lanes_exp_sum`] on the fastest path of this CPU).
pub fn sum_exp_below(v: &[f64], m: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if simd::has_fma() {
        return simd::sum_exp_below(v, m);
    }
    lanes_exp_sum(v, m)
}

/// Independent accumulators of the blocked reductions: a float sum in one accumulator is a
/// serial dependency chain the compiler must not reorder (and so cannot vectorise); fixed lanes
/// summed in a fixed order keep the result identical on every run and path.
pub const LANES: usize = 8;

/// `exp(x)` for `x <= 0` (clamped below at -708, where `exp` leaves the normal range), without a
/// libm call so that the kernel loop vectorises. Range reduction `x = k ln 2 + r`, `|r| <= ln2 / 2`,
/// then a degree-11 Taylor polynomial (truncation error `|r|^12 / 12! < 7e-15`) in fused
/// multiply-adds; the relative error is below 1e-14 (tested), far below the 1e-9 the tests hold
/// the densities to. `mul_add` is exactly rounded everywhere (hardware FMA on the SIMD paths,
/// a correctly rounded software `fma` otherwise), so every path gives the same bits.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split in two (fdlibm): LN2_HI has 11 trailing zero bits, so k * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    let x = x.clamp(-708.0, 0.0);
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let n = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i64;
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x));
    let mut p: f64 = 1.0 / 39_916_800.0;
    for c in [
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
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
    p * f64::from_bits(((n + 1023) as u64) << 52)
}

/// `sum_k exp(t_k - m)` for `t_k <= m`, in [`LANES`] fixed accumulators with
/// [`exp_nonpositive`]: vectorises when inlined into code compiled for AVX2 / AVX-512, and
/// gives the same bits on every path.
#[inline(always)]
pub fn lanes_exp_sum(t: &[f64], m: f64) -> f64 {
    let mut acc = [0.0f64; LANES];
    let mut chunks = t.chunks_exact(LANES);
    for c in &mut chunks {
        for k in 0..LANES {
            acc[k] += exp_nonpositive(c[k] - m);
        }
    }
    let mut tail = 0.0;
    for &v in chunks.remainder() {
        tail += exp_nonpositive(v - m);
    }
    acc.iter().sum::<f64>() + tail
}

/// Uniform draw in `[0, 1)` with 53 random bits.
pub fn uniform01<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal draw (Box-Muller; one of the pair is discarded to keep the stream simple).
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1 = 1.0 - uniform01(rng); // (0, 1]
    let u2 = uniform01(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A joint sample set with diagonal Gaussian kernels.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelDensity {
    dim: usize,
    n: usize,
    /// `cols[j][i]` is dimension j of sample i.
    cols: Vec<Vec<f64>>,
    rule: BandwidthRule,
    h: Vec<f64>,
    indexes: IndexCache,
}

/// The [`CondIndex`]es built so far, one per set of conditioning dims. [`KernelDensity::add`]
/// only appends, so an index stays valid: the samples added since its build are scanned as a
/// tail, until there are more than a quarter as many as it holds and it is rebuilt. A cache, so
/// it takes no part in equality, and clones share its indexes.
#[derive(Default)]
struct IndexCache(Mutex<Vec<Arc<CondIndex>>>);

impl IndexCache {
    fn get(&self, kde: &KernelDensity, dims: &[usize]) -> Arc<CondIndex> {
        let mut v = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let found = v.iter().position(|ix| ix.dims() == dims);
        if let Some(k) = found {
            if !v[k].is_stale(kde.n) {
                return v[k].clone();
            }
            v.swap_remove(k);
        }
        let ix = Arc::new(CondIndex::build(kde, dims));
        v.push(ix.clone());
        ix
    }
}

impl Clone for IndexCache {
    fn clone(&self) -> Self {
        let v = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Self(Mutex::new(v.clone()))
    }
}

impl PartialEq for IndexCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for IndexCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.lock().map_or(0, |v| v.len());
        write!(f, "IndexCache({n} indexes)")
    }
}

impl KernelDensity {
    /// Builds a density from `rows` (row-major N x `dim`).
    ///
    /// # Errors
    /// [`KdeError::EmptySamples`], [`KdeError::LenMismatch`] if `rows.len()` is not a multiple of
    /// `dim`, [`KdeError::NonFinite`], [`KdeError::BadBandwidth`] for a bad fixed bandwidth.
    pub fn new(rows: &[f64], dim: usize, rule: BandwidthRule) -> Result<Self, KdeError> {
        if dim == 0 {
            return Err(KdeError::ZeroDim);
        }
        if let BandwidthRule::Fixed(h) = &rule {
            if h.len() != dim {
                return Err(KdeError::LenMismatch {
                    what: "bandwidth",
                    expected: dim,
                    got: h.len(),
                });
            }
            if let Some(index) = h.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(KdeError::BadBandwidth {
                    index,
                    value: h[index],
                });
            }
        }
        let mut kde = Self {
            dim,
            n: 0,
            cols: vec![Vec::new(); dim],
            rule,
            h: vec![1.0; dim],
            indexes: IndexCache::default(),
        };
        if rows.is_empty() {
            return Err(KdeError::EmptySamples);
        }
        kde.add(rows)?;
        Ok(kde)
    }

    /// Appends samples (row-major, `dim` columns) and recomputes a rule-of-thumb bandwidth.
    ///
    /// The bandwidth of a rule (Silverman/Scott) always describes the current sample set: it is
    /// recomputed from all samples in O(N D), which is cheap next to any query. Fixed bandwidths
    /// stay as given.
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`], [`KdeError::NonFinite`]; the density is unchanged on error.
    pub fn add(&mut self, rows: &[f64]) -> Result<(), KdeError> {
        self.check_rows("samples", rows)?;
        for row in rows.chunks_exact(self.dim) {
            for (col, &v) in self.cols.iter_mut().zip(row) {
                col.push(v);
            }
        }
        self.n += rows.len() / self.dim;
        self.update_bandwidth();
        Ok(())
    }

    /// `v` is row-major with `dim` columns and finite.
    fn check_rows(&self, what: &'static str, v: &[f64]) -> Result<(), KdeError> {
        if !v.len().is_multiple_of(self.dim) {
            return Err(KdeError::LenMismatch {
                what,
                expected: self.dim * (v.len() / self.dim + 1),
                got: v.len(),
            });
        }
        check_finite(what, v)
    }

    fn update_bandwidth(&mut self) {
        let factor = match &self.rule {
            BandwidthRule::Fixed(h) => {
                self.h.clone_from(h);
                return;
            }
            BandwidthRule::Silverman => (4.0 / ((self.dim as f64 + 2.0) * self.n as f64))
                .powf(1.0 / (self.dim as f64 + 4.0)),
            BandwidthRule::Scott => (self.n as f64).powf(-1.0 / (self.dim as f64 + 4.0)),
        };
        for (h, col) in self.h.iter_mut().zip(&self.cols) {
            *h = (std_dev(col) * factor).max(MIN_BANDWIDTH);
        }
    }

    /// Number of dimensions D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of samples N.
    pub fn n_samples(&self) -> usize {
        self.n
    }

    /// Kernel standard deviations h (D,).
    pub fn bandwidth(&self) -> &[f64] {
        &self.h
    }

    /// The bandwidth rule.
    pub fn rule(&self) -> &BandwidthRule {
        &self.rule
    }

    /// Column `j` (N,).
    pub fn column(&self, j: usize) -> &[f64] {
        &self.cols[j]
    }

    /// All samples, row-major N x D.
    pub fn to_rows(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.n * self.dim);
        for i in 0..self.n {
            out.extend(self.cols.iter().map(|c| c[i]));
        }
        out
    }

    /// Joint log density (eq. 9, normalised) at each row of `x` (row-major M x D).
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`], [`KdeError::NonFinite`].
    pub fn log_density(&self, x: &[f64]) -> Result<Vec<f64>, KdeError> {
        self.check_rows("x", x)?;
        let dims: Vec<usize> = (0..self.dim).collect();
        let norm = -(self.n as f64).ln()
            - self.h.iter().map(|h| h.ln()).sum::<f64>()
            - 0.5 * self.dim as f64 * LN_2PI;
        Ok(x.par_chunks_exact(self.dim)
            .map(|row| {
                let d = self.sq_distances_serial(row, &dims);
                let neg: Vec<f64> = d.iter().map(|v| -0.5 * v).collect();
                logsumexp(&neg) + norm
            })
            .collect())
    }

    fn sq_distances_serial(&self, y: &[f64], dims: &[usize]) -> Vec<f64> {
        let mut acc = vec![0.0; self.n];
        for (&j, &yj) in dims.iter().zip(y) {
            let ih = 1.0 / self.h[j];
            for (a, &c) in acc.iter_mut().zip(&self.cols[j]) {
                let u = (yj - c) * ih;
                *a += u * u;
            }
        }
        acc
    }

    /// Squared Mahalanobis distances (eq. 11) of every sample to `y` over the dimensions `dims`
    /// (`y[k]` pairs with `dims[k]`), using the conditioning part of the bandwidth.
    ///
    /// # Errors
    /// See [`KernelDensity::conditional`].
    pub fn sq_mahalanobis(&self, y: &[f64], dims: &[usize]) -> Result<Vec<f64>, KdeError> {
        self.check_dims(y, dims)?;
        let mut acc = vec![0.0; self.n];
        acc.par_chunks_mut(SCAN_CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                let start = c * SCAN_CHUNK;
                for (&j, &yj) in dims.iter().zip(y) {
                    let ih = 1.0 / self.h[j];
                    let col = &self.cols[j][start..start + chunk.len()];
                    for (a, &v) in chunk.iter_mut().zip(col) {
                        let u = (yj - v) * ih;
                        *a += u * u;
                    }
                }
            });
        Ok(acc)
    }

    fn check_dims(&self, y: &[f64], dims: &[usize]) -> Result<(), KdeError> {
        if y.len() != dims.len() {
            return Err(KdeError::LenMismatch {
                what: "y",
                expected: dims.len(),
                got: y.len(),
            });
        }
        check_finite("y", y)?;
        self.check_dim_set(dims)
    }

    /// `dims` are distinct, in range, and leave at least one free dimension.
    fn check_dim_set(&self, dims: &[usize]) -> Result<(), KdeError> {
        let mut seen = vec![false; self.dim];
        for &d in dims {
            if d >= self.dim {
                return Err(KdeError::DimOutOfRange {
                    dim: self.dim,
                    got: d,
                });
            }
            if seen[d] {
                return Err(KdeError::DuplicateDim { got: d });
            }
            seen[d] = true;
        }
        if dims.len() >= self.dim {
            return Err(KdeError::NoFreeDims {
                dim: self.dim,
                got: dims.len(),
            });
        }
        Ok(())
    }

    /// The conditional `p(z | y)` (eqs. 11-14): samples whose squared Mahalanobis distance `d_i`
    /// over `dims` is at most `d_max`, weighted `exp(-d_i / 2)` and normalised to sum to one.
    ///
    /// `z` is the vector of the remaining dimensions in increasing index order. When no sample is
    /// within `d_max` the result is flagged [`Conditional::is_empty_match`] and `fallback`
    /// decides: [`Fallback::Empty`] leaves it without samples, [`Fallback::Nearest`] keeps the `k`
    /// closest samples (ties broken by index) with weights `exp(-d_i / 2)` renormalised.
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`] if `y.len() != dims.len()`, [`KdeError::DimOutOfRange`],
    /// [`KdeError::DuplicateDim`], [`KdeError::NoFreeDims`], [`KdeError::BadDMax`],
    /// [`KdeError::BadKNearest`], [`KdeError::NonFinite`].
    pub fn conditional(
        &self,
        y: &[f64],
        dims: &[usize],
        d_max: f64,
        fallback: Fallback,
    ) -> Result<Conditional, KdeError> {
        self.conditional_capped(y, dims, d_max, fallback, None)
    }

    /// As [`KernelDensity::conditional`], keeping at most `max_samples` samples: when more lie
    /// within `d_max`, only the `max_samples` with the smallest `d_i` (ties by index) are kept, in
    /// increasing index order, and their weights renormalised. This is the conditional with an
    /// adaptive `d_max` (the `max_samples`-th smallest distance); [`Conditional::n_within`] says
    /// how many samples were within `d_max` and [`Conditional::dropped_mass`] how much of the
    /// uncapped weight was left out.
    ///
    /// # Errors
    /// As [`KernelDensity::conditional`]; [`KdeError::BadMaxSamples`] for `Some(0)`.
    pub fn conditional_capped(
        &self,
        y: &[f64],
        dims: &[usize],
        d_max: f64,
        fallback: Fallback,
        max_samples: Option<usize>,
    ) -> Result<Conditional, KdeError> {
        check_cond_args(d_max, fallback, max_samples)?;
        self.check_dims(y, dims)?;
        let sel = self.select_scan(y, dims, d_max, fallback, max_samples)?;
        Ok(self.finish(dims, sel))
    }

    /// As [`KernelDensity::conditional_capped`], through a [`CondIndex`] of `dims` (built on the
    /// first call; samples added later are scanned until it is rebuilt): the same samples,
    /// distances and weights, bit for bit, without scanning every sample when a cap is set. Below
    /// [`MIN_INDEXED`] samples it is the scan. [`Conditional::stats_exact`] says whether
    /// `n_within` and `dropped_mass` counted every sample within `d_max`.
    ///
    /// # Errors
    /// As [`KernelDensity::conditional_capped`].
    pub fn conditional_indexed(
        &self,
        y: &[f64],
        dims: &[usize],
        d_max: f64,
        fallback: Fallback,
        max_samples: Option<usize>,
    ) -> Result<Conditional, KdeError> {
        if self.n < MIN_INDEXED {
            return self.conditional_capped(y, dims, d_max, fallback, max_samples);
        }
        check_cond_args(d_max, fallback, max_samples)?;
        self.check_dims(y, dims)?;
        let ix = self.indexes.get(self, dims);
        let sel = match ix.select(self, y, d_max, max_samples) {
            Some(sel) => sel,
            None => self.select_fallback(y, dims, fallback)?,
        };
        Ok(self.finish(dims, sel))
    }

    /// The [`CondIndex`] of `dims` that [`KernelDensity::conditional_indexed`] uses, built now
    /// if it is not cached (to keep the build out of the first query).
    ///
    /// # Errors
    /// [`KdeError::DimOutOfRange`], [`KdeError::DuplicateDim`], [`KdeError::NoFreeDims`].
    pub fn index(&self, dims: &[usize]) -> Result<Arc<CondIndex>, KdeError> {
        self.check_dim_set(dims)?;
        Ok(self.indexes.get(self, dims))
    }

    /// The scan's selection: every sample within `d_max`, then the fallback or the cap.
    fn select_scan(
        &self,
        y: &[f64],
        dims: &[usize],
        d_max: f64,
        fallback: Fallback,
        max_samples: Option<usize>,
    ) -> Result<Selection, KdeError> {
        // (index, d) of the samples within d_max, in increasing index order.
        let sel = self.within(y, dims, d_max);
        let n_within = sel.len();
        if sel.is_empty() {
            return self.select_fallback(y, dims, fallback);
        }
        let mut out = Selection {
            sel,
            n_within,
            empty: false,
            fallback_used: false,
            dropped_mass: 0.0,
            stats_exact: true,
        };
        if let Some(cap) = max_samples {
            if out.sel.len() > cap {
                let full: Vec<f64> = out.sel.iter().map(|p| -0.5 * p.1).collect();
                let lse_full = logsumexp(&full);
                keep_closest(&mut out.sel, cap);
                out.sel.sort_unstable_by_key(|p| p.0);
                out.dropped_mass = dropped_fraction(&out.sel, lse_full);
            }
        }
        Ok(out)
    }

    /// The selection when no sample is within `d_max`: none, or the `k` nearest.
    fn select_fallback(
        &self,
        y: &[f64],
        dims: &[usize],
        fallback: Fallback,
    ) -> Result<Selection, KdeError> {
        let mut out = Selection {
            sel: Vec::new(),
            n_within: 0,
            empty: true,
            fallback_used: false,
            dropped_mass: 0.0,
            stats_exact: true,
        };
        if let Fallback::Nearest(k) = fallback {
            let d = self.sq_mahalanobis(y, dims)?;
            let mut all: Vec<(usize, f64)> = d.into_iter().enumerate().collect();
            let k = k.min(self.n);
            if k < self.n {
                all.select_nth_unstable_by(k - 1, by_distance);
                all.truncate(k);
            }
            all.sort_unstable_by(by_distance);
            out.sel = all;
            out.fallback_used = true;
        }
        Ok(out)
    }

    /// The conditional of a selection.
    fn finish(&self, dims: &[usize], s: Selection) -> Conditional {
        let Selection {
            sel,
            n_within,
            empty,
            fallback_used,
            dropped_mass,
            stats_exact,
        } = s;
        let mut is_cond = vec![false; self.dim];
        for &j in dims {
            is_cond[j] = true;
        }
        let free: Vec<usize> = (0..self.dim).filter(|&j| !is_cond[j]).collect();
        let l = free.len();
        let mut z = vec![0.0; sel.len() * l];
        for (k, &j) in free.iter().enumerate() {
            let col = &self.cols[j];
            for (row, &(i, _)) in z.chunks_exact_mut(l).zip(&sel) {
                row[k] = col[i];
            }
        }
        let indices: Vec<usize> = sel.iter().map(|p| p.0).collect();
        let sq_dist: Vec<f64> = sel.iter().map(|p| p.1).collect();
        let mut log_w: Vec<f64> = sq_dist.iter().map(|v| -0.5 * v).collect();
        let lse = logsumexp(&log_w);
        if lse.is_finite() {
            log_w.iter_mut().for_each(|v| *v -= lse);
        }
        Conditional {
            free_dims: free.clone(),
            h: free.iter().map(|&j| self.h[j]).collect(),
            z,
            log_w,
            indices,
            sq_dist,
            empty,
            fallback_used,
            n_within,
            dropped_mass,
            stats_exact,
        }
    }

    /// `(index, d_i)` of every sample with `d_i <= d_max`, in increasing index order.
    ///
    /// Blocks of [`BLOCK`] samples are scanned in parallel. Within a block the distance is
    /// accumulated one conditioning column at a time (contiguous loads, no allocation), and after
    /// every [`EXIT_STRIDE`] columns the block stops early once every partial sum exceeds `d_max`
    /// (partial sums only grow). The arithmetic per sample is the same whatever the thread count,
    /// so the result is too.
    fn within(&self, y: &[f64], dims: &[usize], d_max: f64) -> Vec<(usize, f64)> {
        let scaled: Vec<(&[f64], f64, f64)> = dims
            .iter()
            .zip(y)
            .map(|(&j, &yj)| (self.cols[j].as_slice(), yj, 1.0 / self.h[j]))
            .collect();
        let n_blocks = self.n.div_ceil(BLOCK);
        let n = self.n;
        let scan = |b: usize, out: &mut Vec<(usize, f64)>| {
            let start = b * BLOCK;
            scan_block_dispatch(&scaled, start, BLOCK.min(n - start), d_max, out);
        };
        if n_blocks <= BLOCKS_PER_TASK {
            let mut out = Vec::new();
            (0..n_blocks).for_each(|b| scan(b, &mut out));
            return out;
        }
        let parts: Vec<Vec<(usize, f64)>> = (0..n_blocks.div_ceil(BLOCKS_PER_TASK))
            .into_par_iter()
            .map(|t| {
                let mut out = Vec::new();
                let hi = ((t + 1) * BLOCKS_PER_TASK).min(n_blocks);
                (t * BLOCKS_PER_TASK..hi).for_each(|b| scan(b, &mut out));
                out
            })
            .collect();
        parts.concat()
    }
}

/// One block of the conditional's scan: the squared distances of samples `start .. start + len`
/// (`len <= BLOCK`) over the conditioning columns `(column, y_j, 1 / h_j)`, appending those within
/// `d_max` to `out`; the block stops early once every partial distance exceeds `d_max`.
#[inline(always)]
fn scan_block(
    scaled: &[(&[f64], f64, f64)],
    start: usize,
    len: usize,
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    let mut acc = [0.0f64; BLOCK];
    let acc = &mut acc[..len];
    for (k, &(col, yj, ih)) in scaled.iter().enumerate() {
        for (a, &v) in acc.iter_mut().zip(&col[start..start + len]) {
            let u = (yj - v) * ih;
            *a += u * u;
        }
        if (k + 1) % EXIT_STRIDE == 0 && k + 1 < scaled.len() && acc.iter().all(|&a| a > d_max) {
            return;
        }
    }
    out.extend(
        acc.iter()
            .enumerate()
            .filter(|(_, a)| **a <= d_max)
            .map(|(i, a)| (start + i, *a)),
    );
}

/// [`scan_block`] on the fastest path this CPU has (AVX-512 / AVX2 / portable; same bits).
#[inline]
fn scan_block_dispatch(
    scaled: &[(&[f64], f64, f64)],
    start: usize,
    len: usize,
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    #[cfg(target_arch = "x86_64")]
    if simd::has_avx2() {
        return simd::scan_block(scaled, start, len, d_max, out);
    }
    scan_block(scaled, start, len, d_max, out);
}

/// Lower bounds of the leaves' squared distances: per leaf, the scan's arithmetic
/// (`u = (y_j - v) * (1 / h_j)`, `acc += u * u`, dims in order) on the box's nearest point
/// `v = clamp(y_j, lo, hi)`; `lo` / `hi` hold one column of `out.len()` leaves per dimension.
#[inline(always)]
fn leaf_bounds(scaled: &[(&[f64], f64, f64)], lo: &[f64], hi: &[f64], out: &mut [f64]) {
    let nl = out.len();
    out.iter_mut().for_each(|v| *v = 0.0);
    for (kk, &(_, yj, ih)) in scaled.iter().enumerate() {
        let (l, h) = (&lo[kk * nl..(kk + 1) * nl], &hi[kk * nl..(kk + 1) * nl]);
        for ((a, &lv), &hv) in out.iter_mut().zip(l).zip(h) {
            let v = if yj < lv {
                lv
            } else if yj > hv {
                hv
            } else {
                yj
            };
            let u = (yj - v) * ih;
            *a += u * u;
        }
    }
}

/// [`leaf_bounds`] on the fastest path this CPU has (same bits).
fn leaf_bounds_dispatch(scaled: &[(&[f64], f64, f64)], lo: &[f64], hi: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if simd::has_avx2() {
        return simd::leaf_bounds(scaled, lo, hi, out);
    }
    leaf_bounds(scaled, lo, hi, out);
}

/// The scan compiled for AVX2 / AVX-512F and chosen at run time: the same IEEE operations in the
/// same order (no contraction), so the distances are bit-identical to the portable path.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    type Scaled<'a> = [(&'a [f64], f64, f64)];

    /// True when the CPU has AVX2 (cached by the standard library).
    #[inline]
    pub(super) fn has_avx2() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    #[target_feature(enable = "avx2")]
    fn bounds_avx2(s: &Scaled<'_>, lo: &[f64], hi: &[f64], out: &mut [f64]) {
        super::leaf_bounds(s, lo, hi, out);
    }

    #[target_feature(enable = "avx512f,avx2")]
    fn bounds_avx512(s: &Scaled<'_>, lo: &[f64], hi: &[f64], out: &mut [f64]) {
        super::leaf_bounds(s, lo, hi, out);
    }

    /// [`super::leaf_bounds`] with AVX-512F or AVX2; call only when [`has_avx2`] is true.
    pub(super) fn leaf_bounds(s: &Scaled<'_>, lo: &[f64], hi: &[f64], out: &mut [f64]) {
        debug_assert!(has_avx2());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 by every caller (`has_avx2`).
            return unsafe { bounds_avx512(s, lo, hi, out) };
        }
        // SAFETY: as above; every caller checks `has_avx2()` first.
        unsafe { bounds_avx2(s, lo, hi, out) }
    }

    /// True when the CPU has AVX2 and FMA.
    #[inline]
    pub(super) fn has_fma() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    #[target_feature(enable = "avx2,fma")]
    fn sum_exp_avx2(v: &[f64], m: f64) -> f64 {
        super::lanes_exp_sum(v, m)
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn sum_exp_avx512(v: &[f64], m: f64) -> f64 {
        super::lanes_exp_sum(v, m)
    }

    /// [`super::lanes_exp_sum`] with AVX-512F or AVX2+FMA; call only when [`has_fma`] is true.
    pub(super) fn sum_exp_below(v: &[f64], m: f64) -> f64 {
        debug_assert!(has_fma());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 and FMA by every caller (`has_fma`).
            return unsafe { sum_exp_avx512(v, m) };
        }
        // SAFETY: as above; every caller checks `has_fma()` first.
        unsafe { sum_exp_avx2(v, m) }
    }

    #[target_feature(enable = "avx2")]
    fn scan_avx2(s: &Scaled<'_>, start: usize, len: usize, d: f64, out: &mut Vec<(usize, f64)>) {
        super::scan_block(s, start, len, d, out);
    }

    #[target_feature(enable = "avx512f,avx2")]
    fn scan_avx512(s: &Scaled<'_>, start: usize, len: usize, d: f64, out: &mut Vec<(usize, f64)>) {
        super::scan_block(s, start, len, d, out);
    }

    /// [`super::scan_block`] with AVX-512F or AVX2; call only when [`has_avx2`] is true.
    pub(super) fn scan_block(
        s: &Scaled<'_>,
        start: usize,
        len: usize,
        d_max: f64,
        out: &mut Vec<(usize, f64)>,
    ) {
        debug_assert!(has_avx2());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 by every caller (`has_avx2`).
            return unsafe { scan_avx512(s, start, len, d_max, out) };
        }
        // SAFETY: as above; every caller checks `has_avx2()` first.
        unsafe { scan_avx2(s, start, len, d_max, out) }
    }
}

fn std_dev(col: &[f64]) -> f64 {
    let n = col.len();
    if n < 2 {
        return 0.0;
    }
    let mean = col.iter().sum::<f64>() / n as f64;
    let ss: f64 = col.iter().map(|v| (v - mean) * (v - mean)).sum();
    (ss / (n - 1) as f64).sqrt()
}

/// A weighted sample set representing `p(z | y)` (eq. 14), a mixture of Gaussians with the
/// remaining part of the bandwidth.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditional {
    free_dims: Vec<usize>,
    h: Vec<f64>,
    /// Row-major M x L.
    z: Vec<f64>,
    log_w: Vec<f64>,
    indices: Vec<usize>,
    sq_dist: Vec<f64>,
    empty: bool,
    fallback_used: bool,
    n_within: usize,
    dropped_mass: f64,
    stats_exact: bool,
}

/// Samples chosen for a conditional, `(index, d_i)`, with what the choice saw.
struct Selection {
    sel: Vec<(usize, f64)>,
    n_within: usize,
    empty: bool,
    fallback_used: bool,
    dropped_mass: f64,
    stats_exact: bool,
}

/// Keeps the `cap` samples of `sel` with the smallest distances (ties by index), in no order.
fn keep_closest(sel: &mut Vec<(usize, f64)>, cap: usize) {
    if sel.len() > cap {
        sel.select_nth_unstable_by(cap - 1, by_distance);
        sel.truncate(cap);
    }
}

/// The fraction of the weight `exp(lse_full)` of every sample within `d_max` that the kept
/// samples `kept` (`(index, d)`, weights `exp(-d / 2)`) leave out.
fn dropped_fraction(kept: &[(usize, f64)], lse_full: f64) -> f64 {
    let t: Vec<f64> = kept.iter().map(|p| -0.5 * p.1).collect();
    (-(logsumexp(&t) - lse_full).exp_m1()).max(0.0)
}

/// The checks of a conditional's settings.
fn check_cond_args(
    d_max: f64,
    fallback: Fallback,
    max_samples: Option<usize>,
) -> Result<(), KdeError> {
    if !(d_max.is_finite() && d_max > 0.0) {
        return Err(KdeError::BadDMax(d_max));
    }
    if fallback == Fallback::Nearest(0) {
        return Err(KdeError::BadKNearest);
    }
    if max_samples == Some(0) {
        return Err(KdeError::BadMaxSamples);
    }
    Ok(())
}

/// Order of the cap and the fallback: smaller distance first, ties by index.
fn by_distance(a: &(usize, f64), b: &(usize, f64)) -> std::cmp::Ordering {
    a.1.total_cmp(&b.1).then(a.0.cmp(&b.0))
}

impl Conditional {
    /// Number of free dimensions L = D - K.
    pub fn dim(&self) -> usize {
        self.h.len()
    }

    /// Number of weighted samples M.
    pub fn len(&self) -> usize {
        self.log_w.len()
    }

    /// True when the conditional holds no sample (only with [`Fallback::Empty`]).
    pub fn is_empty(&self) -> bool {
        self.log_w.is_empty()
    }

    /// True when no sample was within `d_max` (whatever the fallback did).
    pub fn is_empty_match(&self) -> bool {
        self.empty
    }

    /// True when the nearest-samples fallback supplied the samples.
    pub fn fallback_used(&self) -> bool {
        self.fallback_used
    }

    /// Number of samples that lay within `d_max` (before any `max_samples` cap). A lower bound
    /// when [`Conditional::stats_exact`] is false.
    pub fn n_within(&self) -> usize {
        self.n_within
    }

    /// Fraction of the uncapped conditional's weight left out by a `max_samples` cap (0 when
    /// nothing was dropped). A lower bound when [`Conditional::stats_exact`] is false.
    pub fn dropped_mass(&self) -> f64 {
        self.dropped_mass
    }

    /// False when an index ([`KernelDensity::conditional_indexed`]) skipped samples within
    /// `d_max` that could not make the cap: the selected samples and weights are exact either
    /// way, but then [`Conditional::n_within`] and [`Conditional::dropped_mass`] only count the
    /// samples it looked at (lower bounds).
    pub fn stats_exact(&self) -> bool {
        self.stats_exact
    }

    /// The free (output) dimensions of the joint, increasing.
    pub fn free_dims(&self) -> &[usize] {
        &self.free_dims
    }

    /// Bandwidth of the free dimensions (L,).
    pub fn bandwidth(&self) -> &[f64] {
        &self.h
    }

    /// Selected samples, row-major M x L.
    pub fn samples(&self) -> &[f64] {
        &self.z
    }

    /// Normalised log weights (M,), `logsumexp = 0`.
    pub fn log_weights(&self) -> &[f64] {
        &self.log_w
    }

    /// Normalised weights (M,).
    pub fn weights(&self) -> Vec<f64> {
        self.log_w.iter().map(|v| v.exp()).collect()
    }

    /// Row indices of the selected samples in the joint sample set.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// Squared Mahalanobis distances of the selected samples (M,).
    pub fn sq_distances(&self) -> &[f64] {
        &self.sq_dist
    }

    /// Normalised log density at one point `z` (L,): `-inf` for an empty conditional.
    pub fn log_density_one(&self, z: &[f64]) -> f64 {
        let l = self.dim();
        if self.is_empty() {
            return f64::NEG_INFINITY;
        }
        let norm = -self.h.iter().map(|h| h.ln()).sum::<f64>() - 0.5 * l as f64 * LN_2PI;
        let ih: Vec<f64> = self.h.iter().map(|h| 1.0 / h).collect();
        let terms: Vec<f64> = self
            .z
            .chunks_exact(l)
            .zip(&self.log_w)
            .map(|(zi, lw)| {
                let q: f64 = zi
                    .iter()
                    .zip(z)
                    .zip(&ih)
                    .map(|((a, b), s)| {
                        let u = (b - a) * s;
                        u * u
                    })
                    .sum();
                lw - 0.5 * q
            })
            .collect();
        logsumexp(&terms) + norm
    }

    /// Normalised log density at each row of `z` (row-major M' x L).
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`], [`KdeError::NonFinite`].
    pub fn log_density(&self, z: &[f64]) -> Result<Vec<f64>, KdeError> {
        let l = self.dim();
        if !z.len().is_multiple_of(l) {
            return Err(KdeError::LenMismatch {
                what: "z",
                expected: l * (z.len() / l + 1),
                got: z.len(),
            });
        }
        check_finite("z", z)?;
        Ok(z.par_chunks_exact(l)
            .map(|row| self.log_density_one(row))
            .collect())
    }

    /// Draws `n` samples (row-major n x L) by importance resampling plus Gaussian kernel noise.
    ///
    /// # Errors
    /// [`KdeError::EmptyConditional`] if the conditional holds no sample.
    pub fn sample(&self, n: usize, seed: u64) -> Result<Vec<f64>, KdeError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.sample_with(n, &mut rng)
    }

    /// As [`Conditional::sample`] with a caller's generator.
    ///
    /// # Errors
    /// [`KdeError::EmptyConditional`] if the conditional holds no sample.
    pub fn sample_with<R: Rng + ?Sized>(
        &self,
        n: usize,
        rng: &mut R,
    ) -> Result<Vec<f64>, KdeError> {
        if self.is_empty() {
            return Err(KdeError::EmptyConditional);
        }
        let l = self.dim();
        let mut cdf = Vec::with_capacity(self.len());
        let mut acc = 0.0;
        for lw in &self.log_w {
            acc += lw.exp();
            cdf.push(acc);
        }
        let total = acc;
        let mut out = Vec::with_capacity(n * l);
        for _ in 0..n {
            let u = uniform01(rng) * total;
            let i = cdf.partition_point(|c| *c <= u).min(self.len() - 1);
            let zi = &self.z[i * l..(i + 1) * l];
            for (a, h) in zi.iter().zip(&self.h) {
                out.push(a + h * standard_normal(rng));
            }
        }
        Ok(out)
    }

    /// The weighted mean of the samples (L,): the kernel-regression answer.
    ///
    /// # Errors
    /// [`KdeError::EmptyConditional`] if the conditional holds no sample.
    pub fn mean(&self) -> Result<Vec<f64>, KdeError> {
        if self.is_empty() {
            return Err(KdeError::EmptyConditional);
        }
        let l = self.dim();
        let mut m = vec![0.0; l];
        for (zi, lw) in self.z.chunks_exact(l).zip(&self.log_w) {
            let w = lw.exp();
            for (a, b) in m.iter_mut().zip(zi) {
                *a += w * b;
            }
        }
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn gaussian_rows(n: usize, seed: u64, f: impl Fn(f64, f64) -> [f64; 2]) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(2 * n);
        for _ in 0..n {
            let a = standard_normal(&mut rng);
            let b = standard_normal(&mut rng);
            out.extend(f(a, b));
        }
        out
    }

    #[test]
    fn silverman_and_scott_bandwidths() {
        let rows = [0.0, 1.0, 2.0, 3.0];
        let k = KernelDensity::new(&rows, 1, BandwidthRule::Silverman).expect("kde");
        let sigma = (5.0f64 / 3.0).sqrt();
        let f = (4.0f64 / (3.0 * 4.0)).powf(1.0 / 5.0);
        assert!((k.bandwidth()[0] - sigma * f).abs() < 1e-14);
        let k = KernelDensity::new(&rows, 1, BandwidthRule::Scott).expect("kde");
        assert!((k.bandwidth()[0] - sigma * 4.0f64.powf(-0.2)).abs() < 1e-14);
    }

    #[test]
    fn constant_column_gets_floor() {
        let rows = [0.0, 1.0, 1.0, 1.0, 2.0, 1.0];
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Silverman).expect("kde");
        assert_eq!(k.bandwidth()[1], MIN_BANDWIDTH);
        assert!(k.log_density(&[1.0, 1.0]).expect("ld")[0].is_finite());
    }

    #[test]
    fn add_appends_and_updates_bandwidth() {
        let mut k = KernelDensity::new(&[0.0, 1.0], 1, BandwidthRule::Silverman).expect("kde");
        let h0 = k.bandwidth()[0];
        k.add(&[2.0, 3.0]).expect("add");
        assert_eq!(k.n_samples(), 4);
        assert_ne!(k.bandwidth()[0], h0);
        let fresh =
            KernelDensity::new(&[0.0, 1.0, 2.0, 3.0], 1, BandwidthRule::Silverman).expect("kde");
        assert_eq!(k, fresh);
        assert!(k.add(&[f64::NAN]).is_err());
        assert_eq!(k.n_samples(), 4);
    }

    #[test]
    fn integrates_to_one_1d() {
        let rows = gaussian_rows(50, 1, |a, _| [a, 0.0]);
        let x: Vec<f64> = rows.chunks(2).map(|r| r[0]).collect();
        let k = KernelDensity::new(&x, 1, BandwidthRule::Silverman).expect("kde");
        let grid: Vec<f64> = (0..4001)
            .map(|i| -10.0 + 20.0 * i as f64 / 4000.0)
            .collect();
        let ld = k.log_density(&grid).expect("ld");
        let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * (20.0 / 4000.0);
        assert!((integral - 1.0).abs() < 1e-6, "{integral}");
    }

    #[test]
    fn integrates_to_one_2d() {
        let rows = gaussian_rows(30, 2, |a, b| [a, 0.5 * a + 0.3 * b]);
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Scott).expect("kde");
        let m = 301;
        let step = 16.0 / (m - 1) as f64;
        let mut grid = Vec::with_capacity(2 * m * m);
        for i in 0..m {
            for j in 0..m {
                grid.extend([-8.0 + step * i as f64, -8.0 + step * j as f64]);
            }
        }
        let ld = k.log_density(&grid).expect("ld");
        let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * step * step;
        assert!((integral - 1.0).abs() < 1e-4, "{integral}");
        // The conditional density integrates to one as well.
        let c = k
            .conditional(&[0.3], &[0], 9.0, Fallback::Empty)
            .expect("cond");
        let g: Vec<f64> = (0..4001)
            .map(|i| -10.0 + 20.0 * i as f64 / 4000.0)
            .collect();
        let ci: f64 = c
            .log_density(&g)
            .expect("ld")
            .iter()
            .map(|v| v.exp())
            .sum::<f64>()
            * 0.005;
        assert!((ci - 1.0).abs() < 1e-6, "{ci}");
    }

    #[test]
    fn conditional_approaches_gaussian_conditional() {
        // (y, z) with z = 0.8 y + 0.6 e: z | y ~ N(0.8 y, 0.36).
        let rows = gaussian_rows(200_000, 3, |a, b| [a, 0.8 * a + 0.6 * b]);
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Silverman).expect("kde");
        let y = 0.5;
        let c = k
            .conditional(&[y], &[0], 1.0, Fallback::Empty)
            .expect("cond");
        assert!(c.len() > 1000);
        let mean = c.mean().expect("mean")[0];
        assert!((mean - 0.8 * y).abs() < 0.02, "{mean}");
        // Compare densities: the kernel smoothing inflates the variance by ~h_z^2 + 0.64 h_y^2.
        let hy = k.bandwidth()[0];
        let hz = k.bandwidth()[1];
        let var = 0.36 + hz * hz + 0.64 * hy * hy;
        for z in [0.0, 0.4, 0.8] {
            let got = c.log_density(&[z]).expect("ld")[0];
            let want = -0.5 * (z - 0.8 * y) * (z - 0.8 * y) / var - 0.5 * (LN_2PI + var.ln());
            assert!((got - want).abs() < 0.03, "z={z}: {got} vs {want}");
        }
        let s = c.sample(20_000, 7).expect("sample");
        let sm = s.iter().sum::<f64>() / s.len() as f64;
        let sv = s.iter().map(|v| (v - sm) * (v - sm)).sum::<f64>() / s.len() as f64;
        assert!((sm - 0.8 * y).abs() < 0.02, "{sm}");
        assert!((sv - (0.36 + hz * hz)).abs() < 0.04, "{sv}");
    }

    #[test]
    fn empty_conditional_and_nearest_fallback() {
        let rows = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Fixed(vec![0.1, 0.1])).expect("kde");
        let c = k
            .conditional(&[100.0], &[0], 4.0, Fallback::Empty)
            .expect("cond");
        assert!(c.is_empty() && c.is_empty_match());
        assert_eq!(c.log_density(&[0.0]).expect("ld")[0], f64::NEG_INFINITY);
        assert_eq!(c.sample(3, 0), Err(KdeError::EmptyConditional));
        assert_eq!(c.mean(), Err(KdeError::EmptyConditional));
        let c = k
            .conditional(&[100.0], &[0], 4.0, Fallback::Nearest(2))
            .expect("cond");
        assert!(!c.is_empty() && c.is_empty_match() && c.fallback_used());
        assert_eq!(c.indices(), &[3, 2]);
        let w = c.weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // d differ by (970^2 - 980^2) / 1 ... the closer sample dominates completely.
        assert!(w[0] > 0.999_999);
        assert!(c.log_density(&[3.0]).expect("ld")[0].is_finite());
    }

    #[test]
    fn argument_errors() {
        assert_eq!(
            KernelDensity::new(&[], 2, BandwidthRule::Silverman),
            Err(KdeError::EmptySamples)
        );
        assert!(matches!(
            KernelDensity::new(&[1.0, 2.0, 3.0], 2, BandwidthRule::Silverman),
            Err(KdeError::LenMismatch { .. })
        ));
        let k =
            KernelDensity::new(&[0.0, 1.0, 2.0, 3.0], 2, BandwidthRule::Silverman).expect("kde");
        assert_eq!(
            k.conditional(&[0.0], &[0], 0.0, Fallback::Empty),
            Err(KdeError::BadDMax(0.0))
        );
        assert!(matches!(
            k.conditional(&[0.0], &[2], 1.0, Fallback::Empty),
            Err(KdeError::DimOutOfRange { .. })
        ));
        assert!(matches!(
            k.conditional(&[0.0, 0.0], &[0, 1], 1.0, Fallback::Empty),
            Err(KdeError::NoFreeDims { .. })
        ));
        assert!(matches!(
            KernelDensity::new(&[0.0], 1, BandwidthRule::Fixed(vec![0.0])),
            Err(KdeError::BadBandwidth { .. })
        ));
    }

    #[test]
    fn blocked_scan_matches_brute_force_and_threads() {
        // Large enough for the parallel path (> BLOCKS_PER_TASK blocks) and a ragged last block.
        let n = 3 * BLOCK * BLOCKS_PER_TASK + 77;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rows: Vec<f64> = (0..n * 7).map(|_| standard_normal(&mut rng)).collect();
        let k = KernelDensity::new(&rows, 7, BandwidthRule::Silverman).expect("kde");
        let dims = [4, 0, 2, 5, 1];
        let y = [0.3, -0.2, 0.1, 0.0, 0.5];
        let d = k.sq_mahalanobis(&y, &dims).expect("d");
        for d_max in [0.5, 5.0, 30.0] {
            let want: Vec<usize> = (0..n).filter(|&i| d[i] <= d_max).collect();
            let run = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("pool")
                    .install(|| k.conditional(&y, &dims, d_max, Fallback::Empty))
                    .expect("cond")
            };
            let c1 = run(1);
            assert_eq!(c1.indices(), want.as_slice());
            assert_eq!(c1, run(2));
            for (&i, &di) in c1.indices().iter().zip(c1.sq_distances()) {
                assert_eq!(di.to_bits(), d[i].to_bits());
            }
        }
    }

    #[test]
    fn cap_keeps_the_closest_samples() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let rows: Vec<f64> = (0..3 * 2000).map(|_| standard_normal(&mut rng)).collect();
        let k = KernelDensity::new(&rows, 3, BandwidthRule::Silverman).expect("kde");
        let full = k
            .conditional(&[0.1], &[0], 4.0, Fallback::Empty)
            .expect("cond");
        let c = k
            .conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(100))
            .expect("cond");
        assert!(full.len() > 100 && c.len() == 100 && c.n_within() == full.len());
        assert!(c.indices().windows(2).all(|w| w[0] < w[1]));
        let kept_max = c.sq_distances().iter().copied().fold(0.0, f64::max);
        let dropped_min = full
            .indices()
            .iter()
            .zip(full.sq_distances())
            .filter(|(i, _)| !c.indices().contains(i))
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min);
        assert!(kept_max <= dropped_min);
        // dropped mass = the weight the full conditional gives the samples that were left out.
        let w_kept: f64 = full
            .indices()
            .iter()
            .zip(full.weights())
            .filter(|(i, _)| c.indices().contains(i))
            .map(|(_, w)| w)
            .sum();
        assert!((c.dropped_mass() - (1.0 - w_kept)).abs() < 1e-12);
        assert!((c.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let same = k
            .conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(10 * full.len()))
            .expect("cond");
        assert_eq!(same, full);
        assert_eq!(
            k.conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(0)),
            Err(KdeError::BadMaxSamples)
        );
    }

    /// Samples on a 3-D curved manifold in 9-D plus noise (like push data: few latent causes),
    /// and an unstructured set, with a 2-D motion part.
    fn index_data(n: usize, seed: u64, structured: bool) -> KernelDensity {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rows = Vec::with_capacity(n * 11);
        for _ in 0..n {
            let u: [f64; 3] = std::array::from_fn(|_| 2.0 * uniform01(&mut rng) - 1.0);
            for j in 0..9 {
                let v = if structured {
                    (u[j % 3] * (1.0 + j as f64 * 0.3) + u[(j + 1) % 3] * 0.5).tanh()
                        + 0.02 * standard_normal(&mut rng)
                } else {
                    standard_normal(&mut rng)
                };
                rows.push(v);
            }
            rows.push(u[0] + 0.1 * standard_normal(&mut rng));
            rows.push(u[1] * u[2]);
        }
        KernelDensity::new(&rows, 11, BandwidthRule::Silverman).expect("kde")
    }

    #[test]
    fn index_selects_exactly_what_the_scan_does() {
        let dims = [3, 0, 8, 1, 2, 4, 5, 6, 7];
        for (structured, seed) in [(true, 21), (false, 22)] {
            let k = index_data(3 * MIN_INDEXED + 5, seed, structured);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
            let mut pruned = 0;
            for q in 0..12 {
                // Queries near a sample (most) and far from all of them.
                let base = (q * 97) % k.n_samples();
                let far = if q % 6 == 5 { 3.0 } else { 0.0 };
                let y: Vec<f64> = dims
                    .iter()
                    .map(|&j| k.column(j)[base] + 0.05 * standard_normal(&mut rng) + far)
                    .collect();
                for (d_max, cap) in [
                    (36.0, Some(500)),
                    (36.0, None),
                    (9.0, Some(64)),
                    (200.0, Some(1)),
                ] {
                    for fb in [Fallback::Empty, Fallback::Nearest(7)] {
                        let a = k
                            .conditional_capped(&y, &dims, d_max, fb, cap)
                            .expect("scan");
                        let b = k
                            .conditional_indexed(&y, &dims, d_max, fb, cap)
                            .expect("index");
                        assert_eq!(a.indices(), b.indices());
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(a.sq_distances()), bits(b.sq_distances()));
                        assert_eq!(bits(a.log_weights()), bits(b.log_weights()));
                        assert_eq!(bits(a.samples()), bits(b.samples()));
                        assert_eq!(a.is_empty_match(), b.is_empty_match());
                        assert_eq!(a.fallback_used(), b.fallback_used());
                        assert!(a.stats_exact());
                        if b.stats_exact() {
                            assert_eq!(a.n_within(), b.n_within());
                            assert!((a.dropped_mass() - b.dropped_mass()).abs() < 1e-12);
                        } else {
                            pruned += 1;
                            assert!(b.n_within() <= a.n_within() && b.n_within() >= b.len());
                            assert!(b.dropped_mass() <= a.dropped_mass() + 1e-12);
                        }
                    }
                }
            }
            if structured {
                assert!(pruned > 0, "the index never pruned a leaf");
            }
        }
    }

    #[test]
    fn index_follows_add_and_checks_dims() {
        let mut k = index_data(MIN_INDEXED + 1, 23, true);
        let dims = [0, 1, 2];
        let ix = k.index(&dims).expect("index");
        assert_eq!(ix.dims(), &dims);
        assert!(ix.n_leaves() >= (MIN_INDEXED + 1) / INDEX_LEAF);
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("cached")));
        let more = index_data(700, 24, true).to_rows();
        k.add(&more).expect("add");
        // 700 added samples are a tail the index scans (no rebuild); a query on one finds it.
        let added = MIN_INDEXED + 1;
        let y: Vec<f64> = dims.iter().map(|&j| k.column(j)[added]).collect();
        let a = k
            .conditional_capped(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("scan");
        let b = k
            .conditional_indexed(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("index");
        assert_eq!(a.indices(), b.indices());
        assert!(b.indices().contains(&added));
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("kept")));
        for (d_max, cap) in [(20.0, None), (3.0, Some(5)), (50.0, Some(3000))] {
            let a = k.conditional_capped(&y, &dims, d_max, Fallback::Nearest(4), cap);
            let b = k.conditional_indexed(&y, &dims, d_max, Fallback::Nearest(4), cap);
            let (a, b) = (a.expect("scan"), b.expect("index"));
            assert_eq!(a.indices(), b.indices());
            assert_eq!(a.sq_distances(), b.sq_distances());
        }
        // Many more: rebuilt, covering every sample.
        k.add(&index_data(2000, 25, true).to_rows()).expect("add");
        let ix2 = k.index(&dims).expect("rebuilt");
        assert!(!Arc::ptr_eq(&ix, &ix2));
        assert_eq!(ix2.n_indexed(), k.n_samples());
        let b = k
            .conditional_indexed(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("index");
        let a = k
            .conditional_capped(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("scan");
        assert_eq!(a.indices(), b.indices());
        assert_eq!(
            k.index(&[0, 0]).err(),
            Some(KdeError::DuplicateDim { got: 0 })
        );
        assert!(matches!(
            k.index(&[11]),
            Err(KdeError::DimOutOfRange { .. })
        ));
        assert_eq!(
            k.conditional_indexed(&y, &dims, 0.0, Fallback::Empty, None)
                .err(),
            Some(KdeError::BadDMax(0.0))
        );
    }

    proptest! {
        #[test]
        fn capped_weights_sum_to_one(
            rows in prop::collection::vec(-5.0f64..5.0, 6..300),
            y in -5.0f64..5.0,
            cap in 1usize..20,
        ) {
            let n = rows.len() / 2 * 2;
            let k = KernelDensity::new(&rows[..n], 2, BandwidthRule::Silverman).expect("kde");
            let c = k
                .conditional_capped(&[y], &[0], 50.0, Fallback::Nearest(3), Some(cap))
                .expect("cond");
            prop_assert!(!c.is_empty() && c.len() <= cap.max(3));
            prop_assert!((c.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
            prop_assert!((0.0..=1.0).contains(&c.dropped_mass()));
        }

        #[test]
        fn kde_integrates_to_one_1d(
            pts in prop::collection::vec(-3.0f64..3.0, 2..40),
        ) {
            let k = KernelDensity::new(&pts, 1, BandwidthRule::Scott).expect("kde");
            let h = k.bandwidth()[0];
            // The grid below resolves kernels down to h = 0.01 (30 points per h).
            prop_assume!(h > 0.01);
            let (lo, hi) = (-3.0 - 10.0 * h, 3.0 + 10.0 * h);
            let m = 20_000;
            let step = (hi - lo) / m as f64;
            let grid: Vec<f64> = (0..=m).map(|i| lo + step * i as f64).collect();
            let ld = k.log_density(&grid).expect("ld");
            let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * step;
            prop_assert!((integral - 1.0).abs() < 1e-6, "{}", integral);
        }

        #[test]
        fn conditional_weights_sum_to_one(
            rows in prop::collection::vec(-5.0f64..5.0, 3..60),
            y in -5.0f64..5.0,
            d_max in 0.5f64..100.0,
        ) {
            let n = rows.len() / 3 * 3;
            let k = KernelDensity::new(&rows[..n], 3, BandwidthRule::Silverman).expect("kde");
            let c = k.conditional(&[y], &[1], d_max, Fallback::Nearest(3)).expect("cond");
            prop_assert!(!c.is_empty());
            let s: f64 = c.weights().iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-12);
            prop_assert!(c.sq_distances().iter().all(|d| c.fallback_used() || *d <= d_max));
            prop_assert!(c.log_density(&[0.0, 0.0]).expect("ld")[0].is_finite());
        }
    }
}
