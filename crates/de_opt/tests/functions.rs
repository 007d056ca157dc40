//! DE on standard test functions, and determinism across thread counts.

use de_opt::{minimize, DeOptions, Mutation, Strategy};

fn rosenbrock(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
        .sum()
}

fn rastrigin(x: &[f64]) -> f64 {
    10.0 * x.len() as f64
        + x.iter()
            .map(|v| v * v - 10.0 * (std::f64::consts::TAU * v).cos())
            .sum::<f64>()
}

#[test]
fn rosenbrock_5d() {
    let o = DeOptions {
        popsize: 50,
        max_generations: 3000,
        tol: 1e-12,
        seed: 1,
        // rand/1/bin (the default) solved 40 of 40 seeds; best/1/bin with 50 individuals falls
        // into the local minimum near (-1, 1, 1, 1, 1) for some (4 of 40 with 80).
        strategy: Strategy::Rand1Bin,
        mutation: Mutation::Dither(0.5, 1.0),
        recombination: 0.9,
        init: None,
    };
    let r = minimize(rosenbrock, &[(-5.0, 5.0); 5], &o).expect("de");
    assert!(r.fun < 1e-8, "fun {}", r.fun);
    for v in &r.x {
        assert!((v - 1.0).abs() < 1e-3, "{:?}", r.x);
    }
}

#[test]
fn rastrigin_5d() {
    let o = DeOptions {
        popsize: 50,
        max_generations: 2000,
        tol: 1e-12,
        seed: 2,
        strategy: Strategy::Rand1Bin,
        mutation: Mutation::Dither(0.5, 1.0),
        recombination: 0.2,
        init: None,
    };
    let r = minimize(rastrigin, &[(-5.12, 5.12); 5], &o).expect("de");
    assert!(r.fun < 1e-8, "fun {} at {:?}", r.fun, r.x);
    for v in &r.x {
        assert!(v.abs() < 1e-4, "{:?}", r.x);
    }
}

#[test]
fn bit_identical_across_thread_counts() {
    let run = |threads: usize, strategy: Strategy| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let o = DeOptions {
                popsize: 40,
                max_generations: 200,
                tol: 0.0,
                seed: 42,
                strategy,
                ..DeOptions::default()
            };
            minimize(rastrigin, &[(-5.12, 5.12); 5], &o).expect("de")
        })
    };
    for s in [
        Strategy::Rand1Bin,
        Strategy::Best1Bin,
        Strategy::CurrentToBest1Bin,
        Strategy::Rand2Bin,
        Strategy::Best2Bin,
    ] {
        let a = run(1, s);
        let b = run(2, s);
        assert_eq!(
            a.x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.x.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(a, b);
        assert_eq!(a.nfev, 40 * (a.nit + 1));
    }
}
