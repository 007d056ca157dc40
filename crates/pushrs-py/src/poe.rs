//! Binding of the `poe` crate: `ProductOfExperts` and its conditioned steps (`Step`), searched
//! and scored one at a time, in batches and in the background (`PendingBatch`).

use crate::args::{
    check_count, read_dims, read_rows, read_seed, read_vec, shape_str, to_poses, with_threads,
    with_threads_inline, AnyArray, Rows, MAX_MODES,
};
use crate::errors::{poe_err, value_err, PushrsError};
use crate::kde::PyKde;
use crate::options::{read_cond, read_search};
use crate::prediction::{py_prediction, PyPrediction};
use kde::KernelDensity;
use nalgebra::Isometry3;
use numpy::{IntoPyArray, PyArray1, PyArray3, PyUntypedArrayMethods};
use poe::{PoeError, PredictOptions, Prediction, Prepared};
use poe::{ProductOfExperts, SearchOptions, Timings};
use pyo3::prelude::*;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Product of experts over 6-D motions; expert e is a KernelDensity over [y_e, z_e].
///
/// `local_linear` (a positive prior weight for every expert, a list of one weight or None per
/// expert, or None for the paper's local constant conditionals): the expert's conditional moves
/// its samples of a moving object along their weighted linear trend to the step's conditioning
/// vector, the trend's slopes under a prior worth that many effective samples per coefficient
/// (docs/predictor.md, "Local linear conditionals").
#[pyclass(name = "ProductOfExperts", module = "pushrs._core", frozen)]
pub(crate) struct PyPoe {
    experts: Vec<Py<PyKde>>,
    cond_dims: Vec<Vec<usize>>,
    local_linear: Vec<Option<f64>>,
}

/// `local_linear` of `ProductOfExperts(...)`: None, one positive value for all `n` experts, or
/// a list of `n` values or Nones (the product checks the values' ranges).
fn read_local_linear(v: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Vec<Option<f64>>> {
    let bad = |got: String| {
        value_err(format!(
            "local_linear: expected None, a positive number, or a list of {n} numbers or Nones (one \
             per expert), got {got}"
        ))
    };
    let one = |x: &Bound<'_, PyAny>| -> PyResult<Option<f64>> {
        if x.is_none() {
            return Ok(None);
        }
        if x.is_instance_of::<pyo3::types::PyBool>() {
            return Err(bad(format!("{x}")));
        }
        match x.extract::<f64>() {
            Ok(r) if r.is_finite() && r > 0.0 => Ok(Some(r)),
            _ => Err(bad(format!("{x}"))),
        }
    };
    let Some(v) = v else {
        return Ok(vec![None; n]);
    };
    if v.is_none() {
        return Ok(vec![None; n]);
    }
    if let Ok(list) = v.cast::<pyo3::types::PyList>() {
        if list.len() != n {
            return Err(bad(format!("a list of {}", list.len())));
        }
        return list.iter().map(|x| one(&x)).collect();
    }
    Ok(vec![one(v)?; n])
}

/// `seeds` of a batch of `k` steps: one each (default `0..k`).
fn read_seeds(seeds: Option<&[Bound<'_, PyAny>]>, k: usize) -> PyResult<Vec<u64>> {
    match seeds {
        Some(v) if v.len() != k => Err(value_err(format!(
            "seeds: expected {k} seeds (one per step), got {}",
            v.len()
        ))),
        Some(v) => v.iter().map(read_seed).collect(),
        None => Ok((0..k as u64).collect()),
    }
}

/// One step's result in a batch: the prediction and its timings.
pub(crate) type BatchResults = Vec<Result<(Prediction, Timings), PoeError>>;

/// A batch started on a thread of its own (`ProductOfExperts.search_batch_start`).
#[pyclass(name = "PendingBatch", module = "pushrs._core", frozen)]
pub(crate) struct PyPendingBatch {
    /// The batch's thread until `wait` takes it.
    state: Mutex<Option<std::thread::JoinHandle<PyResult<BatchResults>>>>,
}

impl PyPendingBatch {
    /// Runs `work` on a thread of its own (on a pool of `threads`).
    fn start(
        threads: Option<usize>,
        work: impl FnOnce() -> BatchResults + Send + 'static,
    ) -> PyResult<Self> {
        let handle = std::thread::Builder::new()
            .name("pushrs-batch".into())
            .spawn(move || with_threads(threads, work))
            .map_err(|e| PushrsError::new_err(format!("batch start: no thread: {e}")))?;
        Ok(Self {
            state: Mutex::new(Some(handle)),
        })
    }
}

#[pymethods]
impl PyPendingBatch {
    /// The batch's Predictions (waits for its thread, the GIL released). Raises PushrsError if
    /// called twice.
    fn wait(&self, py: Python<'_>) -> PyResult<Vec<PyPrediction>> {
        let taken = self
            .state
            .lock()
            .map_err(|_| PushrsError::new_err("PendingBatch: lock poisoned"))?
            .take();
        let Some(handle) = taken else {
            return Err(PushrsError::new_err(
                "PendingBatch.wait: already waited for (a batch gives its predictions once)",
            ));
        };
        let joined = py.detach(|| handle.join());
        let results = joined
            .map_err(|_| PushrsError::new_err("PendingBatch: the batch's thread failed"))??;
        finish_search(results)
    }

    /// Whether the batch's thread has finished (`wait` then returns at once).
    #[getter]
    fn done(&self) -> bool {
        match self.state.lock() {
            Ok(s) => s.as_ref().is_none_or(|h| h.is_finished()),
            Err(_) => true,
        }
    }

    fn __repr__(&self) -> String {
        format!("PendingBatch(done={})", self.done())
    }
}

/// A conditioned step (`ProductOfExperts.condition`): every expert's conditional and scorer for
/// one step's conditioning vectors and offsets, searched (`search`) and scored (`log_score`)
/// without conditioning again.
#[pyclass(name = "Step", module = "pushrs._core", frozen)]
pub(crate) struct PyStep {
    prep: Arc<Prepared>,
    /// Whether its conditionals came through the experts' k-d indices (then a one-thread
    /// search or score runs on the calling thread, see `with_threads_inline`).
    use_index: bool,
    time_conditional: f64,
}

impl PyStep {
    fn new(prep: Prepared, use_index: bool, time_conditional: f64) -> Self {
        Self {
            prep: Arc::new(prep),
            use_index,
            time_conditional,
        }
    }

    /// The options of a search of a conditioned step.
    fn options(search: SearchOptions, seed: u64, n_modes: usize) -> PyResult<PredictOptions> {
        check_count("n_modes", n_modes, MAX_MODES)?;
        Ok(PredictOptions {
            seed,
            n_modes,
            search,
            ..PredictOptions::default()
        })
    }

    fn inline(&self, opts: &PredictOptions) -> bool {
        matches!(opts.search, SearchOptions::Newton(_)) && self.use_index
    }
}

#[pymethods]
impl PyStep {
    /// The motion (6,) maximising the product of this step's conditionals, found by `search`
    /// (`Newton()`, the default, or `DE(...)`) from `seed`, with `n_modes` distinct modes.
    /// `time_conditional` is the search's own setup (the conditioning's is this step's
    /// `time_conditional`).
    #[pyo3(signature = (search=None, seed=None, *, n_modes=1, threads=None))]
    fn search(
        &self,
        py: Python<'_>,
        search: Option<Bound<'_, PyAny>>,
        seed: Option<Bound<'_, PyAny>>,
        n_modes: usize,
        threads: Option<usize>,
    ) -> PyResult<PyPrediction> {
        let search = read_search(search.as_ref())?;
        let seed = match &seed {
            Some(s) => read_seed(s)?,
            None => 0,
        };
        let opts = Self::options(search, seed, n_modes)?;
        let prep = &self.prep;
        let (p, t) = py
            .detach(|| with_threads_inline(threads, self.inline(&opts), || prep.search(&opts)))?
            .map_err(poe_err)?;
        Ok(py_prediction(p, t))
    }

    /// Log scores (M,) of the motions (M, 6) (or one (6,)) under this step's conditionals.
    #[pyo3(signature = (motions, *, threads=None))]
    fn log_score<'py>(
        &self,
        py: Python<'py>,
        motions: AnyArray,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let xs = read_motions(&motions, "motions")?;
        let prep = &self.prep;
        let out = py.detach(|| with_threads_inline(threads, true, || prep.log_score(&xs)))?;
        Ok(out.into_pyarray(py))
    }

    /// Hessians (M, 6, 6) of the log score at the motions (M, 6) (or one (6,)), as the Newton
    /// search computes them: at a mode, minus the precision of its Laplace approximation.
    fn hessian<'py>(
        &self,
        py: Python<'py>,
        motions: AnyArray,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let xs = read_motions(&motions, "motions")?;
        let prep = &self.prep;
        let flat: Vec<f64> = py.detach(|| {
            xs.iter()
                .flat_map(|x| poe::search::newton::log_score_hessian(prep, x))
                .flatten()
                .collect()
        });
        let arr = numpy::ndarray::Array3::from_shape_vec((xs.len(), 6, 6), flat)
            .map_err(|e| value_err(format!("motions: {e}")))?;
        Ok(arr.into_pyarray(py))
    }

    /// Per expert: True when no sample lay within d_max.
    #[getter]
    fn empty(&self) -> Vec<bool> {
        self.prep.empty()
    }

    /// Per expert: the samples its conditional kept.
    #[getter]
    fn n_selected(&self) -> Vec<usize> {
        self.prep.n_selected()
    }

    /// Seconds spent conditioning the step.
    #[getter]
    fn time_conditional(&self) -> f64 {
        self.time_conditional
    }

    fn __repr__(&self) -> String {
        format!("Step(n_selected={:?})", self.prep.n_selected())
    }
}

/// Motions (M, 6) or one (6,), finite.
fn read_motions(x: &AnyArray, name: &str) -> PyResult<Vec<se3::Motion>> {
    let xr = read_rows(x, name, Some(6), true)?;
    Ok(xr
        .data
        .chunks_exact(6)
        .map(|c| std::array::from_fn(|j| c[j]))
        .collect())
}

/// The steps' searches, in parallel: step k with `opts[k]`.
fn search_steps(preps: &[Arc<Prepared>], opts: &[PredictOptions]) -> BatchResults {
    preps
        .par_iter()
        .zip(opts)
        .map(|(p, o)| p.search(o))
        .collect()
}

/// The conditioned steps of a search batch and their options (`search`, one seed each,
/// `n_modes`).
#[allow(clippy::type_complexity)]
fn read_search_batch(
    steps: &[Py<PyStep>],
    search: Option<Bound<'_, PyAny>>,
    seeds: Option<Vec<Bound<'_, PyAny>>>,
    n_modes: usize,
) -> PyResult<(Vec<Arc<Prepared>>, Vec<PredictOptions>)> {
    let search = read_search(search.as_ref())?;
    let seeds = read_seeds(seeds.as_deref(), steps.len())?;
    let opts = seeds
        .iter()
        .map(|&seed| PyStep::options(search.clone(), seed, n_modes))
        .collect::<PyResult<Vec<_>>>()?;
    Ok((steps.iter().map(|s| s.get().prep.clone()).collect(), opts))
}

/// The Predictions of a search batch's results.
fn finish_search(results: BatchResults) -> PyResult<Vec<PyPrediction>> {
    results
        .into_iter()
        .map(|r| {
            let (p, t) = r.map_err(poe_err)?;
            Ok(py_prediction(p, t))
        })
        .collect()
}

/// One step's checked inputs: the experts' conditioning vectors and frame offsets.
pub(crate) type Step = (Vec<Vec<f64>>, Vec<Isometry3<f64>>);

impl PyPoe {
    fn kdes(&self, py: Python<'_>) -> Vec<Arc<KernelDensity>> {
        self.experts
            .iter()
            .map(|e| e.borrow(py).inner.clone())
            .collect()
    }

    /// The product of the experts' densities as they are now.
    pub(crate) fn build(&self, py: Python<'_>) -> PyResult<ProductOfExperts> {
        ProductOfExperts::from_parts(self.kdes(py), self.cond_dims.clone())
            .and_then(|p| p.with_local_linear(self.local_linear.clone()))
            .map_err(poe_err)
    }

    /// The steps of a batch: `ys[e]` (K, k_e) and `offsets` (K, n_experts, 7), step by step.
    #[allow(clippy::type_complexity)]
    fn read_batch(
        &self,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
    ) -> PyResult<(Vec<Vec<Vec<f64>>>, Vec<Vec<Isometry3<f64>>>)> {
        let e = self.experts.len();
        if ys.len() != e {
            return Err(value_err(format!(
                "ys: expected {e} arrays (K, k_e) (one per expert), got {}",
                ys.len()
            )));
        }
        let cols: Vec<Rows> = ys
            .iter()
            .enumerate()
            .map(|(i, y)| read_rows(y, &format!("ys[{i}]"), Some(self.cond_dims[i].len()), false))
            .collect::<PyResult<_>>()?;
        let k = cols[0].rows;
        if let Some(i) = cols.iter().position(|c| c.rows != k) {
            return Err(value_err(format!(
                "ys[{i}]: expected {k} rows (one per step, as ys[0]), got {}",
                cols[i].rows
            )));
        }
        let shape = offsets.shape().to_vec();
        if shape.as_slice() != [k, e, 7] {
            return Err(value_err(format!(
                "offsets: expected shape ({k}, {e}, 7) (steps, experts, pose), got {}",
                shape_str(&shape)
            )));
        }
        let flat: Vec<f64> = offsets.as_array().iter().copied().collect();
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(value_err("offsets: expected finite values, got NaN or inf"));
        }
        let all = to_poses(
            &Rows {
                data: flat,
                rows: k * e,
                cols: 7,
                one_d: false,
            },
            "offsets",
        )?;
        let step_ys: Vec<Vec<Vec<f64>>> = (0..k)
            .map(|s| {
                cols.iter()
                    .map(|c| c.data[s * c.cols..(s + 1) * c.cols].to_vec())
                    .collect()
            })
            .collect();
        let step_offsets: Vec<Vec<Isometry3<f64>>> = all
            .chunks(e.max(1))
            .map(<[Isometry3<f64>]>::to_vec)
            .collect();
        Ok((step_ys, step_offsets))
    }

    fn read_step(&self, ys: Vec<AnyArray>, offsets: AnyArray) -> PyResult<Step> {
        let e = self.experts.len();
        if ys.len() != e {
            return Err(value_err(format!(
                "ys: expected {e} conditioning vectors (one per expert), got {}",
                ys.len()
            )));
        }
        let ys = ys
            .iter()
            .enumerate()
            .map(|(i, y)| read_vec(y, &format!("ys[{i}]"), Some(self.cond_dims[i].len())))
            .collect::<PyResult<Vec<_>>>()?;
        let r = read_rows(&offsets, "offsets", Some(7), e == 1)?;
        if r.rows != e {
            return Err(value_err(format!(
                "offsets: expected {e} poses (7,) (one per expert), got {}",
                r.rows
            )));
        }
        Ok((ys, to_poses(&r, "offsets")?))
    }
}

#[pymethods]
impl PyPoe {
    #[new]
    #[pyo3(signature = (experts, cond_dims, *, local_linear=None))]
    fn new(
        py: Python<'_>,
        experts: Vec<Bound<'_, PyKde>>,
        cond_dims: Vec<Vec<i64>>,
        local_linear: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        if experts.is_empty() {
            return Err(value_err(
                "experts: expected at least one KernelDensity, got none",
            ));
        }
        if experts.len() != cond_dims.len() {
            return Err(value_err(format!(
                "cond_dims: expected {} lists (one per expert), got {}",
                experts.len(),
                cond_dims.len()
            )));
        }
        let cond_dims = cond_dims
            .iter()
            .enumerate()
            .map(|(i, c)| read_dims(c, &format!("cond_dims[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        let local_linear = read_local_linear(local_linear.as_ref(), experts.len())?;
        let s = Self {
            experts: experts.into_iter().map(Bound::unbind).collect(),
            cond_dims,
            local_linear,
        };
        s.build(py)?;
        Ok(s)
    }

    #[getter]
    pub(crate) fn n_experts(&self) -> usize {
        self.experts.len()
    }

    #[getter]
    fn cond_dims(&self) -> Vec<Vec<usize>> {
        self.cond_dims.clone()
    }

    /// Per expert, the prior weight of its local linear conditionals (None: local constant,
    /// the paper's).
    #[getter]
    fn local_linear(&self) -> Vec<Option<f64>> {
        self.local_linear.clone()
    }

    /// Conditions one step: every expert e's conditional p_e(z | y_e) for the conditioning
    /// vectors `ys` (one (k_e,) per expert) and frame offsets `offsets` (n_experts, 7), built as
    /// `cond` says (None: `CondOptions()`). The Step is then searched and scored.
    #[pyo3(signature = (ys, offsets, cond=None, *, threads=None))]
    fn condition(
        &self,
        py: Python<'_>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        cond: Option<Bound<'_, PyAny>>,
        threads: Option<usize>,
    ) -> PyResult<PyStep> {
        let (ys, offsets) = self.read_step(ys, offsets)?;
        let cond = read_cond(cond.as_ref(), self.experts.len())?;
        let poe = self.build(py)?;
        let t0 = Instant::now();
        let prep = py
            .detach(|| {
                with_threads_inline(threads, cond.use_index, || {
                    poe.prepare(&ys, &offsets, &cond)
                })
            })?
            .map_err(poe_err)?;
        Ok(PyStep::new(
            prep,
            cond.use_index,
            t0.elapsed().as_secs_f64(),
        ))
    }

    /// Conditions K steps in parallel (the GIL released): step k has the conditioning vectors
    /// `ys[e][k]` (each `ys[e]` is (K, k_e)) and the offsets `offsets[k]` (K, n_experts, 7);
    /// each Step equals `condition` of that step alone, whatever the thread count.
    #[pyo3(signature = (ys, offsets, cond=None, *, threads=None))]
    fn condition_batch(
        &self,
        py: Python<'_>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        cond: Option<Bound<'_, PyAny>>,
        threads: Option<usize>,
    ) -> PyResult<Vec<PyStep>> {
        let (step_ys, step_offsets) = self.read_batch(ys, offsets)?;
        let cond = read_cond(cond.as_ref(), self.experts.len())?;
        let poe = self.build(py)?;
        let preps = py.detach(|| {
            with_threads(threads, || {
                step_ys
                    .par_iter()
                    .zip(&step_offsets)
                    .map(|(y, o)| {
                        let t0 = Instant::now();
                        poe.prepare(y, o, &cond)
                            .map(|p| (p, t0.elapsed().as_secs_f64()))
                    })
                    .collect::<Vec<_>>()
            })
        })?;
        preps
            .into_iter()
            .map(|r| {
                let (p, t) = r.map_err(poe_err)?;
                Ok(PyStep::new(p, cond.use_index, t))
            })
            .collect()
    }

    /// Searches K conditioned steps in parallel (the GIL released): step k from `seeds[k]`
    /// (default k), each with `search` and `n_modes`; each Prediction equals `steps[k].search`
    /// alone, whatever the thread count.
    #[pyo3(signature = (steps, search=None, *, seeds=None, n_modes=1, threads=None))]
    fn search_batch(
        &self,
        py: Python<'_>,
        steps: Vec<Py<PyStep>>,
        search: Option<Bound<'_, PyAny>>,
        seeds: Option<Vec<Bound<'_, PyAny>>>,
        n_modes: usize,
        threads: Option<usize>,
    ) -> PyResult<Vec<PyPrediction>> {
        let (preps, opts) = read_search_batch(&steps, search, seeds, n_modes)?;
        let results = py.detach(|| with_threads(threads, || search_steps(&preps, &opts)))?;
        finish_search(results)
    }

    /// As `search_batch`, started on a thread of its own: returns at once a PendingBatch whose
    /// `wait()` gives the Predictions (the same ones), the steps searched without the GIL while
    /// the caller's Python runs.
    #[pyo3(signature = (steps, search=None, *, seeds=None, n_modes=1, threads=None))]
    fn search_batch_start(
        &self,
        steps: Vec<Py<PyStep>>,
        search: Option<Bound<'_, PyAny>>,
        seeds: Option<Vec<Bound<'_, PyAny>>>,
        n_modes: usize,
        threads: Option<usize>,
    ) -> PyResult<PyPendingBatch> {
        let (preps, opts) = read_search_batch(&steps, search, seeds, n_modes)?;
        PyPendingBatch::start(threads, move || search_steps(&preps, &opts))
    }

    fn __repr__(&self) -> String {
        format!("ProductOfExperts(n_experts={})", self.experts.len())
    }
}
