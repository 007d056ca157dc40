//! The coarse experts and the seeds of the search: each conditional resampled systematically
//! to [`super::COARSE_KERNELS`] kernels, and per expert its drawn kernel centres, weighted mean
//! and heaviest kernels as starting points in the common frame.

use super::{COARSE_KERNELS, SEED_DRAWS, SEED_HEAVIEST};
use crate::kernels::ExpertScorer;
use crate::MOTION_DIM;
use kde::Conditional;
use nalgebra::Isometry3;
use rand_chacha::ChaCha8Rng;
use se3::{FrameOffset, Motion};

pub(super) fn coarse_expert(
    c: &Conditional,
    full: &ExpertScorer,
    l: &Isometry3<f64>,
    rng: &mut ChaCha8Rng,
) -> (Option<ExpertScorer>, Vec<Motion>) {
    let back = FrameOffset::new(&l.inverse());
    let to_common = |z: &[f64]| back.express_motion(&std::array::from_fn(|j| z[j]));
    let lw = c.log_weights();
    let zs = c.samples();
    let n = c.len();
    // The weights once, for the cumulative weight and the weighted mean (the sums of
    // `Conditional::cdf`-order draws and of `Conditional::mean`, in the same order).
    let mut cdf = Vec::with_capacity(n);
    let mut mean = [0.0; MOTION_DIM];
    let mut acc = 0.0;
    for (v, zi) in lw.iter().zip(zs.chunks_exact(MOTION_DIM)) {
        let w = v.exp();
        acc += w;
        cdf.push(acc);
        for (a, b) in mean.iter_mut().zip(zi) {
            *a += w * b;
        }
    }
    let u0 = kde::uniform01(rng);
    // Systematic draw of k kernels: positions (i + u0) / k of the cumulative weight, each the
    // first kernel whose cumulative weight exceeds it (`partition_point`'s answer); the
    // positions increase, so one walk along `cdf` finds them all.
    let draw = |k: usize| -> Vec<usize> {
        let mut j = 0;
        (0..k)
            .map(|i| {
                let pos = (i as f64 + u0) / k as f64 * acc;
                while j < n && cdf[j] <= pos {
                    j += 1;
                }
                j.min(n - 1)
            })
            .collect()
    };
    let mut seeds: Vec<Motion> = Vec::with_capacity(SEED_DRAWS + 1 + SEED_HEAVIEST);
    let mut drawn = draw(SEED_DRAWS);
    drawn.dedup();
    for i in drawn {
        seeds.push(to_common(&zs[i * MOTION_DIM..(i + 1) * MOTION_DIM]));
    }
    if !c.is_empty() {
        seeds.push(to_common(&mean)); // c.mean(), bit for bit
    }
    // The heaviest kernels (ties by index): the first of the full scorer's order, which is
    // `c`'s kernels by decreasing weight, ties by index.
    debug_assert_eq!(full.order.len(), n);
    for &i in full.order.iter().take(SEED_HEAVIEST) {
        seeds.push(to_common(&zs[i * MOTION_DIM..(i + 1) * MOTION_DIM]));
    }
    if n <= COARSE_KERNELS {
        return (None, seeds); // the full conditional is coarse enough
    }
    // The coarse mixture: the drawn kernels, repeats merged (the draw is in cdf order).
    let idx = draw(COARSE_KERNELS);
    let mut rows = Vec::with_capacity(idx.len() * MOTION_DIM);
    let mut w = Vec::with_capacity(idx.len());
    let mut counts = Vec::with_capacity(idx.len());
    let mut k = 0;
    while k < idx.len() {
        let mut r = k + 1;
        while r < idx.len() && idx[r] == idx[k] {
            r += 1;
        }
        rows.extend_from_slice(&zs[idx[k] * MOTION_DIM..(idx[k] + 1) * MOTION_DIM]);
        w.push(((r - k) as f64 / COARSE_KERNELS as f64).ln());
        counts.push(r - k);
        k = r;
    }
    // Decreasing weight, ties by index: the weights are ln(count / COARSE_KERNELS), distinct for
    // distinct counts, so a stable sort on the counts (most of them 1) gives the scorer's order
    // without its radix sort.
    let mut order: Vec<usize> = (0..counts.len()).collect();
    order.sort_by_key(|&j| std::cmp::Reverse(counts[j]));
    (
        Some(ExpertScorer::from_rows_in_order(
            &rows,
            &w,
            c.bandwidth(),
            l,
            order,
        )),
        seeds,
    )
}
