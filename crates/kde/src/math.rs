//! The numerics every density shares: log-sum-exp, the libm-free `exp` of non-positive
//! arguments and its fixed-lane sums (the same bits on every SIMD path), and the random draws.

use rand::Rng;

/// `log(sum(exp(v)))`, `-inf` for an empty slice; the sum through [`exp_nonpositive`]
/// (relative error below 1e-14), vectorised where the CPU allows (same bits everywhere).
pub fn logsumexp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + sum_exp_below(v, m).ln()
}

/// `sum_k exp(v_k - m)` for `v_k <= m` ([`lanes_exp_sum`] on the fastest path of this CPU).
pub fn sum_exp_below(v: &[f64], m: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if crate::scan::simd::has_fma() {
        return crate::scan::simd::sum_exp_below(v, m);
    }
    lanes_exp_sum(v, m)
}

/// Independent accumulators of the blocked reductions: a float sum in one accumulator is a
/// serial dependency chain the compiler must not reorder (and so cannot vectorise); fixed lanes
/// summed in a fixed order keep the result identical on every run and path.
pub const LANES: usize = 8;

/// `exp(x)` for `x <= 0` (clamped below at -708, where `exp` leaves the normal range), without a
/// libm call so that the kernel loop vectorises. Range reduction `x = k ln 2 + r`, `|r| <= ln2 / 2`,
/// then a degree-11 Taylor polynomial (truncation error `|r|^12 / 12! < 7e-15`) in fused
/// multiply-adds; the relative error is below 1e-14 (tested), far below the 1e-9 the tests hold
/// the densities to. `mul_add` is exactly rounded everywhere (hardware FMA on the SIMD paths,
/// a correctly rounded software `fma` otherwise), so every path gives the same bits.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split in two (fdlibm): LN2_HI has 11 trailing zero bits, so k * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    let x = x.clamp(-708.0, 0.0);
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let n = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i64;
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x));
    let mut p: f64 = 1.0 / 39_916_800.0;
    for c in [
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(r, c);
    }
    p * f64::from_bits(((n + 1023) as u64) << 52)
}

/// `sum_k exp(t_k - m)` for `t_k <= m`, in [`LANES`] fixed accumulators with
/// [`exp_nonpositive`]: vectorises when inlined into code compiled for AVX2 / AVX-512, and
/// gives the same bits on every path.
#[inline(always)]
pub fn lanes_exp_sum(t: &[f64], m: f64) -> f64 {
    let mut acc = [0.0f64; LANES];
    let mut chunks = t.chunks_exact(LANES);
    for c in &mut chunks {
        for k in 0..LANES {
            acc[k] += exp_nonpositive(c[k] - m);
        }
    }
    let mut tail = 0.0;
    for &v in chunks.remainder() {
        tail += exp_nonpositive(v - m);
    }
    acc.iter().sum::<f64>() + tail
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
