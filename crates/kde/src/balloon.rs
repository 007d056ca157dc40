//! Balloon bandwidths: a conditional's kernel widths over its free dimensions taken from its own
//! selected samples' weighted spread (Loftsgaarden and Quesenberry 1965; Terrell and Scott
//! 1992), instead of one global bandwidth per dimension for every query (the paper's first named
//! weakness, uniform covariances).
//!
//! For each free dimension `j`: `h_j = sigma_j f`, `sigma_j` the weighted standard deviation of
//! the selected samples' `z_j` (the conditional's own weights), and Silverman's factor
//! `f = (4 / ((L + 2) n_eff))^(1 / (L + 4))` for the conditional's `L` free dimensions and its
//! effective sample size `n_eff = (sum w)^2 / sum w^2`, then clamped to within a factor `range`
//! of the density's own bandwidth. A neighbourhood whose motions agree gets sharp kernels, one
//! that mixes regimes (sliding and toppling) broad ones, and neither strays far from the learnt
//! width.

use crate::error::KdeError;
use crate::Conditional;

impl Conditional {
    /// Replaces the free dimensions' bandwidths by the balloon rule (module docs), each within
    /// a factor `range` of the current one. A conditional of fewer than two samples is left as
    /// it is.
    ///
    /// # Errors
    /// [`KdeError::BadBalloon`] unless `range` is finite and at least 1.
    pub fn balloon_bandwidth(&mut self, range: f64) -> Result<(), KdeError> {
        if !(range.is_finite() && range >= 1.0) {
            return Err(KdeError::BadBalloon(range));
        }
        let l = self.free_dims.len();
        if self.indices.len() < 2 || l == 0 {
            return Ok(());
        }
        let w: Vec<f64> = self.log_w.iter().map(|v| v.exp()).collect();
        let s1: f64 = w.iter().sum();
        let s2: f64 = w.iter().map(|v| v * v).sum();
        if !(s1 > 0.0 && s2 > 0.0) {
            return Ok(());
        }
        let n_eff = s1 * s1 / s2;
        let f = (4.0 / ((l as f64 + 2.0) * n_eff)).powf(1.0 / (l as f64 + 4.0));
        for j in 0..l {
            let mean = w
                .iter()
                .zip(self.z.chunks_exact(l))
                .map(|(wi, z)| wi * z[j])
                .sum::<f64>()
                / s1;
            let var = w
                .iter()
                .zip(self.z.chunks_exact(l))
                .map(|(wi, z)| wi * (z[j] - mean).powi(2))
                .sum::<f64>()
                / s1;
            let h0 = self.h[j];
            let h = var.sqrt() * f;
            self.h[j] = if h.is_finite() {
                h.clamp(h0 / range, h0 * range)
            } else {
                h0
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::{BandwidthRule, Fallback, KdeError, KernelDensity};

    /// Rows `[y, z]`: `z` spread by `spread(y)` around zero.
    fn data(spread: impl Fn(f64) -> f64) -> KernelDensity {
        let mut rows = Vec::new();
        for a in 0..400 {
            let y = a as f64 / 200.0 - 1.0;
            let s = if a % 2 == 0 { 1.0 } else { -1.0 };
            rows.extend([y, s * spread(y)]);
        }
        KernelDensity::new(&rows, 2, BandwidthRule::Fixed(vec![0.05, 0.1])).expect("kde")
    }

    #[test]
    fn agreeing_neighbours_get_sharp_kernels_and_disagreeing_ones_broad() {
        // Motions agree (0.01 either way) at y < 0 and disagree (2 either way) at y > 0.
        let kde = data(|y| if y < 0.0 { 0.01 } else { 2.0 });
        let mut calm = kde
            .conditional(&[-0.5], &[0], 2.0, Fallback::Empty)
            .expect("conditional");
        let mut wild = kde
            .conditional(&[0.5], &[0], 2.0, Fallback::Empty)
            .expect("conditional");
        calm.balloon_bandwidth(3.0).expect("balloon");
        wild.balloon_bandwidth(3.0).expect("balloon");
        assert!(
            (calm.bandwidth()[0] - 0.1 / 3.0).abs() < 1e-12,
            "{:?}",
            calm.bandwidth()
        );
        assert!(
            (wild.bandwidth()[0] - 0.3).abs() < 1e-12,
            "{:?}",
            wild.bandwidth()
        );
        // Within the clamp: the weighted spread times Silverman's factor.
        let kde = data(|_| 0.2);
        let mut c = kde
            .conditional(&[0.0], &[0], 2.0, Fallback::Empty)
            .expect("conditional");
        let (w, z, n) = (c.log_weights().to_vec(), c.samples().to_vec(), c.len());
        c.balloon_bandwidth(100.0).expect("balloon");
        let w: Vec<f64> = w.iter().map(|v| v.exp()).collect();
        let s1: f64 = w.iter().sum();
        let n_eff = s1.powi(2) / w.iter().map(|v| v * v).sum::<f64>();
        let mean = w.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>() / s1;
        let sd = (w
            .iter()
            .zip(&z)
            .map(|(a, b)| a * (b - mean).powi(2))
            .sum::<f64>()
            / s1)
            .sqrt();
        assert!((sd - 0.2).abs() < 0.01);
        let want = sd * (4.0 / (3.0 * n_eff)).powf(0.2);
        assert!(n > 10 && (c.bandwidth()[0] - want).abs() < 1e-9 * want);
    }

    #[test]
    fn bad_ranges_are_refused_and_tiny_conditionals_kept() {
        let kde = data(|_| 0.2);
        let mut c = kde
            .conditional(&[0.0], &[0], 2.0, Fallback::Empty)
            .expect("conditional");
        for bad in [0.5, 0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                c.balloon_bandwidth(bad),
                Err(KdeError::BadBalloon(_))
            ));
        }
        let mut one = kde
            .conditional(&[5.0], &[0], 1e-3, Fallback::Nearest(1))
            .expect("conditional");
        let before = one.bandwidth().to_vec();
        one.balloon_bandwidth(3.0).expect("balloon");
        assert_eq!(one.bandwidth(), before.as_slice());
    }
}
