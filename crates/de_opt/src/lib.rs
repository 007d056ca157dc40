//! Differential evolution (Storn & Price) minimisation over box bounds.
//!
//! Each generation builds every trial vector from its own seeded random stream (Xoshiro256++,
//! keyed by the seed, the generation and the individual), evaluates them (in parallel with rayon
//! in [`minimize`] and [`minimize_par`], which also builds the trials in parallel, or through a
//! caller's batch function in [`minimize_batch`]), then selects. Because no stream depends on
//! evaluation order, results are bit-identical for a seed whatever the number of threads, and
//! the three drivers agree.
//!
//! Stopping is on `max_generations` or on an *absolute* tolerance: the standard deviation of the
//! population's objective values `<= tol`. (scipy's rule `std <= atol + tol * |mean|` makes the
//! stopping point depend on a constant offset added to the objective; this one does not.)
//!
//! `popsize` is the total number of individuals (scipy's `popsize` is a multiplier of D).

use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Errors of the optimiser.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeError {
    #[error("bounds: expected at least one dimension, got none")]
    EmptyBounds,
    #[error("bounds: expected finite low <= high, got [{low}, {high}] for dimension {index}")]
    BadBounds { index: usize, low: f64, high: f64 },
    #[error(
        "bounds: the width high - low of dimension {index} overflows to infinity ([{low}, {high}])"
    )]
    BoundsTooWide { index: usize, low: f64, high: f64 },
    #[error("popsize: strategy {strategy} needs at least {min} individuals, got {got}")]
    PopulationTooSmall {
        strategy: &'static str,
        min: usize,
        got: usize,
    },
    #[error("init: expected rows of {dim} values, got {len} values in all")]
    InitShape { dim: usize, len: usize },
    #[error("init: expected at most popsize = {popsize} rows, got {rows}")]
    InitTooLarge { rows: usize, popsize: usize },
    #[error("init: expected finite values, got {value} at flat index {index}")]
    InitNonFinite { index: usize, value: f64 },
    #[error("mutation: expected 0 <= F <= 2 (and min <= max for dither), got {0}")]
    BadMutation(String),
    #[error("recombination: expected 0 <= CR <= 1, got {0}")]
    BadRecombination(f64),
    #[error("tol: expected a finite number >= 0, got {0}")]
    BadTol(f64),
    #[error("unknown strategy {0:?}: expected one of rand1bin, best1bin, currenttobest1bin, rand2bin, best2bin")]
    UnknownStrategy(String),
    #[error("the objective function failed")]
    Aborted,
}

/// Mutation strategy (scipy names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// `r0 + F (r1 - r2)`
    Rand1Bin,
    /// `best + F (r0 - r1)`
    Best1Bin,
    /// `x_i + F (best - x_i) + F (r0 - r1)`
    CurrentToBest1Bin,
    /// `r0 + F (r1 - r2 + r3 - r4)`
    Rand2Bin,
    /// `best + F (r0 - r1 + r2 - r3)`
    Best2Bin,
}

impl Strategy {
    /// Parses a scipy-style name.
    ///
    /// # Errors
    /// [`DeError::UnknownStrategy`].
    pub fn parse(name: &str) -> Result<Self, DeError> {
        match name {
            "rand1bin" => Ok(Self::Rand1Bin),
            "best1bin" => Ok(Self::Best1Bin),
            "currenttobest1bin" => Ok(Self::CurrentToBest1Bin),
            "rand2bin" => Ok(Self::Rand2Bin),
            "best2bin" => Ok(Self::Best2Bin),
            other => Err(DeError::UnknownStrategy(other.to_string())),
        }
    }

    /// The scipy-style name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rand1Bin => "rand1bin",
            Self::Best1Bin => "best1bin",
            Self::CurrentToBest1Bin => "currenttobest1bin",
            Self::Rand2Bin => "rand2bin",
            Self::Best2Bin => "best2bin",
        }
    }

    /// Number of random individuals drawn, all distinct from each other and from the target.
    fn n_random(self) -> usize {
        match self {
            Self::Rand1Bin => 3,
            Self::Best1Bin | Self::CurrentToBest1Bin => 2,
            Self::Rand2Bin => 5,
            Self::Best2Bin => 4,
        }
    }

    /// Smallest population the strategy can run with.
    pub fn min_popsize(self) -> usize {
        self.n_random() + 1
    }
}

/// The differential weight F.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mutation {
    /// A constant F.
    Constant(f64),
    /// F drawn uniformly from `[min, max)` once per generation (dither).
    Dither(f64, f64),
}

/// Options of [`minimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct DeOptions {
    /// Total number of individuals.
    pub popsize: usize,
    /// Maximum number of generations (0 evaluates the initial population only).
    pub max_generations: usize,
    /// Absolute tolerance on the standard deviation of the population's objective values.
    pub tol: f64,
    pub seed: u64,
    pub strategy: Strategy,
    pub mutation: Mutation,
    /// Crossover probability CR.
    pub recombination: f64,
    /// Initial individuals, row-major (rows x D), clipped to the bounds; the remaining
    /// `popsize - rows` are drawn by Latin hypercube sampling.
    pub init: Option<Vec<f64>>,
}

impl Default for DeOptions {
    fn default() -> Self {
        Self {
            popsize: 60,
            max_generations: 1000,
            tol: 1e-8,
            seed: 0,
            strategy: Strategy::Rand1Bin,
            mutation: Mutation::Dither(0.5, 1.0),
            recombination: 0.7,
            init: None,
        }
    }
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct DeResult {
    /// Best point found (D,).
    pub x: Vec<f64>,
    /// Its objective value.
    pub fun: f64,
    /// Number of objective evaluations.
    pub nfev: usize,
    /// Number of generations run.
    pub nit: usize,
    /// True when the population spread fell to `tol`.
    pub converged: bool,
    /// Final population (popsize x D, row-major) and its objective values.
    pub population: Vec<f64>,
    pub population_fun: Vec<f64>,
    /// Initial population (after clipping and filling) and its objective values.
    pub init_population: Vec<f64>,
    pub init_fun: Vec<f64>,
}

fn uniform01<R: Rng>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

fn below<R: Rng>(rng: &mut R, n: usize) -> usize {
    ((uniform01(rng) * n as f64) as usize).min(n - 1)
}

/// NaN objective values count as +inf so that they never win a selection.
fn sanitize(v: f64) -> f64 {
    if v.is_nan() {
        f64::INFINITY
    } else {
        v
    }
}

fn validate(bounds: &[(f64, f64)], opts: &DeOptions) -> Result<(), DeError> {
    if bounds.is_empty() {
        return Err(DeError::EmptyBounds);
    }
    for (index, &(low, high)) in bounds.iter().enumerate() {
        if !(low.is_finite() && high.is_finite() && low <= high) {
            return Err(DeError::BadBounds { index, low, high });
        }
        // Mutation and initialisation scale by the width: an infinite one makes every
        // candidate infinite (or NaN) although both bounds are finite.
        if !(high - low).is_finite() {
            return Err(DeError::BoundsTooWide { index, low, high });
        }
    }
    let min = opts.strategy.min_popsize();
    if opts.popsize < min {
        return Err(DeError::PopulationTooSmall {
            strategy: opts.strategy.name(),
            min,
            got: opts.popsize,
        });
    }
    let f_ok = |f: f64| f.is_finite() && (0.0..=2.0).contains(&f);
    match opts.mutation {
        Mutation::Constant(f) if !f_ok(f) => return Err(DeError::BadMutation(format!("{f}"))),
        Mutation::Dither(a, b) if !(f_ok(a) && f_ok(b) && a <= b) => {
            return Err(DeError::BadMutation(format!("({a}, {b})")))
        }
        _ => {}
    }
    if !(opts.recombination.is_finite() && (0.0..=1.0).contains(&opts.recombination)) {
        return Err(DeError::BadRecombination(opts.recombination));
    }
    if !(opts.tol.is_finite() && opts.tol >= 0.0) {
        return Err(DeError::BadTol(opts.tol));
    }
    if let Some(init) = &opts.init {
        let d = bounds.len();
        if !init.len().is_multiple_of(d) {
            return Err(DeError::InitShape {
                dim: d,
                len: init.len(),
            });
        }
        if init.len() / d > opts.popsize {
            return Err(DeError::InitTooLarge {
                rows: init.len() / d,
                popsize: opts.popsize,
            });
        }
        if let Some(index) = init.iter().position(|v| !v.is_finite()) {
            return Err(DeError::InitNonFinite {
                index,
                value: init[index],
            });
        }
    }
    Ok(())
}

fn spread(f: &[f64]) -> f64 {
    if f.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    let n = f.len() as f64;
    let mean = f.iter().sum::<f64>() / n;
    (f.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt()
}

fn argmin(f: &[f64]) -> usize {
    let mut best = 0;
    for (i, v) in f.iter().enumerate() {
        if *v < f[best] {
            best = i;
        }
    }
    best
}

/// Minimises `f` over `bounds`, evaluating each generation's trial vectors in parallel.
///
/// # Errors
/// The argument errors of [`DeError`].
pub fn minimize<F>(f: F, bounds: &[(f64, f64)], opts: &DeOptions) -> Result<DeResult, DeError>
where
    F: Fn(&[f64]) -> f64 + Sync,
{
    let d = bounds.len().max(1);
    minimize_par(
        |xs: &[f64], out: &mut [f64]| {
            for (x, o) in xs.chunks_exact(d).zip(out.iter_mut()) {
                *o = f(x);
            }
            Ok(())
        },
        bounds,
        opts,
        1,
    )
}

/// Minimises with a batch objective: `eval(xs, out)` gets the candidates row-major (n x D) and
/// writes their n values. It is called serially, so it may hold a lock (the Python GIL) or
/// evaluate in any order it likes; returning `Err` aborts the run with that error.
///
/// # Errors
/// The argument errors of [`DeError`], or the evaluator's error.
pub fn minimize_batch<E>(
    mut eval: E,
    bounds: &[(f64, f64)],
    opts: &DeOptions,
) -> Result<DeResult, DeError>
where
    E: FnMut(&[f64], &mut [f64]) -> Result<(), DeError>,
{
    run(
        |gen: Option<&Generation<'_>>, xs: &mut [f64], out: &mut [f64]| {
            if let Some(g) = gen {
                let d = g.bounds.len();
                for (i, row) in xs.chunks_exact_mut(d).enumerate() {
                    g.trial(i, row);
                }
            }
            eval(xs, out)
        },
        bounds,
        opts,
    )
}

/// Minimises with an objective over chunks of candidates, building and evaluating every
/// generation's trial vectors in parallel: `eval(xs, out)` gets `chunk` candidates (fewer in the
/// last chunk) row-major and writes their values; chunks run on rayon's threads. Results are
/// those of [`minimize_batch`] with the same objective, bit for bit, whatever the number of
/// threads: each trial vector comes from its own random stream. With nothing serial between
/// two generations but the selection, both cores stay busy (a serial step between parallel
/// evaluations lets rayon's idle worker fall asleep, and waking it costs more than the step).
///
/// # Errors
/// The argument errors of [`DeError`], or the evaluator's error.
pub fn minimize_par<E>(
    eval: E,
    bounds: &[(f64, f64)],
    opts: &DeOptions,
    chunk: usize,
) -> Result<DeResult, DeError>
where
    E: Fn(&[f64], &mut [f64]) -> Result<(), DeError> + Sync,
{
    let chunk = chunk.max(1);
    run(
        |gen: Option<&Generation<'_>>, xs: &mut [f64], out: &mut [f64]| {
            let d = bounds.len();
            xs.par_chunks_mut(chunk * d)
                .zip(out.par_chunks_mut(chunk))
                .enumerate()
                .try_for_each(|(c, (x, o))| {
                    if let Some(g) = gen {
                        for (k, row) in x.chunks_exact_mut(d).enumerate() {
                            g.trial(c * chunk + k, row);
                        }
                    }
                    eval(x, o)
                })
        },
        bounds,
        opts,
    )
}

/// What building the trial vectors of one generation reads.
struct Generation<'a> {
    pop: &'a [f64],
    bounds: &'a [(f64, f64)],
    opts: &'a DeOptions,
    best: usize,
    f: f64,
    nit: usize,
}

impl Generation<'_> {
    /// Trial vector `i` of this generation into `out` (D,), from its own random stream (seeded
    /// by the run's seed, the generation and `i`), so that trials can be built in any order.
    fn trial(&self, i: usize, out: &mut [f64]) {
        let d = self.bounds.len();
        let p = self.pop.len() / d;
        let opts = self.opts;
        // Distinct keys for every (generation, i) of a seed; SplitMix64 expands them.
        let key = (((self.nit as u64) << 20) | i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(opts.seed ^ key);
        let mut picks = [0usize; MAX_PICKS];
        let picks = &mut picks[..opts.strategy.n_random()];
        for k in 0..picks.len() {
            let mut c = below(&mut rng, p);
            while c == i || picks[..k].contains(&c) {
                c = below(&mut rng, p);
            }
            picks[k] = c;
        }
        let row = |r: usize| &self.pop[r * d..(r + 1) * d];
        let (f, best) = (self.f, self.best);
        let j_rand = below(&mut rng, d);
        let r = |k: usize| row(picks[k]);
        let cur = row(i);
        let out = &mut out[..d];
        // The mutant vector first, one loop per strategy (a `match` per dimension compiled to
        // a jump table whose target the CPU mispredicted after every coin flip), then crossover
        // as a branch-free select, then the bounds. The random stream is the same as drawing
        // dimension by dimension: the mutant draws nothing.
        match opts.strategy {
            Strategy::Rand1Bin => {
                let (a, b, c) = (r(0), r(1), r(2));
                for (j, o) in out.iter_mut().enumerate() {
                    *o = a[j] + f * (b[j] - c[j]);
                }
            }
            Strategy::Best1Bin => {
                let (x, a, b) = (row(best), r(0), r(1));
                for (j, o) in out.iter_mut().enumerate() {
                    *o = x[j] + f * (a[j] - b[j]);
                }
            }
            Strategy::CurrentToBest1Bin => {
                let (x, a, b) = (row(best), r(0), r(1));
                for (j, o) in out.iter_mut().enumerate() {
                    *o = cur[j] + f * (x[j] - cur[j]) + f * (a[j] - b[j]);
                }
            }
            Strategy::Rand2Bin => {
                let (a, b, c, e, g) = (r(0), r(1), r(2), r(3), r(4));
                for (j, o) in out.iter_mut().enumerate() {
                    *o = a[j] + f * (b[j] - c[j] + e[j] - g[j]);
                }
            }
            Strategy::Best2Bin => {
                let (x, a, b, c, e) = (row(best), r(0), r(1), r(2), r(3));
                for (j, o) in out.iter_mut().enumerate() {
                    *o = x[j] + f * (a[j] - b[j] + c[j] - e[j]);
                }
            }
        }
        for (j, o) in out.iter_mut().enumerate() {
            let cross = (uniform01(&mut rng) < opts.recombination) | (j == j_rand);
            // All ones when `cross`: the mutant's bits, else the parent's.
            let mask = u64::from(cross).wrapping_neg();
            let v = f64::from_bits((o.to_bits() & mask) | (cur[j].to_bits() & !mask));
            let (lo, hi) = self.bounds[j];
            // Out-of-bounds parameters are redrawn uniformly (as scipy does), which keeps the
            // population from piling up on the box faces.
            *o = if (lo..=hi).contains(&v) {
                v
            } else {
                lo + uniform01(&mut rng) * (hi - lo)
            };
        }
    }
}

/// Most random individuals a strategy draws.
const MAX_PICKS: usize = 5;

/// The generations: `step(None, xs, out)` evaluates the initial population `xs`;
/// `step(Some(gen), xs, out)` builds the trial vectors of `gen` into `xs` and evaluates them.
fn run<S>(mut step: S, bounds: &[(f64, f64)], opts: &DeOptions) -> Result<DeResult, DeError>
where
    S: FnMut(Option<&Generation<'_>>, &mut [f64], &mut [f64]) -> Result<(), DeError>,
{
    validate(bounds, opts)?;
    let d = bounds.len();
    let p = opts.popsize;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);

    // Initial population: the user's rows (clipped), then a Latin hypercube for the rest.
    let mut pop = Vec::with_capacity(p * d);
    if let Some(init) = &opts.init {
        for row in init.chunks_exact(d) {
            pop.extend(
                row.iter()
                    .zip(bounds)
                    .map(|(v, (lo, hi))| v.clamp(*lo, *hi)),
            );
        }
    }
    let n_fill = p - pop.len() / d;
    if n_fill > 0 {
        let mut fill = vec![0.0; n_fill * d];
        for (j, &(lo, hi)) in bounds.iter().enumerate() {
            let mut strata: Vec<usize> = (0..n_fill).collect();
            for k in (1..n_fill).rev() {
                strata.swap(k, below(&mut rng, k + 1));
            }
            for (k, s) in strata.iter().enumerate() {
                let u = (*s as f64 + uniform01(&mut rng)) / n_fill as f64;
                fill[k * d + j] = lo + u * (hi - lo);
            }
        }
        pop.extend(fill);
    }
    let mut fpop = vec![0.0; p];
    step(None, &mut pop, &mut fpop)?;
    fpop.iter_mut().for_each(|v| *v = sanitize(*v));
    let init_population = pop.clone();
    let init_fun = fpop.clone();
    let mut nfev = p;
    let mut nit = 0;
    let mut converged = spread(&fpop) <= opts.tol;

    let mut trials = vec![0.0; p * d];
    let mut ftrial = vec![0.0; p];
    while !converged && nit < opts.max_generations {
        let f = match opts.mutation {
            Mutation::Constant(f) => f,
            Mutation::Dither(a, b) => a + (b - a) * uniform01(&mut rng),
        };
        let gen = Generation {
            pop: &pop,
            bounds,
            opts,
            best: argmin(&fpop),
            f,
            nit,
        };
        step(Some(&gen), &mut trials, &mut ftrial)?;
        nfev += p;
        for i in 0..p {
            let ft = sanitize(ftrial[i]);
            if ft <= fpop[i] {
                fpop[i] = ft;
                pop[i * d..(i + 1) * d].copy_from_slice(&trials[i * d..(i + 1) * d]);
            }
        }
        nit += 1;
        converged = spread(&fpop) <= opts.tol;
    }
    let best = argmin(&fpop);
    Ok(DeResult {
        x: pop[best * d..(best + 1) * d].to_vec(),
        fun: fpop[best],
        nfev,
        nit,
        converged,
        population: pop,
        population_fun: fpop,
        init_population,
        init_fun,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(x: &[f64]) -> f64 {
        x.iter().map(|v| v * v).sum()
    }

    #[test]
    fn errors() {
        let o = DeOptions {
            popsize: 3,
            ..DeOptions::default()
        };
        assert!(matches!(
            minimize(sphere, &[(0.0, 1.0)], &o),
            Err(DeError::PopulationTooSmall { min: 4, .. })
        ));
        let o = DeOptions::default();
        assert!(matches!(
            minimize(sphere, &[(1.0, 0.0)], &o),
            Err(DeError::BadBounds { index: 0, .. })
        ));
        assert_eq!(minimize(sphere, &[], &o), Err(DeError::EmptyBounds));
        assert!(matches!(
            minimize(sphere, &[(0.0, 1.0), (-1e308, 1e308)], &o),
            Err(DeError::BoundsTooWide { index: 1, .. })
        ));
        let o = DeOptions {
            init: Some(vec![0.0; 3]),
            ..DeOptions::default()
        };
        assert!(matches!(
            minimize(sphere, &[(0.0, 1.0), (0.0, 1.0)], &o),
            Err(DeError::InitShape { .. })
        ));
        assert!(Strategy::parse("rand3exp").is_err());
    }

    #[test]
    fn init_is_clipped_and_used() {
        let o = DeOptions {
            popsize: 5,
            max_generations: 0,
            init: Some(vec![5.0, -5.0]),
            ..DeOptions::default()
        };
        let r = minimize(sphere, &[(-1.0, 1.0), (-1.0, 1.0)], &o).expect("de");
        assert_eq!(&r.init_population[..2], &[1.0, -1.0]);
        assert_eq!(r.nfev, 5);
        assert_eq!(r.nit, 0);
        assert!(r.init_population.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn absolute_tol_is_offset_invariant() {
        let bounds = [(-2.0, 2.0); 3];
        let o = DeOptions {
            tol: 1e-6,
            seed: 3,
            ..DeOptions::default()
        };
        let a = minimize(sphere, &bounds, &o).expect("de");
        let b = minimize(|x| sphere(x) + 1e6, &bounds, &o).expect("de");
        assert!(a.converged);
        // Same trajectory up to rounding of the offset: the stopping generation barely moves.
        assert!(
            (a.nit as i64 - b.nit as i64).abs() <= 2,
            "{} vs {}",
            a.nit,
            b.nit
        );
    }

    #[test]
    fn nan_never_wins() {
        let o = DeOptions {
            max_generations: 50,
            ..DeOptions::default()
        };
        let r = minimize(
            |x| if x[0] > 0.0 { f64::NAN } else { x[0] * x[0] },
            &[(-1.0, 1.0)],
            &o,
        )
        .expect("de");
        assert!(r.x[0] <= 0.0 && r.fun.is_finite());
    }

    #[test]
    fn drivers_agree_whatever_the_threads() {
        let rastrigin = |x: &[f64]| -> f64 {
            x.iter()
                .map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos() + 10.0)
                .sum()
        };
        let bounds = [(-5.12, 5.12); 4];
        for strategy in [Strategy::Rand1Bin, Strategy::Best2Bin] {
            let o = DeOptions {
                popsize: 37,
                max_generations: 60,
                seed: 11,
                strategy,
                ..DeOptions::default()
            };
            let batch = minimize_batch(
                |xs: &[f64], out: &mut [f64]| {
                    for (x, v) in xs.chunks_exact(4).zip(out.iter_mut()) {
                        *v = rastrigin(x);
                    }
                    Ok(())
                },
                &bounds,
                &o,
            )
            .expect("batch");
            for threads in [1, 2, 3] {
                for chunk in [1, 4, 100] {
                    let par = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .expect("pool")
                        .install(|| {
                            minimize_par(
                                |xs: &[f64], out: &mut [f64]| {
                                    for (x, v) in xs.chunks_exact(4).zip(out.iter_mut()) {
                                        *v = rastrigin(x);
                                    }
                                    Ok(())
                                },
                                &bounds,
                                &o,
                                chunk,
                            )
                        })
                        .expect("par");
                    assert_eq!(batch, par, "{threads} threads, chunks of {chunk}");
                }
            }
            assert_eq!(batch, minimize(rastrigin, &bounds, &o).expect("minimize"));
        }
        let failing = minimize_par(
            |_: &[f64], _: &mut [f64]| Err(DeError::Aborted),
            &bounds,
            &DeOptions::default(),
            4,
        );
        assert_eq!(failing, Err(DeError::Aborted));
    }
}
