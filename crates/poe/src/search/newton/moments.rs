//! The kernel moments of one expert at a query: the log of the responsibilities' sum and their
//! first and second moments, in f64 (scalar and fixed lanes) and in f32, each compiled again
//! for AVX2 + FMA and AVX-512 and chosen at run time (the same bits on every path).

use crate::kernels::{exp_nonpositive_f32, ExpertScorer, KERNEL_CUTOFF};
use crate::MOTION_DIM;
use kde::exp_nonpositive;

/// Kernels per block of a pass: the block's terms and weights (2 KiB each) stay in L1.
pub(super) const PASS_BLOCK: usize = 256;

/// Lanes of the pass's sums (vectorise for f64 on AVX2 and AVX-512).
pub(super) const PASS_LANES: usize = 8;

/// Lanes of the f32 pass's sums: one 256-bit vector, which Zen 4 issues two a cycle against one
/// 512-bit one, with half the lanes to add up at the end of a block.
pub(super) const PASS_LANES_F32: usize = 8;

/// `sum_k a_k b_k` in fixed lanes (vectorises; the order of the sums is fixed).
#[inline(always)]
pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; PASS_LANES];
    let mut ca = a.chunks_exact(PASS_LANES);
    let mut cb = b.chunks_exact(PASS_LANES);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..PASS_LANES {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail = x.mul_add(*y, tail);
    }
    acc.iter().sum::<f64>() + tail
}

/// `sum_k a_k` in fixed lanes.
#[inline(always)]
pub(super) fn sum(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; PASS_LANES];
    let mut c = a.chunks_exact(PASS_LANES);
    for x in &mut c {
        for l in 0..PASS_LANES {
            acc[l] += x[l];
        }
    }
    acc.iter().sum::<f64>() + c.remainder().iter().sum::<f64>()
}

/// A pass's running sums over the kernels: the responsibilities' total, and their first and
/// second moments (upper triangle), all relative to the largest term so far.
pub(super) struct Sums {
    s0: f64,
    s1: [f64; MOTION_DIM],
    s2: [f64; 21],
}

// (`inline(always)`: called from the dispatchers' AVX2 / AVX-512 code, see
// [`moments_by_block`].)
impl Sums {
    #[inline(always)]
    fn zero() -> Self {
        Self {
            s0: 0.0,
            s1: [0.0; MOTION_DIM],
            s2: [0.0; 21],
        }
    }

    /// Raises the running maximum `m` to `bm` if it is larger, rescaling the sums to it; true
    /// when it did.
    #[inline(always)]
    fn raise_max(&mut self, m: &mut f64, bm: f64) -> bool {
        // (`bm > m`, not `bm <= m` negated: a NaN `bm` changes nothing.)
        let larger = bm > *m;
        if larger {
            if *m > f64::NEG_INFINITY {
                let f = exp_nonpositive(*m - bm);
                self.s0 *= f;
                self.s1.iter_mut().for_each(|v| *v *= f);
                self.s2.iter_mut().for_each(|v| *v *= f);
            }
            *m = bm;
        }
        larger
    }

    /// The log of the sum (`m` the running maximum, `half` the query's `|u|^2 / 2`) and the
    /// moments relative to the sum.
    #[inline(always)]
    fn finish(&self, m: f64, half: f64) -> (f64, [f64; 6], [f64; 21]) {
        let inv = 1.0 / self.s0;
        (
            (m + self.s0.ln()) - half,
            self.s1.map(|v| v * inv),
            self.s2.map(|v| v * inv),
        )
    }
}

/// The scaled moments of one expert's kernels at the centred scaled query `u`: `log sum_i
/// exp(log w_i - |u - Y_i|^2 / 2)`, the responsibilities' mean of `Y` (6) and their second
/// moments (upper triangle, 21), all relative to the responsibilities' sum. Block by block: the
/// block's terms and their exponentials relative to the running maximum (the sums rescaled when
/// it grows), then [`add_block_lanes`] (`LANES`) or [`add_block`] accumulates the block's
/// weights `t` and columns `c` into the sums. Called directly, not through a closure or a
/// function value: a closure, and the shim that calls a function value, are compiled for the
/// crate's baseline target whatever calls them, where each `mul_add` is a call to the software
/// `fma` (the AVX2 path ran so: 64% of a step's instructions); inlined, they are compiled into
/// the dispatcher's AVX2 + FMA or AVX-512 code.
#[inline(always)]
pub(super) fn moments_by_block<const LANES: bool>(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    let n = s.a.len();
    let mut m = f64::NEG_INFINITY;
    let mut acc = Sums::zero();
    let mut t = [0.0f64; PASS_BLOCK];
    let mut start = 0;
    while start < n {
        // Weights decrease along the kernels: once a block's largest weight is KERNEL_CUTOFF
        // below the largest term so far, no later kernel matters.
        if s.log_w[start] < (m - half) - KERNEL_CUTOFF {
            break;
        }
        let end = (start + PASS_BLOCK).min(n);
        let len = end - start;
        let a = &s.a[start..end];
        let c: [&[f64]; MOTION_DIM] = std::array::from_fn(|j| &s.cols[j][start..end]);
        let t = &mut t[..len];
        for k in 0..len {
            let mut v = a[k];
            for j in 0..MOTION_DIM {
                v = u[j].mul_add(c[j][k], v);
            }
            t[k] = v;
        }
        acc.raise_max(&mut m, t.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        for v in t.iter_mut() {
            *v = exp_nonpositive(*v - m);
        }
        if LANES {
            add_block_lanes(t, &c, &mut acc);
        } else {
            add_block(t, &c, &mut acc);
        }
        start = end;
    }
    acc.finish(m, half)
}

/// The scaled moments ([`moments_by_block`]), each of a block's 28 sums in turn.
#[inline(always)]
pub(super) fn moments(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    moments_by_block::<false>(s, u, half)
}

/// [`moments`]' sums of one block (see [`moments_by_block`] for why it is called directly).
#[inline(always)]
pub(super) fn add_block(t: &[f64], c: &[&[f64]; MOTION_DIM], acc: &mut Sums) {
    let len = t.len();
    acc.s0 += sum(t);
    let mut wc = [0.0f64; PASS_BLOCK];
    let wc = &mut wc[..len];
    let mut p = 0;
    for j in 0..MOTION_DIM {
        for k in 0..len {
            wc[k] = t[k] * c[j][k];
        }
        acc.s1[j] += sum(wc);
        for cl in &c[j..] {
            acc.s2[p] += dot(wc, cl);
            p += 1;
        }
    }
}

/// [`moments`] with the block's sums accumulated one [`PASS_LANES`]-kernel chunk at a time, all
/// 28 sums' lanes side by side (27 vectors: they fit AVX-512's 32 registers). [`moments`] runs
/// each sum over the block in turn, one chain of dependent multiply-adds each, so it waits on
/// their latency; here the chains are independent. Every lane sums the same terms in the same
/// order, and the tail past the last full chunk is summed apart and added as [`sum`] and [`dot`]
/// add theirs, so the bits are [`moments`]'. Measured on 128 and 512 kernels: 1.8x faster with
/// AVX-512, slower with AVX2 (16 registers spill), where [`moments`] stays.
#[inline(always)]
pub(super) fn moments_lanes(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    moments_by_block::<true>(s, u, half)
}

/// [`moments_lanes`]' sums of one block.
#[inline(always)]
pub(super) fn add_block_lanes(t: &[f64], c: &[&[f64]; MOTION_DIM], acc: &mut Sums) {
    const L: usize = PASS_LANES;
    let len = t.len();
    let mut a0 = [0.0f64; L];
    let mut a1 = [[0.0f64; L]; MOTION_DIM];
    let mut a2 = [[0.0f64; L]; 21];
    let full = len / L * L;
    for k in (0..full).step_by(L) {
        let w: [f64; L] = std::array::from_fn(|l| t[k + l]);
        let cc: [[f64; L]; MOTION_DIM] =
            std::array::from_fn(|j| std::array::from_fn(|l| c[j][k + l]));
        for l in 0..L {
            a0[l] += w[l];
        }
        let mut p = 0;
        for j in 0..MOTION_DIM {
            let wc: [f64; L] = std::array::from_fn(|l| w[l] * cc[j][l]);
            for l in 0..L {
                a1[j][l] += wc[l];
            }
            for ci in &cc[j..] {
                for l in 0..L {
                    a2[p][l] = wc[l].mul_add(ci[l], a2[p][l]);
                }
                p += 1;
            }
        }
    }
    // The tail as `sum` and `dot` add theirs.
    acc.s0 += a0.iter().sum::<f64>() + t[full..].iter().sum::<f64>();
    let mut p = 0;
    for j in 0..MOTION_DIM {
        acc.s1[j] += a1[j].iter().sum::<f64>() + (full..len).map(|k| t[k] * c[j][k]).sum::<f64>();
        for cl in &c[j..] {
            let mut tail = 0.0;
            for k in full..len {
                tail = (t[k] * c[j][k]).mul_add(cl[k], tail);
            }
            acc.s2[p] += a2[p].iter().sum::<f64>() + tail;
            p += 1;
        }
    }
}

/// The scaled moments with AVX-512F or AVX2+FMA where the CPU has them (the same operations in
/// the same order, every multiply-add exactly rounded, so the same bits on every path).
pub(super) fn moments_dispatch(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        #[target_feature(enable = "avx512f,avx2,fma")]
        fn avx512(s: &ExpertScorer, u: &[f64; MOTION_DIM], h: f64) -> (f64, [f64; 6], [f64; 21]) {
            moments_lanes(s, u, h)
        }
        #[target_feature(enable = "avx2,fma")]
        fn avx2(s: &ExpertScorer, u: &[f64; MOTION_DIM], h: f64) -> (f64, [f64; 6], [f64; 21]) {
            moments(s, u, h)
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked above).
                return unsafe { avx512(s, u, half) };
            }
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { avx2(s, u, half) };
        }
    }
    moments(s, u, half)
}

/// One chunk of [`moments_f32`]'s sums: the weights `w` and columns `c` of
/// [`PASS_LANES_F32`] kernels added into the lanes.
#[inline(always)]
pub(super) fn add_chunk_f32(
    w: &[f32; PASS_LANES_F32],
    c: &[[f32; PASS_LANES_F32]; MOTION_DIM],
    a0: &mut [f32; PASS_LANES_F32],
    a1: &mut [[f32; PASS_LANES_F32]; MOTION_DIM],
    a2: &mut [[f32; PASS_LANES_F32]; 21],
) {
    const L: usize = PASS_LANES_F32;
    for l in 0..L {
        a0[l] += w[l];
    }
    let mut p = 0;
    for j in 0..MOTION_DIM {
        let wc: [f32; L] = std::array::from_fn(|l| w[l] * c[j][l]);
        for l in 0..L {
            a1[j][l] += wc[l];
        }
        for ci in &c[j..] {
            for l in 0..L {
                a2[p][l] = wc[l].mul_add(ci[l], a2[p][l]);
            }
            p += 1;
        }
    }
}

/// The sum of an f32 pass's lanes, in f64.
#[inline(always)]
pub(super) fn lane_sum(v: &[f32; PASS_LANES_F32]) -> f64 {
    f64::from(v.iter().sum::<f32>())
}

/// [`moments_by_block`] in f32 (the coarse climb's passes): the terms, their exponentials and
/// each block's sums in f32 lanes relative to the block's largest term, the blocks' sums
/// combined in f64. Twice the kernels a cycle of the f64 pass on Zen 4 (8 f32 lanes in a
/// 256-bit vector, two issued a cycle, against 8 f64 lanes in one 512-bit vector) and a
/// shorter exponential: 1.7x on 128 kernels. The log density, mean and covariance agree with
/// the f64 pass to 1e-4 relative (tested), which moves where a coarse seed stops by far less
/// than its tolerance ([`COARSE_TOL`]); the refinement is in f64. The same operations in the
/// same order on every path, so the same bits.
#[inline(always)]
pub(super) fn moments_f32(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    const L: usize = PASS_LANES_F32;
    let f = s.f32_columns();
    let n = f.a.len();
    let uf: [f32; MOTION_DIM] = u.map(|v| v as f32);
    let mut m = f64::NEG_INFINITY;
    let mut acc = Sums::zero();
    let mut t = [0.0f32; PASS_BLOCK];
    let mut start = 0;
    while start < n {
        if s.log_w[start] < (m - half) - KERNEL_CUTOFF {
            break;
        }
        let end = (start + PASS_BLOCK).min(n);
        let len = end - start;
        let a = &f.a[start..end];
        let c: [&[f32]; MOTION_DIM] = std::array::from_fn(|j| &f.cols[j][start..end]);
        let t = &mut t[..len];
        for k in 0..len {
            let mut v = a[k];
            for j in 0..MOTION_DIM {
                v = uf[j].mul_add(c[j][k], v);
            }
            t[k] = v;
        }
        let bm = t.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        for v in t.iter_mut() {
            *v = exp_nonpositive_f32(*v - bm);
        }
        let mut a0 = [0.0f32; L];
        let mut a1 = [[0.0f32; L]; MOTION_DIM];
        let mut a2 = [[0.0f32; L]; 21];
        let full = len / L * L;
        // (Copied with `copy_from_slice`, not `array::from_fn`: that was compiled apart, for the
        // baseline target, and called for every chunk.)
        let mut w = [0.0f32; L];
        let mut cc = [[0.0f32; L]; MOTION_DIM];
        for k in (0..full).step_by(L) {
            w.copy_from_slice(&t[k..k + L]);
            for j in 0..MOTION_DIM {
                cc[j].copy_from_slice(&c[j][k..k + L]);
            }
            add_chunk_f32(&w, &cc, &mut a0, &mut a1, &mut a2);
        }
        if full < len {
            // The tail as one chunk padded with zero weights.
            let r = len - full;
            w = [0.0; L];
            w[..r].copy_from_slice(&t[full..]);
            for j in 0..MOTION_DIM {
                cc[j] = [0.0; L];
                cc[j][..r].copy_from_slice(&c[j][full..]);
            }
            add_chunk_f32(&w, &cc, &mut a0, &mut a1, &mut a2);
        }
        let bm = f64::from(bm);
        let r = if acc.raise_max(&mut m, bm) {
            1.0
        } else {
            exp_nonpositive(bm - m)
        };
        acc.s0 += r * lane_sum(&a0);
        for (v, a) in acc.s1.iter_mut().zip(&a1) {
            *v += r * lane_sum(a);
        }
        for (v, a) in acc.s2.iter_mut().zip(&a2) {
            *v += r * lane_sum(a);
        }
        start = end;
    }
    acc.finish(m, half)
}

/// [`moments_f32`] with AVX-512F or AVX2+FMA where the CPU has them (the same bits).
pub(super) fn moments_f32_dispatch(
    s: &ExpertScorer,
    u: &[f64; MOTION_DIM],
    half: f64,
) -> (f64, [f64; 6], [f64; 21]) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
        fn avx512(s: &ExpertScorer, u: &[f64; MOTION_DIM], h: f64) -> (f64, [f64; 6], [f64; 21]) {
            moments_f32(s, u, h)
        }
        #[target_feature(enable = "avx2,fma")]
        fn avx2(s: &ExpertScorer, u: &[f64; MOTION_DIM], h: f64) -> (f64, [f64; 6], [f64; 21]) {
            moments_f32(s, u, h)
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vl")
            {
                // SAFETY: the CPU has AVX-512F and VL, AVX2 and FMA (checked above).
                return unsafe { avx512(s, u, half) };
            }
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { avx2(s, u, half) };
        }
    }
    moments_f32(s, u, half)
}
