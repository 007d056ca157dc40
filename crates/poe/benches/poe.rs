//! Criterion benches of the product-of-experts step: scoring kernels and a whole prediction.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use kde::{standard_normal, BandwidthRule, KernelDensity};
use nalgebra::Isometry3;
use poe::{CondOptions, DMax, Precision, PredictOptions, ProductOfExperts, Search};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::sync::Arc;

/// A global (18 + 6) and a local (12 + 6) expert over correlated Gaussian data.
fn experts(n: usize) -> ProductOfExperts {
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
    ProductOfExperts::from_parts(vec![g, l], vec![(0..18).collect(), (0..12).collect()])
        .expect("poe")
}

fn inputs() -> (Vec<Vec<f64>>, Vec<Isometry3<f64>>) {
    let ys = vec![vec![0.1; 18], vec![0.1; 12]];
    let offsets = vec![
        Isometry3::identity(),
        se3::exp(&[0.02, 0.01, 0.01, 0.0, 0.0, 0.5]),
    ];
    (ys, offsets)
}

fn score(c: &mut Criterion) {
    let poe = experts(10_000);
    let (ys, offsets) = inputs();
    let mut g = c.benchmark_group("score_90_candidates");
    for cap in [Some(256usize), Some(1024), None] {
        let cond = CondOptions {
            d_max: DMax::PerExpert(vec![72.0, 48.0]),
            max_samples: cap,
            ..CondOptions::default()
        };
        let prep = poe.prepare(&ys, &offsets, &cond).expect("prepare");
        let xs: Vec<[f64; 6]> = (0..90)
            .map(|i| std::array::from_fn(|j| 0.001 * ((i * 7 + j) % 13) as f64))
            .collect();
        let name = cap.map_or("no_cap".to_string(), |c| format!("cap_{c}"));
        g.bench_function(BenchmarkId::new(name.clone(), 10_000), |b| {
            b.iter(|| xs.iter().map(|x| prep.score(black_box(x))).sum::<f64>())
        });
        // The DE objective: a batch in f32 on pools of 1 and 2 threads.
        let flat: Vec<f64> = xs.iter().flatten().copied().collect();
        for threads in [1usize, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let id = BenchmarkId::new(format!("{name}_batch_f32_{threads}_threads"), 10_000);
            g.bench_function(id, |b| {
                let mut out = vec![0.0; xs.len()];
                pool.install(|| {
                    b.iter(|| prep.score_batch_with(black_box(&flat), &mut out, Precision::F32))
                })
            });
        }
    }
    g.finish();
}

fn predict(c: &mut Criterion) {
    let mut g = c.benchmark_group("predict_pop90_gen100");
    g.sample_size(10);
    for n in [10_000usize, 100_000] {
        let poe = experts(n);
        let (ys, offsets) = inputs();
        let opts = PredictOptions {
            cond: CondOptions {
                d_max: DMax::PerExpert(vec![72.0, 48.0]),
                ..CondOptions::default()
            },
            search: Search::De.into(),
            ..PredictOptions::default()
        };
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| poe.predict(black_box(&ys), &offsets, &opts))
        });
    }
    g.finish();
}

/// The multi-start Newton search (the default) on the same steps.
fn predict_newton(c: &mut Criterion) {
    let mut g = c.benchmark_group("predict_newton");
    g.sample_size(20);
    for n in [10_000usize, 100_000] {
        let poe = experts(n);
        let (ys, offsets) = inputs();
        let opts = PredictOptions {
            cond: CondOptions {
                d_max: DMax::PerExpert(vec![72.0, 48.0]),
                ..CondOptions::default()
            },
            search: Search::Newton.into(),
            ..PredictOptions::default()
        };
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| poe.predict(black_box(&ys), &offsets, &opts))
        });
    }
    g.finish();
}

criterion_group!(benches, score, predict, predict_newton);
criterion_main!(benches);
