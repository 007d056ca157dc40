//! A leaf-bucketed k-d partition of the conditioning columns in their principal axes, so that
//! a capped conditional does not scan all N samples.
//!
//! At build time the conditioning columns are divided by the bandwidth and rotated onto their
//! principal axes (the eigenvectors of their covariance, largest variance first); the first
//! [`PROJ_DIMS`] rotated coordinates of every sample are kept. Push data has few latent causes,
//! so a handful of principal coordinates carry almost all of a distance: the squared distance
//! over them is a tight lower bound of the full one. The samples are split recursively at the
//! median of the rotated coordinate with the largest spread, down to leaves of at most
//! [`LEAF`] samples, and the columns (original and rotated) are copied in leaf order with each
//! leaf's bounding box in the rotated coordinates. The rotated coordinates and the boxes are
//! stored in f32 (they only filter; see [`filter_threshold`] and [`leaf_bounds`]).
//!
//! A query rotates `y` the same way, computes a lower bound of every leaf's squared distance
//! (the distance to its box), visits the leaves in increasing bound and keeps the
//! `max_samples` closest samples seen so far, their cap-th distance `tau` shrinking as it goes.
//! In a visited leaf each sample's rotated distance is a lower bound of its own distance: only
//! samples whose bound is at most `tau` get their exact distance. The search stops at the first
//! leaf whose bound exceeds `tau`.
//!
//! Exactness: the distance of every sample that can enter the cap is computed with the scan's
//! arithmetic (the same operations in the same order), so the selected samples, distances and
//! weights are the scan's bit for bit (tested, ties included). The bounds are in different
//! arithmetic (a rotation), so each is lowered by a margin far above its rounding error
//! ([`CondIndex::threshold`]) before it is compared; and when the bandwidth has changed since
//! the build (samples added), the bounds are scaled by the smallest squared ratio of the old
//! bandwidth to the new, which keeps them below the new distances. Only the statistics of the
//! samples the query never looked at ([`super::Conditional::stats_exact`]) are lost.

use crate::conditional::{dropped_fraction, keep_closest, Selection};
use crate::scan::{scan_block_dispatch, BLOCK};
use crate::KernelDensity;

/// Samples per leaf. Small leaves have tight boxes (more leaves pruned) but more bounds to
/// compute and sort; 128 measured best on the benchmark's data at N = 1e4 - 1e6.
pub const LEAF: usize = 64;

/// Rotated (principal) coordinates kept per sample for the bounds: on the benchmark's data
/// (four latent causes in 12-18 conditioning columns) four bound the cap's distances within a
/// few percent. Eight cost 16 more bytes a sample and expert and were no faster (a bound only
/// filters; the selection is exact whatever their number).
pub const PROJ_DIMS: usize = 4;

/// Members of a node looked at to choose its split dimension.
const SPREAD_SAMPLE: usize = 512;

/// The packed position of a tail sample (not in the leaves).
const TAIL: usize = 0xffff_ffff;

/// Relative margin of a bound against rounding (the rounding errors are ~1e-15 relative).
const REL_MARGIN: f64 = 1e-9;

/// Below this many samples the full scan is about as fast, and
/// [`KernelDensity::conditional_indexed`] uses it.
pub const MIN_INDEXED: usize = 4096;

/// The index of one set of conditioning dimensions of one [`KernelDensity`].
#[derive(Debug, Clone)]
pub struct CondIndex {
    dims: Vec<usize>,
    /// Samples `0..n_indexed` are in the leaves; later ones (added since) form a tail that every
    /// query scans.
    n_indexed: usize,
    /// Leaf `l` holds positions `starts[l] .. starts[l + 1]`.
    starts: Vec<usize>,
    /// Position of each sample index in leaf order, only where an index and a position do not
    /// pack into one word (otherwise empty: a selection carries the position with the index).
    inv: Vec<usize>,
    /// The same where they pack (otherwise empty): the density's rare paths find a sample's
    /// row through it once the index holds the samples.
    inv32: Vec<u32>,
    /// The samples in leaf order, row-major, `width + 1` values each: the conditioning
    /// dimensions (in `dims` order), the sample's index (exact in f64 below 2^53), then the free
    /// dimensions in increasing order (a conditional's `z`). The index sits in the cache line
    /// that the exact distance has just read, where a separate array cost a miss per leaf.
    rows: Vec<f64>,
    /// Dimensions of the density (conditioning and free).
    width: usize,
    /// The rotated coordinates rounded to f32, leaf by leaf: leaf `l` (positions `a .. a +
    /// len`) holds coordinate `r` of its samples at `proj[a * m + r * len ..][.. len]`. They
    /// only filter (with a margin over their rounding, [`filter_threshold`]), so half the bytes
    /// of f64 serve: at N = 1e5 the filter's reads are most of a query's memory traffic.
    proj: Vec<f32>,
    /// Rotated coordinates kept per sample (`m`).
    n_proj: usize,
    /// The bandwidths of `dims` at the build, the mean of the scaled columns and the rotation
    /// (`basis[k * m + r]`: component `k` of axis `r`, `m = proj.len()`).
    h_build: Vec<f64>,
    mean: Vec<f64>,
    basis: Vec<f64>,
    /// Largest norm of a centred scaled sample (sets the margin of the bounds).
    radius: f64,
    /// Bounding boxes in the rotated coordinates, `lo[r * n_leaves + l] ..= hi[r * n_leaves +
    /// l]` (one column per coordinate, so the bounds of all leaves are one vectorised pass),
    /// the extremes of their samples' f32 coordinates ([`f32_box`]), which is all the filter
    /// reads; every query reads all of them.
    lo: Vec<f32>,
    hi: Vec<f32>,
}

/// The principal axes of the rows `x` (`n x k`, row-major), largest variance first: at most
/// `m` of them, as `basis[j * m + r]`.
fn principal_axes(x: &[f64], k: usize, m: usize) -> Vec<f64> {
    let n = x.len() / k.max(1);
    let mut cov = nalgebra::DMatrix::<f64>::zeros(k, k);
    // At most 20,000 evenly spaced rows: the axes only need to be good, not exact.
    let step = n.div_ceil(20_000).max(1);
    let mut cnt = 0.0f64;
    for row in x.chunks_exact(k).step_by(step) {
        for a in 0..k {
            for b in a..k {
                cov[(a, b)] += row[a] * row[b];
            }
        }
        cnt += 1.0;
    }
    for a in 0..k {
        for b in a..k {
            let v = cov[(a, b)] / cnt.max(1.0);
            cov[(a, b)] = v;
            cov[(b, a)] = v;
        }
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| {
        eig.eigenvalues[b]
            .total_cmp(&eig.eigenvalues[a])
            .then(a.cmp(&b))
    });
    let mut basis = vec![0.0; k * m];
    for (r, &c) in order.iter().take(m).enumerate() {
        for j in 0..k {
            let v = eig.eigenvectors[(j, c)];
            basis[j * m + r] = if v.is_finite() { v } else { 0.0 };
        }
    }
    basis
}

impl CondIndex {
    /// Builds the index of `kde` over `dims` (checked by the caller).
    pub(crate) fn build(kde: &KernelDensity, dims: &[usize]) -> Self {
        let k = dims.len();
        let n = kde.n;
        let m = PROJ_DIMS.min(k);
        let h_build: Vec<f64> = dims.iter().map(|&j| kde.h[j]).collect();
        let cols = kde.cols();
        let mean: Vec<f64> = dims
            .iter()
            .zip(&h_build)
            .map(|(&j, h)| cols[j].iter().map(|v| v / h).sum::<f64>() / n.max(1) as f64)
            .collect();
        // Centred scaled rows.
        let mut rows = vec![0.0; n * k];
        for (kk, (&j, h)) in dims.iter().zip(&h_build).enumerate() {
            for (i, v) in cols[j].iter().enumerate() {
                rows[i * k + kk] = v / h - mean[kk];
            }
        }
        let basis = principal_axes(&rows, k, m);
        let radius = rows
            .chunks_exact(k.max(1))
            .map(|r| r.iter().map(|v| v * v).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        let mut proj_rows: Vec<Vec<f64>> = vec![vec![0.0; n]; m];
        for (i, row) in rows.chunks_exact(k.max(1)).enumerate() {
            let p = project(row, &basis, m);
            for (r, v) in p.iter().enumerate().take(m) {
                proj_rows[r][i] = *v;
            }
        }
        drop(rows);
        let pcols: Vec<&[f64]> = proj_rows.iter().map(Vec::as_slice).collect();
        let ones = vec![1.0; m];
        let mut perm: Vec<usize> = (0..n).collect();
        let mut lens = Vec::new();
        split(&mut perm, &pcols, &ones, &mut lens);
        let mut starts = Vec::with_capacity(lens.len() + 1);
        starts.push(0);
        for l in &lens {
            starts.push(starts.last().copied().unwrap_or(0) + l);
        }
        let mut is_cond = vec![false; kde.dim];
        for &j in dims {
            is_cond[j] = true;
        }
        let order: Vec<usize> = dims
            .iter()
            .copied()
            .chain((0..kde.dim).filter(|&j| !is_cond[j]))
            .collect();
        let width = order.len();
        // Rows written in place in leaf order from blocks of samples: the column reads are
        // sequential and a block's rows (512 of them) stay in cache while its columns are
        // scattered into them. (A row-major copy in sample order first, then moved whole, cost
        // a third copy of the samples at the fit's peak.)
        let mut pos_of = vec![0usize; n];
        for (p, &i) in perm.iter().enumerate() {
            pos_of[i] = p;
        }
        let stride = width + 1;
        let mut out_rows = vec![0.0; n * stride];
        for a0 in (0..n).step_by(512) {
            let b0 = (a0 + 512).min(n);
            for (c, &j) in order.iter().enumerate() {
                let slot = if c < k { c } else { c + 1 };
                for (&v, &p) in cols[j][a0..b0].iter().zip(&pos_of[a0..b0]) {
                    out_rows[p * stride + slot] = v;
                }
            }
            for (i, &p) in pos_of.iter().enumerate().take(b0).skip(a0) {
                out_rows[p * stride + k] = i as f64;
            }
        }
        drop(cols);
        // The rotated coordinates row-major too (one cache line per sample for m = 8).
        let mut prow = vec![0.0; n * m];
        for (r, c) in proj_rows.iter().enumerate() {
            for (i, &v) in c.iter().enumerate() {
                prow[i * m + r] = v;
            }
        }
        // Only needed where positions and indices do not pack into one word (see `select`).
        let inv32: Vec<u32> = if packs(n) {
            pos_of.iter().map(|&p| p as u32).collect()
        } else {
            Vec::new()
        };
        let inv = if packs(n) { Vec::new() } else { pos_of };
        let n_leaves = lens.len();
        let mut proj = vec![0.0f32; n * m];
        let mut lo = vec![0.0f32; n_leaves * m];
        let mut hi = vec![0.0f32; n_leaves * m];
        for l in 0..n_leaves {
            let (a, b) = (starts[l], starts[l + 1]);
            let len = b - a;
            for (t, &i) in perm[a..b].iter().enumerate() {
                for r in 0..m {
                    proj[a * m + r * len + t] = prow[i * m + r] as f32;
                }
            }
            // The boxes of the f32 coordinates.
            for r in 0..m {
                let (l32, h32) = f32_box(perm[a..b].iter().map(|&i| prow[i * m + r]));
                lo[r * n_leaves + l] = l32;
                hi[r * n_leaves + l] = h32;
            }
        }
        Self {
            dims: dims.to_vec(),
            n_indexed: n,
            inv,
            inv32,
            starts,
            rows: out_rows,
            width,
            proj,
            n_proj: m,
            h_build,
            mean,
            basis,
            radius,
            lo,
            hi,
        }
    }

    /// The sample index at position `p` in leaf order.
    #[inline(always)]
    fn index_at(&self, p: usize) -> usize {
        self.rows[p * (self.width + 1) + self.dims.len()] as usize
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

    /// The density's columns (`dim` of them, `n` samples, `n` at least `n_indexed`) read back
    /// from the rows: the index holds every sample once the density has dropped its own
    /// columns (`crate::density::Columns`), and only then is this called.
    pub(crate) fn read_columns(&self, dim: usize, n: usize) -> Vec<Vec<f64>> {
        let k = self.dims.len();
        let stride = self.width + 1;
        let slot = self.slots(dim);
        let mut cols = vec![vec![0.0; n]; dim];
        for row in self.rows.chunks_exact(stride) {
            let i = row[k] as usize;
            for (col, &s) in cols.iter_mut().zip(&slot) {
                col[i] = row[s];
            }
        }
        cols
    }

    /// The row slot of each of the density's `dim` dimensions.
    fn slots(&self, dim: usize) -> Vec<usize> {
        let k = self.dims.len();
        let mut slot = vec![usize::MAX; dim];
        for (c, &j) in self.dims.iter().enumerate() {
            slot[j] = c;
        }
        let free: Vec<usize> = (0..dim).filter(|&j| slot[j] == usize::MAX).collect();
        for (c, j) in free.into_iter().enumerate() {
            slot[j] = k + 1 + c;
        }
        slot
    }

    /// The position in leaf order of sample `i` (below `n_indexed`).
    fn position(&self, i: usize) -> usize {
        if self.inv.is_empty() {
            self.inv32[i] as usize
        } else {
            self.inv[i]
        }
    }

    /// Dimensions `dims` of the samples `idx` (below `n_indexed`), row-major in `idx` order.
    pub(crate) fn gather(&self, dim: usize, idx: &[usize], dims: &[usize]) -> Vec<f64> {
        let slot = self.slots(dim);
        let stride = self.width + 1;
        let mut out = Vec::with_capacity(idx.len() * dims.len());
        for &i in idx {
            let r = self.position(i) * stride;
            out.extend(dims.iter().map(|&j| self.rows[r + slot[j]]));
        }
        out
    }

    /// `f(i, d)` for every sample `i` in the rows, in leaf order, `d` its squared distance to
    /// `y` over `dims` with the inverse bandwidths `ih`, in the scan's arithmetic (the same
    /// operations in the same order as [`crate::scan::scan_block`]).
    pub(crate) fn distances(
        &self,
        dim: usize,
        y: &[f64],
        dims: &[usize],
        ih: &[f64],
        mut f: impl FnMut(usize, f64),
    ) {
        let slot = self.slots(dim);
        let terms: Vec<(usize, f64, f64)> = dims
            .iter()
            .zip(y.iter().zip(ih))
            .map(|(&j, (&yj, &h))| (slot[j], yj, h))
            .collect();
        let k = self.dims.len();
        for row in self.rows.chunks_exact(self.width + 1) {
            let mut acc = 0.0f64;
            for &(s, yj, h) in &terms {
                let u = (yj - row[s]) * h;
                acc += u * u;
            }
            f(row[k] as usize, acc);
        }
    }

    /// Number of leaves.
    pub fn n_leaves(&self) -> usize {
        self.starts.len() - 1
    }

    /// Bytes held: the copied and rotated columns (with the indices), the positions and the boxes.
    pub fn bytes(&self) -> usize {
        8 * (self.rows.len() + self.inv.len() + self.starts.len())
            + 4 * (self.inv32.len() + self.proj.len() + self.lo.len() + self.hi.len())
            + 8 * self.basis.len()
    }

    /// The largest rotated squared distance `b` (of a sample, or of a leaf's box) for which the
    /// true squared distance may be at most `tau`: with `s` the squared ratio of the build's
    /// bandwidth to today's (at least its smallest, `scale`) and `e` a bound on the rotation's
    /// rounding error in distance units, the true distance is at least
    /// `scale (1 - REL_MARGIN) (sqrt(b) - e)^2`; this solves that for `b` and rounds up.
    fn threshold(&self, tau: f64, scale: f64, err: f64) -> f64 {
        let t = (tau / (scale * (1.0 - REL_MARGIN))).max(0.0).sqrt() + err;
        t * t * (1.0 + REL_MARGIN)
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
        let k = self.dims.len();
        let m = self.n_proj;
        let stride = self.width + 1;
        // The exact distance's terms, as the scan computes them.
        let exact: Vec<(f64, f64)> = self
            .dims
            .iter()
            .zip(y)
            .map(|(&j, &yj)| (yj, 1.0 / kde.h[j]))
            .collect();
        // The query in the rotated coordinates, and how far the bounds may be off.
        let yc: Vec<f64> = y
            .iter()
            .zip(&self.h_build)
            .zip(&self.mean)
            .map(|((v, h), c)| v / h - c)
            .collect();
        let py = project(&yc, &self.basis, m);
        let py32: [f32; PROJ_DIMS] = py.map(|v| v as f32);
        let ynorm = yc.iter().map(|v| v * v).sum::<f64>().sqrt();
        let err = 1e-9 * (self.radius + ynorm) * (k as f64).sqrt() + f64::MIN_POSITIVE;
        // How far the f32 filter's distance may be from the f64 one, in distance units.
        let err32 = 8.0 * f64::from(f32::EPSILON) * (self.radius + ynorm) + f64::MIN_POSITIVE;
        let scale = self
            .dims
            .iter()
            .zip(&self.h_build)
            .map(|(&j, hb)| (hb / kde.h[j]).powi(2))
            .fold(f64::INFINITY, f64::min);
        // (`err32` is finite where `err` is: both scale `radius + ynorm`.)
        // (Leaf numbers are u32 below: more leaves than that would be 2^38 samples.)
        let usable = scale.is_finite()
            && scale > 0.0
            && err.is_finite()
            && u32::try_from(self.n_leaves()).is_ok();
        if !usable {
            return None;
        }
        let nl = self.n_leaves();
        let mut lbs = vec![0.0f32; nl];
        leaf_bounds_dispatch(&py32[..m], &self.lo, &self.hi, &mut lbs);
        let thr_max = self.threshold(d_max, scale, err);
        // Leaves that may hold a sample within d_max, sorted lazily by bound (ties by leaf):
        // a step needs the first few dozen, so sorting all of them would cost more.
        let thr32_max = filter_threshold(thr_max, err32);
        // Each as one key, the bound's bits above the leaf's number: the bounds are sums of
        // squares from +0.0, never negative or NaN, so their bits order as their values and
        // the keys as (bound, leaf); integer keys select and sort faster than pairs compared
        // by a closure. Collected without a branch: about 60% of the leaves pass, at random, so
        // a branch would miss about every other time.
        let key = |b: f32, l: usize| (u64::from(b.to_bits()) << 32) | l as u64;
        let bound_of = |k: u64| f32::from_bits((k >> 32) as u32);
        let leaf_of = |k: u64| (k & 0xffff_ffff) as usize;
        let mut order: Vec<u64> = vec![0; nl];
        let mut kept_leaves = 0;
        for (l, &b) in lbs.iter().enumerate() {
            order[kept_leaves] = key(b, l);
            kept_leaves += usize::from(b <= thr32_max);
        }
        order.truncate(kept_leaves);
        let mut sorted = 0usize;
        let cap = cap.unwrap_or(usize::MAX);
        let mut tau = d_max;
        let mut thr = thr_max;
        let mut kept: Vec<(usize, f64)> = Vec::new();
        let mut within = 0usize;
        // -d/2 of every sample found within d_max (for the dropped mass).
        let mut neg: Vec<f64> = Vec::new();
        let mut buf: Vec<(usize, f64)> = Vec::with_capacity(BLOCK);
        // Whether a sample that might be within d_max was left unexamined.
        let mut pruned = false;
        // A visited block's samples within d_max, `(sample index, d)`.
        let mut take = |buf: &[(usize, f64)], tau: &mut f64, thr: &mut f64| {
            within += buf.len();
            for &(i, d) in buf {
                neg.push(-0.5 * d);
                if d <= *tau {
                    kept.push((i, d));
                }
            }
            if cap != usize::MAX && kept.len() >= cap && (*tau == d_max || kept.len() >= 2 * cap) {
                keep_closest(&mut kept, cap);
                // The cap-th distance: the largest kept one (`keep_closest` leaves it last
                // when it dropped any; with exactly `cap` kept it did nothing).
                *tau = kept.iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max);
                *thr = self.threshold(*tau, scale, err);
            }
        };
        // Indices and positions fit in 32 bits each (the tail's are packed too).
        let packed = packs(kde.n);
        // The tail (samples added since the build), in blocks over the density's own columns
        // (which it holds when it has more samples than the index).
        let cols = (kde.n > self.n_indexed).then(|| kde.cols());
        if let Some(cols) = &cols {
            let tail: Vec<(&[f64], f64, f64)> = self
                .dims
                .iter()
                .zip(y)
                .map(|(&j, &yj)| (cols[j].as_slice(), yj, 1.0 / kde.h[j]))
                .collect();
            for a in (self.n_indexed..kde.n).step_by(BLOCK) {
                let len = BLOCK.min(kde.n - a);
                buf.clear();
                scan_block_dispatch(&tail, a, len, d_max, &mut buf);
                if packed {
                    buf.iter_mut().for_each(|p| p.0 = (p.0 << 32) | TAIL);
                }
                take(&buf, &mut tau, &mut thr);
            }
        }
        let mut lb = [0.0f32; LEAF];
        let mut pos: Vec<usize> = Vec::with_capacity(LEAF);
        // `(position, rotated distance)` of the filtered samples of the leaf before this one
        // (`pend`), and of this one (`next_pend`).
        let mut pend: Vec<(usize, f32)> = Vec::with_capacity(LEAF);
        let mut next_pend: Vec<(usize, f32)> = Vec::with_capacity(LEAF);
        let mut i = 0;
        loop {
            // The filter's threshold, the boxes' too ([`leaf_bounds`]): `thr` changes only in
            // `take`, after all of its uses below.
            let thr32 = filter_threshold(thr, err32);
            // The next leaf to visit, if any.
            let leaf = 'next: {
                if i >= order.len() {
                    break 'next None;
                }
                if i == sorted {
                    // The threshold only shrinks: leaves not yet sorted whose bound exceeds it
                    // now can never be visited, so they leave the selection before it (most of
                    // them once the cap is full), and the search is as pruned as at a break.
                    let before = order.len();
                    let mut w = sorted;
                    for r in sorted..before {
                        if bound_of(order[r]) <= thr32 {
                            order[w] = order[r];
                            w += 1;
                        }
                    }
                    order.truncate(w);
                    if w < before {
                        pruned = true;
                    }
                    if sorted == order.len() {
                        break 'next None;
                    }
                    // Sort the next (at least 32, doubling) leaves: the smallest bounds not yet
                    // taken.
                    let want = (2 * sorted).max(32).min(order.len());
                    let rest = &mut order[sorted..];
                    if want - sorted < rest.len() {
                        rest.select_nth_unstable(want - sorted - 1);
                    }
                    rest[..want - sorted].sort_unstable();
                    sorted = want;
                }
                let (bound, l) = (bound_of(order[i]), leaf_of(order[i]));
                if bound > thr32 {
                    // This leaf and every later one might hold samples within d_max; none can
                    // enter the cap.
                    pruned = true;
                    break 'next None;
                }
                Some(l)
            };
            // A two-stage pipeline over the leaves: leaf i is filtered (its rotated coordinates
            // were fetched while leaf i - 1 was) and the rows of its samples that pass are
            // fetched, while the exact distances of leaf i - 1's are computed. At N = 1e5 the
            // leaves are in main memory; without the prefetches each leaf's loads waited in turn.
            if let Some(l) = leaf {
                if i + 1 < sorted {
                    let next = leaf_of(order[i + 1]);
                    let (a2, b2) = (self.starts[next], self.starts[next + 1]);
                    prefetch(&self.proj[a2 * m..b2 * m]);
                }
                let (a, b) = (self.starts[l], self.starts[l + 1]);
                let len = b - a;
                let lb = &mut lb[..len];
                leaf_filter_dispatch(&self.proj[a * m..b * m], m, &py32, lb);
                for (p, v) in lb.iter().enumerate() {
                    if *v <= thr32 {
                        next_pend.push((a + p, *v));
                        let r = (a + p) * stride;
                        prefetch(&self.rows[r..r + k + 1]);
                    }
                }
                if next_pend.len() < len {
                    pruned = true;
                }
            }
            // The exact distances of the previous leaf's samples that can still enter the cap
            // (`thr` may have shrunk since they were filtered).
            pos.clear();
            pos.extend(pend.iter().filter(|e| e.1 <= thr32).map(|e| e.0));
            if pos.len() < pend.len() {
                pruned = true;
            }
            pend.clear();
            buf.clear();
            exact_dispatch(&self.rows, stride, &exact, &pos, d_max, &mut buf);
            // `(index << 32 | position, d)`: orders as the index (ties of the cap) and keeps
            // the position for gathering z.
            if packed {
                buf.iter_mut()
                    .for_each(|p| p.0 = (self.index_at(p.0) << 32) | p.0);
            } else {
                buf.iter_mut().for_each(|p| p.0 = self.index_at(p.0));
            }
            take(&buf, &mut tau, &mut thr);
            std::mem::swap(&mut pend, &mut next_pend);
            if leaf.is_none() {
                break;
            }
            i += 1;
        }
        if kept.is_empty() {
            return None;
        }
        keep_closest(&mut kept, cap);
        // By index (the keys are distinct, so any sort gives this order): a radix sort, a third
        // of the comparison sort's time at the cap of 512 on the packed index's 32 bits.
        if packed {
            radsort::sort_by_key(&mut kept, |p| (p.0 >> 32) as u32);
        } else {
            radsort::sort_by_key(&mut kept, |p| p.0);
        }
        // The free dimensions of the kept samples, from their (nearby) leaf-ordered rows; the
        // tail's from the density's columns.
        let free = self.width - k;
        let mut z = Vec::with_capacity(kept.len() * free);
        let mut yk = Vec::with_capacity(kept.len() * k);
        let mut is_cond = vec![false; kde.dim];
        for &j in &self.dims {
            is_cond[j] = true;
        }
        for e in kept.iter_mut() {
            let (i, p) = if packed {
                (e.0 >> 32, e.0 & 0xffff_ffff)
            } else {
                (
                    e.0,
                    if e.0 < self.n_indexed {
                        self.inv[e.0]
                    } else {
                        TAIL
                    },
                )
            };
            e.0 = i;
            if p != TAIL {
                let r = p * stride;
                yk.extend_from_slice(&self.rows[r..r + k]);
                z.extend_from_slice(&self.rows[r + k + 1..r + stride]);
            } else if let Some(cols) = &cols {
                yk.extend(self.dims.iter().map(|&j| cols[j][i]));
                z.extend((0..kde.dim).filter(|&j| !is_cond[j]).map(|j| cols[j][i]));
            }
        }
        let dropped_mass = if within > kept.len() {
            dropped_fraction(&kept, super::logsumexp(&neg))
        } else {
            0.0
        };
        // Without a cap, tau stays d_max and only samples beyond d_max are skipped.
        let stats_exact = !pruned || cap == usize::MAX;
        Some(Selection {
            sel: kept,
            n_within: within,
            empty: false,
            fallback_used: false,
            dropped_mass,
            stats_exact,
            z: Some(z),
            y: Some(yk),
        })
    }
}

/// Whether a sample's index and its position fit in one word, 32 bits each (then the index
/// keeps no map from index to position).
fn packs(n: usize) -> bool {
    usize::BITS == 64 && n < (1usize << 32)
}

/// Asks the CPU to bring every cache line of `v` into its caches (a hint: no other effect).
/// The lines are those of `v`'s bytes wherever it starts in its first line: a row of the index
/// starts anywhere in a line (its stride is not a multiple of 64 bytes), and stepping 64 bytes
/// from its first element missed the last line of up to half the rows, which the exact distance
/// then waited for.
#[inline(always)]
fn prefetch<T>(v: &[T]) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let bytes = std::mem::size_of_val(v);
        if bytes == 0 {
            return;
        }
        let base = v.as_ptr().cast::<i8>();
        // From the start of the first line (at or before `base`) to the last byte's line.
        let lead = (base as usize % 64) as isize;
        let mut off = -lead;
        while off < bytes as isize {
            // SAFETY: `_mm_prefetch` reads nothing and changes no state a program can observe
            // (any address is allowed; this one is in a line of `v`); x86-64 always has SSE.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(base.wrapping_offset(off)) };
            off += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = v;
}

/// `row . basis` (the first `m` principal coordinates of a centred scaled row).
fn project(row: &[f64], basis: &[f64], m: usize) -> [f64; PROJ_DIMS] {
    let mut p = [0.0; PROJ_DIMS];
    for (j, v) in row.iter().enumerate() {
        for r in 0..m {
            p[r] += v * basis[j * m + r];
        }
    }
    p
}

/// The f32 filter's threshold: every sample whose rotated squared distance (in f64) is at most
/// `thr` has an f32 one at most this. Rounding the query's and the sample's coordinates to f32
/// and subtracting moves their difference by at most `3u (|py| + |p|) <= err32 / 2` in norm (`u
/// = 2^-24`; a rotation keeps norms, so `|p|` is at most the radius); the f32 sum of squares of
/// `m <= 8` terms errs by at most `9u` relative, far inside the `1e-5` added.
fn filter_threshold(thr: f64, err32: f64) -> f32 {
    let t = thr.max(0.0).sqrt() + err32;
    (t * t * (1.0 + 1e-5)) as f32
}

/// The interval of `vals` in f32: it holds each of them rounded to f32 (the rounding is
/// monotone, so the rounded extremes are the extremes of the rounded values).
pub(crate) fn f32_box(vals: impl Iterator<Item = f64> + Clone) -> (f32, f32) {
    (
        vals.clone().fold(f64::INFINITY, f64::min) as f32,
        vals.fold(f64::NEG_INFINITY, f64::max) as f32,
    )
}

/// Lower bounds of the leaves' f32 squared distances to `py`: per leaf, the distance to its box
/// (`lo` / `hi` hold one column of `out.len()` leaves per coordinate). Bit for bit at most the
/// [`leaf_filter`] distance of each of its samples: the box holds their f32 coordinates, so each
/// coordinate's difference is at most theirs in magnitude, and rounding, squaring and adding in
/// the same order (no fused operations) are monotone. So the filter's threshold prunes the boxes
/// with no margin of their own.
#[inline(always)]
fn leaf_bounds(py: &[f32], lo: &[f32], hi: &[f32], out: &mut [f32]) {
    let nl = out.len();
    out.iter_mut().for_each(|v| *v = 0.0);
    for (r, &q) in py.iter().enumerate() {
        let (l, h) = (&lo[r * nl..(r + 1) * nl], &hi[r * nl..(r + 1) * nl]);
        for ((a, &lv), &hv) in out.iter_mut().zip(l).zip(h) {
            let u = (lv - q).max(0.0) + (q - hv).max(0.0);
            *a += u * u;
        }
    }
}

/// [`leaf_bounds`] on the widest vectors this CPU has.
pub(crate) fn leaf_bounds_dispatch(py: &[f32], lo: &[f32], hi: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        #[target_feature(enable = "avx512f,avx2")]
        fn avx512(py: &[f32], lo: &[f32], hi: &[f32], out: &mut [f32]) {
            leaf_bounds(py, lo, hi, out);
        }
        #[target_feature(enable = "avx2")]
        fn avx2(py: &[f32], lo: &[f32], hi: &[f32], out: &mut [f32]) {
            leaf_bounds(py, lo, hi, out);
        }
        if std::is_x86_feature_detected!("avx512f") && crate::scan::simd::has_avx2() {
            // SAFETY: the CPU has AVX-512F and AVX2 (checked on the line above).
            return unsafe { avx512(py, lo, hi, out) };
        }
        if crate::scan::simd::has_avx2() {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { avx2(py, lo, hi, out) };
        }
    }
    leaf_bounds(py, lo, hi, out);
}

/// The rotated squared distances to `py` of one leaf's samples, from its block `proj`
/// (`m` coordinates of `out.len()` samples, coordinate by coordinate), in f32.
#[inline(always)]
fn leaf_filter(proj: &[f32], m: usize, py: &[f32; PROJ_DIMS], out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let len = out.len();
    for (c, &q) in proj.chunks_exact(len.max(1)).zip(&py[..m]) {
        for (o, &v) in out.iter_mut().zip(c) {
            let u = q - v;
            *o += u * u;
        }
    }
}

/// The scan's squared distances of the positions `pos` (the same operations in the same
/// order as [`crate::scan::scan_block`], four samples side by side), appending `(position,
/// d)` for `d <= d_max`.
#[inline(always)]
fn exact(
    rows: &[f64],
    width: usize,
    terms: &[(f64, f64)],
    pos: &[usize],
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    let k = terms.len();
    let mut quads = pos.chunks_exact(4);
    for q in &mut quads {
        let r: [&[f64]; 4] = std::array::from_fn(|t| &rows[q[t] * width..q[t] * width + k]);
        let mut acc = [0.0f64; 4];
        for (j, &(yj, ih)) in terms.iter().enumerate() {
            for t in 0..4 {
                let u = (yj - r[t][j]) * ih;
                acc[t] += u * u;
            }
        }
        for t in 0..4 {
            if acc[t] <= d_max {
                out.push((q[t], acc[t]));
            }
        }
    }
    for &p in quads.remainder() {
        let r = &rows[p * width..p * width + k];
        let mut acc = 0.0f64;
        for (&v, &(yj, ih)) in r.iter().zip(terms) {
            let u = (yj - v) * ih;
            acc += u * u;
        }
        if acc <= d_max {
            out.push((p, acc));
        }
    }
}

pub(crate) fn leaf_filter_dispatch(proj: &[f32], m: usize, py: &[f32; PROJ_DIMS], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        #[target_feature(enable = "avx2")]
        fn avx2(proj: &[f32], m: usize, py: &[f32; PROJ_DIMS], out: &mut [f32]) {
            leaf_filter(proj, m, py, out);
        }
        if crate::scan::simd::has_avx2() {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { avx2(proj, m, py, out) };
        }
    }
    leaf_filter(proj, m, py, out);
}

fn exact_dispatch(
    rows: &[f64],
    width: usize,
    terms: &[(f64, f64)],
    pos: &[usize],
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        #[target_feature(enable = "avx2")]
        fn avx2(
            rows: &[f64],
            width: usize,
            terms: &[(f64, f64)],
            pos: &[usize],
            d_max: f64,
            out: &mut Vec<(usize, f64)>,
        ) {
            exact(rows, width, terms, pos, d_max, out);
        }
        if crate::scan::simd::has_avx2() {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { avx2(rows, width, terms, pos, d_max, out) };
        }
    }
    exact(rows, width, terms, pos, d_max, out);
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
