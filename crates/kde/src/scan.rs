//! The conditional's scan kernels: blockwise squared distances over the conditioning columns
//! with an early exit, and the index's leaf bounds, compiled for AVX2 / AVX-512 and chosen at
//! run time.

/// Chunk length for parallel scans over samples: large enough to amortise rayon's task overhead.
pub(crate) const SCAN_CHUNK: usize = 4096;

/// Samples per block of the conditional's scan: the partial distances (2 KiB) stay in L1.
pub(crate) const BLOCK: usize = 256;

/// Conditioning columns between two early-exit checks of a block: a check costs about as much as
/// one column, so checking every fourth keeps the overhead near 25% of a column.
pub(crate) const EXIT_STRIDE: usize = 4;

/// Blocks per parallel task (16 K samples): enough work to amortise rayon's scheduling.
pub(crate) const BLOCKS_PER_TASK: usize = 64;

/// One block of the conditional's scan: the squared distances of samples `start .. start + len`
/// (`len <= BLOCK`) over the conditioning columns `(column, y_j, 1 / h_j)`, appending those within
/// `d_max` to `out`; the block stops early once every partial distance exceeds `d_max`.
#[inline(always)]
pub(crate) fn scan_block(
    scaled: &[(&[f64], f64, f64)],
    start: usize,
    len: usize,
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    let mut acc = [0.0f64; BLOCK];
    let acc = &mut acc[..len];
    for (k, &(col, yj, ih)) in scaled.iter().enumerate() {
        for (a, &v) in acc.iter_mut().zip(&col[start..start + len]) {
            let u = (yj - v) * ih;
            *a += u * u;
        }
        if (k + 1) % EXIT_STRIDE == 0 && k + 1 < scaled.len() && acc.iter().all(|&a| a > d_max) {
            return;
        }
    }
    out.extend(
        acc.iter()
            .enumerate()
            .filter(|(_, a)| **a <= d_max)
            .map(|(i, a)| (start + i, *a)),
    );
}

/// [`scan_block`] on the fastest path this CPU has (AVX-512 / AVX2 / portable; same bits).
#[inline]
pub(crate) fn scan_block_dispatch(
    scaled: &[(&[f64], f64, f64)],
    start: usize,
    len: usize,
    d_max: f64,
    out: &mut Vec<(usize, f64)>,
) {
    #[cfg(target_arch = "x86_64")]
    if simd::has_avx2() {
        return simd::scan_block(scaled, start, len, d_max, out);
    }
    scan_block(scaled, start, len, d_max, out);
}

/// The scan compiled for AVX2 / AVX-512F and chosen at run time: the same IEEE operations in the
/// same order (no contraction), so the distances are bit-identical to the portable path.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(crate) mod simd {
    type Scaled<'a> = [(&'a [f64], f64, f64)];

    /// True when the CPU has AVX2 (cached by the standard library).
    #[inline]
    pub(crate) fn has_avx2() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    #[target_feature(enable = "avx2")]
    pub(crate) fn scan_avx2(
        s: &Scaled<'_>,
        start: usize,
        len: usize,
        d: f64,
        out: &mut Vec<(usize, f64)>,
    ) {
        super::scan_block(s, start, len, d, out);
    }

    #[target_feature(enable = "avx512f,avx2")]
    pub(crate) fn scan_avx512(
        s: &Scaled<'_>,
        start: usize,
        len: usize,
        d: f64,
        out: &mut Vec<(usize, f64)>,
    ) {
        super::scan_block(s, start, len, d, out);
    }

    /// [`super::scan_block`] with AVX-512F or AVX2; call only when [`has_avx2`] is true.
    pub(crate) fn scan_block(
        s: &Scaled<'_>,
        start: usize,
        len: usize,
        d_max: f64,
        out: &mut Vec<(usize, f64)>,
    ) {
        debug_assert!(has_avx2());
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: a `target_feature` function only requires that the CPU has the features:
            // AVX-512F checked on the line above, AVX2 by every caller (`has_avx2`).
            return unsafe { scan_avx512(s, start, len, d_max, out) };
        }
        // SAFETY: as above; every caller checks `has_avx2()` first.
        unsafe { scan_avx2(s, start, len, d_max, out) }
    }
}
