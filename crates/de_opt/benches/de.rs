//! Criterion benches of differential evolution on a cheap objective (the optimiser's overhead).

use criterion::{criterion_group, criterion_main, Criterion};
use de_opt::{minimize, DeOptions, Strategy};
use std::hint::black_box;

fn rastrigin(x: &[f64]) -> f64 {
    10.0 * x.len() as f64
        + x.iter()
            .map(|v| v * v - 10.0 * (std::f64::consts::TAU * v).cos())
            .sum::<f64>()
}

fn de(c: &mut Criterion) {
    let bounds = [(-5.12, 5.12); 6];
    for strategy in [Strategy::Rand1Bin, Strategy::Best1Bin] {
        let opts = DeOptions {
            popsize: 90,
            max_generations: 100,
            tol: 0.0,
            seed: 1,
            strategy,
            ..DeOptions::default()
        };
        c.bench_function(&format!("de_6d_pop90_gen100_{}", strategy.name()), |b| {
            b.iter(|| minimize(rastrigin, black_box(&bounds), &opts))
        });
    }
}

criterion_group!(benches, de);
criterion_main!(benches);
