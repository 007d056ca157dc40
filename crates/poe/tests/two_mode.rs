//! A synthetic two-mode step: one expert sees "slide" and "topple", the other (in another frame)
//! sees "topple" and "spin". Only topple is feasible for both, so the product must pick it, while
//! the first expert's weighted mean (kernel regression) lands between slide and topple.

use kde::{standard_normal, BandwidthRule, Fallback, KernelDensity};
use poe::{DMax, EmptyPolicy, PoeError, PredictOptions, ProductOfExperts};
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
        .conditional(&ys[0], &[0, 1], opts.d_max.get(0), Fallback::Empty)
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
    let opts = PredictOptions {
        fallback: EmptyPolicy::Skip,
        ..PredictOptions::default()
    };
    assert_eq!(
        poe.predict(&far, &offsets, &opts),
        Err(PoeError::AllExpertsEmpty)
    );
    let opts = PredictOptions {
        fallback: EmptyPolicy::Error,
        ..PredictOptions::default()
    };
    assert_eq!(
        poe.predict(&far, &offsets, &opts),
        Err(PoeError::EmptyConditional { expert: 0 })
    );
    // One expert far away, skipped: the other alone decides (topple or spin).
    let half = vec![vec![100.0, 100.0], vec![0.0]];
    let opts = PredictOptions {
        fallback: EmptyPolicy::Skip,
        ..PredictOptions::default()
    };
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
    let tight = PredictOptions {
        d_max: DMax::PerExpert(vec![2.0, 1.0]),
        max_samples: None,
        ..PredictOptions::default()
    };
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
    let capped = PredictOptions {
        max_samples: Some(50),
        ..tight.clone()
    };
    let q = poe.predict(&ys, &offsets, &capped).expect("predict");
    assert_eq!(q.n_selected, vec![50, 50]);
    assert!(q.dropped_mass.iter().all(|&m| m > 0.0 && m < 1.0));
    assert!(dist(&q.motion, &TOPPLE) < 3.0, "{:?}", q.motion);
    let bad = PredictOptions {
        d_max: DMax::PerExpert(vec![2.0]),
        ..PredictOptions::default()
    };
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
