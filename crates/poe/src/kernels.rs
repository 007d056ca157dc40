//! KERNELS

use crate::{Precision, MOTION_DIM};
pub use kde::exp_nonpositive;
pub use kde::exp_nonpositive_f32;
use kde::{lanes_exp_sum, Conditional, LANES};
use nalgebra::{Isometry3, Matrix3, Vector3};
use se3::{FrameOffset, Motion};
use std::sync::OnceLock;

/// Log-space cutoff of the kernel sum: once the largest remaining weight is more than 36 nats
/// below the largest term so far, every remaining term is below `exp(-36) ~ 2e-16` of it, under
/// f64 resolution, so stopping changes the log score by at most `M * 2e-16` (`M` selected
/// samples).
pub const KERNEL_CUTOFF: f64 = 36.0;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Kernels per block of the score's inner loop: their terms (4 KiB per f64 query, 16 KiB for a
/// group) stay in L1, the block's loops vectorise, and the per-block reductions are amortised.
const SCORE_BLOCK: usize = 512;

/// Candidates scored together by [`crate::Prepared::score_batch`]: each block of kernel columns is
/// loaded once for the group. A candidate's arithmetic does not depend on its group (each keeps
/// its own maximum, sum and cutoff), so a batch gives the same bits as [`crate::Prepared::score`].
pub const SCORE_GROUP: usize = 4;

/// Largest value of `t` (`lowest` for an empty slice), in `L` fixed lanes (a power of two)
/// with a tree reduction: no loop-carried branch, and the loop vectorises for f64 and f32.
#[inline(always)]
fn lanes_max<T: Copy + PartialOrd, const L: usize>(t: &[T], lowest: T) -> T {
    let mut mx = [lowest; L];
    let mut chunks = t.chunks_exact(L);
    for c in &mut chunks {
        for k in 0..L {
            mx[k] = if c[k] > mx[k] { c[k] } else { mx[k] };
        }
    }
    let mut w = L / 2;
    while w > 0 {
        for k in 0..w {
            mx[k] = if mx[k + w] > mx[k] { mx[k + w] } else { mx[k] };
        }
        w /= 2;
    }
    let mut out = mx[0];
    for &v in chunks.remainder() {
        out = if v > out { v } else { out };
    }
    out
}

/// Lanes of the f32 reductions.
const LANES32: usize = 16;

/// `sum_k exp(t_k - m)` for `t_k <= m`, in f32 lanes (a block is at most [`SCORE_BLOCK`] terms).
#[inline(always)]
fn lanes_exp_sum_f32(t: &[f32], m: f32) -> f64 {
    let mut acc = [0.0f32; LANES32];
    let mut chunks = t.chunks_exact(LANES32);
    for c in &mut chunks {
        for k in 0..LANES32 {
            acc[k] += exp_nonpositive_f32(c[k] - m);
        }
    }
    let mut tail = 0.0f64;
    for &v in chunks.remainder() {
        tail += f64::from(exp_nonpositive_f32(v - m));
    }
    acc.iter().map(|v| f64::from(*v)).sum::<f64>() + tail
}

/// `a + u . y` in f32 as three short chains (`a + u0 y0 + u1 y1`, `u2 y2 + u3 y3`,
/// `u4 y4 + u5 y5`) instead of one of six dependent FMAs: the one-pass sum is bound by latency,
/// and the split made it 8% faster.
#[inline(always)]
fn term32(a: f32, u: &[f32; MOTION_DIM], y: &[f32; MOTION_DIM]) -> f32 {
    let c1 = u[1].mul_add(y[1], u[0].mul_add(y[0], a));
    let c2 = u[3].mul_add(y[3], u[2] * y[2]);
    let c3 = u[5].mul_add(y[5], u[4] * y[4]);
    c1 + (c2 + c3)
}

/// Below this (relative to the largest weight, in nats) the one-pass f32 sum hands a query to
/// the two-pass one: its terms would come near the floor of [`exp_f32_one_pass`].
const ONE_PASS_FLOOR: f64 = -50.0;

/// `exp(x)` in f32 for the one-pass kernel sum, `x <= 0` up to rounding (a slightly positive
/// `x` is fine), clamped below at -80 (every term there is negligible; the clamp keeps `2^n`
/// normal): `x = n ln 2 + r`, `|r| <= ln2 / 2` (one fused multiply-add: the error of `ln 2` in
/// f32 costs at most 2e-7 relative at the clamp), a degree-4 minimax polynomial (relative error
/// 2.6e-6, fitted with Lawson's algorithm; a log score then errs by at most ~3e-6 nats, far
/// below any DE tolerance used here, and degree 5 cost 5% more time) and `2^n` added to the
/// exponent bits: with `t = x log2(e) + 1.5 * 2^23`, the low bits of `t` are `n`, so
/// `bits(t) << 23` is `n << 23`. Relative error below 3e-6 over `[-80, 0]` (tested).
#[inline(always)]
pub fn exp_f32_one_pass(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2: f32 = std::f32::consts::LN_2;
    let x = if x < -80.0 { -80.0 } else { x };
    let t = x.mul_add(LOG2E, MAGIC);
    let k = t - MAGIC;
    let r = (-k).mul_add(LN2, x);
    let p = 0.041_458_607_f32
        .mul_add(r, 0.167_909_07)
        .mul_add(r, 0.500_043_6)
        .mul_add(r, 0.999_963_4)
        .mul_add(r, 0.999_999_3);
    f32::from_bits(p.to_bits().wrapping_add(t.to_bits() << 23))
}

/// [`ExpertScorer`]'s columns in f32.
#[derive(Debug, Clone)]
pub(crate) struct F32Columns {
    pub(crate) cols: [Vec<f32>; MOTION_DIM],
    pub(crate) a: Vec<f32>,
    /// `a_i - log w_0` (the one-pass f32 path).
    a_s: Vec<f32>,
}

/// A key whose increasing order is the decreasing [`f64::total_cmp`] order of `v`.
fn descending_key(v: f64) -> u64 {
    let b = v.to_bits() as i64;
    let ordered = b ^ (((b >> 63) as u64) >> 1) as i64; // total_cmp's i64 order
    !((ordered as u64) ^ (1 << 63))
}

/// Precomputed per-expert data for the score's inner loop.
///
/// With `Z_i` a selected motion divided by the bandwidth, `c` the mean of the `Z_i`, `u = zs - c`
/// the scaled, centred query and `Y_i = Z_i - c`, the kernel term is
/// `log w_i - |u - Y_i|^2 / 2 = a_i + u . Y_i - |u|^2 / 2` with `a_i = log w_i - |Y_i|^2 / 2`
/// precomputed: six fused multiply-adds per kernel (instead of 18 operations), and the
/// `-|u|^2 / 2` leaves the sum. Centring keeps `|Y_i|` and `|u|` at the scale of the distances,
/// so the cancellation costs at most a decimal digit (the scorer agrees with the direct formula
/// to 1e-12, tested).
#[derive(Debug, Clone)]
pub(crate) struct ExpertScorer {
    pub(crate) offset: FrameOffset,
    /// `R_L^T` and `t_L` of the frame offset (the Jacobian of the map, [`crate::search::newton`]).
    pub(crate) rot_t: Matrix3<f64>,
    pub(crate) t_l: Vector3<f64>,
    /// Whether the frame offset is the identity (set once: every Newton pass asks).
    identity: bool,
    /// Centred scaled samples `Y_i`, one column per motion dimension (struct of arrays), sorted
    /// by decreasing log weight.
    pub(crate) cols: [Vec<f64>; MOTION_DIM],
    /// `a_i = log w_i - |Y_i|^2 / 2`, same order.
    pub(crate) a: Vec<f64>,
    /// `log w_i`, same order (for the cutoff).
    pub(crate) log_w: Vec<f64>,
    /// The rows' indices in that order (decreasing weight, ties by index).
    pub(crate) order: Vec<usize>,
    /// `cols` and `a` rounded to f32 (the [`Precision::F32`] path), made on first use: the
    /// Newton search and the reported scores never need them.
    f32: OnceLock<F32Columns>,
    pub(crate) inv_h: [f64; MOTION_DIM],
    /// Mean of the scaled samples.
    pub(crate) center: [f64; MOTION_DIM],
    pub(crate) norm: f64,
}

impl ExpertScorer {
    pub(crate) fn new(cond: &Conditional, l: &Isometry3<f64>) -> Self {
        Self::from_rows(cond.samples(), cond.log_weights(), cond.bandwidth(), l)
    }

    /// The scorer of the mixture of the rows `s` (row-major M x 6, in the expert's frame) with
    /// log weights `lw` and bandwidth `h`.
    pub(crate) fn from_rows(s: &[f64], lw: &[f64], h: &[f64], l: &Isometry3<f64>) -> Self {
        // Decreasing weight, ties by index: a stable radix sort of (weight key, index) pairs in
        // index order on the key (4.8 against 7.8 us for a comparison sort of 512 in a
        // microbenchmark, the same order).
        let mut keyed: Vec<(u64, usize)> = lw
            .iter()
            .enumerate()
            .map(|(i, &v)| (descending_key(v), i))
            .collect();
        radsort::sort_by_key(&mut keyed, |p| p.0);
        let order: Vec<usize> = keyed.into_iter().map(|p| p.1).collect();
        Self::from_rows_in_order(s, lw, h, l, order)
    }

    /// [`Self::from_rows`] with the rows' order (decreasing weight, ties by index) already
    /// known.
    pub(crate) fn from_rows_in_order(
        s: &[f64],
        lw: &[f64],
        h: &[f64],
        l: &Isometry3<f64>,
        order: Vec<usize>,
    ) -> Self {
        debug_assert_eq!(order.len(), lw.len());
        let mut inv_h = [0.0; MOTION_DIM];
        for (a, b) in inv_h.iter_mut().zip(h) {
            *a = 1.0 / b;
        }
        let n = order.len().max(1) as f64;
        // The scaled samples in weight order, their mean, then centred in place (the same
        // products and sums as computing each from the rows).
        let mut cols: [Vec<f64>; MOTION_DIM] = std::array::from_fn(|j| {
            order
                .iter()
                .map(|&i| s[i * MOTION_DIM + j] * inv_h[j])
                .collect()
        });
        let center: [f64; MOTION_DIM] = std::array::from_fn(|j| cols[j].iter().sum::<f64>() / n);
        for (col, c) in cols.iter_mut().zip(center) {
            col.iter_mut().for_each(|v| *v -= c);
        }
        let log_w: Vec<f64> = order.iter().map(|&i| lw[i]).collect();
        let a: Vec<f64> = (0..order.len())
            .map(|k| {
                let q: f64 = cols.iter().map(|c| c[k] * c[k]).sum();
                log_w[k] - 0.5 * q
            })
            .collect();
        let rot_t = l.rotation.to_rotation_matrix().into_inner().transpose();
        let t_l = l.translation.vector;
        Self {
            offset: FrameOffset::new(l),
            rot_t,
            t_l,
            identity: rot_t == Matrix3::identity() && t_l == Vector3::zeros(),
            f32: OnceLock::new(),
            cols,
            a,
            log_w,
            order,
            inv_h,
            center,
            norm: -h.iter().map(|v| v.ln()).sum::<f64>() - 0.5 * MOTION_DIM as f64 * LN_2PI,
        }
    }

    /// The f32 columns, made on first use.
    pub(crate) fn f32_columns(&self) -> &F32Columns {
        self.f32.get_or_init(|| F32Columns {
            cols: std::array::from_fn(|j| self.cols[j].iter().map(|&v| v as f32).collect()),
            a: self.a.iter().map(|&v| v as f32).collect(),
            a_s: self.a.iter().map(|&v| (v - self.log_w[0]) as f32).collect(),
        })
    }

    /// Whether the frame offset is the identity (its Jacobian is then the identity too).
    pub(crate) fn offset_is_identity(&self) -> bool {
        self.identity
    }

    /// The centred scaled query `u` of `x` (common frame) and `|u|^2 / 2`.
    #[inline]
    pub(crate) fn query(&self, x: &Motion) -> ([f64; MOTION_DIM], f64) {
        let z = self.offset.express_motion(x);
        let u: [f64; MOTION_DIM] = std::array::from_fn(|j| z[j] * self.inv_h[j] - self.center[j]);
        let half = 0.5 * u.iter().map(|v| v * v).sum::<f64>();
        (u, half)
    }

    /// `log p_e(log(L^-1 exp(x) L) | y_e)` for a group of `G` hypotheses.
    pub(crate) fn score_group<const G: usize>(
        &self,
        xs: &[Motion; G],
        precision: Precision,
    ) -> [f64; G] {
        let mut us = [[0.0; MOTION_DIM]; G];
        let mut half = [0.0; G];
        for g in 0..G {
            (us[g], half[g]) = self.query(&xs[g]);
        }
        let mut out = [0.0; G];
        match precision {
            Precision::F64 => {
                #[cfg(target_arch = "x86_64")]
                if simd::has_fast() {
                    simd::log_kernel_sums(self, &us, &half, &mut out);
                    return out.map(|v| v + self.norm);
                }
                self.log_kernel_sums(&us, &half, &mut out);
            }
            Precision::F32 => {
                #[cfg(target_arch = "x86_64")]
                if simd::has_fast() {
                    simd::log_kernel_sums_f32(self, &us, &half, &mut out);
                    return out.map(|v| v + self.norm);
                }
                self.log_kernel_sums_f32(&us, &half, &mut out);
            }
        }
        out.map(|v| v + self.norm)
    }

    /// `log p_e(log(L^-1 exp(x) L) | y_e)`.
    pub(crate) fn score(&self, x: &Motion) -> f64 {
        self.score_group::<1>(&[*x], Precision::F64)[0]
    }

    /// As [`ExpertScorer::log_kernel_sums`] in f32 (16 lanes per AVX-512 register instead of 8,
    /// a cheaper `exp`), in one pass: no buffer of terms and no search for their maximum.
    ///
    /// Every log kernel is at most `W0 = max_i log w_i` (the first weight), so with
    /// `x_i = log w_i - |u - Y_i|^2 / 2 - W0 = (a_i - W0) + u . Y_i - |u|^2 / 2 <= 0` the sum is
    /// `W0 + ln sum_i exp(x_i)` and each `exp(x_i)` is computed straight from the fused
    /// multiply-adds ([`exp_f32_one_pass`]). Block sums are accumulated in f64. A query whose
    /// kernels all lie more than [`ONE_PASS_FLOOR`] nats below `W0` (far from every sample,
    /// where `exp` would lose its precision) is recomputed with the two-pass algorithm
    /// ([`ExpertScorer::log_kernel_sums_f32_two_pass`]). The weight cutoff is that of the f64
    /// path, against the running sum. A query's arithmetic does not depend on its group.
    /// Absolute error of the log score below 1e-4 nats on the benchmark's data (tested against
    /// the f64 path: 1e-4 plus 1e-6 relative).
    #[inline(always)]
    fn log_kernel_sums_f32<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let us32: [[f32; MOTION_DIM]; G] = std::array::from_fn(|g| us[g].map(|v| v as f32));
        let h32: [f32; G] = half.map(|v| v as f32);
        let f32c = self.f32_columns();
        let n = f32c.a_s.len();
        let w0 = self.log_w.first().copied().unwrap_or(f64::NEG_INFINITY);
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            // `ln s` is at least the largest term so far (relative to W0): stop once the block's
            // largest weight is KERNEL_CUTOFF below it, i.e. `s > exp(wb + cutoff)` (one `exp`
            // per block for the group instead of a `ln` per candidate).
            let thr = (self.log_w[start] - w0 + KERNEL_CUTOFF).exp();
            for g in 0..G {
                if !done[g] && s[g] > thr {
                    done[g] = true; // weights only decrease from here
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &f32c.a_s[start..end];
            let c: [&[f32]; MOTION_DIM] = std::array::from_fn(|j| &f32c.cols[j][start..end]);
            let whole = len - len % LANES32;
            // Two queries at a time over the block (their coordinates stay in registers, and two
            // independent dependency chains per kernel keep the FMA pipes busy; the block's
            // columns, 14 KiB, stay in L1 for the group). A finished query of a pair is computed
            // along and discarded.
            for g0 in (0..G).step_by(2) {
                let g1 = (g0 + 1).min(G - 1);
                if done[g0] && done[g1] {
                    continue;
                }
                let (u0, u1) = (&us32[g0], &us32[g1]);
                let (h0, h1) = (h32[g0], h32[g1]);
                let mut acc0 = [0.0f32; LANES32];
                let mut acc1 = [0.0f32; LANES32];
                for b in (0..whole).step_by(LANES32) {
                    let a16 = &a[b..b + LANES32];
                    let y16: [&[f32]; MOTION_DIM] = c.map(|col| &col[b..b + LANES32]);
                    for l in 0..LANES32 {
                        let y = [
                            y16[0][l], y16[1][l], y16[2][l], y16[3][l], y16[4][l], y16[5][l],
                        ];
                        acc0[l] += exp_f32_one_pass(term32(a16[l] - h0, u0, &y));
                        acc1[l] += exp_f32_one_pass(term32(a16[l] - h1, u1, &y));
                    }
                }
                for (g, acc) in [(g0, acc0), (g1, acc1)] {
                    if done[g] || (g == g1 && g1 == g0) {
                        continue;
                    }
                    let mut tail = 0.0f64;
                    for k in whole..len {
                        let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                        tail += f64::from(exp_f32_one_pass(term32(a[k] - h32[g], &us32[g], &y)));
                    }
                    s[g] += acc.iter().map(|v| f64::from(*v)).sum::<f64>() + tail;
                }
            }
            start = end;
        }
        for g in 0..G {
            if s[g] > ONE_PASS_FLOOR.exp() {
                out[g] = w0 + s[g].ln();
            } else {
                let mut o = [0.0f64; 1];
                self.log_kernel_sums_f32_two_pass(&[us[g]], &[half[g]], &mut o);
                out[g] = o[0];
            }
        }
    }

    /// The two-pass f32 kernel sum: as [`ExpertScorer::log_kernel_sums`] with the terms, their
    /// maximum and the block sums in f32; the running sum and the result are f64. The centred
    /// query is rounded to f32 once. The fallback of [`ExpertScorer::log_kernel_sums_f32`].
    #[inline(always)]
    fn log_kernel_sums_f32_two_pass<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let us32: [[f32; MOTION_DIM]; G] = std::array::from_fn(|g| us[g].map(|v| v as f32));
        let mut m = [f32::NEG_INFINITY; G];
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut buf = [[0.0f32; SCORE_BLOCK]; G];
        let f32c = self.f32_columns();
        let n = f32c.a.len();
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            let w0 = self.log_w[start];
            for g in 0..G {
                if !done[g] && w0 < (f64::from(m[g]) - half[g]) - KERNEL_CUTOFF {
                    done[g] = true;
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &f32c.a[start..end];
            let c: [&[f32]; MOTION_DIM] = std::array::from_fn(|j| &f32c.cols[j][start..end]);
            // One pass over the block: each column value is loaded once for the G queries, the
            // terms stay in registers (the loop vectorises over the kernels).
            let c: [&[f32]; MOTION_DIM] = c.map(|col| &col[..len]);
            let mut rows = buf.each_mut().map(|r| &mut r[..len]);
            for k in 0..len {
                let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                for (row, u) in rows.iter_mut().zip(&us32) {
                    let mut t = a[k];
                    for j in 0..MOTION_DIM {
                        t = u[j].mul_add(y[j], t);
                    }
                    row[k] = t;
                }
            }
            for g in 0..G {
                if done[g] {
                    continue;
                }
                let t = &buf[g][..len];
                let bm = lanes_max::<f32, LANES32>(t, f32::NEG_INFINITY);
                if bm > m[g] {
                    if m[g] > f32::NEG_INFINITY {
                        s[g] *= exp_nonpositive(f64::from(m[g]) - f64::from(bm));
                    }
                    m[g] = bm;
                }
                s[g] += lanes_exp_sum_f32(t, m[g]);
            }
            start = end;
        }
        for g in 0..G {
            out[g] = (f64::from(m[g]) + s[g].ln()) - half[g];
        }
    }

    /// `log sum_i exp(log w_i - |u_g - Y_i|^2 / 2)` for each centred scaled query `u_g`.
    ///
    /// Blocks of [`SCORE_BLOCK`] kernels: the terms `a_i + u . Y_i` of a block are computed into
    /// a stack buffer (each column value loaded once for the `G` queries), each query's running
    /// maximum is updated once per block, and the block's `exp`s are summed with
    /// [`exp_nonpositive`]. Weights decrease along the samples, so once a block's largest weight
    /// is [`KERNEL_CUTOFF`] nats below a query's running maximum no later kernel can matter to it
    /// and it stops accumulating (the group stops when every query has). No allocation; the order
    /// of the sums is fixed per query, so the result depends neither on the thread nor on the
    /// other queries of the group.
    #[inline(always)]
    fn log_kernel_sums<const G: usize>(
        &self,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        let mut m = [f64::NEG_INFINITY; G];
        let mut s = [0.0f64; G];
        let mut done = [false; G];
        let mut buf = [[0.0f64; SCORE_BLOCK]; G];
        let n = self.a.len();
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_BLOCK).min(n);
            let w0 = self.log_w[start];
            for g in 0..G {
                // `m - half` is the largest true term so far.
                if !done[g] && w0 < (m[g] - half[g]) - KERNEL_CUTOFF {
                    done[g] = true; // weights only decrease from here
                }
            }
            if done.iter().all(|d| *d) {
                break;
            }
            let len = end - start;
            let a = &self.a[start..end];
            let c: [&[f64]; MOTION_DIM] = std::array::from_fn(|j| &self.cols[j][start..end]);
            // One pass over the block: each column value is loaded once for the G queries, the
            // terms stay in registers (the loop vectorises over the kernels).
            let c: [&[f64]; MOTION_DIM] = c.map(|col| &col[..len]);
            let mut rows = buf.each_mut().map(|r| &mut r[..len]);
            for k in 0..len {
                let y = [c[0][k], c[1][k], c[2][k], c[3][k], c[4][k], c[5][k]];
                for (row, u) in rows.iter_mut().zip(us) {
                    let mut t = a[k];
                    for j in 0..MOTION_DIM {
                        t = u[j].mul_add(y[j], t);
                    }
                    row[k] = t;
                }
            }
            for g in 0..G {
                if done[g] {
                    continue;
                }
                let t = &buf[g][..len];
                let bm = lanes_max::<f64, LANES>(t, f64::NEG_INFINITY);
                if bm > m[g] {
                    if m[g] > f64::NEG_INFINITY {
                        s[g] *= exp_nonpositive(m[g] - bm);
                    }
                    m[g] = bm;
                }
                s[g] += lanes_exp_sum(t, m[g]);
            }
            start = end;
        }
        for g in 0..G {
            out[g] = (m[g] + s[g].ln()) - half[g];
        }
    }
}

/// The kernel sums compiled for AVX2+FMA / AVX-512F (4- / 8-wide f64) and chosen at run time. The
/// instructions are the same IEEE operations in the same order as the portable path (every
/// multiply-add is an explicit, exactly rounded `mul_add`; no other contraction), so every path
/// gives bit-identical scores; only the speed differs.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    use super::{ExpertScorer, MOTION_DIM};

    /// True when the CPU has AVX2 and FMA (the checks are cached by the standard library).
    #[inline]
    pub(super) fn has_fast() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    #[target_feature(enable = "avx2,fma")]
    fn sums_avx2<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums(us, half, out);
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn sums_avx512<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums(us, half, out);
    }

    #[target_feature(enable = "avx2,fma")]
    fn sums32_avx2<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums_f32(us, half, out);
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn sums32_avx512<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        s.log_kernel_sums_f32(us, half, out);
    }

    /// [`ExpertScorer::log_kernel_sums_f32`] with AVX-512F or AVX2 enabled; call only when
    /// [`has_fast`] is true.
    pub(super) fn log_kernel_sums_f32<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        debug_assert!(has_fast());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: as in `log_kernel_sums`.
            return unsafe { sums32_avx512(s, us, half, out) };
        }
        // SAFETY: as in `log_kernel_sums`.
        unsafe { sums32_avx2(s, us, half, out) }
    }

    /// [`ExpertScorer::log_kernel_sums`] with AVX-512F or AVX2 enabled; call only when
    /// [`has_fast`] is true.
    pub(super) fn log_kernel_sums<const G: usize>(
        s: &ExpertScorer,
        us: &[[f64; MOTION_DIM]; G],
        half: &[f64; G],
        out: &mut [f64; G],
    ) {
        debug_assert!(has_fast());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 and FMA by every caller (`has_fast`).
            return unsafe { sums_avx512(s, us, half, out) };
        }
        // SAFETY: as above; every caller checks `has_fast()` first.
        unsafe { sums_avx2(s, us, half, out) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descending_keys_sort_as_total_cmp_descending() {
        let mut v = vec![
            0.0,
            -0.0,
            -1.0,
            1.0,
            f64::NEG_INFINITY,
            f64::INFINITY,
            -1e-300,
            -7.25,
            -7.25,
            f64::MIN,
            3.5e-12,
        ];
        let mut x = 0.5f64;
        for _ in 0..500 {
            x = (x * 3.7 + 0.123).fract();
            v.push(-40.0 * x);
        }
        let mut by_cmp: Vec<usize> = (0..v.len()).collect();
        by_cmp.sort_by(|&a, &b| v[b].total_cmp(&v[a]).then(a.cmp(&b)));
        let mut by_key: Vec<usize> = (0..v.len()).collect();
        by_key.sort_by_key(|&i| (descending_key(v[i]), i));
        assert_eq!(by_cmp, by_key);
    }
    use kde::{Fallback, KernelDensity};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::sync::Arc;

    fn kde_from(rows: &[f64], dim: usize) -> Arc<KernelDensity> {
        Arc::new(KernelDensity::new(rows, dim, kde::BandwidthRule::Silverman).expect("kde"))
    }

    #[test]
    fn one_pass_exp_is_accurate() {
        for i in 0..=400_000 {
            let x = -80.0 * (i as f32 / 400_000.0);
            let want = f64::from(x).exp();
            let got = f64::from(exp_f32_one_pass(x));
            assert!((got - want).abs() <= 3e-6 * want, "{x}: {got} vs {want}");
        }
        assert!((exp_f32_one_pass(1e-4) - 1.0001).abs() < 1e-6);
        assert_eq!(exp_f32_one_pass(-1e3), exp_f32_one_pass(-80.0));
        assert_eq!(exp_f32_one_pass(f32::NEG_INFINITY), exp_f32_one_pass(-80.0));
    }

    #[test]
    fn fast_exp_is_accurate() {
        for i in 0..=200_000 {
            let x = -745.0 * (i as f64 / 200_000.0).powi(3);
            let want = x.max(-708.0).exp();
            let got = exp_nonpositive(x);
            assert!((got - want).abs() <= 1e-14 * want, "{x}: {got} vs {want}");
        }
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_path_is_bit_identical() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let rows: Vec<f64> = (0..7 * 3000)
            .map(|_| kde::standard_normal(&mut rng))
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.2], &[0], 20.0, Fallback::Empty)
            .expect("cond");
        let s = ExpertScorer::new(&c, &Isometry3::identity());
        if !simd::has_fast() {
            return;
        }
        for t in 0..50 {
            let x: Motion = std::array::from_fn(|j| 0.1 * (t as f64 - 25.0) * (j as f64 - 2.0));
            let (u, half) = s.query(&x);
            let mut a = [0.0; 1];
            let mut b = [0.0; 1];
            s.log_kernel_sums(&[u], &[half], &mut a);
            simd::log_kernel_sums(&s, &[u], &[half], &mut b);
            assert_eq!(a[0].to_bits(), b[0].to_bits(), "{} vs {}", a[0], b[0]);
        }
    }

    #[test]
    fn scorer_matches_conditional_density() {
        // 7-D joint with varied data; the fast scorer (cutoff, frame offset) must agree with the
        // plain conditional log density of the re-expressed motion.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let rows: Vec<f64> = (0..7 * 300)
            .map(|_| kde::standard_normal(&mut rng) * 0.3)
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.1], &[0], 50.0, Fallback::Empty)
            .expect("cond");
        let l = se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]);
        let s = ExpertScorer::new(&c, &l);
        for t in 0..20 {
            let x: Motion = std::array::from_fn(|j| 0.05 * (t as f64) * ((j as f64) - 2.5) / 3.0);
            let z = se3::express_motion(&x, &l);
            let want = c.log_density_one(&z);
            let got = s.score(&x);
            assert!(
                (got - want).abs() < 1e-10 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn fast_exp_f32_is_accurate() {
        for i in 0..=200_000 {
            let x = -90.0 * (i as f64 / 200_000.0).powi(2);
            let want = x.max(-87.0).exp();
            let got = f64::from(exp_nonpositive_f32(x as f32));
            let want32 = f64::from((x as f32).max(-87.0)).exp();
            assert!(
                (got - want32).abs() <= 3e-7 * want32,
                "{x}: {got} vs {want32} ({want})"
            );
        }
        assert_eq!(exp_nonpositive_f32(0.0), 1.0);
    }

    /// A conditional over varied 7-D data and its scorer in a rotated, shifted frame.
    fn varied_scorer(n: usize, seed: u64) -> (Conditional, Isometry3<f64>, ExpertScorer) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<f64> = (0..7 * n)
            .map(|i| kde::standard_normal(&mut rng) * (0.05 + 0.1 * (i % 7) as f64))
            .collect();
        let k = kde_from(&rows, 7);
        let c = k
            .conditional(&[0.05], &[0], 50.0, Fallback::Empty)
            .expect("cond");
        let l = se3::exp(&[0.1, -0.2, 0.3, 0.4, -0.5, 0.6]);
        let s = ExpertScorer::new(&c, &l);
        (c, l, s)
    }

    #[test]
    fn groups_and_precisions_agree() {
        let (c, l, s) = varied_scorer(2000, 11);
        let xs: Vec<Motion> = (0..37)
            .map(|t| std::array::from_fn(|j| 0.03 * (t as f64 - 18.0) * ((j as f64) - 2.5) / 3.0))
            .collect();
        for chunk in xs.chunks(SCORE_GROUP) {
            if chunk.len() < SCORE_GROUP {
                break;
            }
            let group: [Motion; SCORE_GROUP] = std::array::from_fn(|g| chunk[g]);
            let g64 = s.score_group(&group, Precision::F64);
            let g32 = s.score_group(&group, Precision::F32);
            for (g, x) in chunk.iter().enumerate() {
                // A query's bits do not depend on its group.
                assert_eq!(g64[g].to_bits(), s.score(x).to_bits());
                let want = c.log_density_one(&se3::express_motion(x, &l));
                assert!(
                    (g64[g] - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "{} vs {want}",
                    g64[g]
                );
                assert!(
                    (g32[g] - want).abs() <= 1e-4 + 1e-6 * want.abs(),
                    "{} vs {want}",
                    g32[g]
                );
            }
        }
    }
}
