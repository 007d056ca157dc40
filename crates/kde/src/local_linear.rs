//! Local linear conditionals: the selected samples' free parts moved along the conditional's
//! local linear trend to the query's conditioning vector.
//!
//! The paper's conditional (eqs. 11-14) is a local constant estimate: every sample within
//! `d_max` of `y` contributes its own `z_i` as it is, however far its `y_i` lies from `y`. Where
//! `z` changes with `y` across the neighbourhood, the mixture is biased towards the
//! neighbourhood's average; worst of all where `z` changes sign across it (a push left of an
//! object's centre turns it one way, right of it the other, so neighbours on both sides cancel
//! each other's turn). A local linear conditional (Fan, Yao and Tong 1996; Hyndman, Bashtannyk
//! and Grunwald 1996) fits `z ≈ c + B a` by weighted least squares over the selected samples,
//! `a_i = (y_i - y) / h` the sample's offset in bandwidths, with the conditional's own weights,
//! and uses the samples `z_i - B a_i`: each is what that sample's neighbourhood says `z` is at
//! `y`. The kernels, weights and bandwidths are unchanged.
//!
//! Only the samples that `moving` accepts are fitted and moved; the others stay where they are.
//! For pushes `moving` rejects the samples of an object at rest: a point mass at zero motion that
//! a trend must not smear (a finger that is not yet touching the object leaves it still, however
//! close the moving samples' trend comes).
//!
//! A ridge on the slopes, `lambda (k + 1) / n_eff` against the normal equations of the
//! conditional's normalised weights (`k` conditioning dimensions, `n_eff = (sum w)^2 / sum w^2`
//! of the fitted samples), is a prior worth `lambda` effective samples per coefficient: a
//! well-populated neighbourhood fits its trend, a sparse one (a few heavy samples, where a trend
//! would chase their noise across a switch of regime such as slide / topple) is shrunk towards
//! the local constant conditional. It also keeps the fit defined when the samples do not span
//! every conditioning direction.

use crate::error::KdeError;
use crate::{Conditional, KernelDensity};
use nalgebra::{DMatrix, DVector};

/// What [`Conditional::shift_local_linear`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LocalLinear {
    /// The samples were moved along the fitted trend.
    Shifted,
    /// Left as they were: fewer than two samples that move, or the fallback's nearest samples (which
    /// are beyond `d_max`: a trend through them would extrapolate).
    Skipped,
    /// Left as they were: the weighted normal equations were not positive definite.
    Singular,
}

impl Conditional {
    /// Moves every sample's free part `z_i` to `z_i - B a_i` (see the module docs): `B` the
    /// weighted least-squares slopes of `z` on the samples' scaled offsets
    /// `a_i = (y_i - y) / h` over `dims` (those the conditional was computed on, with `y`),
    /// `lambda` the weight of the ridge on the slopes in effective samples per coefficient (see
    /// the module docs). Only the samples whose free part `moving` accepts take part, in the fit
    /// and in the shift.
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`] if `y` and `dims` differ in length, [`KdeError::BadPrior`] if
    /// `lambda` is not positive and finite, [`KdeError::DimOutOfRange`] for a dimension beyond
    /// the density's.
    pub fn shift_local_linear(
        &mut self,
        kde: &KernelDensity,
        y: &[f64],
        dims: &[usize],
        lambda: f64,
        moving: impl Fn(&[f64]) -> bool,
    ) -> Result<LocalLinear, KdeError> {
        if !(lambda.is_finite() && lambda > 0.0) {
            return Err(KdeError::BadPrior(lambda));
        }
        if y.len() != dims.len() {
            return Err(KdeError::LenMismatch {
                what: "y",
                expected: dims.len(),
                got: y.len(),
            });
        }
        if let Some(&j) = dims.iter().find(|&&j| j >= kde.dim) {
            return Err(KdeError::DimOutOfRange {
                dim: kde.dim,
                got: j,
            });
        }
        let l = self.free_dims.len();
        let rows: Vec<usize> = (0..self.indices.len())
            .filter(|&r| moving(&self.z[r * l..(r + 1) * l]))
            .collect();
        let n = rows.len();
        if n < 2 || self.fallback_used {
            return Ok(LocalLinear::Skipped);
        }
        let k = dims.len();
        let p = k + 1;
        let inv_h: Vec<f64> = dims.iter().map(|&j| 1.0 / kde.h[j]).collect();
        // The samples' scaled offsets, row-major n x k.
        let mut a = vec![0.0; n * k];
        match &self.y_sel {
            Some((d, ys)) if d == dims => {
                for (c, (&yj, &ih)) in y.iter().zip(&inv_h).enumerate() {
                    for (row, &r) in a.chunks_exact_mut(k).zip(&rows) {
                        row[c] = (ys[r * k + c] - yj) * ih;
                    }
                }
            }
            _ => {
                let idx: Vec<usize> = rows.iter().map(|&r| self.indices[r]).collect();
                let ys = kde.gather(&idx, dims);
                for (c, (&yj, &ih)) in y.iter().zip(&inv_h).enumerate() {
                    for (row, yr) in a.chunks_exact_mut(k).zip(ys.chunks_exact(k)) {
                        row[c] = (yr[c] - yj) * ih;
                    }
                }
            }
        }
        // Weighted normal equations of [1, a] -> z: the upper triangle of G, and R.
        let mut g = DMatrix::<f64>::zeros(p, p);
        let mut r = DMatrix::<f64>::zeros(p, l);
        let mut x = vec![0.0; p];
        x[0] = 1.0;
        let ws: Vec<f64> = rows.iter().map(|&r| self.log_w[r].exp()).collect();
        for ((ai, &row), &w) in a.chunks_exact(k).zip(&rows).zip(&ws) {
            let zi = &self.z[row * l..(row + 1) * l];
            x[1..].copy_from_slice(ai);
            for u in 0..p {
                let wu = w * x[u];
                for v in u..p {
                    g[(u, v)] += wu * x[v];
                }
                for (m, &zm) in zi.iter().enumerate() {
                    r[(u, m)] += wu * zm;
                }
            }
        }
        for u in 0..p {
            for v in 0..u {
                g[(u, v)] = g[(v, u)];
            }
        }
        // The ridge: `lambda (k + 1) / n_eff` against the normal equations of the conditional's
        // weights (normalised over all its samples), `n_eff` the effective number of the
        // fitted samples: a prior on the slopes that a well-populated neighbourhood outweighs
        // and a sparse one does not.
        let (s1, s2) = ws.iter().fold((0.0, 0.0), |(a, b), &w| (a + w, b + w * w));
        let n_eff = s1 * s1 / s2;
        let ridge = lambda * p as f64 / n_eff;
        if !ridge.is_finite() {
            return Ok(LocalLinear::Singular);
        }
        for u in 1..p {
            g[(u, u)] += ridge;
        }
        let Some(chol) = g.cholesky() else {
            return Ok(LocalLinear::Singular);
        };
        let coef = chol.solve(&r);
        if coef.iter().any(|v| !v.is_finite()) {
            return Ok(LocalLinear::Singular);
        }
        // z_i -= B^T a_i, B the slope rows 1..p of the coefficients.
        let mut shift = DVector::<f64>::zeros(l);
        for (ai, &row) in a.chunks_exact(k).zip(&rows) {
            let zi = &mut self.z[row * l..(row + 1) * l];
            shift.fill(0.0);
            for (c, &ac) in ai.iter().enumerate() {
                for m in 0..l {
                    shift[m] += coef[(c + 1, m)] * ac;
                }
            }
            for (zm, s) in zi.iter_mut().zip(shift.iter()) {
                *zm -= s;
            }
        }
        Ok(LocalLinear::Shifted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BandwidthRule, Fallback};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `z = (1 + 2 y0 - y1, 0.5 + 3 y1)` on a grid of `y` in `[-1, 1]^2`: rows `[y0, y1, z0, z1]`.
    fn linear_data() -> KernelDensity {
        let mut rows = Vec::new();
        for a in 0..21 {
            for b in 0..21 {
                let (y0, y1) = (a as f64 / 10.0 - 1.0, b as f64 / 10.0 - 1.0);
                rows.extend([y0, y1, 1.0 + 2.0 * y0 - y1, 0.5 + 3.0 * y1]);
            }
        }
        KernelDensity::new(&rows, 4, BandwidthRule::Fixed(vec![0.3, 0.3, 0.05, 0.05])).expect("kde")
    }

    fn truth(y: &[f64]) -> [f64; 2] {
        [1.0 + 2.0 * y[0] - y[1], 0.5 + 3.0 * y[1]]
    }

    fn mean(c: &Conditional) -> [f64; 2] {
        let mut m = [0.0; 2];
        for (z, lw) in c.samples().chunks_exact(2).zip(c.log_weights()) {
            m[0] += lw.exp() * z[0];
            m[1] += lw.exp() * z[1];
        }
        m
    }

    #[test]
    fn a_linear_trend_is_moved_to_the_query() {
        let kde = linear_data();
        // Near a corner the neighbours lie on one side: the local constant mean is biased.
        let y = [0.9, -0.85];
        let want = truth(&y);
        let mut c = kde
            .conditional(&y, &[0, 1], 20.0, Fallback::Empty)
            .expect("conditional");
        let before = mean(&c);
        assert!((before[0] - want[0]).abs() > 0.05 && (before[1] - want[1]).abs() > 0.05);
        let got = c
            .shift_local_linear(&kde, &y, &[0, 1], 1e-9, |_| true)
            .expect("shift");
        assert_eq!(got, LocalLinear::Shifted);
        for z in c.samples().chunks_exact(2) {
            assert!(
                (z[0] - want[0]).abs() < 1e-6 && (z[1] - want[1]).abs() < 1e-6,
                "{z:?}"
            );
        }
    }

    #[test]
    fn samples_the_filter_rejects_stay_and_take_no_part() {
        let kde = linear_data();
        let y = [0.1, 0.2];
        let c0 = kde
            .conditional(&y, &[0, 1], 20.0, Fallback::Empty)
            .expect("conditional");
        let mut c = c0.clone();
        // Only samples with z0 >= 1 (y0 >= y1 / 2) move.
        let keep = |z: &[f64]| z[0] >= 1.0;
        c.shift_local_linear(&kde, &y, &[0, 1], 1e-9, keep)
            .expect("shift");
        let want = truth(&y);
        let (mut moved, mut stayed) = (0, 0);
        for (z, z0) in c
            .samples()
            .chunks_exact(2)
            .zip(c0.samples().chunks_exact(2))
        {
            if keep(z0) {
                assert!((z[0] - want[0]).abs() < 1e-6 && (z[1] - want[1]).abs() < 1e-6);
                moved += 1;
            } else {
                assert_eq!(z, z0);
                stayed += 1;
            }
        }
        assert!(moved > 10 && stayed > 10);
        assert_eq!(c.log_weights(), c0.log_weights());
        assert_eq!(c.indices(), c0.indices());
    }

    #[test]
    fn a_ridge_shrinks_the_slopes() {
        let kde = linear_data();
        let y = [0.9, -0.85];
        let base = kde
            .conditional(&y, &[0, 1], 20.0, Fallback::Empty)
            .expect("conditional");
        let err = |lambda: f64| {
            let mut c = base.clone();
            c.shift_local_linear(&kde, &y, &[0, 1], lambda, |_| true)
                .expect("shift");
            let (m, w) = (mean(&c), truth(&y));
            (m[0] - w[0]).abs() + (m[1] - w[1]).abs()
        };
        let (small, mid, big) = (err(1e-9), err(0.1), err(1e6));
        assert!(small < mid && mid < big, "{small} {mid} {big}");
        let m0 = mean(&base);
        let w = truth(&y);
        assert!((big - ((m0[0] - w[0]).abs() + (m0[1] - w[1]).abs())).abs() < 1e-3);
    }

    #[test]
    fn what_it_skips_and_refuses() {
        let kde = linear_data();
        let y = [0.0, 0.0];
        let mut c = kde
            .conditional(&y, &[0, 1], 20.0, Fallback::Empty)
            .expect("conditional");
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                c.shift_local_linear(&kde, &y, &[0, 1], bad, |_| true),
                Err(KdeError::BadPrior(_))
            ));
        }
        assert!(matches!(
            c.shift_local_linear(&kde, &[0.0], &[0, 1], 0.1, |_| true),
            Err(KdeError::LenMismatch { .. })
        ));
        assert!(matches!(
            c.shift_local_linear(&kde, &y, &[0, 7], 0.1, |_| true),
            Err(KdeError::DimOutOfRange { .. })
        ));
        let before = c.clone();
        assert_eq!(
            c.shift_local_linear(&kde, &y, &[0, 1], 0.1, |_| false),
            Ok(LocalLinear::Skipped)
        );
        assert_eq!(c, before);
        // The nearest samples of the fallback lie beyond d_max: no trend through them.
        let far = [30.0, 30.0];
        let mut f = kde
            .conditional(&far, &[0, 1], 1.0, Fallback::Nearest(8))
            .expect("conditional");
        assert!(f.fallback_used());
        let f0 = f.clone();
        assert_eq!(
            f.shift_local_linear(&kde, &far, &[0, 1], 0.1, |_| true),
            Ok(LocalLinear::Skipped)
        );
        assert_eq!(f, f0);
        // Noisy data: still finite, and closer to the truth than the local constant mean.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut rows = Vec::new();
        for _ in 0..2000 {
            let (y0, y1) = (
                crate::uniform01(&mut rng) * 2.0 - 1.0,
                crate::uniform01(&mut rng) * 2.0 - 1.0,
            );
            let t = truth(&[y0, y1]);
            rows.extend([
                y0,
                y1,
                t[0] + 0.05 * crate::standard_normal(&mut rng),
                t[1] + 0.05 * crate::standard_normal(&mut rng),
            ]);
        }
        let kde = KernelDensity::new(&rows, 4, BandwidthRule::Fixed(vec![0.3, 0.3, 0.05, 0.05]))
            .expect("kde");
        let y = [-0.8, 0.9];
        let mut c = kde
            .conditional(&y, &[0, 1], 20.0, Fallback::Empty)
            .expect("conditional");
        let (m0, w) = (mean(&c), truth(&y));
        c.shift_local_linear(&kde, &y, &[0, 1], 0.01, |_| true)
            .expect("shift");
        let m1 = mean(&c);
        let e = |m: [f64; 2]| (m[0] - w[0]).hypot(m[1] - w[1]);
        assert!(c.samples().iter().all(|v| v.is_finite()));
        assert!(e(m1) < 0.2 * e(m0), "{} against {}", e(m1), e(m0));
    }
}
