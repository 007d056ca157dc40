//! Tests of the crate.

#[allow(unused_imports)]
use crate::{conditional::*, density::*, error::*, exp::*, math::*, scan::*, *};
#[allow(unused_imports)]
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
#[allow(unused_imports)]
use std::sync::Arc;

mod inner {
    use super::*;
    use proptest::prelude::*;

    fn gaussian_rows(n: usize, seed: u64, f: impl Fn(f64, f64) -> [f64; 2]) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(2 * n);
        for _ in 0..n {
            let a = standard_normal(&mut rng);
            let b = standard_normal(&mut rng);
            out.extend(f(a, b));
        }
        out
    }

    #[test]
    fn silverman_and_scott_bandwidths() {
        let rows = [0.0, 1.0, 2.0, 3.0];
        let k = KernelDensity::new(&rows, 1, BandwidthRule::Silverman).expect("kde");
        let sigma = (5.0f64 / 3.0).sqrt();
        let f = (4.0f64 / (3.0 * 4.0)).powf(1.0 / 5.0);
        assert!((k.bandwidth()[0] - sigma * f).abs() < 1e-14);
        let k = KernelDensity::new(&rows, 1, BandwidthRule::Scott).expect("kde");
        assert!((k.bandwidth()[0] - sigma * 4.0f64.powf(-0.2)).abs() < 1e-14);
    }

    #[test]
    fn constant_column_gets_floor() {
        let rows = [0.0, 1.0, 1.0, 1.0, 2.0, 1.0];
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Silverman).expect("kde");
        assert_eq!(k.bandwidth()[1], MIN_BANDWIDTH);
        assert!(k.log_density(&[1.0, 1.0]).expect("ld")[0].is_finite());
    }

    #[test]
    fn add_appends_and_updates_bandwidth() {
        let mut k = KernelDensity::new(&[0.0, 1.0], 1, BandwidthRule::Silverman).expect("kde");
        let h0 = k.bandwidth()[0];
        k.add(&[2.0, 3.0]).expect("add");
        assert_eq!(k.n_samples(), 4);
        assert_ne!(k.bandwidth()[0], h0);
        let fresh =
            KernelDensity::new(&[0.0, 1.0, 2.0, 3.0], 1, BandwidthRule::Silverman).expect("kde");
        assert_eq!(k, fresh);
        assert!(k.add(&[f64::NAN]).is_err());
        assert_eq!(k.n_samples(), 4);
    }

    #[test]
    fn integrates_to_one_1d() {
        let rows = gaussian_rows(50, 1, |a, _| [a, 0.0]);
        let x: Vec<f64> = rows.chunks(2).map(|r| r[0]).collect();
        let k = KernelDensity::new(&x, 1, BandwidthRule::Silverman).expect("kde");
        let grid: Vec<f64> = (0..4001)
            .map(|i| -10.0 + 20.0 * i as f64 / 4000.0)
            .collect();
        let ld = k.log_density(&grid).expect("ld");
        let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * (20.0 / 4000.0);
        assert!((integral - 1.0).abs() < 1e-6, "{integral}");
    }

    #[test]
    fn integrates_to_one_2d() {
        let rows = gaussian_rows(30, 2, |a, b| [a, 0.5 * a + 0.3 * b]);
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Scott).expect("kde");
        let m = 301;
        let step = 16.0 / (m - 1) as f64;
        let mut grid = Vec::with_capacity(2 * m * m);
        for i in 0..m {
            for j in 0..m {
                grid.extend([-8.0 + step * i as f64, -8.0 + step * j as f64]);
            }
        }
        let ld = k.log_density(&grid).expect("ld");
        let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * step * step;
        assert!((integral - 1.0).abs() < 1e-4, "{integral}");
        // The conditional density integrates to one as well.
        let c = k
            .conditional(&[0.3], &[0], 9.0, Fallback::Empty)
            .expect("cond");
        let g: Vec<f64> = (0..4001)
            .map(|i| -10.0 + 20.0 * i as f64 / 4000.0)
            .collect();
        let ci: f64 = c
            .log_density(&g)
            .expect("ld")
            .iter()
            .map(|v| v.exp())
            .sum::<f64>()
            * 0.005;
        assert!((ci - 1.0).abs() < 1e-6, "{ci}");
    }

    #[test]
    fn conditional_approaches_gaussian_conditional() {
        // (y, z) with z = 0.8 y + 0.6 e: z | y ~ N(0.8 y, 0.36).
        let rows = gaussian_rows(200_000, 3, |a, b| [a, 0.8 * a + 0.6 * b]);
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Silverman).expect("kde");
        let y = 0.5;
        let c = k
            .conditional(&[y], &[0], 1.0, Fallback::Empty)
            .expect("cond");
        assert!(c.len() > 1000);
        let mean = c.mean().expect("mean")[0];
        assert!((mean - 0.8 * y).abs() < 0.02, "{mean}");
        // Compare densities: the kernel smoothing inflates the variance by ~h_z^2 + 0.64 h_y^2.
        let hy = k.bandwidth()[0];
        let hz = k.bandwidth()[1];
        let var = 0.36 + hz * hz + 0.64 * hy * hy;
        for z in [0.0, 0.4, 0.8] {
            let got = c.log_density(&[z]).expect("ld")[0];
            let want = -0.5 * (z - 0.8 * y) * (z - 0.8 * y) / var - 0.5 * (LN_2PI + var.ln());
            assert!((got - want).abs() < 0.03, "z={z}: {got} vs {want}");
        }
        let s = c.sample(20_000, 7).expect("sample");
        let sm = s.iter().sum::<f64>() / s.len() as f64;
        let sv = s.iter().map(|v| (v - sm) * (v - sm)).sum::<f64>() / s.len() as f64;
        assert!((sm - 0.8 * y).abs() < 0.02, "{sm}");
        assert!((sv - (0.36 + hz * hz)).abs() < 0.04, "{sv}");
    }

    #[test]
    fn empty_conditional_and_nearest_fallback() {
        let rows = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let k = KernelDensity::new(&rows, 2, BandwidthRule::Fixed(vec![0.1, 0.1])).expect("kde");
        let c = k
            .conditional(&[100.0], &[0], 4.0, Fallback::Empty)
            .expect("cond");
        assert!(c.is_empty() && c.is_empty_match());
        assert_eq!(c.log_density(&[0.0]).expect("ld")[0], f64::NEG_INFINITY);
        assert_eq!(c.sample(3, 0), Err(KdeError::EmptyConditional));
        assert_eq!(c.mean(), Err(KdeError::EmptyConditional));
        let c = k
            .conditional(&[100.0], &[0], 4.0, Fallback::Nearest(2))
            .expect("cond");
        assert!(!c.is_empty() && c.is_empty_match() && c.fallback_used());
        assert_eq!(c.indices(), &[3, 2]);
        let w = c.weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // d differ by (970^2 - 980^2) / 1 ... the closer sample dominates completely.
        assert!(w[0] > 0.999_999);
        assert!(c.log_density(&[3.0]).expect("ld")[0].is_finite());
    }

    #[test]
    fn argument_errors() {
        assert_eq!(
            KernelDensity::new(&[], 2, BandwidthRule::Silverman),
            Err(KdeError::EmptySamples)
        );
        assert!(matches!(
            KernelDensity::new(&[1.0, 2.0, 3.0], 2, BandwidthRule::Silverman),
            Err(KdeError::LenMismatch { .. })
        ));
        let k =
            KernelDensity::new(&[0.0, 1.0, 2.0, 3.0], 2, BandwidthRule::Silverman).expect("kde");
        assert_eq!(
            k.conditional(&[0.0], &[0], 0.0, Fallback::Empty),
            Err(KdeError::BadDMax(0.0))
        );
        assert!(matches!(
            k.conditional(&[0.0], &[2], 1.0, Fallback::Empty),
            Err(KdeError::DimOutOfRange { .. })
        ));
        assert!(matches!(
            k.conditional(&[0.0, 0.0], &[0, 1], 1.0, Fallback::Empty),
            Err(KdeError::NoFreeDims { .. })
        ));
        assert!(matches!(
            KernelDensity::new(&[0.0], 1, BandwidthRule::Fixed(vec![0.0])),
            Err(KdeError::BadBandwidth { .. })
        ));
    }

    #[test]
    fn blocked_scan_matches_brute_force_and_threads() {
        // Large enough for the parallel path (> BLOCKS_PER_TASK blocks) and a ragged last block.
        let n = 3 * BLOCK * BLOCKS_PER_TASK + 77;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rows: Vec<f64> = (0..n * 7).map(|_| standard_normal(&mut rng)).collect();
        let k = KernelDensity::new(&rows, 7, BandwidthRule::Silverman).expect("kde");
        let dims = [4, 0, 2, 5, 1];
        let y = [0.3, -0.2, 0.1, 0.0, 0.5];
        let d = k.sq_mahalanobis(&y, &dims).expect("d");
        for d_max in [0.5, 5.0, 30.0] {
            let want: Vec<usize> = (0..n).filter(|&i| d[i] <= d_max).collect();
            let run = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("pool")
                    .install(|| k.conditional(&y, &dims, d_max, Fallback::Empty))
                    .expect("cond")
            };
            let c1 = run(1);
            assert_eq!(c1.indices(), want.as_slice());
            assert_eq!(c1, run(2));
            for (&i, &di) in c1.indices().iter().zip(c1.sq_distances()) {
                assert_eq!(di.to_bits(), d[i].to_bits());
            }
        }
    }

    #[test]
    fn cap_keeps_the_closest_samples() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let rows: Vec<f64> = (0..3 * 2000).map(|_| standard_normal(&mut rng)).collect();
        let k = KernelDensity::new(&rows, 3, BandwidthRule::Silverman).expect("kde");
        let full = k
            .conditional(&[0.1], &[0], 4.0, Fallback::Empty)
            .expect("cond");
        let c = k
            .conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(100))
            .expect("cond");
        assert!(full.len() > 100 && c.len() == 100 && c.n_within() == full.len());
        assert!(c.indices().windows(2).all(|w| w[0] < w[1]));
        let kept_max = c.sq_distances().iter().copied().fold(0.0, f64::max);
        let dropped_min = full
            .indices()
            .iter()
            .zip(full.sq_distances())
            .filter(|(i, _)| !c.indices().contains(i))
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min);
        assert!(kept_max <= dropped_min);
        // dropped mass = the weight the full conditional gives the samples that were left out.
        let w_kept: f64 = full
            .indices()
            .iter()
            .zip(full.weights())
            .filter(|(i, _)| c.indices().contains(i))
            .map(|(_, w)| w)
            .sum();
        assert!((c.dropped_mass() - (1.0 - w_kept)).abs() < 1e-12);
        assert!((c.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let same = k
            .conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(10 * full.len()))
            .expect("cond");
        assert_eq!(same, full);
        assert_eq!(
            k.conditional_capped(&[0.1], &[0], 4.0, Fallback::Empty, Some(0)),
            Err(KdeError::BadMaxSamples)
        );
    }

    /// Samples on a 3-D curved manifold in 9-D plus noise (like push data: few latent causes),
    /// and an unstructured set, with a 2-D motion part.
    fn index_data(n: usize, seed: u64, structured: bool) -> KernelDensity {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rows = Vec::with_capacity(n * 11);
        for _ in 0..n {
            let u: [f64; 3] = std::array::from_fn(|_| 2.0 * uniform01(&mut rng) - 1.0);
            for j in 0..9 {
                let v = if structured {
                    (u[j % 3] * (1.0 + j as f64 * 0.3) + u[(j + 1) % 3] * 0.5).tanh()
                        + 0.02 * standard_normal(&mut rng)
                } else {
                    standard_normal(&mut rng)
                };
                rows.push(v);
            }
            rows.push(u[0] + 0.1 * standard_normal(&mut rng));
            rows.push(u[1] * u[2]);
        }
        KernelDensity::new(&rows, 11, BandwidthRule::Silverman).expect("kde")
    }

    #[test]
    fn index_selects_exactly_what_the_scan_does() {
        let dims = [3, 0, 8, 1, 2, 4, 5, 6, 7];
        for (structured, seed) in [(true, 21), (false, 22)] {
            let k = index_data(3 * MIN_INDEXED + 5, seed, structured);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
            let mut pruned = 0;
            for q in 0..12 {
                // Queries near a sample (most) and far from all of them.
                let base = (q * 97) % k.n_samples();
                let far = if q % 6 == 5 { 3.0 } else { 0.0 };
                let y: Vec<f64> = dims
                    .iter()
                    .map(|&j| k.column(j)[base] + 0.05 * standard_normal(&mut rng) + far)
                    .collect();
                for (d_max, cap) in [
                    (36.0, Some(500)),
                    (36.0, None),
                    (9.0, Some(64)),
                    (200.0, Some(1)),
                ] {
                    for fb in [Fallback::Empty, Fallback::Nearest(7)] {
                        let a = k
                            .conditional_capped(&y, &dims, d_max, fb, cap)
                            .expect("scan");
                        let b = k
                            .conditional_indexed(&y, &dims, d_max, fb, cap)
                            .expect("index");
                        assert_eq!(a.indices(), b.indices());
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(a.sq_distances()), bits(b.sq_distances()));
                        assert_eq!(bits(a.log_weights()), bits(b.log_weights()));
                        assert_eq!(bits(a.samples()), bits(b.samples()));
                        assert_eq!(a.is_empty_match(), b.is_empty_match());
                        assert_eq!(a.fallback_used(), b.fallback_used());
                        assert!(a.stats_exact());
                        if b.stats_exact() {
                            assert_eq!(a.n_within(), b.n_within());
                            assert!((a.dropped_mass() - b.dropped_mass()).abs() < 1e-12);
                        } else {
                            pruned += 1;
                            assert!(b.n_within() <= a.n_within() && b.n_within() >= b.len());
                            assert!(b.dropped_mass() <= a.dropped_mass() + 1e-12);
                        }
                    }
                }
            }
            if structured {
                assert!(pruned > 0, "the index never pruned a leaf");
            }
        }
    }

    /// The leaves' filter runs in f32: far from the data's mean (3e4 bandwidths here) a
    /// rotated coordinate's f32 rounding (~2e-3) is a large part of the distances that decide
    /// the cap, and its margin must still keep every sample the scan keeps.
    #[test]
    fn index_filter_in_f32_keeps_what_the_scan_keeps_far_from_the_mean() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let n = 2 * MIN_INDEXED + 11;
        let mut rows = Vec::with_capacity(n * 8);
        for i in 0..n {
            let off = if i % 2 == 0 { 0.0 } else { 3e4 };
            let u = standard_normal(&mut rng);
            for j in 0..6 {
                rows.push(off + 2.0 * u * (1.0 + 0.1 * j as f64) + standard_normal(&mut rng));
            }
            rows.push(u);
            rows.push(standard_normal(&mut rng));
        }
        let k = KernelDensity::new(&rows, 8, BandwidthRule::Fixed(vec![1.0; 8])).expect("kde");
        let dims = [0, 1, 2, 3, 4, 5];
        for q in 0..16 {
            let base = 262 * q + 1; // an odd sample: the far cluster
            let y: Vec<f64> = dims
                .iter()
                .map(|&j| k.column(j)[base] + 0.3 * standard_normal(&mut rng))
                .collect();
            for (d_max, cap) in [(36.0, Some(500)), (9.0, Some(64)), (9.0, None)] {
                let a = k
                    .conditional_capped(&y, &dims, d_max, Fallback::Empty, cap)
                    .expect("scan");
                let b = k
                    .conditional_indexed(&y, &dims, d_max, Fallback::Empty, cap)
                    .expect("index");
                assert!(
                    a.len() > 1,
                    "query {q}: the test needs samples within d_max"
                );
                assert_eq!(
                    a.indices(),
                    b.indices(),
                    "query {q}, d_max {d_max}, cap {cap:?}"
                );
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(a.sq_distances()), bits(b.sq_distances()));
                assert_eq!(bits(a.log_weights()), bits(b.log_weights()));
            }
        }
    }

    proptest! {
        /// The leaves' f32 boxes prune with the filter's threshold and no margin of their own:
        /// that needs each box's bound to be at most, bit for bit, the filter's distance of every
        /// sample in it. Coordinates of mixed magnitudes, so that rounding to f32 matters, and
        /// queries inside, at the edge of and outside the box.
        #[test]
        fn leaf_box_bound_is_at_most_each_samples_filter_distance(
            m in 1usize..=crate::index::PROJ_DIMS,
            len in 1usize..=crate::index::LEAF,
            seed in 0u64..u64::MAX,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let scales: Vec<f64> = (0..m).map(|_| 10f64.powf(6.0 * uniform01(&mut rng) - 3.0)).collect();
            // Coordinate by coordinate, as the index stores a leaf.
            let vals: Vec<Vec<f64>> = scales
                .iter()
                .map(|s| (0..len).map(|_| s * (standard_normal(&mut rng) + 1e4 * (uniform01(&mut rng) < 0.1) as u8 as f64)).collect())
                .collect();
            let (mut lo, mut hi) = (vec![0f32; m], vec![0f32; m]);
            for r in 0..m {
                (lo[r], hi[r]) = crate::index::f32_box(vals[r].iter().copied());
            }
            let proj: Vec<f32> = vals.iter().flatten().map(|&v| v as f32).collect();
            let mut py = [0f32; crate::index::PROJ_DIMS];
            for (r, q) in py.iter_mut().take(m).enumerate() {
                let v = &vals[r];
                *q = match rng.random_range(0..3) {
                    0 => v[rng.random_range(0..len)] as f32,
                    1 => (v[rng.random_range(0..len)] * (1.0 + 1e-7 * standard_normal(&mut rng))) as f32,
                    _ => (scales[r] * 3.0 * standard_normal(&mut rng)) as f32,
                };
            }
            let mut bound = [0f32; 1];
            crate::index::leaf_bounds_dispatch(&py[..m], &lo, &hi, &mut bound);
            let mut dist = vec![0f32; len];
            crate::index::leaf_filter_dispatch(&proj, m, &py, &mut dist);
            for (t, d) in dist.iter().enumerate() {
                prop_assert!(bound[0] <= *d, "sample {}: bound {} > distance {}", t, bound[0], d);
            }
        }
    }

    /// The index against the scan on ties (every row three times, coordinates on a coarse
    /// grid, so many distances are equal and the cap cuts through them), with fewer
    /// conditioning columns than principal coordinates (2) and more (18, a 4-D latent like the
    /// benchmark's), and the k-nearest fallback.
    #[test]
    fn index_matches_the_scan_on_ties_and_dimensions() {
        for (k_cond, grid, seed) in [(2usize, true, 31u64), (18, true, 32), (18, false, 33)] {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n_base = MIN_INDEXED;
            let d = k_cond + 6;
            let mut rows = Vec::with_capacity(3 * n_base * d);
            for _ in 0..n_base {
                let u: [f64; 4] = std::array::from_fn(|_| 2.0 * uniform01(&mut rng) - 1.0);
                let mut row = Vec::with_capacity(d);
                for j in 0..k_cond {
                    let v = (u[j % 4] * (1.0 + 0.2 * j as f64) + 0.4 * u[(j + 1) % 4]).tanh()
                        + 0.02 * standard_normal(&mut rng);
                    row.push(if grid { (v * 4.0).round() / 4.0 } else { v });
                }
                for j in 0..6 {
                    row.push(0.01 * u[j % 4] + 0.001 * standard_normal(&mut rng));
                }
                for _ in 0..3 {
                    rows.extend_from_slice(&row);
                }
            }
            let k = KernelDensity::new(&rows, d, BandwidthRule::Silverman).expect("kde");
            let dims: Vec<usize> = (0..k_cond).collect();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for q in 0..10 {
                let base = (q * 1013) % k.n_samples();
                let far = if q == 9 { 40.0 } else { 0.0 };
                let y: Vec<f64> = dims.iter().map(|&j| k.column(j)[base] + far).collect();
                // Every cap up to 150 on two queries: some make the kept count hit the cap
                // exactly at a leaf's end.
                let caps: Vec<Option<usize>> = if q < 2 {
                    (1..=150).map(Some).collect()
                } else {
                    vec![Some(1), Some(7), Some(64), Some(1000), None]
                };
                for cap in caps {
                    for d_max in [4.0 * k_cond as f64, 0.5] {
                        let fb = Fallback::Nearest(5);
                        let a = k
                            .conditional_capped(&y, &dims, d_max, fb, cap)
                            .expect("scan");
                        let b = k
                            .conditional_indexed(&y, &dims, d_max, fb, cap)
                            .expect("ix");
                        assert_eq!(a.indices(), b.indices(), "k {k_cond} q {q} cap {cap:?}");
                        assert_eq!(bits(a.sq_distances()), bits(b.sq_distances()));
                        assert_eq!(bits(a.log_weights()), bits(b.log_weights()));
                        assert_eq!(bits(a.samples()), bits(b.samples()));
                        assert_eq!(a.fallback_used(), b.fallback_used());
                        assert_eq!(a.is_empty_match(), b.is_empty_match());
                        if b.stats_exact() {
                            assert_eq!(a.n_within(), b.n_within());
                        } else {
                            assert!(b.n_within() <= a.n_within() && b.n_within() >= b.len());
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn an_index_holds_the_samples_in_place_of_the_columns() {
        // A copy that never builds an index keeps its columns: every answer must equal its.
        let mut k = index_data(MIN_INDEXED + 300, 31, true);
        let plain = k.clone();
        let rows = k.to_rows();
        assert_eq!(k.column_bytes(), 8 * k.n_samples() * k.dim());
        let dims = [0, 2];
        let ix = k.index(&dims).expect("index");
        assert_eq!(k.column_bytes(), 0, "the index holds the samples");
        assert_eq!(k.to_rows(), rows);
        assert_eq!(k, plain);
        let y: Vec<f64> = dims.iter().map(|&j| rows[7 * k.dim() + j] + 0.01).collect();
        let far: Vec<f64> = y.iter().map(|v| v + 1e3).collect();
        for q in [&y, &far] {
            for cap in [None, Some(40)] {
                let a = plain.conditional_capped(q, &dims, 4.0, Fallback::Nearest(9), cap);
                let b = k.conditional_capped(q, &dims, 4.0, Fallback::Nearest(9), cap);
                let c = k.conditional_indexed(q, &dims, 4.0, Fallback::Nearest(9), cap);
                let (a, b, c) = (a.expect("plain"), b.expect("scan"), c.expect("index"));
                assert_eq!(a, b);
                assert_eq!(a.indices(), c.indices());
                assert_eq!(a.samples(), c.samples());
                assert_eq!(a.log_weights(), c.log_weights());
                // The local linear shift reads the conditioning values the index gathered.
                let (mut a, mut c) = (a, c);
                let ra = a.shift_local_linear(&plain, q, &dims, 1.0, |_| true);
                let rc = c.shift_local_linear(&k, q, &dims, 1.0, |_| true);
                assert_eq!(ra.expect("plain"), rc.expect("index"));
                assert_eq!(a.samples(), c.samples());
            }
        }
        assert_eq!(
            plain.sq_mahalanobis(&y, &dims).expect("plain"),
            k.sq_mahalanobis(&y, &dims).expect("index")
        );
        let x = &rows[..5 * k.dim()];
        assert_eq!(
            plain.log_density(x).expect("plain"),
            k.log_density(x).expect("index")
        );
        // Adding reads the columns back first; the index stays valid with a tail.
        let more = index_data(50, 32, true).to_rows();
        let mut plain = plain;
        plain.add(&more).expect("add");
        k.add(&more).expect("add");
        assert_eq!(k.column_bytes(), 8 * k.n_samples() * k.dim());
        assert_eq!(k, plain);
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("kept")));
    }

    #[test]
    fn building_an_index_under_a_read_of_the_columns_does_not_wait() {
        // Whoever reads the columns while an index over every sample is built (a rayon task
        // stolen inside that read, or the same thread) must not deadlock its hand-over: the
        // columns stay until a later call finds them unread.
        let k = index_data(MIN_INDEXED + 300, 33, true);
        let dims = [0, 2];
        let cols = k.cols();
        let ix = k.index(&dims).expect("index");
        assert_eq!(k.column_bytes(), 8 * k.n_samples() * k.dim(), "still held");
        drop(cols);
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("cached")));
        assert_eq!(k.column_bytes(), 0, "handed over once unread");
    }

    #[test]
    fn index_follows_add_and_checks_dims() {
        let mut k = index_data(MIN_INDEXED + 1, 23, true);
        let dims = [0, 1, 2];
        let ix = k.index(&dims).expect("index");
        assert_eq!(ix.dims(), &dims);
        assert!(ix.n_leaves() >= (MIN_INDEXED + 1) / INDEX_LEAF);
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("cached")));
        let more = index_data(700, 24, true).to_rows();
        k.add(&more).expect("add");
        // 700 added samples are a tail the index scans (no rebuild); a query on one finds it.
        let added = MIN_INDEXED + 1;
        let y: Vec<f64> = dims.iter().map(|&j| k.column(j)[added]).collect();
        let a = k
            .conditional_capped(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("scan");
        let b = k
            .conditional_indexed(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("index");
        assert_eq!(a.indices(), b.indices());
        assert!(b.indices().contains(&added));
        assert!(Arc::ptr_eq(&ix, &k.index(&dims).expect("kept")));
        for (d_max, cap) in [(20.0, None), (3.0, Some(5)), (50.0, Some(3000))] {
            let a = k.conditional_capped(&y, &dims, d_max, Fallback::Nearest(4), cap);
            let b = k.conditional_indexed(&y, &dims, d_max, Fallback::Nearest(4), cap);
            let (a, b) = (a.expect("scan"), b.expect("index"));
            assert_eq!(a.indices(), b.indices());
            assert_eq!(a.sq_distances(), b.sq_distances());
        }
        // Many more: rebuilt, covering every sample.
        k.add(&index_data(2000, 25, true).to_rows()).expect("add");
        let ix2 = k.index(&dims).expect("rebuilt");
        assert!(!Arc::ptr_eq(&ix, &ix2));
        assert_eq!(ix2.n_indexed(), k.n_samples());
        let b = k
            .conditional_indexed(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("index");
        let a = k
            .conditional_capped(&y, &dims, 20.0, Fallback::Empty, Some(50))
            .expect("scan");
        assert_eq!(a.indices(), b.indices());
        assert_eq!(
            k.index(&[0, 0]).err(),
            Some(KdeError::DuplicateDim { got: 0 })
        );
        assert!(matches!(
            k.index(&[11]),
            Err(KdeError::DimOutOfRange { .. })
        ));
        assert_eq!(
            k.conditional_indexed(&y, &dims, 0.0, Fallback::Empty, None)
                .err(),
            Some(KdeError::BadDMax(0.0))
        );
    }

    proptest! {
        #[test]
        fn capped_weights_sum_to_one(
            rows in prop::collection::vec(-5.0f64..5.0, 6..300),
            y in -5.0f64..5.0,
            cap in 1usize..20,
        ) {
            let n = rows.len() / 2 * 2;
            let k = KernelDensity::new(&rows[..n], 2, BandwidthRule::Silverman).expect("kde");
            let c = k
                .conditional_capped(&[y], &[0], 50.0, Fallback::Nearest(3), Some(cap))
                .expect("cond");
            prop_assert!(!c.is_empty() && c.len() <= cap.max(3));
            prop_assert!((c.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
            prop_assert!((0.0..=1.0).contains(&c.dropped_mass()));
        }

        #[test]
        fn kde_integrates_to_one_1d(
            pts in prop::collection::vec(-3.0f64..3.0, 2..40),
        ) {
            let k = KernelDensity::new(&pts, 1, BandwidthRule::Scott).expect("kde");
            let h = k.bandwidth()[0];
            // The grid below resolves kernels down to h = 0.01 (30 points per h).
            prop_assume!(h > 0.01);
            let (lo, hi) = (-3.0 - 10.0 * h, 3.0 + 10.0 * h);
            let m = 20_000;
            let step = (hi - lo) / m as f64;
            let grid: Vec<f64> = (0..=m).map(|i| lo + step * i as f64).collect();
            let ld = k.log_density(&grid).expect("ld");
            let integral: f64 = ld.iter().map(|v| v.exp()).sum::<f64>() * step;
            prop_assert!((integral - 1.0).abs() < 1e-6, "{}", integral);
        }

        #[test]
        fn conditional_weights_sum_to_one(
            rows in prop::collection::vec(-5.0f64..5.0, 3..60),
            y in -5.0f64..5.0,
            d_max in 0.5f64..100.0,
        ) {
            let n = rows.len() / 3 * 3;
            let k = KernelDensity::new(&rows[..n], 3, BandwidthRule::Silverman).expect("kde");
            let c = k.conditional(&[y], &[1], d_max, Fallback::Nearest(3)).expect("cond");
            prop_assert!(!c.is_empty());
            let s: f64 = c.weights().iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-12);
            prop_assert!(c.sq_distances().iter().all(|d| c.fallback_used() || *d <= d_max));
            prop_assert!(c.log_density(&[0.0, 0.0]).expect("ld")[0].is_finite());
        }
    }
}

#[test]
fn keep_closest_in_order_is_keep_closest_then_sorted() {
    use crate::conditional::{keep_closest, keep_closest_in_order};
    let mut x = 0.3f64;
    for n in [1usize, 5, 100, 2000] {
        // Distances with many ties (a coarse grid), in increasing index order.
        let sel: Vec<(usize, f64)> = (0..n)
            .map(|i| {
                x = (x * 3.9 + 0.17).fract();
                (3 * i + 1, (x * 20.0).floor() / 4.0)
            })
            .collect();
        for cap in [1, 2, n / 3 + 1, n.saturating_sub(1).max(1), n, n + 4] {
            let mut want = sel.clone();
            keep_closest(&mut want, cap);
            want.sort_unstable_by_key(|p| p.0);
            let mut got = sel.clone();
            keep_closest_in_order(&mut got, cap);
            assert_eq!(got, want, "n {n}, cap {cap}");
        }
    }
}
