//! Coarse-to-fine multi-start Newton ascent on the product of experts.
//!
//! The objective `sum_e log p_e(f_e(x))` is a smooth sum of logs of Gaussian mixtures, so one
//! sweep over an expert's kernels gives its value, gradient and a Hessian, and a few Newton steps
//! reach a mode. The search:
//!
//! 1. **Coarse experts.** Each conditional is resampled systematically to [`COARSE_KERNELS`]
//!    kernels (equal weights, repeated kernels merged into one of summed weight, the same
//!    bandwidth).
//! 2. **Seeds.** Per expert, [`SEED_DRAWS`] weighted kernel centres (a systematic draw), its
//!    weighted mean and its [`SEED_HEAVIEST`] heaviest kernels, mapped to the common frame
//!    through `f_e^-1`. One seed alone (the mean, or the heaviest kernel) lands on a lower mode
//!    on a few percent of steps; many seeds do not.
//! 3. **One Newton pass at `x`** per expert ([`step::expert_pass`]): the responsibilities
//!    `g_i` of the kernels at `z = f_e(x)` give `log p_e`, the mean `m` and covariance `C` of
//!    the kernel centres; the gradient is `J^T D (m - z)` and the Hessian
//!    `J^T (-D + D C D) J` (`D` the inverse squared bandwidth, `J` the Jacobian of `f_e`,
//!    [`step::frame_jacobian`]).
//! 4. **The step.** Newton's `-H^-1 g` where `-H` is positive definite (a Cholesky test), the
//!    EM / mean-shift step `(sum J^T D J)^-1 g` otherwise; capped at one bandwidth per
//!    coordinate and halved back while the log score falls.
//! 5. **Lock-step.** Every seed climbs until its step is below [`COARSE_TOL`] bandwidths (the
//!    coarse experts, whose passes sum their kernels in f32: [`moments::moments_f32`]) or
//!    [`FULL_TOL`] (the full ones, in f64), or for [`MAX_ITER`] iterations; a seed that comes
//!    within [`MERGE_DIST`] bandwidths of a better one stops, and so does a seed whose next
//!    trial point is that close to a better seed's (before its pass is spent on it).
//! 6. **Refine.** The coarse end points are grouped into distinct modes [`GROUP_DIST`] apart;
//!    the best [`REFINE`] (or `n_modes`, if more) climb on the full conditionals, the rest are
//!    rescored on them. The modes are returned best first by their full score.
//!
//! The only randomness is the systematic resampling's offset, one ChaCha stream per expert from
//! the step's seed; the seeds climb independently, so the result does not depend on the thread
//! count.
//!
//! The parts: [`step`] (one expert's pass, the Jacobian, the ascent step), [`moments`] (the
//! kernel sums of a pass in f64 and f32 and their SIMD dispatch), [`coarse`] (the coarse
//! experts and the seeds), and here the climb and the search.

mod coarse;
mod moments;
mod step;
#[cfg(test)]
mod tests;

use super::{Found, ModeSearch};
use crate::conditioning::Prepared;
use crate::kernels::ExpertScorer;
use crate::modes::pick_modes;
use crate::{PoeError, Precision, PredictOptions, MOTION_DIM};
use coarse::coarse_expert;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use se3::Motion;
use step::{advance, ascent_step, pass, scaled_dist2, step_size};

/// Kernels of each coarse expert: enough that the coarse product has the full one's modes (the
/// kernels are a weighted draw from it) at half the work of a conditional at the default cap
/// ([`crate::DEFAULT_MAX_SAMPLES`]).
pub const COARSE_KERNELS: usize = 128;

/// Weighted kernel centres drawn per expert as seeds.
pub const SEED_DRAWS: usize = 8;

/// Heaviest kernels per expert taken as seeds.
pub const SEED_HEAVIEST: usize = 2;

/// Most Newton iterations of one seed.
pub const MAX_ITER: usize = 30;

/// A coarse seed stops when its step is below this many bandwidths.
pub const COARSE_TOL: f64 = 1e-2;

/// A refined mode stops when its step is below this many bandwidths.
pub const FULL_TOL: f64 = 1e-4;

/// A seed within this many bandwidths of a better one stops (it would climb to the same mode).
pub const MERGE_DIST: f64 = 0.05;

/// Coarse end points closer than this many bandwidths are one mode.
pub const GROUP_DIST: f64 = 1.0;

/// Distinct coarse modes refined on the full conditionals (at least; `n_modes` if larger).
pub const REFINE: usize = 3;

/// Multi-start Newton search ([`crate::Search::Newton`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct MultiStartNewton;

/// One climbing seed.
#[derive(Debug, Clone)]
struct Climber {
    x: Motion,
    logp: f64,
    trial: Motion,
    step: [f64; MOTION_DIM],
    started: bool,
    active: bool,
    converged: bool,
    iters: usize,
    passes: usize,
}

impl Climber {
    fn new(x: Motion) -> Self {
        Self {
            x,
            logp: f64::NEG_INFINITY,
            trial: x,
            step: [0.0; MOTION_DIM],
            started: false,
            active: true,
            converged: false,
            iters: 0,
            passes: 0,
        }
    }

    /// The point this seed is at next: its trial while it climbs, else where it stopped.
    fn next_point(&self) -> &Motion {
        if self.active {
            &self.trial
        } else {
            &self.x
        }
    }

    /// One iteration: a pass at the trial point, then accept it and take the next step, or
    /// halve the step back.
    fn iterate(
        &mut self,
        scorers: &[&ExpertScorer],
        scale: &[f64; MOTION_DIM],
        tol: f64,
        precision: Precision,
    ) {
        let p = pass(scorers, &self.trial, precision);
        self.passes += 1;
        self.iters += 1;
        let ok = p.logp.is_finite();
        if !self.started || (ok && p.logp >= self.logp) {
            self.started = true;
            self.x = self.trial;
            self.logp = p.logp;
            let d = ascent_step(&p, scorers, &self.x);
            let mut d: [f64; MOTION_DIM] = std::array::from_fn(|j| d[j]);
            if !d.iter().all(|v| v.is_finite()) {
                self.active = false;
                return;
            }
            // At most one bandwidth per coordinate.
            let size = step_size(&d, scale);
            if size > 1.0 {
                d.iter_mut().for_each(|v| *v /= size);
            }
            if size.min(1.0) < tol {
                self.converged = true;
                self.active = false;
                return;
            }
            self.step = d;
        } else {
            // The log score fell: halve the step back.
            self.step.iter_mut().for_each(|v| *v *= 0.5);
            if step_size(&self.step, scale) < tol {
                self.converged = true;
                self.active = false;
                return;
            }
        }
        self.trial = advance(&self.x, &self.step);
        if self.iters >= MAX_ITER {
            self.active = false;
        }
    }
}

/// Climbs every start in lock-step (seeds in parallel; each seed's arithmetic is its own, so
/// the result does not depend on the thread count). With `merge`, after each iteration a seed
/// within [`MERGE_DIST`] bandwidths of a better one (ties: the earlier) stops, and so does a seed
/// whose trial point is within it of the better one's point (its trial while it climbs, its end
/// once it stopped). Most seeds' first Newton steps land together: the trial rule saves each but
/// one of them the pass at the common point (a third of the coarse passes on the bench's data).
fn climb(
    scorers: &[&ExpertScorer],
    starts: &[Motion],
    scale: &[f64; MOTION_DIM],
    tol: f64,
    merge: bool,
    precision: Precision,
) -> Vec<Climber> {
    let mut cs: Vec<Climber> = starts.iter().map(|x| Climber::new(*x)).collect();
    let merge2 = MERGE_DIST * MERGE_DIST;
    while cs.iter().any(|c| c.active) {
        if crate::par::is_serial() {
            cs.iter_mut()
                .filter(|c| c.active)
                .for_each(|c| c.iterate(scorers, scale, tol, precision));
        } else {
            cs.par_iter_mut()
                .filter(|c| c.active)
                .for_each(|c| c.iterate(scorers, scale, tol, precision));
        }
        if merge {
            for i in 0..cs.len() {
                if !cs[i].active {
                    continue;
                }
                let worse = (0..cs.len()).any(|j| {
                    j != i
                        && cs[j].started
                        && (cs[j].logp > cs[i].logp || (cs[j].logp == cs[i].logp && j < i))
                        && (scaled_dist2(&cs[i].x, &cs[j].x, scale) < merge2
                            || scaled_dist2(&cs[i].trial, cs[j].next_point(), scale) < merge2)
                });
                if worse {
                    cs[i].active = false;
                    cs[i].converged = true;
                }
            }
        }
    }
    cs
}

/// The Hessian of the product's log score at `x` (common frame) as a Newton pass computes it, in
/// f64 over the full conditionals (the frame map's second derivative left out): at a mode, minus
/// the precision of the Laplace approximation there.
pub fn log_score_hessian(prep: &Prepared, x: &Motion) -> [[f64; MOTION_DIM]; MOTION_DIM] {
    let full: Vec<&ExpertScorer> = prep.scorers.iter().collect();
    let h = pass(&full, x, Precision::F64).hess;
    std::array::from_fn(|i| std::array::from_fn(|j| h[(i, j)]))
}

impl ModeSearch for MultiStartNewton {
    fn find(&self, prep: &Prepared, opts: &PredictOptions) -> Result<Found, PoeError> {
        let scale = prep.scale();
        let active = prep.active();
        // Coarse experts and seeds, per expert in parallel (one ChaCha stream each).
        let one = |(k, (&i, full)): (usize, (&usize, &ExpertScorer))| {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
            rng.set_stream(k as u64);
            coarse_expert(&prep.conds[i], full, &prep.offsets[i], &mut rng)
        };
        let parts: Vec<(Option<ExpertScorer>, Vec<Motion>)> = if crate::par::is_serial() {
            active
                .iter()
                .zip(&prep.scorers)
                .enumerate()
                .map(one)
                .collect()
        } else {
            active
                .par_iter()
                .zip(prep.scorers.par_iter())
                .enumerate()
                .map(one)
                .collect()
        };
        let coarse: Vec<&ExpertScorer> = parts
            .iter()
            .zip(&prep.scorers)
            .map(|((c, _), full)| c.as_ref().unwrap_or(full))
            .collect();
        let starts: Vec<Motion> = parts.iter().flat_map(|(_, s)| s.iter().copied()).collect();
        let climbed = climb(&coarse, &starts, &scale, COARSE_TOL, true, Precision::F32);
        let mut nfev: usize = climbed.iter().map(|c| c.passes).sum();
        let nit_coarse = climbed.iter().map(|c| c.iters).max().unwrap_or(0);

        // Distinct coarse modes, best first.
        let ends: Vec<f64> = climbed.iter().flat_map(|c| c.x).collect();
        let scores: Vec<f64> = climbed.iter().map(|c| c.logp).collect();
        let idx: Vec<usize> = (0..climbed.len())
            .filter(|&i| climbed[i].started && scores[i].is_finite())
            .collect();
        let want = REFINE.max(opts.n_modes);
        let (groups, _) = pick_modes(&ends, &scores, &idx, &scale, GROUP_DIST, idx.len());
        let full: Vec<&ExpertScorer> = prep.scorers.iter().collect();
        let n_refine = want.min(groups.len());
        let refined = climb(
            &full,
            &groups[..n_refine],
            &scale,
            FULL_TOL,
            false,
            Precision::F64,
        );
        nfev += refined.iter().map(|c| c.passes).sum::<usize>();
        let nit_full = refined.iter().map(|c| c.iters).max().unwrap_or(0);
        let mut cand: Vec<f64> = refined.iter().flat_map(|c| c.x).collect();
        let mut cand_scores: Vec<f64> = refined.iter().map(|c| c.logp).collect();
        // Further modes (only when more are asked for than refined): rescored on the full
        // conditionals.
        let rest = &groups[n_refine..groups.len().min(want)];
        if !rest.is_empty() {
            let xs: Vec<f64> = rest.iter().flatten().copied().collect();
            let mut out = vec![0.0; rest.len()];
            prep.score_batch(&xs, &mut out);
            nfev += rest.len();
            cand.extend(xs);
            cand_scores.extend(out);
        }
        let all: Vec<usize> = (0..cand_scores.len())
            .filter(|&i| cand_scores[i].is_finite())
            .collect();
        let (modes, mode_scores) = pick_modes(
            &cand,
            &cand_scores,
            &all,
            &scale,
            opts.mode_separation,
            opts.n_modes,
        );
        if modes.is_empty() {
            return Err(PoeError::Option(
                "search \"newton\": no seed reached a finite log score".into(),
            ));
        }
        Ok(Found {
            modes,
            mode_scores,
            nfev,
            nit: nit_coarse + nit_full,
            converged: refined.iter().all(|c| c.converged),
            bounds: Vec::new(),
            setup_s: 0.0,
        })
    }
}
