//! Distinct modes among scored candidates: the best first, each at least a separation (in
//! bandwidths, scaled Euclidean distance) from those already taken. Both searches report their
//! modes through [`pick_modes`]; DE's f32 scores are rescored in f64 lazily ([`modes_rescored`]).

use crate::conditioning::Prepared;
use crate::MOTION_DIM;
use se3::Motion;

/// Largest difference between an f32 and the f64 log score that [`modes_rescored`] allows for:
/// ten times the f32 objective's tested error bound (`1e-4 + 1e-6 |score|` nats, for scores up
/// to 100 nats in size), so the modes it picks are those that rescoring every candidate would
/// pick. It must stay small: a converged population lies within a few hundredths of a nat.
const F32_SCORE_SLACK: f64 = 2e-3;

/// Up to `n_modes` distinct modes among the candidates `idx` (rows of `all`, scores `score`):
/// by decreasing score (ties by row), each at least `mode_separation` bandwidths from those
/// already taken.
pub(crate) fn pick_modes(
    all: &[f64],
    score: &[f64],
    idx: &[usize],
    scale: &[f64; MOTION_DIM],
    mode_separation: f64,
    n_modes: usize,
) -> (Vec<Motion>, Vec<f64>) {
    let mut order = idx.to_vec();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
    let sep2 = mode_separation * mode_separation;
    let mut modes: Vec<Motion> = Vec::new();
    let mut mode_scores = Vec::new();
    for i in order {
        if modes.len() == n_modes {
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
pub(crate) fn modes_rescored(
    prep: &Prepared,
    all: &[f64],
    fun32: &[f64],
    scale: &[f64; MOTION_DIM],
    mode_separation: f64,
    n_modes: usize,
) -> (Vec<Motion>, Vec<f64>) {
    let n = fun32.len();
    let mut by32: Vec<usize> = (0..n).collect();
    by32.sort_by(|&a, &b| fun32[b].total_cmp(&fun32[a]).then(a.cmp(&b)));
    let mut exact = vec![f64::NEG_INFINITY; n];
    let mut done = 0;
    let mut k = (2 * n_modes).max(16).min(n);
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
        let picked = pick_modes(all, &exact, &by32[..k], scale, mode_separation, n_modes);
        let last = picked.1.last().copied().unwrap_or(f64::NEG_INFINITY);
        let rest_best = by32.get(k).map_or(f64::NEG_INFINITY, |&i| fun32[i]);
        if k == n || (picked.0.len() == n_modes && rest_best + F32_SCORE_SLACK < last) {
            return picked;
        }
        k = (2 * k).min(n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CondOptions, Precision, PredictOptions, ProductOfExperts};
    use kde::KernelDensity;
    use nalgebra::Isometry3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::sync::Arc;

    fn kde_from(rows: &[f64], dim: usize) -> Arc<KernelDensity> {
        Arc::new(KernelDensity::new(rows, dim, kde::BandwidthRule::Silverman).expect("kde"))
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
                let sep = opts.mode_separation;
                let want = pick_modes(&all, &f64s, &idx, &scale, sep, n_modes);
                let got = modes_rescored(&prep, &all, &f32s, &scale, sep, n_modes);
                assert_eq!(want, got, "trial {trial}, {n_modes} modes");
            }
        }
    }
}
