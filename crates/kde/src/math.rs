//! The numerics every density shares: log-sum-exp (through [`crate::exp`]'s libm-free sums)
//! and the random draws.

use crate::exp::sum_exp_below;
use rand::Rng;

/// `log(sum(exp(v)))`, `-inf` for an empty slice; the sum through [`crate::exp_nonpositive`]
/// (relative error below 1e-14), vectorised where the CPU allows (same bits everywhere).
pub fn logsumexp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + sum_exp_below(v, m).ln()
}

/// Uniform draw in `[0, 1)` with 53 random bits.
pub fn uniform01<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal draw (Box-Muller; one of the pair is discarded to keep the stream simple).
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1 = 1.0 - uniform01(rng); // (0, 1]
    let u2 = uniform01(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
