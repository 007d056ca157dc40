//! Coarse-to-fine multi-start Newton ascent on the product of experts.
//!
//! The objective `sum_e log p_e(f_e(x))` is a smooth sum of logs of Gaussian mixtures, so one
//! sweep over an expert's kernels gives its value, gradient and a Hessian, and a few Newton steps
//! reach a mode. The search:
//!
//! 1. **Coarse experts.** Each conditional is resampled systematically to [`COARSE_KERNELS`]
//!    kernels (equal weights, repeated kernels merged into one of summed weight, the same
//!    bandwidth).
//! 2. **Seeds.** Per expert, [`SEED_DRAWS`] weighted kernel centres (a systematic draw), its
//!    weighted mean and its [`SEED_HEAVIEST`] heaviest kernels, mapped to the common frame
//!    through `f_e^-1`. One seed alone (the mean, or the heaviest kernel) lands on a lower mode
//!    on a few percent of steps; many seeds do not.
//! 3. **One Newton pass at `x`** per expert ([`expert_pass`]): the responsibilities `g_i` of the
//!    kernels at `z = f_e(x)` give `log p_e`, the mean `m` and covariance `C` of the kernel
//!    centres; the gradient is `J^T D (m - z)` and the Hessian `J^T (-D + D C D) J` (`D` the
//!    inverse squared bandwidth, `J` the Jacobian of `f_e`, [`frame_jacobian`]).
//! 4. **The step.** Newton's `-H^-1 g` where `-H` is positive definite (a Cholesky test), the
//!    EM / mean-shift step `(sum J^T D J)^-1 g` otherwise; capped at one bandwidth per
//!    coordinate and halved back while the log score falls.
//! 5. **Lock-step.** Every seed climbs until its step is below [`COARSE_TOL`] bandwidths (the
//!    coarse experts, whose passes sum their kernels in f32: [`moments_f32`]) or [`FULL_TOL`]
//!    (the full ones, in f64), or for [`MAX_ITER`] iterations; a seed
//!    that comes within [`MERGE_DIST`] bandwidths of a better one stops, and so does a seed whose
//!    next trial point is that close to a better seed's (before its pass is spent on it).
//! 6. **Refine.** The coarse end points are grouped into distinct modes [`GROUP_DIST`] apart;
//!    the best [`REFINE`] (or `n_modes`, if more) climb on the full conditionals, the rest are
//!    rescored on them. The modes are returned best first by their full score.
//!
//! The only randomness is the systematic resampling's offset, one ChaCha stream per expert from
//! the step's seed; the seeds climb independently, so the result does not depend on the thread
//! count.

use super::{Found, ModeSearch};
use crate::conditioning::Prepared;
use crate::kernels::{exp_nonpositive_f32, ExpertScorer, KERNEL_CUTOFF};
use crate::modes::pick_modes;
use crate::{PoeError, Precision, PredictOptions, MOTION_DIM};
use kde::{exp_nonpositive, Conditional};
use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use se3::{FrameOffset, Motion};

/// Kernels of each coarse expert: enough that the coarse product has the full one's modes (the
/// kernels are a weighted draw from it) at an eighth of the work of the default 1,024.
pub const COARSE_KERNELS: usize = 128;

/// Weighted kernel centres drawn per expert as seeds.
pub const SEED_DRAWS: usize = 8;

/// Heaviest kernels per expert taken as seeds.
pub const SEED_HEAVIEST: usize = 2;

/// Most Newton iterations of one seed.
pub const MAX_ITER: usize = 30;

/// A coarse seed stops when its step is below this many bandwidths.
pub const COARSE_TOL: f64 = 1e-2;

/// A refined mode stops when its step is below this many bandwidths.
pub const FULL_TOL: f64 = 1e-4;

/// A seed within this many bandwidths of a better one stops (it would climb to the same mode).
pub const MERGE_DIST: f64 = 0.05;

/// Coarse end points closer than this many bandwidths are one mode.
pub const GROUP_DIST: f64 = 1.0;

/// Distinct coarse modes refined on the full conditionals (at least; `n_modes` if larger).
pub const REFINE: usize = 3;

/// Kernels per block of a pass: the block's terms and weights (2 KiB each) stay in L1.
const PASS_BLOCK: usize = 256;

/// Lanes of the pass's sums (vectorise for f64 on AVX2 and AVX-512).
const PASS_LANES: usize = 8;

/// Lanes of the f32 pass's sums: one 256-bit vector, which Zen 4 issues two a cycle against one
/// 512-bit one, with half the lanes to add up at the end of a block.
const PASS_LANES_F32: usize = 8;

/// Multi-start Newton search ([`crate::Search::Newton`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct MultiStartNewton;

/// One expert's contribution at `x`: log density, gradient and Hessian in the common frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pass {
    pub logp: f64,
    pub grad: Vector6<f64>,
    pub hess: Matrix6<f64>,
}

impl Pass {
    fn zero() -> Self {
        Self {
            logp: 0.0,
            grad: Vector6::zeros(),
            hess: Matrix6::zeros(),
        }
    }

    fn add(&mut self, o: &Pass) {
        self.logp += o.logp;
        self.grad += o.grad;
        self.hess += o.hess;
    }
}

/// `[v]_x`, the cross-product matrix.
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The Jacobian of `f(x) = log(L^-1 exp(x) L)` at `x` (its rotation vector wrapped, `|r| <= pi`):
/// `[[R_L^T, -R_L^T [R(r) t_L]_x J_l(r)], [0, R_L^T]]` with the left Jacobian of SO(3)
/// `J_l = I + (1 - cos a) / a^2 [r]_x + (a - sin a) / a^3 [r]_x^2`.
pub(crate) fn frame_jacobian(rot_t: &Matrix3<f64>, t_l: &Vector3<f64>, x: &Motion) -> Matrix6<f64> {
    let r = se3::wrap_rotvec(&Vector3::new(x[3], x[4], x[5]));
    let a = r.norm();
    let k = skew(&r);
    let (c1, c2) = if a < 1e-4 {
        (0.5 - a * a / 24.0, 1.0 / 6.0 - a * a / 120.0)
    } else {
        ((1.0 - a.cos()) / (a * a), (a - a.sin()) / (a * a * a))
    };
    let jl = Matrix3::identity() + k * c1 + k * k * c2;
    let rt_l = se3::rotvec_to_matrix(&r) * t_l;
    let top_right = -(rot_t * skew(&rt_l) * jl);
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(rot_t);
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&top_right);
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(rot_t);
    j
}

/// `sum_k a_k b_k` in fixed lanes (vectorises; the order of the sums is fixed).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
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
fn sum(a: &[f64]) -> f64 {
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
struct Sums {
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
fn moments_by_block<const LANES: bool>(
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
fn moments(s: &ExpertScorer, u: &[f64; MOTION_DIM], half: f64) -> (f64, [f64; 6], [f64; 21]) {
    moments_by_block::<false>(s, u, half)
}

/// [`moments`]' sums of one block (see [`moments_by_block`] for why it is called directly).
#[inline(always)]
fn add_block(t: &[f64], c: &[&[f64]; MOTION_DIM], acc: &mut Sums) {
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
fn moments_lanes(s: &ExpertScorer, u: &[f64; MOTION_DIM], half: f64) -> (f64, [f64; 6], [f64; 21]) {
    moments_by_block::<true>(s, u, half)
}

/// [`moments_lanes`]' sums of one block.
#[inline(always)]
fn add_block_lanes(t: &[f64], c: &[&[f64]; MOTION_DIM], acc: &mut Sums) {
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
fn moments_dispatch(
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
fn add_chunk_f32(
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
fn lane_sum(v: &[f32; PASS_LANES_F32]) -> f64 {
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
fn moments_f32(s: &ExpertScorer, u: &[f64; MOTION_DIM], half: f64) -> (f64, [f64; 6], [f64; 21]) {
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
fn moments_f32_dispatch(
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

/// One expert's log density, gradient and Hessian at `x` (common frame), its kernel moments in
/// `precision`.
pub(crate) fn expert_pass(s: &ExpertScorer, x: &Motion, precision: Precision) -> Pass {
    let (u, half) = s.query(x);
    let (lse, mean, second) = match precision {
        Precision::F64 => moments_dispatch(s, &u, half),
        Precision::F32 => moments_f32_dispatch(s, &u, half),
    };
    // In the scaled coordinates u: gradient mean - u, Hessian -I + C.
    let g_u = Vector6::from_fn(|j, _| mean[j] - u[j]);
    let mut h_u = Matrix6::zeros();
    let mut p = 0;
    for j in 0..MOTION_DIM {
        for l in j..MOTION_DIM {
            let c = second[p] - mean[j] * mean[l];
            h_u[(j, l)] = c;
            h_u[(l, j)] = c;
            p += 1;
        }
        h_u[(j, j)] -= 1.0;
    }
    if s.offset_is_identity() {
        // A = du/dx = diag(1 / h): the products below with the zeros left out (the same bits).
        let d = &s.inv_h;
        return Pass {
            logp: lse + s.norm,
            grad: Vector6::from_fn(|j, _| d[j] * g_u[j]),
            hess: Matrix6::from_fn(|j, l| (d[j] * h_u[(j, l)]) * d[l]),
        };
    }
    let a = scaled_jacobian(s, x);
    let at = a.transpose();
    Pass {
        logp: lse + s.norm,
        grad: at * g_u,
        hess: at * h_u * a,
    }
}

/// `A = du/dx = diag(1 / h) J` of an expert at `x` (`u = diag(1 / h) f(x) - centre`).
fn scaled_jacobian(s: &ExpertScorer, x: &Motion) -> Matrix6<f64> {
    let jac = if s.offset_is_identity() {
        Matrix6::identity()
    } else {
        frame_jacobian(&s.rot_t, &s.t_l, x)
    };
    Matrix6::from_diagonal(&Vector6::from_column_slice(&s.inv_h)) * jac
}

/// The EM / mean-shift matrix `sum_e A_e^T A_e` at `x`, for the steps where `-H` is not
/// positive definite (about 5% of them; computed only then).
fn em_matrix(scorers: &[&ExpertScorer], x: &Motion) -> Matrix6<f64> {
    let mut em = Matrix6::zeros();
    for s in scorers {
        let a = scaled_jacobian(s, x);
        em += a.transpose() * a;
    }
    em
}

/// The product's pass at `x`: the experts' passes summed.
fn pass(scorers: &[&ExpertScorer], x: &Motion, precision: Precision) -> Pass {
    let mut p = Pass::zero();
    for s in scorers {
        p.add(&expert_pass(s, x, precision));
    }
    p
}

/// The ascent step at a pass at `x`: Newton's where `-H` is positive definite, else EM's.
fn ascent_step(p: &Pass, scorers: &[&ExpertScorer], x: &Motion) -> Vector6<f64> {
    if let Some(ch) = (-p.hess).cholesky() {
        return ch.solve(&p.grad);
    }
    match em_matrix(scorers, x).cholesky() {
        Some(ch) => ch.solve(&p.grad),
        None => p.grad,
    }
}

/// Largest step coordinate in bandwidths.
fn step_size(d: &[f64; MOTION_DIM], scale: &[f64; MOTION_DIM]) -> f64 {
    d.iter()
        .zip(scale)
        .map(|(v, s)| (v / s).abs())
        .fold(0.0, f64::max)
}

/// `x + d` with the rotation vector wrapped into the ball of radius pi (the same rotation).
fn advance(x: &Motion, d: &[f64; MOTION_DIM]) -> Motion {
    let mut y: Motion = std::array::from_fn(|j| x[j] + d[j]);
    let r = se3::wrap_rotvec(&Vector3::new(y[3], y[4], y[5]));
    y[3] = r.x;
    y[4] = r.y;
    y[5] = r.z;
    y
}

fn scaled_dist2(a: &Motion, b: &Motion, scale: &[f64; MOTION_DIM]) -> f64 {
    (0..MOTION_DIM)
        .map(|j| ((a[j] - b[j]) / scale[j]).powi(2))
        .sum()
}

/// One climbing seed.
#[derive(Debug, Clone)]
struct Climber {
    x: Motion,
    logp: f64,
    trial: Motion,
    step: [f64; MOTION_DIM],
    started: bool,
    active: bool,
    converged: bool,
    iters: usize,
    passes: usize,
}

impl Climber {
    fn new(x: Motion) -> Self {
        Self {
            x,
            logp: f64::NEG_INFINITY,
            trial: x,
            step: [0.0; MOTION_DIM],
            started: false,
            active: true,
            converged: false,
            iters: 0,
            passes: 0,
        }
    }

    /// The point this seed is at next: its trial while it climbs, else where it stopped.
    fn next_point(&self) -> &Motion {
        if self.active {
            &self.trial
        } else {
            &self.x
        }
    }

    /// One iteration: a pass at the trial point, then accept it and take the next step, or
    /// halve the step back.
    fn iterate(
        &mut self,
        scorers: &[&ExpertScorer],
        scale: &[f64; MOTION_DIM],
        tol: f64,
        precision: Precision,
    ) {
        let p = pass(scorers, &self.trial, precision);
        self.passes += 1;
        self.iters += 1;
        let ok = p.logp.is_finite();
        if !self.started || (ok && p.logp >= self.logp) {
            self.started = true;
            self.x = self.trial;
            self.logp = p.logp;
            let d = ascent_step(&p, scorers, &self.x);
            let mut d: [f64; MOTION_DIM] = std::array::from_fn(|j| d[j]);
            if !d.iter().all(|v| v.is_finite()) {
                self.active = false;
                return;
            }
            // At most one bandwidth per coordinate.
            let size = step_size(&d, scale);
            if size > 1.0 {
                d.iter_mut().for_each(|v| *v /= size);
            }
            if size.min(1.0) < tol {
                self.converged = true;
                self.active = false;
                return;
            }
            self.step = d;
        } else {
            // The log score fell: halve the step back.
            self.step.iter_mut().for_each(|v| *v *= 0.5);
            if step_size(&self.step, scale) < tol {
                self.converged = true;
                self.active = false;
                return;
            }
        }
        self.trial = advance(&self.x, &self.step);
        if self.iters >= MAX_ITER {
            self.active = false;
        }
    }
}

/// Climbs every start in lock-step (seeds in parallel; each seed's arithmetic is its own, so
/// the result does not depend on the thread count). With `merge`, after each iteration a seed
/// within [`MERGE_DIST`] bandwidths of a better one (ties: the earlier) stops, and so does a seed
/// whose trial point is within it of the better one's point (its trial while it climbs, its end
/// once it stopped). Most seeds' first Newton steps land together: the trial rule saves each but
/// one of them the pass at the common point (a third of the coarse passes on the bench's data).
fn climb(
    scorers: &[&ExpertScorer],
    starts: &[Motion],
    scale: &[f64; MOTION_DIM],
    tol: f64,
    merge: bool,
    precision: Precision,
) -> Vec<Climber> {
    let mut cs: Vec<Climber> = starts.iter().map(|x| Climber::new(*x)).collect();
    let merge2 = MERGE_DIST * MERGE_DIST;
    while cs.iter().any(|c| c.active) {
        if crate::par::is_serial() {
            cs.iter_mut()
                .filter(|c| c.active)
                .for_each(|c| c.iterate(scorers, scale, tol, precision));
        } else {
            cs.par_iter_mut()
                .filter(|c| c.active)
                .for_each(|c| c.iterate(scorers, scale, tol, precision));
        }
        if merge {
            for i in 0..cs.len() {
                if !cs[i].active {
                    continue;
                }
                let worse = (0..cs.len()).any(|j| {
                    j != i
                        && cs[j].started
                        && (cs[j].logp > cs[i].logp || (cs[j].logp == cs[i].logp && j < i))
                        && (scaled_dist2(&cs[i].x, &cs[j].x, scale) < merge2
                            || scaled_dist2(&cs[i].trial, cs[j].next_point(), scale) < merge2)
                });
                if worse {
                    cs[i].active = false;
                    cs[i].converged = true;
                }
            }
        }
    }
    cs
}

/// An expert's coarse scorer and seeds (common frame).
fn coarse_expert(
    c: &Conditional,
    full: &ExpertScorer,
    l: &Isometry3<f64>,
    rng: &mut ChaCha8Rng,
) -> (Option<ExpertScorer>, Vec<Motion>) {
    let back = FrameOffset::new(&l.inverse());
    let to_common = |z: &[f64]| back.express_motion(&std::array::from_fn(|j| z[j]));
    let lw = c.log_weights();
    let zs = c.samples();
    let n = c.len();
    // The weights once, for the cumulative weight and the weighted mean (the sums of
    // `Conditional::cdf`-order draws and of `Conditional::mean`, in the same order).
    let mut cdf = Vec::with_capacity(n);
    let mut mean = [0.0; MOTION_DIM];
    let mut acc = 0.0;
    for (v, zi) in lw.iter().zip(zs.chunks_exact(MOTION_DIM)) {
        let w = v.exp();
        acc += w;
        cdf.push(acc);
        for (a, b) in mean.iter_mut().zip(zi) {
            *a += w * b;
        }
    }
    let u0 = kde::uniform01(rng);
    // Systematic draw of k kernels: positions (i + u0) / k of the cumulative weight, each the
    // first kernel whose cumulative weight exceeds it (`partition_point`'s answer); the
    // positions increase, so one walk along `cdf` finds them all.
    let draw = |k: usize| -> Vec<usize> {
        let mut j = 0;
        (0..k)
            .map(|i| {
                let pos = (i as f64 + u0) / k as f64 * acc;
                while j < n && cdf[j] <= pos {
                    j += 1;
                }
                j.min(n - 1)
            })
            .collect()
    };
    let mut seeds: Vec<Motion> = Vec::with_capacity(SEED_DRAWS + 1 + SEED_HEAVIEST);
    let mut drawn = draw(SEED_DRAWS);
    drawn.dedup();
    for i in drawn {
        seeds.push(to_common(&zs[i * MOTION_DIM..(i + 1) * MOTION_DIM]));
    }
    if !c.is_empty() {
        seeds.push(to_common(&mean)); // c.mean(), bit for bit
    }
    // The heaviest kernels (ties by index): the first of the full scorer's order, which is
    // `c`'s kernels by decreasing weight, ties by index.
    debug_assert_eq!(full.order.len(), n);
    for &i in full.order.iter().take(SEED_HEAVIEST) {
        seeds.push(to_common(&zs[i * MOTION_DIM..(i + 1) * MOTION_DIM]));
    }
    if n <= COARSE_KERNELS {
        return (None, seeds); // the full conditional is coarse enough
    }
    // The coarse mixture: the drawn kernels, repeats merged (the draw is in cdf order).
    let idx = draw(COARSE_KERNELS);
    let mut rows = Vec::with_capacity(idx.len() * MOTION_DIM);
    let mut w = Vec::with_capacity(idx.len());
    let mut counts = Vec::with_capacity(idx.len());
    let mut k = 0;
    while k < idx.len() {
        let mut r = k + 1;
        while r < idx.len() && idx[r] == idx[k] {
            r += 1;
        }
        rows.extend_from_slice(&zs[idx[k] * MOTION_DIM..(idx[k] + 1) * MOTION_DIM]);
        w.push(((r - k) as f64 / COARSE_KERNELS as f64).ln());
        counts.push(r - k);
        k = r;
    }
    // Decreasing weight, ties by index: the weights are ln(count / COARSE_KERNELS), distinct for
    // distinct counts, so a stable sort on the counts (most of them 1) gives the scorer's order
    // without its radix sort.
    let mut order: Vec<usize> = (0..counts.len()).collect();
    order.sort_by_key(|&j| std::cmp::Reverse(counts[j]));
    (
        Some(ExpertScorer::from_rows_in_order(
            &rows,
            &w,
            c.bandwidth(),
            l,
            order,
        )),
        seeds,
    )
}

impl ModeSearch for MultiStartNewton {
    fn find(&self, prep: &Prepared, opts: &PredictOptions) -> Result<Found, PoeError> {
        let scale = prep.scale();
        let active = prep.active();
        // Coarse experts and seeds, per expert in parallel (one ChaCha stream each).
        let one = |(k, (&i, full)): (usize, (&usize, &ExpertScorer))| {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
            rng.set_stream(k as u64);
            coarse_expert(&prep.conds[i], full, &prep.offsets[i], &mut rng)
        };
        let parts: Vec<(Option<ExpertScorer>, Vec<Motion>)> = if crate::par::is_serial() {
            active
                .iter()
                .zip(&prep.scorers)
                .enumerate()
                .map(one)
                .collect()
        } else {
            active
                .par_iter()
                .zip(prep.scorers.par_iter())
                .enumerate()
                .map(one)
                .collect()
        };
        let coarse: Vec<&ExpertScorer> = parts
            .iter()
            .zip(&prep.scorers)
            .map(|((c, _), full)| c.as_ref().unwrap_or(full))
            .collect();
        let starts: Vec<Motion> = parts.iter().flat_map(|(_, s)| s.iter().copied()).collect();
        let climbed = climb(&coarse, &starts, &scale, COARSE_TOL, true, Precision::F32);
        let mut nfev: usize = climbed.iter().map(|c| c.passes).sum();
        let nit_coarse = climbed.iter().map(|c| c.iters).max().unwrap_or(0);

        // Distinct coarse modes, best first.
        let ends: Vec<f64> = climbed.iter().flat_map(|c| c.x).collect();
        let scores: Vec<f64> = climbed.iter().map(|c| c.logp).collect();
        let idx: Vec<usize> = (0..climbed.len())
            .filter(|&i| climbed[i].started && scores[i].is_finite())
            .collect();
        let want = REFINE.max(opts.n_modes);
        let (groups, _) = pick_modes(&ends, &scores, &idx, &scale, GROUP_DIST, idx.len());
        let full: Vec<&ExpertScorer> = prep.scorers.iter().collect();
        let n_refine = want.min(groups.len());
        let refined = climb(
            &full,
            &groups[..n_refine],
            &scale,
            FULL_TOL,
            false,
            Precision::F64,
        );
        nfev += refined.iter().map(|c| c.passes).sum::<usize>();
        let nit_full = refined.iter().map(|c| c.iters).max().unwrap_or(0);
        let mut cand: Vec<f64> = refined.iter().flat_map(|c| c.x).collect();
        let mut cand_scores: Vec<f64> = refined.iter().map(|c| c.logp).collect();
        // Further modes (only when more are asked for than refined): rescored on the full
        // conditionals.
        let rest = &groups[n_refine..groups.len().min(want)];
        if !rest.is_empty() {
            let xs: Vec<f64> = rest.iter().flatten().copied().collect();
            let mut out = vec![0.0; rest.len()];
            prep.score_batch(&xs, &mut out);
            nfev += rest.len();
            cand.extend(xs);
            cand_scores.extend(out);
        }
        let all: Vec<usize> = (0..cand_scores.len())
            .filter(|&i| cand_scores[i].is_finite())
            .collect();
        let (modes, mode_scores) = pick_modes(
            &cand,
            &cand_scores,
            &all,
            &scale,
            opts.mode_separation,
            opts.n_modes,
        );
        if modes.is_empty() {
            return Err(PoeError::Option(
                "search \"newton\": no seed reached a finite log score".into(),
            ));
        }
        Ok(Found {
            modes,
            mode_scores,
            nfev,
            nit: nit_coarse + nit_full,
            converged: refined.iter().all(|c| c.converged),
            bounds: Vec::new(),
            setup_s: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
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
}
