//! The libm-free `exp` of non-positive arguments, in f64 and f32, and its fixed-lane sums: the
//! kernel loops call it so that they vectorise, and every SIMD path gives the same bits. The
//! bottom of the crate: it uses nothing else of it ([`crate::math`] builds on it, and the `poe`
//! crate's f32 kernels use its f32 twin).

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

/// `exp(x)` in f32 for `x <= 0` (clamped below at -87, where f32 `exp` leaves the normal range):
/// `x = k ln 2 + r`, `|r| <= ln2 / 2`, degree-7 Taylor polynomial (truncation `|r|^8 / 8! < 5e-9`)
/// in fused multiply-adds; relative error below 3e-7 (tested).
#[inline(always)]
pub fn exp_nonpositive_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two (cephes): LN2_HI has 9 significant bits, so k * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 0.0);
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let n = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x));
    let mut p: f32 = 1.0 / 5_040.0;
    for c in [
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
    p * f32::from_bits(((n + 127) as u32) << 23)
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

/// `sum_k exp(v_k - m)` for `v_k <= m` ([`lanes_exp_sum`] on the fastest path of this CPU).
pub fn sum_exp_below(v: &[f64], m: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if simd::has_fma() {
        return simd::sum_exp_below(v, m);
    }
    lanes_exp_sum(v, m)
}

/// The sums compiled for AVX2 + FMA / AVX-512F and chosen at run time (the same bits).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    /// True when the CPU has AVX2 and FMA.
    #[inline]
    pub(crate) fn has_fma() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn sum_exp_avx2(v: &[f64], m: f64) -> f64 {
        super::lanes_exp_sum(v, m)
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(crate) fn sum_exp_avx512(v: &[f64], m: f64) -> f64 {
        super::lanes_exp_sum(v, m)
    }

    /// [`super::lanes_exp_sum`] with AVX-512F or AVX2+FMA; call only when [`has_fma`] is true.
    pub(crate) fn sum_exp_below(v: &[f64], m: f64) -> f64 {
        debug_assert!(has_fma());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 and FMA by every caller (`has_fma`).
            return unsafe { sum_exp_avx512(v, m) };
        }
        // SAFETY: as above; every caller checks `has_fma()` first.
        unsafe { sum_exp_avx2(v, m) }
    }
}
