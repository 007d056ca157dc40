//! [`KernelDensity`]: the joint sample set, column by column, its bandwidth rule and its
//! densities.

use crate::error::{check_finite, BandwidthRule, KdeError};
use crate::math::logsumexp;
use crate::scan::SCAN_CHUNK;
use crate::LN_2PI;
use crate::{CondIndex, MIN_BANDWIDTH};
use rayon::prelude::*;
use std::ops::Deref;
use std::sync::{Arc, Mutex, RwLock, RwLockReadGuard};

/// A joint sample set with diagonal Gaussian kernels.
#[derive(Debug, Clone)]
pub struct KernelDensity {
    pub(crate) dim: usize,
    pub(crate) n: usize,
    /// The samples: by column, or in the index that holds them ([`KernelDensity::cols`]).
    pub(crate) cols: Columns,
    pub(crate) rule: BandwidthRule,
    pub(crate) h: Vec<f64>,
    pub(crate) indexes: IndexCache,
}

impl PartialEq for KernelDensity {
    fn eq(&self, other: &Self) -> bool {
        self.dim == other.dim
            && self.n == other.n
            && self.rule == other.rule
            && self.h == other.h
            && *self.cols() == *other.cols()
    }
}

/// Where the samples are. A [`CondIndex`] built over all of them copies every column into its
/// leaf-ordered rows, so once one exists the columns are dropped and read back from it on the
/// rare paths that need them (the full scans, the fallback, `to_rows`): one copy of the samples
/// instead of two, which halves a fitted model's memory.
#[derive(Debug)]
pub(crate) struct Columns(RwLock<Held>);

#[derive(Debug, Clone)]
pub enum Held {
    /// `cols[j][i]` is dimension j of sample i.
    Cols(Vec<Vec<f64>>),
    /// Every sample is in this index's rows.
    Index(Arc<CondIndex>),
}

impl Clone for Columns {
    fn clone(&self) -> Self {
        let g = self
            .0
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Self(RwLock::new(g.clone()))
    }
}

impl Columns {
    fn new(dim: usize) -> Self {
        Self(RwLock::new(Held::Cols(vec![Vec::new(); dim])))
    }

    /// The columns to append to (read back from the index if it holds them).
    fn get_mut(&mut self, dim: usize, n: usize) -> &mut Vec<Vec<f64>> {
        let held = self
            .0
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Held::Index(ix) = held {
            *held = Held::Cols(ix.read_columns(dim, n));
        }
        match held {
            Held::Cols(c) => c,
            Held::Index(_) => unreachable!("the columns were read back just above"),
        }
    }

    /// Drops the columns, if no one is reading them: `ix` holds every sample. Never waits: a
    /// reader may hold the columns across a rayon loop whose stolen task is the caller, so a
    /// blocking write could deadlock; the columns then stay (memory only) until a later call.
    pub(crate) fn hand_to(&self, ix: Arc<CondIndex>) {
        match self.0.try_write() {
            Ok(mut g) => {
                if matches!(*g, Held::Cols(_)) {
                    *g = Held::Index(ix);
                }
            }
            Err(std::sync::TryLockError::Poisoned(p)) => {
                let mut g = p.into_inner();
                if matches!(*g, Held::Cols(_)) {
                    *g = Held::Index(ix);
                }
            }
            Err(std::sync::TryLockError::WouldBlock) => {}
        }
    }

    /// Whether the columns are held (not only in an index).
    pub(crate) fn held(&self) -> bool {
        matches!(
            *self
                .0
                .read()
                .unwrap_or_else(std::sync::PoisonError::into_inner),
            Held::Cols(_)
        )
    }
}

/// The columns of a [`KernelDensity`]: borrowed, or read back from the index holding them.
pub enum ColsRef<'a> {
    /// The density's own columns.
    Held(RwLockReadGuard<'a, Held>),
    /// A copy read back from the index's rows.
    Read(Vec<Vec<f64>>),
}

impl Deref for ColsRef<'_> {
    type Target = [Vec<f64>];
    fn deref(&self) -> &[Vec<f64>] {
        match self {
            ColsRef::Held(g) => match &**g {
                Held::Cols(c) => c,
                Held::Index(_) => &[],
            },
            ColsRef::Read(c) => c,
        }
    }
}

/// The [`CondIndex`]es built so far, one per set of conditioning dims. [`KernelDensity::add`]
/// only appends, so an index stays valid: the samples added since its build are scanned as a
/// tail, until there are more than a quarter as many as it holds and it is rebuilt. A cache, so
/// it takes no part in equality, and clones share its indexes.
#[derive(Default)]
pub(crate) struct IndexCache(Mutex<Vec<Arc<CondIndex>>>);

impl IndexCache {
    pub(crate) fn get(&self, kde: &KernelDensity, dims: &[usize]) -> Arc<CondIndex> {
        let mut v = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let found = v.iter().position(|ix| ix.dims() == dims);
        let ix = match found {
            Some(k) if !v[k].is_stale(kde.n) => v[k].clone(),
            _ => {
                if let Some(k) = found {
                    v.swap_remove(k);
                }
                let ix = Arc::new(CondIndex::build(kde, dims));
                v.push(ix.clone());
                ix
            }
        };
        // The cache's lock is released before the columns' is tried: never both at once.
        drop(v);
        if ix.n_indexed() == kde.n && kde.n >= crate::MIN_INDEXED {
            kde.cols.hand_to(ix.clone());
        }
        ix
    }
}

impl Clone for IndexCache {
    fn clone(&self) -> Self {
        let v = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Self(Mutex::new(v.clone()))
    }
}

impl PartialEq for IndexCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for IndexCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.lock().map_or(0, |v| v.len());
        write!(f, "IndexCache({n} indexes)")
    }
}

impl KernelDensity {
    /// Builds a density from `rows` (row-major N x `dim`).
    ///
    /// # Errors
    /// [`KdeError::EmptySamples`], [`KdeError::LenMismatch`] if `rows.len()` is not a multiple of
    /// `dim`, [`KdeError::NonFinite`], [`KdeError::BadBandwidth`] for a bad fixed bandwidth.
    pub fn new(rows: &[f64], dim: usize, rule: BandwidthRule) -> Result<Self, KdeError> {
        if dim == 0 {
            return Err(KdeError::ZeroDim);
        }
        if let BandwidthRule::Fixed(h) = &rule {
            if h.len() != dim {
                return Err(KdeError::LenMismatch {
                    what: "bandwidth",
                    expected: dim,
                    got: h.len(),
                });
            }
            if let Some(index) = h.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(KdeError::BadBandwidth {
                    index,
                    value: h[index],
                });
            }
        }
        let mut kde = Self {
            dim,
            n: 0,
            cols: Columns::new(dim),
            rule,
            h: vec![1.0; dim],
            indexes: IndexCache::default(),
        };
        if rows.is_empty() {
            return Err(KdeError::EmptySamples);
        }
        kde.add(rows)?;
        Ok(kde)
    }

    /// Appends samples (row-major, `dim` columns) and recomputes a rule-of-thumb bandwidth.
    ///
    /// The bandwidth of a rule (Silverman/Scott) always describes the current sample set: it is
    /// recomputed from all samples in O(N D), which is cheap next to any query. Fixed bandwidths
    /// stay as given.
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`], [`KdeError::NonFinite`]; the density is unchanged on error.
    pub fn add(&mut self, rows: &[f64]) -> Result<(), KdeError> {
        self.check_rows("samples", rows)?;
        let cols = self.cols.get_mut(self.dim, self.n);
        for row in rows.chunks_exact(self.dim) {
            for (col, &v) in cols.iter_mut().zip(row) {
                col.push(v);
            }
        }
        self.n += rows.len() / self.dim;
        self.update_bandwidth();
        Ok(())
    }

    /// `v` is row-major with `dim` columns and finite.
    pub(crate) fn check_rows(&self, what: &'static str, v: &[f64]) -> Result<(), KdeError> {
        if !v.len().is_multiple_of(self.dim) {
            return Err(KdeError::LenMismatch {
                what,
                expected: self.dim * (v.len() / self.dim + 1),
                got: v.len(),
            });
        }
        check_finite(what, v)
    }

    pub(crate) fn update_bandwidth(&mut self) {
        let factor = match &self.rule {
            BandwidthRule::Fixed(h) => {
                self.h.clone_from(h);
                return;
            }
            BandwidthRule::Silverman => (4.0 / ((self.dim as f64 + 2.0) * self.n as f64))
                .powf(1.0 / (self.dim as f64 + 4.0)),
            BandwidthRule::Scott => (self.n as f64).powf(-1.0 / (self.dim as f64 + 4.0)),
        };
        let h: Vec<f64> = self
            .cols()
            .iter()
            .map(|col| (std_dev(col) * factor).max(MIN_BANDWIDTH))
            .collect();
        self.h = h;
    }

    /// Number of dimensions D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of samples N.
    pub fn n_samples(&self) -> usize {
        self.n
    }

    /// Kernel standard deviations h (D,).
    pub fn bandwidth(&self) -> &[f64] {
        &self.h
    }

    /// The bandwidth rule.
    pub fn rule(&self) -> &BandwidthRule {
        &self.rule
    }

    /// Column `j` (N,).
    pub fn column(&self, j: usize) -> Vec<f64> {
        self.cols()[j].clone()
    }

    /// The columns, `cols[j][i]` dimension j of sample i: borrowed, or read back (O(N D)) from
    /// the index that holds the samples once one is built.
    pub fn cols(&self) -> ColsRef<'_> {
        let g = self
            .cols
            .0
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match &*g {
            Held::Cols(_) => ColsRef::Held(g),
            Held::Index(ix) => ColsRef::Read(ix.read_columns(self.dim, self.n)),
        }
    }

    /// The index holding the samples, once the columns are dropped.
    pub(crate) fn holder(&self) -> Option<Arc<CondIndex>> {
        match &*self
            .cols
            .0
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
        {
            Held::Cols(_) => None,
            Held::Index(ix) => Some(ix.clone()),
        }
    }

    /// Dimensions `dims` of the samples `idx`, row-major in `idx` order (from the columns, or
    /// from the rows of the index that holds them).
    pub(crate) fn gather(&self, idx: &[usize], dims: &[usize]) -> Vec<f64> {
        if let Some(ix) = self.holder() {
            return ix.gather(self.dim, idx, dims);
        }
        let cols = self.cols();
        let mut out = Vec::with_capacity(idx.len() * dims.len());
        for &i in idx {
            out.extend(dims.iter().map(|&j| cols[j][i]));
        }
        out
    }

    /// Bytes of the samples held by column (none once an index holds them; the indexes count
    /// apart, [`CondIndex::bytes`]).
    pub fn column_bytes(&self) -> usize {
        if self.cols.held() {
            8 * self.n * self.dim
        } else {
            0
        }
    }

    /// All samples, row-major N x D.
    pub fn to_rows(&self) -> Vec<f64> {
        let cols = self.cols();
        let mut out = Vec::with_capacity(self.n * self.dim);
        for i in 0..self.n {
            out.extend(cols.iter().map(|c| c[i]));
        }
        out
    }

    /// Joint log density (eq. 9, normalised) at each row of `x` (row-major M x D).
    ///
    /// # Errors
    /// [`KdeError::LenMismatch`], [`KdeError::NonFinite`].
    pub fn log_density(&self, x: &[f64]) -> Result<Vec<f64>, KdeError> {
        self.check_rows("x", x)?;
        let dims: Vec<usize> = (0..self.dim).collect();
        let norm = -(self.n as f64).ln()
            - self.h.iter().map(|h| h.ln()).sum::<f64>()
            - 0.5 * self.dim as f64 * LN_2PI;
        let cols = self.cols();
        let cols: &[Vec<f64>] = &cols;
        Ok(x.par_chunks_exact(self.dim)
            .map(|row| {
                let d = self.sq_distances_serial(cols, row, &dims);
                let neg: Vec<f64> = d.iter().map(|v| -0.5 * v).collect();
                logsumexp(&neg) + norm
            })
            .collect())
    }

    pub(crate) fn sq_distances_serial(
        &self,
        cols: &[Vec<f64>],
        y: &[f64],
        dims: &[usize],
    ) -> Vec<f64> {
        let mut acc = vec![0.0; self.n];
        for (&j, &yj) in dims.iter().zip(y) {
            let ih = 1.0 / self.h[j];
            for (a, &c) in acc.iter_mut().zip(&cols[j]) {
                let u = (yj - c) * ih;
                *a += u * u;
            }
        }
        acc
    }

    /// Squared Mahalanobis distances (eq. 11) of every sample to `y` over the dimensions `dims`
    /// (`y[k]` pairs with `dims[k]`), using the conditioning part of the bandwidth.
    ///
    /// # Errors
    /// See [`KernelDensity::conditional`].
    pub fn sq_mahalanobis(&self, y: &[f64], dims: &[usize]) -> Result<Vec<f64>, KdeError> {
        self.check_dims(y, dims)?;
        if let Some(ix) = self.holder() {
            let ih: Vec<f64> = dims.iter().map(|&j| 1.0 / self.h[j]).collect();
            let mut acc = vec![0.0; self.n];
            ix.distances(self.dim, y, dims, &ih, |i, d| acc[i] = d);
            return Ok(acc);
        }
        let cols = self.cols();
        let cols: &[Vec<f64>] = &cols;
        let mut acc = vec![0.0; self.n];
        acc.par_chunks_mut(SCAN_CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                let start = c * SCAN_CHUNK;
                for (&j, &yj) in dims.iter().zip(y) {
                    let ih = 1.0 / self.h[j];
                    let col = &cols[j][start..start + chunk.len()];
                    for (a, &v) in chunk.iter_mut().zip(col) {
                        let u = (yj - v) * ih;
                        *a += u * u;
                    }
                }
            });
        Ok(acc)
    }

    pub(crate) fn check_dims(&self, y: &[f64], dims: &[usize]) -> Result<(), KdeError> {
        if y.len() != dims.len() {
            return Err(KdeError::LenMismatch {
                what: "y",
                expected: dims.len(),
                got: y.len(),
            });
        }
        check_finite("y", y)?;
        self.check_dim_set(dims)
    }

    /// `dims` are distinct, in range, and leave at least one free dimension.
    pub(crate) fn check_dim_set(&self, dims: &[usize]) -> Result<(), KdeError> {
        let mut seen = vec![false; self.dim];
        for &d in dims {
            if d >= self.dim {
                return Err(KdeError::DimOutOfRange {
                    dim: self.dim,
                    got: d,
                });
            }
            if seen[d] {
                return Err(KdeError::DuplicateDim { got: d });
            }
            seen[d] = true;
        }
        if dims.len() >= self.dim {
            return Err(KdeError::NoFreeDims {
                dim: self.dim,
                got: dims.len(),
            });
        }
        Ok(())
    }
}

pub(crate) fn std_dev(col: &[f64]) -> f64 {
    let n = col.len();
    if n < 2 {
        return 0.0;
    }
    let mean = col.iter().sum::<f64>() / n as f64;
    let ss: f64 = col.iter().map(|v| (v - mean) * (v - mean)).sum();
    (ss / (n - 1) as f64).sqrt()
}
