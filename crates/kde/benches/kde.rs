//! Criterion benches of the kernel-density hot paths: joint log density and conditionals.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use kde::{standard_normal, BandwidthRule, Fallback, KernelDensity};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

fn density(n: usize, dim: usize) -> KernelDensity {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let rows: Vec<f64> = (0..n * dim).map(|_| standard_normal(&mut rng)).collect();
    KernelDensity::new(&rows, dim, BandwidthRule::Silverman).expect("kde")
}

fn conditional(c: &mut Criterion) {
    let mut g = c.benchmark_group("conditional_24d_k18");
    let dims: Vec<usize> = (0..18).collect();
    let y = vec![0.1; 18];
    for n in [10_000usize, 100_000, 1_000_000] {
        let k = density(n, 24);
        g.bench_with_input(BenchmarkId::new("d_max_72", n), &n, |b, _| {
            b.iter(|| k.conditional(black_box(&y), &dims, 72.0, Fallback::Nearest(32)))
        });
        g.bench_with_input(BenchmarkId::new("d_max_72_cap_1024", n), &n, |b, _| {
            b.iter(|| {
                k.conditional_capped(
                    black_box(&y),
                    &dims,
                    72.0,
                    Fallback::Nearest(32),
                    Some(1024),
                )
            })
        });
        // Through the k-d index (built beforehand). These samples are unstructured 24-D
        // Gaussians, the index's worst case: push data lie near a low-dimensional set.
        k.index(&dims).expect("index");
        g.bench_with_input(
            BenchmarkId::new("d_max_72_cap_1024_indexed", n),
            &n,
            |b, _| {
                b.iter(|| {
                    k.conditional_indexed(
                        black_box(&y),
                        &dims,
                        72.0,
                        Fallback::Nearest(32),
                        Some(1024),
                    )
                })
            },
        );
    }
    g.finish();
}

fn joint_log_density(c: &mut Criterion) {
    let k = density(10_000, 6);
    let x = vec![0.2; 6 * 64];
    c.bench_function("log_density_6d_n10000_64pts", |b| {
        b.iter(|| k.log_density(black_box(&x)))
    });
}

criterion_group!(benches, conditional, joint_log_density);
criterion_main!(benches);
