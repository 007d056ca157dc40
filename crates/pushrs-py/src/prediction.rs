//! `Prediction`: a step's result, its arrays made into NumPy arrays on first read.

use crate::args::out_rows;
use numpy::IntoPyArray;
use poe::{Prediction, Timings};
use pyo3::prelude::*;

/// The data of a Prediction's array field, made into its NumPy array on first read: a step's
/// Python overhead was mostly the nine arrays made for every result, and most callers read one
/// or two (a rollout the motion). Read again, the field is the same array object.
pub(crate) struct LazyArray {
    data: ArrayData,
    cell: pyo3::sync::PyOnceLock<Py<PyAny>>,
}

/// What a [`LazyArray`] holds: f64 values (rows of `cols` when `Some`), integers or flags.
pub(crate) enum ArrayData {
    F64(Vec<f64>, Option<usize>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
}

impl LazyArray {
    fn new(data: ArrayData) -> Self {
        Self {
            data,
            cell: pyo3::sync::PyOnceLock::new(),
        }
    }

    fn get(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.cell
            .get_or_try_init(py, || -> PyResult<Py<PyAny>> {
                Ok(match &self.data {
                    ArrayData::F64(v, None) => v.clone().into_pyarray(py).into_any().unbind(),
                    ArrayData::F64(v, Some(cols)) => {
                        out_rows(py, v.clone(), *cols, false)?.unbind()
                    }
                    ArrayData::I64(v) => v.clone().into_pyarray(py).into_any().unbind(),
                    ArrayData::Bool(v) => v.clone().into_pyarray(py).into_any().unbind(),
                })
            })
            .map(|a| a.clone_ref(py))
    }
}

/// Result of `ProductOfExperts.predict`.
#[pyclass(name = "Prediction", module = "pushrs._core", frozen)]
pub(crate) struct PyPrediction {
    motion: LazyArray,
    #[pyo3(get)]
    log_score: f64,
    #[pyo3(get)]
    nfev: usize,
    #[pyo3(get)]
    nit: usize,
    #[pyo3(get)]
    converged: bool,
    modes: LazyArray,
    mode_scores: LazyArray,
    empty: LazyArray,
    n_selected: LazyArray,
    n_within: LazyArray,
    dropped_mass: LazyArray,
    stats_exact: LazyArray,
    bounds: LazyArray,
    #[pyo3(get)]
    time_conditional: f64,
    #[pyo3(get)]
    time_optimise: f64,
}

#[pymethods]
impl PyPrediction {
    /// The predicted motion (6,).
    #[getter]
    fn motion(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.motion.get(py)
    }

    /// The distinct modes found, best first (n_modes, 6).
    #[getter]
    fn modes(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.modes.get(py)
    }

    /// The modes' log scores (n_modes,).
    #[getter]
    fn mode_scores(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.mode_scores.get(py)
    }

    /// Per expert: True when no sample lay within d_max (even if the "nearest" fallback filled
    /// the conditional).
    #[getter]
    fn empty(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.empty.get(py)
    }

    /// Per expert: the samples its conditional kept.
    #[getter]
    fn n_selected(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.n_selected.get(py)
    }

    /// Per expert: the samples within d_max before the max_samples cap.
    #[getter]
    fn n_within(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.n_within.get(py)
    }

    /// Per expert: the fraction of the uncapped weight that the max_samples cap left out.
    #[getter]
    fn dropped_mass(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.dropped_mass.get(py)
    }

    /// Per expert: False when n_within and dropped_mass are lower bounds (index pruning).
    #[getter]
    fn stats_exact(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.stats_exact.get(py)
    }

    /// The search's box, a (low, high) row per motion dimension: DE's bounds; none (0, 2) for
    /// the Newton search, which needs no box.
    #[getter]
    fn bounds(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.bounds.get(py)
    }

    fn __repr__(&self) -> String {
        format!(
            "Prediction(log_score={}, nfev={}, nit={}, converged={})",
            self.log_score, self.nfev, self.nit, self.converged
        )
    }
}

pub(crate) fn py_prediction(p: Prediction, timings: Timings) -> PyPrediction {
    let modes: Vec<f64> = p.modes.iter().flatten().copied().collect();
    let bounds: Vec<f64> = p.bounds.iter().flat_map(|(a, b)| [*a, *b]).collect();
    let n_sel: Vec<i64> = p.n_selected.iter().map(|&n| n as i64).collect();
    let n_within: Vec<i64> = p.n_within.iter().map(|&n| n as i64).collect();
    PyPrediction {
        motion: LazyArray::new(ArrayData::F64(p.motion.to_vec(), None)),
        log_score: p.log_score,
        nfev: p.nfev,
        nit: p.nit,
        converged: p.converged,
        modes: LazyArray::new(ArrayData::F64(modes, Some(6))),
        mode_scores: LazyArray::new(ArrayData::F64(p.mode_scores, None)),
        empty: LazyArray::new(ArrayData::Bool(p.empty)),
        n_selected: LazyArray::new(ArrayData::I64(n_sel)),
        n_within: LazyArray::new(ArrayData::I64(n_within)),
        dropped_mass: LazyArray::new(ArrayData::F64(p.dropped_mass, None)),
        stats_exact: LazyArray::new(ArrayData::Bool(p.stats_exact)),
        bounds: LazyArray::new(ArrayData::F64(bounds, Some(2))),
        time_conditional: timings.conditional_s,
        time_optimise: timings.optimise_s,
    }
}
