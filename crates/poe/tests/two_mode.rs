//! A synthetic two-mode step: one expert sees "slide" and "topple", the other (in another frame)
//! sees "topple" and "spin". Only topple is feasible for both, so the product must pick it, while
//! the first expert's weighted mean (kernel regression) lands between slide and topple.

use kde::{standard_normal, BandwidthRule, Fallback, KernelDensity};
use poe::{
    CondOptions, DMax, DeSettings, EmptyPolicy, PoeError, Precision, PredictOptions,
    ProductOfExperts, Search, SearchOptions,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use se3::Motion;
use std::sync::Arc;

const SLIDE: Motion = [0.02, 0.0, 0.0, 0.0, 0.0, 0.05];
const TOPPLE: Motion = [0.01, 0.0, 0.005, 0.0, 0.4, 0.0];
const SPIN: Motion = [0.0, 0.02, 0.0, 0.0, 0.0, -0.3];
const NOISE: [f64; 6] = [0.001, 0.001, 0.001, 0.01, 0.01, 0.01];

fn expert(
    n: usize,
    n_cond: usize,
    modes: &[(f64, Motion)],
    frame: &nalgebra::Isometry3<f64>,
    seed: u64,
) -> Arc<KernelDensity> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    for _ in 0..n {
        for _ in 0..n_cond {
            rows.push(standard_normal(&mut rng));
        }
        let u = kde::uniform01(&mut rng);
        let mut acc = 0.0;
        let mut m = modes[modes.len() - 1].1;
        for (p, mm) in modes {
            acc += p;
            if u < acc {
                m = *mm;
                break;
            }
        }
        let z = se3::express_motion(&m, frame);
        for j in 0..6 {
            rows.push(z[j] + NOISE[j] * standard_normal(&mut rng));
        }
    }
    Arc::new(KernelDensity::new(&rows, n_cond + 6, BandwidthRule::Silverman).expect("kde"))
}

fn dist(a: &Motion, b: &Motion) -> f64 {
    (0..6)
        .map(|j| ((a[j] - b[j]) / NOISE[j]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn setup() -> (ProductOfExperts, Vec<nalgebra::Isometry3<f64>>) {
    let la = nalgebra::Isometry3::identity();
    let lb = se3::exp(&[0.05, 0.0, 0.02, 0.0, 0.0, std::f64::consts::FRAC_PI_2]);
    let a = expert(3000, 2, &[(0.6, SLIDE), (0.4, TOPPLE)], &la, 1);
    let b = expert(3000, 1, &[(0.5, TOPPLE), (0.5, SPIN)], &lb, 2);
    let poe = ProductOfExperts::from_parts(vec![a, b], vec![vec![0, 1], vec![0]]).expect("poe");
    (poe, vec![la, lb])
}

#[test]
fn product_picks_the_feasible_mode_and_beats_the_mean() {
    let (poe, offsets) = setup();
    let ys = vec![vec![0.1, -0.2], vec![0.3]];
    let opts = PredictOptions {
        seed: 7,
        n_modes: 3,
        ..PredictOptions::default()
    };
    let p = poe.predict(&ys, &offsets, &opts).expect("predict");
    assert!(dist(&p.motion, &TOPPLE) < 2.0, "{:?}", p.motion);
    assert_eq!(p.modes[0], p.motion);
    assert!(p.mode_scores.windows(2).all(|w| w[0] >= w[1]));
    assert_eq!(p.empty, vec![false, false]);
    assert!(p.n_selected.iter().all(|&n| n > 100));
    // Kernel regression on the first expert averages slide and topple.
    let c = poe.experts()[0]
        .kde()
        .conditional(&ys[0], &[0, 1], opts.cond.d_max.get(0), Fallback::Empty)
        .expect("cond");
    let mean: Vec<f64> = c.mean().expect("mean");
    let mean: Motion = std::array::from_fn(|j| mean[j]);
    assert!(dist(&mean, &TOPPLE) > 5.0 * dist(&p.motion, &TOPPLE));
    // Same seed, same answer.
    let q = poe.predict(&ys, &offsets, &opts).expect("predict");
    assert_eq!(p, q);
}

#[test]
fn empty_policies() {
    let (poe, offsets) = setup();
    let far = vec![vec![100.0, 100.0], vec![100.0]];
    let opts = with_cond(CondOptions {
        fallback: EmptyPolicy::Skip,
        ..CondOptions::default()
    });
    assert_eq!(
        poe.predict(&far, &offsets, &opts),
        Err(PoeError::AllExpertsEmpty)
    );
    let opts = with_cond(CondOptions {
        fallback: EmptyPolicy::Error,
        ..CondOptions::default()
    });
    assert_eq!(
        poe.predict(&far, &offsets, &opts),
        Err(PoeError::EmptyConditional { expert: 0 })
    );
    // One expert far away, skipped: the other alone decides (topple or spin).
    let half = vec![vec![100.0, 100.0], vec![0.0]];
    let opts = with_cond(CondOptions {
        fallback: EmptyPolicy::Skip,
        ..CondOptions::default()
    });
    let p = poe.predict(&half, &offsets, &opts).expect("predict");
    assert_eq!(p.empty, vec![true, false]);
    assert_eq!(p.n_selected[0], 0);
    assert!(dist(&p.motion, &TOPPLE) < 3.0 || dist(&p.motion, &SPIN) < 3.0);
    // Nearest fallback: flagged empty but contributes.
    let p = poe
        .predict(&half, &offsets, &PredictOptions::default())
        .expect("predict");
    assert_eq!(p.empty, vec![true, false]);
    assert_eq!(p.n_selected[0], kde::DEFAULT_K_NEAREST);
}

#[test]
fn per_expert_d_max_and_cap() {
    let (poe, offsets) = setup();
    let ys = vec![vec![0.1, -0.2], vec![0.3]];
    let tight = with_cond(CondOptions {
        d_max: DMax::PerExpert(vec![2.0, 1.0]),
        max_samples: None,
        ..CondOptions::default()
    });
    let p = poe.predict(&ys, &offsets, &tight).expect("predict");
    // Each expert's conditional used its own cut-off.
    for (e, dm) in [(0usize, 2.0), (1, 1.0)] {
        let c = poe.experts()[e]
            .kde()
            .conditional(&ys[e], poe.experts()[e].cond_dims(), dm, Fallback::Empty)
            .expect("cond");
        assert_eq!(p.n_selected[e], c.len());
        assert_eq!(p.n_within[e], c.len());
    }
    assert_eq!(p.dropped_mass, vec![0.0, 0.0]);
    let capped = with_cond(CondOptions {
        max_samples: Some(50),
        ..tight.cond.clone()
    });
    let q = poe.predict(&ys, &offsets, &capped).expect("predict");
    assert_eq!(q.n_selected, vec![50, 50]);
    assert!(q.dropped_mass.iter().all(|&m| m > 0.0 && m < 1.0));
    assert!(dist(&q.motion, &TOPPLE) < 3.0, "{:?}", q.motion);
    let bad = with_cond(CondOptions {
        d_max: DMax::PerExpert(vec![2.0]),
        ..CondOptions::default()
    });
    assert!(matches!(
        poe.predict(&ys, &offsets, &bad),
        Err(PoeError::CountMismatch { what: "d_max", .. })
    ));
}

#[test]
fn identical_across_thread_counts() {
    let (poe, offsets) = setup();
    let ys = vec![vec![0.1, -0.2], vec![0.3]];
    let opts = PredictOptions {
        seed: 3,
        n_modes: 2,
        ..PredictOptions::default()
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| poe.predict(&ys, &offsets, &opts))
            .expect("predict")
    };
    let a = run(1);
    let b = run(2);
    assert_eq!(a, b);
    assert_eq!(a.log_score.to_bits(), b.log_score.to_bits());
}

/// A product with two feasible modes: both experts see slide and topple, with weights that
/// depend on the query, so either mode can be the better one.
fn setup_both() -> (ProductOfExperts, Vec<nalgebra::Isometry3<f64>>) {
    let la = nalgebra::Isometry3::identity();
    let lb = se3::exp(&[0.05, 0.0, 0.02, 0.0, 0.0, std::f64::consts::FRAC_PI_2]);
    let a = expert(3000, 2, &[(0.5, SLIDE), (0.5, TOPPLE)], &la, 11);
    let b = expert(3000, 1, &[(0.5, SLIDE), (0.5, TOPPLE)], &lb, 12);
    let poe = ProductOfExperts::from_parts(vec![a, b], vec![vec![0, 1], vec![0]]).expect("poe");
    (poe, vec![la, lb])
}

/// The conditionals' cap in the search comparison (keeps the debug-build test short).
const SMALL_CAP: usize = 300;

/// The default options with the conditionals' options `cond`.
fn with_cond(cond: CondOptions) -> PredictOptions {
    PredictOptions {
        cond,
        ..PredictOptions::default()
    }
}

/// The default conditionals capped at [`SMALL_CAP`].
fn small_cap() -> CondOptions {
    CondOptions {
        max_samples: Some(SMALL_CAP),
        ..CondOptions::default()
    }
}

/// A thorough DE (f64 scores, large population, tight tolerance) as the reference maximum.
fn thorough_de(seed: u64) -> PredictOptions {
    PredictOptions {
        seed,
        search: SearchOptions::De(DeSettings {
            precision: Precision::F64,
            popsize: 100,
            max_generations: 150,
            tol: 1e-8,
            ..DeSettings::default()
        }),
        cond: small_cap(),
        ..PredictOptions::default()
    }
}

#[test]
fn newton_reaches_the_maximum_of_two_mode_products() {
    let mut worst: f64 = f64::INFINITY;
    let mut both_modes = [false, false];
    for (poe, offsets) in [setup(), setup_both()] {
        for q in 0..4u64 {
            let t = q as f64 / 3.0 - 0.5;
            let ys = vec![vec![1.5 * t, -0.7 * t], vec![1.2 * t + 0.1]];
            let newton = PredictOptions {
                seed: q,
                search: Search::Newton.into(),
                cond: small_cap(),
                ..PredictOptions::default()
            };
            let n = poe.predict(&ys, &offsets, &newton).expect("newton");
            let d = poe.predict(&ys, &offsets, &thorough_de(q)).expect("de");
            // The reported score is the product's log score at the reported motion.
            let s = poe
                .log_score(&ys, &offsets, &[n.motion], &newton.cond)
                .expect("score")[0];
            assert!((s - n.log_score).abs() < 1e-9, "{s} vs {}", n.log_score);
            worst = worst.min(n.log_score - d.log_score);
            assert!(
                n.log_score >= d.log_score - 1e-6,
                "query {q}: newton {} at {:?} vs de {} at {:?}",
                n.log_score,
                n.motion,
                d.log_score,
                d.motion
            );
            both_modes[usize::from(dist(&n.motion, &SLIDE) < dist(&n.motion, &TOPPLE))] = true;
        }
    }
    // The queries exercise both modes as the winner.
    assert_eq!(both_modes, [true, true], "worst margin {worst}");
}

#[test]
fn identical_across_thread_counts_for_both_searches() {
    let (poe, offsets) = setup_both();
    let ys = vec![vec![0.1, -0.2], vec![0.3]];
    for search in [Search::Newton, Search::De] {
        let opts = PredictOptions {
            seed: 5,
            n_modes: 3,
            search: search.into(),
            ..PredictOptions::default()
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| poe.predict(&ys, &offsets, &opts))
                .expect("predict")
        };
        let a = run(1);
        for threads in [2, 3] {
            assert_eq!(a, run(threads), "{search:?}, {threads} threads");
        }
        // On the calling thread, outside any pool (poe::par::serial), and its log scores.
        let inline = poe::par::serial(|| {
            assert!(poe::par::is_serial());
            poe.predict(&ys, &offsets, &opts).expect("predict")
        });
        assert_eq!(a, inline, "{search:?}, serial");
        let cond = &opts.cond;
        let pooled = poe.log_score(&ys, &offsets, &a.modes, cond).expect("score");
        let serial =
            poe::par::serial(|| poe.log_score(&ys, &offsets, &a.modes, cond)).expect("score");
        assert_eq!(pooled, serial, "{search:?}, log_score serial");
        match search {
            // DE's mode scores are the scorer's own (score_batch): the same bits.
            Search::De => assert_eq!(pooled, a.mode_scores, "{search:?}, log_score of the modes"),
            // Newton's refined modes carry the log density of its last moment pass (blocks
            // with a running maximum), the same sum in another order: equal to rounding, not
            // always to the bit.
            Search::Newton => {
                assert_eq!(pooled.len(), a.mode_scores.len());
                for (p, m) in pooled.iter().zip(&a.mode_scores) {
                    assert!(
                        (p - m).abs() <= 1e-12 * p.abs().max(1.0),
                        "{search:?}: {p} vs {m}"
                    );
                }
            }
        }
    }
}

#[test]
fn predict_batch_equals_one_at_a_time() {
    let (poe, offsets) = setup_both();
    let k = 5;
    let ys: Vec<Vec<Vec<f64>>> = (0..k)
        .map(|i| {
            let t = i as f64 / 4.0 - 0.5;
            vec![vec![t, 0.3 * t], vec![-t]]
        })
        .collect();
    let offs = vec![offsets.clone(); k];
    let opts: Vec<PredictOptions> = (0..k as u64)
        .map(|seed| PredictOptions {
            seed,
            n_modes: 2,
            search: if seed % 2 == 0 {
                Search::Newton
            } else {
                Search::De
            }
            .into(),
            ..PredictOptions::default()
        })
        .collect();
    let single: Vec<_> = (0..k)
        .map(|i| poe.predict(&ys[i], &offs[i], &opts[i]).expect("predict"))
        .collect();
    for threads in [1, 3] {
        let batch = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| poe.predict_batch(&ys, &offs, &opts))
            .expect("batch");
        let got: Vec<_> = batch.into_iter().map(|r| r.expect("step").0).collect();
        assert_eq!(got, single, "{threads} threads");
    }
    assert!(matches!(
        poe.predict_batch(&ys, &offs[..3], &opts),
        Err(PoeError::CountMismatch {
            what: "offsets",
            ..
        })
    ));
}

#[test]
fn a_prepared_step_searches_as_predict() {
    let (poe, offsets) = setup_both();
    let ys = vec![vec![0.1, -0.2], vec![0.3]];
    for search in [Search::Newton, Search::De] {
        let opts = PredictOptions {
            seed: 4,
            n_modes: 2,
            search: search.into(),
            ..PredictOptions::default()
        };
        let want = poe.predict(&ys, &offsets, &opts).expect("predict");
        let prep = poe.prepare(&ys, &offsets, &opts.cond).expect("prepare");
        let (got, _) = prep.search(&opts).expect("search");
        assert_eq!(want, got, "{search:?}");
        let again = prep.search(&opts).expect("search again").0;
        assert_eq!(want, again, "{search:?}, searched twice");
    }
    let none = PredictOptions {
        n_modes: 0,
        ..PredictOptions::default()
    };
    let prep = poe.prepare(&ys, &offsets, &none.cond).expect("prepare");
    assert!(matches!(prep.search(&none), Err(PoeError::Option(_))));
}
