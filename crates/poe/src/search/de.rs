//! Differential evolution over the search box of the selected samples (the paper's search).
//!
//! The population is seeded by sampling each expert's conditional and mapping the draws back to
//! the common frame (`x = log(L_e exp(z) L_e^-1)`), and the box bounds come from the selected
//! samples (mapped the same way) plus a margin of [`crate::DeSettings::bounds_margin`]
//! bandwidths. The objective is [`Prepared::score_serial`] in the chosen precision; distinct
//! modes come from the final population and the seeds ([`crate::modes`]).

use super::{Found, ModeSearch};
use crate::conditioning::Prepared;
use crate::kernels::SCORE_GROUP;
use crate::modes::{modes_rescored, pick_modes};
use crate::{DeSettings, PoeError, Precision, PredictOptions, SearchOptions, MOTION_DIM};
use de_opt::{DeError, DeOptions, Mutation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use se3::FrameOffset;
use std::f64::consts::PI;
use std::time::Instant;

/// Differential evolution ([`crate::Search::De`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct DifferentialEvolution;

/// Candidates per parallel DE task: two tasks per thread of the current pool (whole groups of
/// [`SCORE_GROUP`]). Fewer, larger tasks cut rayon's per-generation scheduling (a generation is
/// only ~20 us of work); two per thread still let a thread that ran late hand one over. The
/// results do not depend on it.
fn de_chunk(popsize: usize) -> usize {
    let tasks = 2 * rayon::current_num_threads().max(1);
    popsize.div_ceil(tasks).div_ceil(SCORE_GROUP).max(1) * SCORE_GROUP
}

/// Checks DE's own settings (population for the strategy, mutation, recombination, tolerance,
/// box margin) with DE's messages.
///
/// # Errors
/// [`PoeError::De`]; [`PoeError::Option`] naming `bounds_margin`.
pub fn check_options(de: &DeSettings) -> Result<(), PoeError> {
    crate::check_at_least_zero("bounds_margin", de.bounds_margin)?;
    let min = de.strategy.min_popsize();
    if de.popsize < min {
        return Err(DeError::PopulationTooSmall {
            strategy: de.strategy.name(),
            min,
            got: de.popsize,
        }
        .into());
    }
    let f_ok = |f: f64| f.is_finite() && (0.0..=2.0).contains(&f);
    match de.mutation {
        Mutation::Constant(f) if !f_ok(f) => {
            return Err(DeError::BadMutation(format!("{f}")).into())
        }
        Mutation::Dither(a, b) if !(f_ok(a) && f_ok(b) && a <= b) => {
            return Err(DeError::BadMutation(format!("({a}, {b})")).into())
        }
        _ => {}
    }
    if !(de.recombination.is_finite() && (0.0..=1.0).contains(&de.recombination)) {
        return Err(DeError::BadRecombination(de.recombination).into());
    }
    if !(de.tol.is_finite() && de.tol >= 0.0) {
        return Err(DeError::BadTol(de.tol).into());
    }
    Ok(())
}

impl ModeSearch for DifferentialEvolution {
    /// With DE's settings from `opts.search` (the defaults when it holds another search's).
    fn find(&self, prep: &Prepared, opts: &PredictOptions) -> Result<Found, PoeError> {
        let t0 = Instant::now();
        let default;
        let de = match &opts.search {
            SearchOptions::De(de) => de,
            SearchOptions::Newton(_) => {
                default = DeSettings::default();
                &default
            }
        };
        let scale = prep.scale();
        // Seeds and bounds from the selected samples, mapped to the common frame.
        let active: Vec<usize> = (0..prep.conds.len())
            .filter(|&i| !prep.conds[i].is_empty())
            .collect();
        let per = de.popsize / active.len();
        let extra = de.popsize % active.len();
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
        let mut seeds: Vec<f64> = Vec::with_capacity(de.popsize * MOTION_DIM);
        for part in parts {
            let (b, s) = part?;
            bx = merge(bx, b);
            seeds.extend(s);
        }
        let (lo, hi) = bx;
        let bounds: Vec<(f64, f64)> = (0..MOTION_DIM)
            .map(|j| {
                let m = de.bounds_margin * scale[j];
                let (mut a, mut b) = (lo[j] - m, hi[j] + m);
                if j >= 3 {
                    a = a.max(-PI);
                    b = b.min(PI);
                }
                (a, b.max(a))
            })
            .collect();

        let setup_s = t0.elapsed().as_secs_f64();
        let de_opts = DeOptions {
            popsize: de.popsize,
            max_generations: de.max_generations,
            tol: de.tol,
            seed: opts.seed ^ 0x9E37_79B9_7F4A_7C15,
            strategy: de.strategy,
            mutation: de.mutation,
            recombination: de.recombination,
            init: Some(seeds),
        };
        // Trials are built and scored in parallel, a group of candidates per task.
        let res = de_opt::minimize_par(
            |xs: &[f64], out: &mut [f64]| {
                prep.score_serial(xs, out, de.precision);
                for v in out.iter_mut() {
                    *v = -*v;
                }
                Ok(())
            },
            &bounds,
            &de_opts,
            de_chunk(de.popsize),
        )?;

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
        let (modes, mode_scores) = if de.precision == Precision::F64 {
            pick_modes(
                &all,
                &fun,
                &(0..fun.len()).collect::<Vec<_>>(),
                &scale,
                opts.mode_separation,
                opts.n_modes,
            )
        } else {
            modes_rescored(prep, &all, &fun, &scale, opts.mode_separation, opts.n_modes)
        };
        Ok(Found {
            modes,
            mode_scores,
            nfev: res.nfev,
            nit: res.nit,
            converged: res.converged,
            bounds,
            setup_s,
        })
    }
}
