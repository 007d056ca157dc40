//! Conditionals `p(z | y)` (eqs. 11-14): which samples a conditional keeps (scan, cap,
//! fallback, or the k-d index) and the weighted [`Conditional`] they make.

use crate::density::*;
use crate::error::{check_finite, Fallback, KdeError};
use crate::math::*;
use crate::scan::*;
use crate::CondIndex;
use crate::{LN_2PI, MIN_INDEXED};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Arc;

impl KernelDensity {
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
    pub(crate) fn select_scan(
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
            z: None,
            y: None,
        };
        if let Some(cap) = max_samples {
            if out.sel.len() > cap {
                let full: Vec<f64> = out.sel.iter().map(|p| -0.5 * p.1).collect();
                let lse_full = logsumexp(&full);
                keep_closest_in_order(&mut out.sel, cap);
                out.dropped_mass = dropped_fraction(&out.sel, lse_full);
            }
        }
        Ok(out)
    }

    /// The selection when no sample is within `d_max`: none, or the `k` nearest.
    pub(crate) fn select_fallback(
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
            z: None,
            y: None,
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
    pub(crate) fn finish(&self, dims: &[usize], s: Selection) -> Conditional {
        let Selection {
            sel,
            n_within,
            empty,
            fallback_used,
            dropped_mass,
            stats_exact,
            z: pre,
            y: y_pre,
        } = s;
        let mut is_cond = vec![false; self.dim];
        for &j in dims {
            is_cond[j] = true;
        }
        let free: Vec<usize> = (0..self.dim).filter(|&j| !is_cond[j]).collect();
        let l = free.len();
        let z = match pre {
            Some(z) if z.len() == sel.len() * l => z,
            _ => {
                let idx: Vec<usize> = sel.iter().map(|p| p.0).collect();
                self.gather(&idx, &free)
            }
        };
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
            y_sel: y_pre
                .filter(|y| y.len() == sel.len() * dims.len())
                .map(|y| (dims.to_vec(), y)),
        }
    }

    /// `(index, d_i)` of every sample with `d_i <= d_max`, in increasing index order.
    ///
    /// Blocks of [`BLOCK`] samples are scanned in parallel. Within a block the distance is
    /// accumulated one conditioning column at a time (contiguous loads, no allocation), and after
    /// every [`EXIT_STRIDE`] columns the block stops early once every partial sum exceeds `d_max`
    /// (partial sums only grow). The arithmetic per sample is the same whatever the thread count,
    /// so the result is too.
    pub(crate) fn within(&self, y: &[f64], dims: &[usize], d_max: f64) -> Vec<(usize, f64)> {
        if let Some(ix) = self.holder() {
            // The index holds the samples: its rows in one pass, then by index.
            let ih: Vec<f64> = dims.iter().map(|&j| 1.0 / self.h[j]).collect();
            let mut out = Vec::new();
            ix.distances(self.dim, y, dims, &ih, |i, d| {
                if d <= d_max {
                    out.push((i, d));
                }
            });
            out.sort_unstable_by_key(|p| p.0);
            return out;
        }
        let cols = self.cols();
        let scaled: Vec<(&[f64], f64, f64)> = dims
            .iter()
            .zip(y)
            .map(|(&j, &yj)| (cols[j].as_slice(), yj, 1.0 / self.h[j]))
            .collect();
        let n_blocks = self.n.div_ceil(BLOCK);
        let n = self.n;
        let scan = |b: usize, out: &mut Vec<(usize, f64)>| {
            let start = b * BLOCK;
            scan_block_dispatch(&scaled, start, BLOCK.min(n - start), d_max, out);
        };
        if n_blocks <= BLOCKS_PER_TASK {
            let mut out = Vec::with_capacity(n); // at most BLOCKS_PER_TASK * BLOCK samples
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

/// A weighted sample set representing `p(z | y)` (eq. 14), a mixture of Gaussians with the
/// remaining part of the bandwidth.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditional {
    pub(crate) free_dims: Vec<usize>,
    pub(crate) h: Vec<f64>,
    /// Row-major M x L.
    pub(crate) z: Vec<f64>,
    pub(crate) log_w: Vec<f64>,
    pub(crate) indices: Vec<usize>,
    pub(crate) sq_dist: Vec<f64>,
    pub(crate) empty: bool,
    pub(crate) fallback_used: bool,
    pub(crate) n_within: usize,
    pub(crate) dropped_mass: f64,
    pub(crate) stats_exact: bool,
    /// The conditioning dimensions and, row-major in `indices`' order, the selected samples'
    /// values of them, when the index gathered them from its rows (the local linear shift reads
    /// them there instead of from the density's columns, which an index may hold instead).
    pub(crate) y_sel: Option<(Vec<usize>, Vec<f64>)>,
}

/// Samples chosen for a conditional, `(index, d_i)`, with what the choice saw.
pub(crate) struct Selection {
    pub(crate) sel: Vec<(usize, f64)>,
    pub(crate) n_within: usize,
    pub(crate) empty: bool,
    pub(crate) fallback_used: bool,
    pub(crate) dropped_mass: f64,
    pub(crate) stats_exact: bool,
    /// The free dimensions of the selected samples, row-major in `sel`'s order, when the
    /// selection already gathered them (the index, from its leaf-ordered rows).
    pub(crate) z: Option<Vec<f64>>,
    /// Their conditioning dimensions likewise (in the conditional's `dims` order), when the
    /// selection gathered them.
    pub(crate) y: Option<Vec<f64>>,
}

/// Keeps the `cap` samples of `sel` with the smallest distances (ties by index), in no order.
pub(crate) fn keep_closest(sel: &mut Vec<(usize, f64)>, cap: usize) {
    if sel.len() > cap {
        sel.select_nth_unstable_by(cap - 1, by_distance);
        sel.truncate(cap);
    }
}

/// [`keep_closest`] then a sort by index, for `sel` in increasing index order (the scan's): the
/// `cap` closest (ties by index) are those not after the `cap`-th in [`by_distance`] order, kept
/// in place, so no sort is needed.
pub(crate) fn keep_closest_in_order(sel: &mut Vec<(usize, f64)>, cap: usize) {
    if sel.len() > cap {
        let mut scratch = sel.clone();
        let (_, pivot, _) = scratch.select_nth_unstable_by(cap - 1, by_distance);
        let pivot = *pivot;
        sel.retain(|p| by_distance(p, &pivot) != std::cmp::Ordering::Greater);
    }
}

/// The fraction of the weight `exp(lse_full)` of every sample within `d_max` that the kept
/// samples `kept` (`(index, d)`, weights `exp(-d / 2)`) leave out.
pub(crate) fn dropped_fraction(kept: &[(usize, f64)], lse_full: f64) -> f64 {
    let t: Vec<f64> = kept.iter().map(|p| -0.5 * p.1).collect();
    (-(logsumexp(&t) - lse_full).exp_m1()).max(0.0)
}

/// The checks of a conditional's settings.
pub(crate) fn check_cond_args(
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
pub(crate) fn by_distance(a: &(usize, f64), b: &(usize, f64)) -> std::cmp::Ordering {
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
