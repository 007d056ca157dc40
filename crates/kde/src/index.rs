//! A leaf-bucketed k-d partition of the conditioning columns, so that a capped conditional does
//! not scan all N samples.
//!
//! The samples are split recursively at the median of the dimension with the largest spread in
//! bandwidth units, down to leaves of at most [`LEAF`] samples; the conditioning columns are
//! copied in leaf order (struct of arrays, contiguous per leaf) with each leaf's bounding box.
//! A query computes a lower bound of every leaf's squared Mahalanobis distance (the distance to
//! the box), visits the leaves in increasing bound and keeps the `max_samples` closest samples
//! seen so far; it stops at the first leaf whose bound exceeds the current `max_samples`-th
//! distance, since no sample there can enter the cap.
//!
//! Exactness: a leaf's bound is computed with the same floating-point operations in the same
//! order as a sample's distance, with each coordinate replaced by the box's nearest value, and
//! every one of those operations is monotone, so the bound never exceeds the computed distance
//! of any sample in the leaf. The distances of the visited samples are computed exactly as the
//! full scan computes them. The selected samples, distances and weights are therefore identical
//! to the scan's, bit for bit (tested); only the statistics of the samples the query never
//! looked at ([`super::Conditional::stats_exact`]) are lost.

use super::{by_distance, scan_block_dispatch, KernelDensity, Selection, BLOCK};

/// Samples per leaf. Small leaves have tight boxes (more leaves pruned) but more bounds to
/// compute and sort; 128 measured best on the benchmark's data at N = 1e4 - 1e6.
pub const LEAF: usize = 128;

/// Below this many samples the full scan is about as fast and [`KernelDensity::conditional_indexed`]
/// uses it.
pub const MIN_INDEXED: usize = 4 * LEAF * 8;

/// The index of one set of conditioning dimensions of one [`KernelDensity`].
#[derive(Debug, Clone)]
pub struct CondIndex {
    dims: Vec<usize>,
    /// Sample index of each position in leaf order.
    perm: Vec<usize>,
    /// Leaf `l` holds positions `starts[l] .. starts[l + 1]`.
    starts: Vec<usize>,
    /// `cols[k][p]`: conditioning dimension `dims[k]` of the sample at position `p`.
    cols: Vec<Vec<f64>>,
    /// Bounding boxes, `lo[l * K + k] ..= hi[l * K + k]`.
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl CondIndex {
    /// Builds the index of `kde` over `dims` (checked by the caller).
    pub(crate) fn build(kde: &KernelDensity, dims: &[usize]) -> Self {
        let k = dims.len();
        let cols: Vec<&[f64]> = dims.iter().map(|&j| kde.cols[j].as_slice()).collect();
        let ih: Vec<f64> = dims.iter().map(|&j| 1.0 / kde.h[j]).collect();
        let mut perm: Vec<usize> = (0..kde.n).collect();
        let mut lens = Vec::new();
        split(&mut perm, &cols, &ih, &mut lens);
        let mut starts = Vec::with_capacity(lens.len() + 1);
        starts.push(0);
        for l in &lens {
            starts.push(starts.last().copied().unwrap_or(0) + l);
        }
        let pcols: Vec<Vec<f64>> = cols
            .iter()
            .map(|c| perm.iter().map(|&i| c[i]).collect())
            .collect();
        let n_leaves = lens.len();
        let mut lo = vec![0.0; n_leaves * k];
        let mut hi = vec![0.0; n_leaves * k];
        for l in 0..n_leaves {
            for (kk, c) in pcols.iter().enumerate() {
                let part = &c[starts[l]..starts[l + 1]];
                lo[l * k + kk] = part.iter().copied().fold(f64::INFINITY, f64::min);
                hi[l * k + kk] = part.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            }
        }
        Self {
            dims: dims.to_vec(),
            perm,
            starts,
            cols: pcols,
            lo,
            hi,
        }
    }

    /// The conditioning dimensions the index covers.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// Number of leaves.
    pub fn n_leaves(&self) -> usize {
        self.starts.len() - 1
    }

    /// Bytes held: the copied columns, the permutation and the boxes.
    pub fn bytes(&self) -> usize {
        8 * (self.cols.len() * self.perm.len() + self.perm.len() + self.starts.len())
            + 8 * (self.lo.len() + self.hi.len())
    }

    /// The samples within `d_max` of `y` (the `cap` closest of them with a cap), as the full
    /// scan would choose them; `None` when none is within `d_max` (the caller falls back).
    /// Also returns the number of samples whose distance it computed.
    pub(crate) fn select(
        &self,
        kde: &KernelDensity,
        y: &[f64],
        d_max: f64,
        cap: Option<usize>,
    ) -> (Option<Selection>, usize) {
        let k = self.dims.len();
        let scaled: Vec<(&[f64], f64, f64)> = self
            .cols
            .iter()
            .zip(&self.dims)
            .zip(y)
            .map(|((c, &j), &yj)| (c.as_slice(), yj, 1.0 / kde.h[j]))
            .collect();
        // Lower bound of each leaf: the scan's arithmetic on the box's nearest point.
        let mut order: Vec<(f64, usize)> = (0..self.n_leaves())
            .filter_map(|l| {
                let mut acc = 0.0f64;
                for (kk, &(_, yj, ih)) in scaled.iter().enumerate() {
                    let v = yj.clamp(self.lo[l * k + kk], self.hi[l * k + kk]);
                    let u = (yj - v) * ih;
                    acc += u * u;
                }
                (acc <= d_max).then_some((acc, l))
            })
            .collect();
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let cap = cap.unwrap_or(usize::MAX);
        let mut tau = d_max;
        let mut kept: Vec<(usize, f64)> = Vec::new();
        let mut within = 0usize;
        // Log-sum-exp of -d/2 over every visited sample within d_max, kept as (max, sum).
        let (mut lse_m, mut lse_s) = (f64::NEG_INFINITY, 0.0f64);
        let mut buf: Vec<(usize, f64)> = Vec::with_capacity(BLOCK);
        let mut scanned = 0usize;
        let mut pruned = false;
        for &(lb, l) in &order {
            if lb > tau {
                // This leaf and every later one might hold samples within d_max; none can
                // enter the cap.
                pruned = true;
                break;
            }
            let (a, b) = (self.starts[l], self.starts[l + 1]);
            buf.clear();
            scan_block_dispatch(&scaled, a, b - a, d_max, &mut buf);
            scanned += b - a;
            within += buf.len();
            for &(p, d) in &buf {
                let t = -0.5 * d;
                if t > lse_m {
                    lse_s = lse_s * (lse_m - t).exp() + 1.0;
                    lse_m = t;
                } else {
                    lse_s += (t - lse_m).exp();
                }
                if d <= tau {
                    kept.push((self.perm[p], d));
                }
            }
            if cap != usize::MAX && kept.len() >= 2 * cap {
                kept.select_nth_unstable_by(cap - 1, by_distance);
                kept.truncate(cap);
                tau = kept[cap - 1].1;
            }
        }
        if kept.is_empty() {
            return (None, scanned);
        }
        let mut dropped_mass = 0.0;
        if kept.len() > cap {
            kept.select_nth_unstable_by(cap - 1, by_distance);
            kept.truncate(cap);
        }
        kept.sort_unstable_by_key(|p| p.0);
        if within > kept.len() {
            let lse_full = lse_m + lse_s.ln();
            let t: Vec<f64> = kept.iter().map(|p| -0.5 * p.1).collect();
            dropped_mass = (-(super::logsumexp(&t) - lse_full).exp_m1()).max(0.0);
        }
        let sel = Selection {
            sel: kept,
            n_within: within,
            empty: false,
            fallback_used: false,
            dropped_mass,
            stats_exact: !pruned,
        };
        (Some(sel), scanned)
    }
}

/// Splits `perm` in place into leaves of at most [`LEAF`] samples (pushing their lengths in
/// order): the median of the dimension with the largest spread in bandwidth units, ties by
/// sample index (deterministic whatever the thread count).
fn split(perm: &mut [usize], cols: &[&[f64]], ih: &[f64], lens: &mut Vec<usize>) {
    let n = perm.len();
    if n <= LEAF {
        lens.push(n);
        return;
    }
    let mut best = (f64::NEG_INFINITY, 0usize);
    for (kk, (c, &s)) in cols.iter().zip(ih).enumerate() {
        let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
        for &i in perm.iter() {
            a = a.min(c[i]);
            b = b.max(c[i]);
        }
        let spread = (b - a) * s;
        if spread > best.0 {
            best = (spread, kk);
        }
    }
    let c = cols[best.1];
    let mid = n / 2;
    perm.select_nth_unstable_by(mid, |&x, &y| c[x].total_cmp(&c[y]).then(x.cmp(&y)));
    let (left, right) = perm.split_at_mut(mid);
    if n >= 16 * 1024 {
        let mut lr = Vec::new();
        rayon::join(
            || split(left, cols, ih, lens),
            || split(right, cols, ih, &mut lr),
        );
        lens.extend(lr);
    } else {
        split(left, cols, ih, lens);
        split(right, cols, ih, lens);
    }
}
