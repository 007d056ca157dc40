//! Binding of the `kde` crate: `KernelDensity` and its `Conditional`.

use crate::args::{
    check_count, check_max_samples, out_rows, read_dims, read_rows, read_seed, read_vec, AnyArray,
    MAX_K_NEAREST, MAX_OUTPUT_BYTES,
};
use crate::errors::{kde_err, value_err};
use kde::{BandwidthRule, Conditional, Fallback, KernelDensity};
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::PyString;
use std::sync::Arc;

/// Kernel density over joint samples (N, D) with diagonal Gaussian kernels.
#[pyclass(name = "KernelDensity", module = "pushrs._core")]
pub(crate) struct PyKde {
    pub(crate) inner: Arc<KernelDensity>,
}

pub(crate) fn read_bandwidth(bw: Option<&Bound<'_, PyAny>>) -> PyResult<BandwidthRule> {
    let Some(bw) = bw else {
        return Ok(BandwidthRule::Silverman);
    };
    if bw.is_none() {
        return Ok(BandwidthRule::Silverman);
    }
    if let Ok(s) = bw.cast::<PyString>() {
        return match s.to_str()? {
            "silverman" => Ok(BandwidthRule::Silverman),
            "scott" => Ok(BandwidthRule::Scott),
            other => Err(value_err(format!(
                "bandwidth: expected \"silverman\", \"scott\" or an array of D positive values, got {other:?}"
            ))),
        };
    }
    let a: AnyArray = bw.extract().map_err(|_| {
        value_err("bandwidth: expected \"silverman\", \"scott\" or an array of D positive values")
    })?;
    Ok(BandwidthRule::Fixed(read_vec(&a, "bandwidth", None)?))
}

#[pymethods]
impl PyKde {
    #[new]
    #[pyo3(signature = (samples, bandwidth=None))]
    fn new(
        py: Python<'_>,
        samples: AnyArray,
        bandwidth: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let r = read_rows(&samples, "samples", None, false)?;
        if r.rows == 0 {
            return Err(value_err(
                "samples: expected at least one row, got shape (0, D)",
            ));
        }
        let rule = read_bandwidth(bandwidth.as_ref())?;
        let kde = py
            .detach(|| KernelDensity::new(&r.data, r.cols, rule))
            .map_err(kde_err)?;
        Ok(Self {
            inner: Arc::new(kde),
        })
    }

    /// Kernel standard deviations (D,).
    #[getter]
    fn bandwidth<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.bandwidth().to_vec().into_pyarray(py)
    }

    #[getter]
    fn n_samples(&self) -> usize {
        self.inner.n_samples()
    }

    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// Bytes of the samples held by column: 8 N D, or 0 once a k-d index holds them (its
    /// bytes are `build_index`'s answer).
    #[getter]
    fn column_bytes(&self) -> usize {
        self.inner.column_bytes()
    }

    /// The joint samples (N, D), a copy.
    #[getter]
    fn samples(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        Ok(out_rows(py, self.inner.to_rows(), self.inner.dim(), false)?.unbind())
    }

    /// Appends samples (M, D); a rule-of-thumb bandwidth is recomputed from all samples.
    fn add(&mut self, py: Python<'_>, samples: AnyArray) -> PyResult<()> {
        let r = read_rows(&samples, "samples", Some(self.inner.dim()), true)?;
        let inner = Arc::make_mut(&mut self.inner);
        py.detach(|| inner.add(&r.data)).map_err(kde_err)
    }

    /// Joint log density at x (M, D) -> (M,).
    fn log_density<'py>(
        &self,
        py: Python<'py>,
        x: AnyArray,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let r = read_rows(&x, "x", Some(self.inner.dim()), true)?;
        let inner = &self.inner;
        let out = py.detach(|| inner.log_density(&r.data)).map_err(kde_err)?;
        Ok(out.into_pyarray(py))
    }

    /// Conditional p(z | y) on the columns `dims` (y[k] pairs with dims[k]).
    /// With `use_index=True` the samples are chosen through a k-d index of `dims` (built on
    /// the first such call, kept until `add`): the same samples and weights without scanning all
    /// N when `max_samples` is set; `n_within` and `dropped_mass` are then lower bounds where
    /// `stats_exact` is False.
    #[pyo3(signature = (y, dims, d_max=kde::DEFAULT_D_MAX, fallback="empty",
                        k_nearest=kde::DEFAULT_K_NEAREST, max_samples=None, use_index=false))]
    #[allow(clippy::too_many_arguments)]
    fn conditional(
        &self,
        py: Python<'_>,
        y: AnyArray,
        dims: Vec<i64>,
        d_max: f64,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        use_index: bool,
    ) -> PyResult<PyConditional> {
        check_max_samples(max_samples)?;
        let y = read_vec(&y, "y", Some(dims.len()))?;
        let dims = read_dims(&dims, "dims")?;
        if !(d_max.is_finite() && d_max > 0.0) {
            return Err(value_err(format!(
                "d_max: expected a positive finite number, got {d_max}"
            )));
        }
        let fb = match fallback {
            "empty" => Fallback::Empty,
            "nearest" => Fallback::Nearest(check_count("k_nearest", k_nearest, MAX_K_NEAREST)?),
            other => {
                return Err(value_err(format!(
                    "fallback: expected \"empty\" or \"nearest\", got {other:?}"
                )))
            }
        };
        let inner = &self.inner;
        let c = py
            .detach(|| {
                if use_index {
                    inner.conditional_indexed(&y, &dims, d_max, fb, max_samples)
                } else {
                    inner.conditional_capped(&y, &dims, d_max, fb, max_samples)
                }
            })
            .map_err(kde_err)?;
        Ok(PyConditional { inner: c })
    }

    /// Builds the k-d index of the conditioning columns `dims` now (otherwise the first
    /// indexed conditional or prediction builds it); returns its size in bytes.
    fn build_index(&self, py: Python<'_>, dims: Vec<i64>) -> PyResult<usize> {
        if dims.is_empty() {
            return Err(value_err(
                "dims: expected at least one conditioning column, got none",
            ));
        }
        let dims = read_dims(&dims, "dims")?;
        let inner = &self.inner;
        let ix = py.detach(|| inner.index(&dims)).map_err(kde_err)?;
        Ok(ix.bytes())
    }

    fn __repr__(&self) -> String {
        format!(
            "KernelDensity(n_samples={}, dim={})",
            self.inner.n_samples(),
            self.inner.dim()
        )
    }
}

/// A weighted sample set representing p(z | y).
#[pyclass(name = "Conditional", module = "pushrs._core", frozen)]
pub(crate) struct PyConditional {
    inner: Conditional,
}

#[pymethods]
impl PyConditional {
    /// Normalised weights (M,).
    #[getter]
    fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.weights().into_pyarray(py)
    }

    /// Normalised log weights (M,).
    #[getter]
    fn log_weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.log_weights().to_vec().into_pyarray(py)
    }

    /// Selected samples of the free dimensions (M, D-K).
    #[getter]
    fn samples(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        Ok(out_rows(py, self.inner.samples().to_vec(), self.inner.dim(), false)?.unbind())
    }

    /// Bandwidth of the free dimensions (D-K,).
    #[getter]
    fn bandwidth<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.bandwidth().to_vec().into_pyarray(py)
    }

    /// The free (output) columns of the joint, increasing.
    #[getter]
    fn dims(&self) -> Vec<usize> {
        self.inner.free_dims().to_vec()
    }

    /// Row indices of the selected samples in the joint sample set (M,).
    #[getter]
    fn indices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        let v: Vec<i64> = self.inner.indices().iter().map(|&i| i as i64).collect();
        v.into_pyarray(py)
    }

    /// Squared Mahalanobis distances of the selected samples (M,).
    #[getter]
    fn sq_distances<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.sq_distances().to_vec().into_pyarray(py)
    }

    /// True when no sample was within d_max (even if the "nearest" fallback filled it).
    #[getter]
    fn empty(&self) -> bool {
        self.inner.is_empty_match()
    }

    /// True when the "nearest" fallback supplied the samples.
    #[getter]
    fn fallback_used(&self) -> bool {
        self.inner.fallback_used()
    }

    /// Samples that lay within d_max before a max_samples cap.
    #[getter]
    fn n_within(&self) -> usize {
        self.inner.n_within()
    }

    /// Fraction of the uncapped weight that a max_samples cap left out.
    #[getter]
    fn dropped_mass(&self) -> f64 {
        self.inner.dropped_mass()
    }

    /// False when the index skipped samples within d_max that could not make the cap: then
    /// n_within and dropped_mass are lower bounds (the samples and weights are exact).
    #[getter]
    fn stats_exact(&self) -> bool {
        self.inner.stats_exact()
    }

    #[getter]
    fn n_samples(&self) -> usize {
        self.inner.len()
    }

    /// Normalised log density at z (M', D-K) -> (M',); -inf everywhere when it has no samples.
    fn log_density<'py>(
        &self,
        py: Python<'py>,
        z: AnyArray,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let r = read_rows(&z, "z", Some(self.inner.dim()), true)?;
        let inner = &self.inner;
        let out = py.detach(|| inner.log_density(&r.data)).map_err(kde_err)?;
        Ok(out.into_pyarray(py))
    }

    /// n draws (n, D-K): importance resampling plus Gaussian kernel noise.
    #[pyo3(signature = (n, seed=None))]
    fn sample(
        &self,
        py: Python<'_>,
        n: usize,
        seed: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Py<PyAny>> {
        let max = MAX_OUTPUT_BYTES / (8 * self.inner.dim().max(1));
        if n > max {
            return Err(value_err(format!(
                "n: expected at most {max} draws of {} values ({MAX_OUTPUT_BYTES} bytes), got {n}",
                self.inner.dim()
            )));
        }
        let seed = match &seed {
            Some(s) => read_seed(s)?,
            None => 0,
        };
        let inner = &self.inner;
        let out = py.detach(|| inner.sample(n, seed)).map_err(kde_err)?;
        Ok(out_rows(py, out, self.inner.dim(), false)?.unbind())
    }

    /// Weighted mean of the samples (D-K,): the kernel-regression answer.
    fn mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.inner.mean().map_err(kde_err)?.into_pyarray(py))
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Conditional(n_samples={}, dim={}, empty={})",
            self.inner.len(),
            self.inner.dim(),
            self.inner.is_empty_match()
        )
    }
}
