use kde::{standard_normal, BandwidthRule, KernelDensity};
use nalgebra::Isometry3;
use poe::{CondOptions, DMax, Precision, ProductOfExperts};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let n = 10_000;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let make = |rng: &mut ChaCha8Rng, k: usize| {
        let mut rows = Vec::with_capacity(n * (k + 6));
        for _ in 0..n {
            let u: [f64; 4] = std::array::from_fn(|_| standard_normal(rng));
            for j in 0..k {
                rows.push((u[j % 4] + 0.5 * u[(j + 1) % 4]).tanh() + 0.02 * standard_normal(rng));
            }
            for j in 0..6 {
                rows.push(0.01 * u[j % 4] + 0.001 * standard_normal(rng));
            }
        }
        Arc::new(KernelDensity::new(&rows, k + 6, BandwidthRule::Silverman).expect("kde"))
    };
    let g = make(&mut rng, 18);
    let l = make(&mut rng, 12);
    let poe = ProductOfExperts::from_parts(vec![g, l], vec![(0..18).collect(), (0..12).collect()])
        .unwrap();
    let ys = vec![vec![0.1; 18], vec![0.1; 12]];
    let offsets = vec![
        Isometry3::identity(),
        se3::exp(&[0.02, 0.01, 0.01, 0.0, 0.0, 0.5]),
    ];
    let cond = CondOptions {
        d_max: DMax::PerExpert(vec![72.0, 48.0]),
        ..CondOptions::default()
    };
    let prep = poe.prepare(&ys, &offsets, &cond).unwrap();
    let xs: Vec<f64> = (0..90 * 6).map(|i| 0.001 * ((i * 7) % 13) as f64).collect();
    let mut out = vec![0.0; 90];
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            for _ in 0..200 {
                prep.score_batch_with(&xs, &mut out, Precision::F32);
            }
            let reps = 3000;
            let mut tb = 0.0;
            for _ in 0..reps {
                let s0 = Instant::now();
                while s0.elapsed().as_secs_f64() < 5e-6 {}
                let t1 = Instant::now();
                prep.score_batch_with(&xs, &mut out, Precision::F32);
                tb += t1.elapsed().as_secs_f64();
            }
            println!(
                "  with 5us serial gaps: batch {:.1} us",
                tb / reps as f64 * 1e6
            );
            let t = Instant::now();
            for _ in 0..reps {
                prep.score_batch_with(&xs, &mut out, Precision::F32);
            }
            let dt = t.elapsed().as_secs_f64() / reps as f64;
            println!(
                "threads {threads}: {:.1} us per generation, {:.3} ns per kernel",
                dt * 1e6,
                dt * 1e9 / (90.0 * 2048.0)
            );
        });
    }
}
