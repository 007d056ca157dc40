//! The finite-difference tests of the pass and the bit-for-bit tests of its moments.

use super::moments::*;
use super::step::{expert_pass, frame_jacobian};
use crate::kernels::ExpertScorer;
use crate::{Precision, MOTION_DIM};
use nalgebra::Matrix6;
use se3::FrameOffset;

use super::*;

#[test]
fn jacobian_matches_finite_differences() {
    let l = se3::exp(&[0.1, -0.2, 0.05, 0.4, -0.3, 0.9]);
    let off = FrameOffset::new(&l);
    let rot_t = l.rotation.to_rotation_matrix().into_inner().transpose();
    let t_l = l.translation.vector;
    for x in [
        [0.01, 0.02, -0.01, 0.1, 0.2, -0.3],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.03, -0.02, 0.0, 1.5, -0.8, 0.6],
    ] {
        let j = frame_jacobian(&rot_t, &t_l, &x);
        let eps = 1e-6;
        for c in 0..MOTION_DIM {
            let mut xp = x;
            let mut xm = x;
            xp[c] += eps;
            xm[c] -= eps;
            let (fp, fm) = (off.express_motion(&xp), off.express_motion(&xm));
            for r in 0..MOTION_DIM {
                let fd = (fp[r] - fm[r]) / (2.0 * eps);
                assert!(
                    (fd - j[(r, c)]).abs() < 1e-7,
                    "x {x:?} ({r},{c}): {fd} vs {}",
                    j[(r, c)]
                );
            }
        }
    }
}

#[test]
fn chunked_moments_are_the_moments_bit_for_bit() {
    use kde::{Fallback, KernelDensity};
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // Conditionals with tails past the last full chunk, and of several blocks.
    let mut lens = Vec::new();
    for (n, d_max, seed) in [
        (60, 50.0, 1),
        (400, 50.0, 2),
        (2500, 50.0, 3),
        (2500, 4.0, 4),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<f64> = (0..7 * n)
            .map(|i| kde::standard_normal(&mut rng) * (0.05 + 0.05 * (i % 7) as f64))
            .collect();
        let k = KernelDensity::new(&rows, 7, kde::BandwidthRule::Silverman).expect("kde");
        let c = k
            .conditional(&[0.0], &[0], d_max, Fallback::Empty)
            .expect("cond");
        let s = ExpertScorer::new(&c, &se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]));
        for q in 0..8 {
            let x: Motion = std::array::from_fn(|j| 0.05 * (q as f64 - 3.5) * (j as f64 - 2.0));
            let (u, half) = s.query(&x);
            let (l0, m0, c0) = moments(&s, &u, half);
            for (l1, m1, c1) in [moments_lanes(&s, &u, half), moments_dispatch(&s, &u, half)] {
                assert_eq!(l0.to_bits(), l1.to_bits(), "n {n}, query {q}");
                assert_eq!(bits(&m0), bits(&m1), "n {n}, query {q}");
                assert_eq!(bits(&c0), bits(&c1), "n {n}, query {q}");
            }
        }
        lens.push(s.a.len());
    }
    assert!(
        lens.iter().any(|l| l % PASS_LANES != 0),
        "no tail in {lens:?}"
    );
    assert!(
        lens.iter().any(|l| *l > PASS_BLOCK),
        "one block only in {lens:?}"
    );
}

#[test]
fn f32_moments_are_the_f64_ones_to_single_precision() {
    use kde::{Fallback, KernelDensity};
    // Tails past the last chunk, one block and several, and kernels far from the query.
    for (n, seed) in [(37, 1), (128, 2), (700, 3)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<f64> = (0..7 * n)
            .map(|i| kde::standard_normal(&mut rng) * (0.05 + 0.05 * (i % 7) as f64))
            .collect();
        let k = KernelDensity::new(&rows, 7, kde::BandwidthRule::Silverman).expect("kde");
        let c = k
            .conditional(&[0.0], &[0], 500.0, Fallback::Empty)
            .expect("cond");
        let s = ExpertScorer::new(&c, &se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]));
        for q in 0..8 {
            let x: Motion = std::array::from_fn(|j| 0.04 * (q as f64 - 3.5) * (j as f64 - 2.0));
            let (u, half) = s.query(&x);
            let (l64, m64, c64) = moments(&s, &u, half);
            let (l32, m32, c32) = moments_f32(&s, &u, half);
            // The same bits on every path.
            let (ld, md, cd) = moments_f32_dispatch(&s, &u, half);
            assert_eq!(l32.to_bits(), ld.to_bits(), "n {n}, query {q}");
            assert_eq!(m32, md, "n {n}, query {q}");
            assert_eq!(c32, cd, "n {n}, query {q}");
            assert!(
                (l32 - l64).abs() < 1e-4 * l64.abs().max(1.0),
                "n {n}, q {q}: {l32} {l64}"
            );
            // The covariance of the responsibilities, which the Hessian uses.
            let scale = c64.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let mut p = 0;
            for j in 0..MOTION_DIM {
                assert!(
                    (m32[j] - m64[j]).abs() < 1e-4 * scale,
                    "mean {j}: {m32:?} {m64:?}"
                );
                for l in j..MOTION_DIM {
                    let cov = |m: &[f64; 6], c: &[f64; 21]| c[p] - m[j] * m[l];
                    let (a, b) = (cov(&m32, &c32), cov(&m64, &c64));
                    assert!(
                        (a - b).abs() < 1e-4 * scale,
                        "cov ({j},{l}), n {n}: {a} {b}"
                    );
                    p += 1;
                }
            }
        }
    }
}

#[test]
fn pass_matches_finite_differences_of_the_score() {
    use kde::{Fallback, KernelDensity};
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let rows: Vec<f64> = (0..7 * 400)
        .map(|i| kde::standard_normal(&mut rng) * (0.05 + 0.05 * (i % 7) as f64))
        .collect();
    let k = KernelDensity::new(&rows, 7, kde::BandwidthRule::Silverman).expect("kde");
    let c = k
        .conditional(&[0.0], &[0], 50.0, Fallback::Empty)
        .expect("cond");
    let l = se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]);
    let s = ExpertScorer::new(&c, &l);
    let x: Motion = [0.02, -0.03, 0.01, 0.05, 0.1, -0.08];
    let p = expert_pass(&s, &x, Precision::F64);
    assert!((p.logp - s.score(&x)).abs() < 1e-9);
    let eps = 1e-5;
    let mut hess_fd = Matrix6::zeros();
    for c in 0..MOTION_DIM {
        let (mut xp, mut xm) = (x, x);
        xp[c] += eps;
        xm[c] -= eps;
        let fd = (s.score(&xp) - s.score(&xm)) / (2.0 * eps);
        assert!(
            (fd - p.grad[c]).abs() < 1e-5 * fd.abs().max(1.0),
            "{c}: {fd} vs {}",
            p.grad[c]
        );
        let g = (expert_pass(&s, &xp, Precision::F64).grad
            - expert_pass(&s, &xm, Precision::F64).grad)
            / (2.0 * eps);
        hess_fd.set_column(c, &g);
    }
    // The pass's Hessian leaves out the second derivative of the frame map, which is
    // small next to the kernels' curvature: agree to a few percent.
    let err = (hess_fd - p.hess).norm() / hess_fd.norm();
    assert!(err < 0.05, "relative Hessian error {err}");
}
