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

use crate::conditional::{dropped_fraction, keep_closest, Selection};
use crate::scan::{scan_block_dispatch, BLOCK};
use crate::KernelDensity;

/// Samples per leaf. Small leaves have tight boxes (more leaves pruned) but more bounds to
/// compute and sort; 128 measured best on the benchmark's data at N = 1e4 - 1e6.
pub const LEAF: usize = 128;

/// Members of a node looked at to choose its split dimension.
const SPREAD_SAMPLE: usize = 512;

/// Below this many samples the full scan is about as fast, and
/// [`KernelDensity::conditional_indexed`] uses it.
pub const MIN_INDEXED: usize = 4 * LEAF * 8;

/// The index of one set of conditioning dimensions of one [`KernelDensity`].
#[derive(Debug, Clone)]
pub struct CondIndex {
    dims: Vec<usize>,
    /// Samples `0..n_indexed` are in the leaves; later ones (added since) form a tail that every
    /// query scans.
    n_indexed: usize,
    /// Sample index of each position in leaf order.
    perm: Vec<usize>,
    /// Leaf `l` holds positions `starts[l] .. starts[l + 1]`.
    starts: Vec<usize>,
    /// `cols[k][p]`: conditioning dimension `dims[k]` of the sample at position `p`.
    cols: Vec<Vec<f64>>,
    /// Bounding boxes, `lo[k * n_leaves + l] ..= hi[k * n_leaves + l]` (one column per
    /// dimension, so the bounds of all leaves are computed in one vectorised pass).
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
                lo[kk * n_leaves + l] = part.iter().copied().fold(f64::INFINITY, f64::min);
                hi[kk * n_leaves + l] = part.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            }
        }
        Self {
            dims: dims.to_vec(),
            n_indexed: kde.n,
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

    /// Number of samples in the leaves (the density's count when the index was built).
    pub fn n_indexed(&self) -> usize {
        self.n_indexed
    }

    /// True when the samples added since the build are too many to scan at every query
    /// (more than a quarter of the indexed ones): the cache then rebuilds the index.
    pub(crate) fn is_stale(&self, n: usize) -> bool {
        n - self.n_indexed > (self.n_indexed / 4).max(2 * BLOCK)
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
    pub(crate) fn select(
        &self,
        kde: &KernelDensity,
        y: &[f64],
        d_max: f64,
        cap: Option<usize>,
    ) -> Option<Selection> {
        let scaled: Vec<(&[f64], f64, f64)> = self
            .cols
            .iter()
            .zip(&self.dims)
            .zip(y)
            .map(|((c, &j), &yj)| (c.as_slice(), yj, 1.0 / kde.h[j]))
            .collect();
        let nl = self.n_leaves();
        let mut lbs = vec![0.0f64; nl];
        crate::scan::leaf_bounds_dispatch(&scaled, &self.lo, &self.hi, &mut lbs);
        // Leaves that may hold a sample within d_max, sorted lazily by bound (ties by leaf):
        // a step needs the first few dozen, so sorting all of them would cost more.
        let mut order: Vec<(f64, usize)> = lbs
            .iter()
            .enumerate()
            .filter(|(_, b)| **b <= d_max)
            .map(|(l, b)| (*b, l))
            .collect();
        let by_bound = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        let mut sorted = 0usize;
        let cap = cap.unwrap_or(usize::MAX);
        let mut tau = d_max;
        let mut kept: Vec<(usize, f64)> = Vec::new();
        let mut within = 0usize;
        // -d/2 of every visited sample within d_max (for the dropped mass).
        let mut neg: Vec<f64> = Vec::new();
        let mut buf: Vec<(usize, f64)> = Vec::with_capacity(BLOCK);
        let mut pruned = false;
        // A visited block's samples, `(sample index, d)`.
        let mut take = |buf: &[(usize, f64)], tau: &mut f64| {
            within += buf.len();
            for &(i, d) in buf {
                neg.push(-0.5 * d);
                if d <= *tau {
                    kept.push((i, d));
                }
            }
            if cap != usize::MAX && kept.len() >= 2 * cap {
                keep_closest(&mut kept, cap);
                // The cap-th distance: `keep_closest` leaves it last.
                *tau = kept[cap - 1].1;
            }
        };
        // The tail (samples added since the build), in blocks over the density's own columns.
        if kde.n > self.n_indexed {
            let tail: Vec<(&[f64], f64, f64)> = self
                .dims
                .iter()
                .zip(y)
                .map(|(&j, &yj)| (kde.cols[j].as_slice(), yj, 1.0 / kde.h[j]))
                .collect();
            for a in (self.n_indexed..kde.n).step_by(BLOCK) {
                let len = BLOCK.min(kde.n - a);
                buf.clear();
                scan_block_dispatch(&tail, a, len, d_max, &mut buf);
                take(&buf, &mut tau);
            }
        }
        for i in 0..order.len() {
            if i == sorted {
                // Sort the next (at least 32, doubling) leaves: the smallest bounds not yet taken.
                let want = (2 * sorted).max(32).min(order.len());
                let rest = &mut order[sorted..];
                if want - sorted < rest.len() {
                    rest.select_nth_unstable_by(want - sorted - 1, by_bound);
                }
                rest[..want - sorted].sort_unstable_by(by_bound);
                sorted = want;
            }
            let (lb, l) = order[i];
            if lb > tau {
                // This leaf and every later one might hold samples within d_max; none can
                // enter the cap.
                pruned = true;
                break;
            }
            let (a, b) = (self.starts[l], self.starts[l + 1]);
            buf.clear();
            scan_block_dispatch(&scaled, a, b - a, d_max, &mut buf);
            buf.iter_mut().for_each(|p| p.0 = self.perm[p.0]);
            take(&buf, &mut tau);
        }
        if kept.is_empty() {
            return None;
        }
        keep_closest(&mut kept, cap);
        kept.sort_unstable_by_key(|p| p.0);
        let dropped_mass = if within > kept.len() {
            dropped_fraction(&kept, super::logsumexp(&neg))
        } else {
            0.0
        };
        let sel = Selection {
            sel: kept,
            n_within: within,
            empty: false,
            fallback_used: false,
            dropped_mass,
            stats_exact: !pruned,
        };
        Some(sel)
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
    // The spread from at most SPREAD_SAMPLE evenly spaced members (the split only needs a good
    // dimension, not the exact extent; the boxes are computed exactly afterwards).
    let step = n.div_ceil(SPREAD_SAMPLE);
    let mut best = (f64::NEG_INFINITY, 0usize);
    for (kk, (c, &s)) in cols.iter().zip(ih).enumerate() {
        let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
        for &i in perm.iter().step_by(step) {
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
