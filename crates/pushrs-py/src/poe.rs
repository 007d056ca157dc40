//! Binding of the `poe` crate: `ProductOfExperts`, its predictions one step at a time, in
//! batches and in the background (`PendingBatch`), and its log scores.

use crate::args::{
    check_count, read_dims, read_rows, read_seed, read_vec, shape_str, to_poses, with_threads,
    with_threads_inline, AnyArray, Rows, MAX_MODES,
};
use crate::errors::{poe_err, value_err, PushrsError};
use crate::kde::PyKde;
use crate::options::{read_cond, read_search, PyCondOptions, PyDe};
use crate::prediction::{py_prediction, PyPrediction};
use kde::KernelDensity;
use nalgebra::Isometry3;
use numpy::{IntoPyArray, PyArray1, PyUntypedArrayMethods};
use poe::{CondOptions, NewtonSettings, PoeError, PredictOptions, Prediction, Prepared};
use poe::{ProductOfExperts, Search, SearchOptions, Timings};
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
    /// The conditionals of the last [`KEPT_CALLS`] `predict` / `predict_batch` calls made with
    /// `keep=True`, the newest last.
    kept: Mutex<std::collections::VecDeque<Vec<Kept>>>,
}

/// `keep=True` calls whose conditionals are held: two, so that a rollout that alternates two
/// groups of trials (one group's batch predicted while the other's steps are finished,
/// `PushPredictor.predict_trajectories`) finds each group's.
pub(crate) const KEPT_CALLS: usize = 2;

/// A step's conditionals kept by `predict(..., keep=True)`, with what made them: `log_score`
/// of the same step (the same experts, conditioning vectors, offsets and conditioning options)
/// scores with them instead of conditioning again (the same numbers).
pub(crate) struct Kept {
    /// The experts' densities when the step was conditioned: a `KernelDensity.add` since moves
    /// a density to a new allocation (`Arc::make_mut` with a weak reference outstanding), so a
    /// stale entry never matches (and the weak reference keeps the old address from reuse).
    kdes: Vec<std::sync::Weak<KernelDensity>>,
    ys: Vec<Vec<f64>>,
    offsets: Vec<Isometry3<f64>>,
    cond: CondOptions,
    prep: Arc<poe::Prepared>,
}

impl Kept {
    fn matches(
        &self,
        kdes: &[Arc<KernelDensity>],
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        cond: &CondOptions,
    ) -> bool {
        self.kdes.len() == kdes.len()
            && self
                .kdes
                .iter()
                .zip(kdes)
                .all(|(w, a)| std::ptr::eq(w.as_ptr(), Arc::as_ptr(a)))
            && self.ys == ys
            && self.offsets == offsets
            && &self.cond == cond
    }
}

/// Transitional: the checked options of the keyword methods (`predict`, `predict_batch`,
/// `predict_batch_start`), read through the same checks as `CondOptions` and `DE` (the seed is
/// the caller's).
#[allow(clippy::too_many_arguments)]
pub(crate) fn read_options(
    n_experts: usize,
    popsize: usize,
    max_generations: usize,
    tol: f64,
    n_modes: usize,
    d_max: Option<&Bound<'_, PyAny>>,
    fallback: &str,
    k_nearest: usize,
    max_samples: Option<usize>,
    strategy: &str,
    mutation: Option<&Bound<'_, PyAny>>,
    recombination: f64,
    precision: &str,
    use_index: bool,
    search: &str,
) -> PyResult<PredictOptions> {
    let cond = PyCondOptions::read(
        d_max,
        Some(n_experts),
        fallback,
        k_nearest,
        max_samples,
        use_index,
    )?;
    let search = Search::parse(search).map_err(|e| value_err(e.to_string()))?;
    // DE's settings are read, and checked, whichever search runs, so that a bad one is named
    // the same way under either.
    let de = PyDe::read(
        popsize,
        max_generations,
        tol,
        strategy,
        mutation,
        recombination,
        precision,
    )?;
    check_count("n_modes", n_modes, MAX_MODES)?;
    Ok(PredictOptions {
        n_modes,
        cond: cond.inner,
        search: match search {
            Search::De => SearchOptions::De(de.inner),
            Search::Newton => SearchOptions::Newton(NewtonSettings),
        },
        ..PredictOptions::default()
    })
}

/// `local_linear` (or the retired `balloon`, `what`) of `ProductOfExperts(...)`: None, one
/// positive value for all `n` experts, or a list of `n` values or Nones (the product checks the
/// values' ranges).
pub(crate) fn read_per_expert(
    v: Option<&Bound<'_, PyAny>>,
    n: usize,
    what: &str,
) -> PyResult<Vec<Option<f64>>> {
    let bad = |got: String| {
        value_err(format!(
            "{what}: expected None, a positive number, or a list of {n} numbers or Nones (one \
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

/// One step's result in a batch: the prediction, its timings and its conditionals (those of a
/// keyword batch; a batch of conditioned steps has them already).
pub(crate) type BatchResults = Vec<Result<(Prediction, Timings, Option<poe::Prepared>), PoeError>>;

/// `ProductOfExperts::predict_batch_kept` with each step's conditionals as a [`BatchResults`].
fn batch_kept(
    poe: &ProductOfExperts,
    ys: &[Vec<Vec<f64>>],
    offsets: &[Vec<Isometry3<f64>>],
    opts: &[PredictOptions],
) -> Result<BatchResults, PoeError> {
    Ok(poe
        .predict_batch_kept(ys, offsets, opts)?
        .into_iter()
        .map(|r| r.map(|(p, t, prep)| (p, t, Some(prep))))
        .collect())
}

/// What turns a finished batch's results into its Predictions (and keeps its conditionals
/// where a keyword batch asked).
type Finish = Box<dyn FnOnce(Python<'_>, BatchResults) -> PyResult<Vec<PyPrediction>> + Send>;

/// `predict_batch`'s checked inputs.
pub(crate) struct BatchJob {
    poe: ProductOfExperts,
    kdes: Vec<Arc<KernelDensity>>,
    ys: Vec<Vec<Vec<f64>>>,
    offsets: Vec<Vec<Isometry3<f64>>>,
    opts: Vec<PredictOptions>,
    threads: Option<usize>,
    keep: bool,
}

/// A batch started on a thread of its own (`ProductOfExperts.search_batch_start`, or the
/// transitional `predict_batch_start`).
#[pyclass(name = "PendingBatch", module = "pushrs._core", frozen)]
pub(crate) struct PyPendingBatch {
    /// The batch's finishing step and its thread until `wait` takes them.
    #[allow(clippy::type_complexity)]
    state: Mutex<
        Option<(
            Finish,
            std::thread::JoinHandle<PyResult<Result<BatchResults, PoeError>>>,
        )>,
    >,
}

impl PyPendingBatch {
    /// Runs `work` on a thread of its own (on a pool of `threads`), its results finished by
    /// `finish` in `wait`.
    fn start(
        threads: Option<usize>,
        work: impl FnOnce() -> Result<BatchResults, PoeError> + Send + 'static,
        finish: Finish,
    ) -> PyResult<Self> {
        let handle = std::thread::Builder::new()
            .name("pushrs-batch".into())
            .spawn(move || with_threads(threads, work))
            .map_err(|e| PushrsError::new_err(format!("batch start: no thread: {e}")))?;
        Ok(Self {
            state: Mutex::new(Some((finish, handle))),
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
        let Some((finish, handle)) = taken else {
            return Err(PushrsError::new_err(
                "PendingBatch.wait: already waited for (a batch gives its predictions once)",
            ));
        };
        let joined = py.detach(|| handle.join());
        let results = joined
            .map_err(|_| PushrsError::new_err("PendingBatch: the batch's thread failed"))??
            .map_err(poe_err)?;
        finish(py, results)
    }

    /// Whether the batch's thread has finished (`wait` then returns at once).
    #[getter]
    fn done(&self) -> bool {
        match self.state.lock() {
            Ok(s) => s.as_ref().is_none_or(|(_, h)| h.is_finished()),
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
    /// (`Newton()`, the default, or `DE(...)`) from `seed`, with `n_modes` distinct modes; the
    /// same Prediction as the keyword `predict` of the step. `time_conditional` is the search's
    /// own setup (the conditioning's is this step's `time_conditional`).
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
        .map(|(p, o)| p.search(o).map(|(p, t)| (p, t, None)))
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
            let (p, t, _) = r.map_err(poe_err)?;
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

    pub(crate) fn build(&self, py: Python<'_>) -> PyResult<ProductOfExperts> {
        self.product(self.kdes(py))
    }

    /// The product of the densities `kdes` (this product's, as [`PyPoe::kdes`] gives them).
    fn product(&self, kdes: Vec<Arc<KernelDensity>>) -> PyResult<ProductOfExperts> {
        ProductOfExperts::from_parts(kdes, self.cond_dims.clone())
            .and_then(|p| p.with_local_linear(self.local_linear.clone()))
            .map_err(poe_err)
    }

    /// The checked inputs of `predict_batch` (see there).
    #[allow(clippy::too_many_arguments)]
    fn batch_job(
        &self,
        py: Python<'_>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        seeds: Option<Vec<Bound<'_, PyAny>>>,
        popsize: usize,
        max_generations: usize,
        tol: f64,
        n_modes: usize,
        d_max: Option<Bound<'_, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        strategy: &str,
        mutation: Option<Bound<'_, PyAny>>,
        recombination: f64,
        threads: Option<usize>,
        precision: &str,
        use_index: bool,
        search: &str,
        keep: bool,
    ) -> PyResult<BatchJob> {
        let (step_ys, step_offsets) = self.read_batch(ys, offsets)?;
        let seeds = read_seeds(seeds.as_deref(), step_ys.len())?;
        let base = read_options(
            self.experts.len(),
            popsize,
            max_generations,
            tol,
            n_modes,
            d_max.as_ref(),
            fallback,
            k_nearest,
            max_samples,
            strategy,
            mutation.as_ref(),
            recombination,
            precision,
            use_index,
            search,
        )?;
        let opts: Vec<PredictOptions> = seeds
            .iter()
            .map(|&seed| PredictOptions {
                seed,
                ..base.clone()
            })
            .collect();
        let kdes = self.kdes(py);
        let poe = self.product(kdes.clone())?;
        Ok(BatchJob {
            poe,
            kdes,
            ys: step_ys,
            offsets: step_offsets,
            opts,
            threads,
            keep,
        })
    }

    /// The Predictions of a batch's results, and its conditionals kept when it asked.
    fn finish_batch(&self, job: &BatchJob, results: BatchResults) -> PyResult<Vec<PyPrediction>> {
        let mut out = Vec::with_capacity(results.len());
        let mut kept = Vec::new();
        for (s, r) in results.into_iter().enumerate() {
            let (p, t, prep) = r.map_err(poe_err)?;
            out.push(py_prediction(p, t));
            if let (true, Some(prep)) = (job.keep, prep) {
                kept.push(Kept {
                    kdes: job.kdes.iter().map(Arc::downgrade).collect(),
                    ys: job.ys[s].clone(),
                    offsets: job.offsets[s].clone(),
                    cond: job.opts[s].cond.clone(),
                    prep: Arc::new(prep),
                });
            }
        }
        if job.keep {
            self.keep(kept);
        }
        Ok(out)
    }

    /// Keeps the conditionals `entries` of one call, dropping the oldest call's beyond
    /// [`KEPT_CALLS`] (a poisoned lock only loses the cache).
    fn keep(&self, entries: Vec<Kept>) {
        if let Ok(mut k) = self.kept.lock() {
            if k.len() >= KEPT_CALLS {
                k.pop_front();
            }
            k.push_back(entries);
        }
    }

    /// The kept conditionals of this step, if a `keep=True` prediction made them.
    fn find_kept(
        &self,
        kdes: &[Arc<KernelDensity>],
        ys: &[Vec<f64>],
        offsets: &[Isometry3<f64>],
        cond: &CondOptions,
    ) -> Option<Arc<poe::Prepared>> {
        let k = self.kept.lock().ok()?;
        k.iter()
            .rev()
            .flatten()
            .find(|e| e.matches(kdes, ys, offsets, cond))
            .map(|e| e.prep.clone())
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
    #[pyo3(signature = (experts, cond_dims, *, local_linear=None, balloon=None))]
    fn new(
        py: Python<'_>,
        experts: Vec<Bound<'_, PyKde>>,
        cond_dims: Vec<Vec<i64>>,
        local_linear: Option<Bound<'_, PyAny>>,
        balloon: Option<Bound<'_, PyAny>>,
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
        let local_linear = read_per_expert(local_linear.as_ref(), experts.len(), "local_linear")?;
        // Transitional: `balloon` (retired) is accepted only as None or one None per expert,
        // for callers written before it was retired; removed with the keyword wrappers.
        if read_per_expert(balloon.as_ref(), experts.len(), "balloon")?
            .iter()
            .any(Option::is_some)
        {
            return Err(value_err(
                "balloon: balloon bandwidths were retired (measured and left off); expected None",
            ));
        }
        let s = Self {
            experts: experts.into_iter().map(Bound::unbind).collect(),
            cond_dims,
            local_linear,
            kept: Mutex::new(std::collections::VecDeque::new()),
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
        PyPendingBatch::start(
            threads,
            move || Ok(search_steps(&preps, &opts)),
            Box::new(|_, results| finish_search(results)),
        )
    }

    // Transitional: the keyword methods below (`predict`, `predict_batch`,
    // `predict_batch_start`, `log_score` and their `keep=` cache, `Kept`) are thin wrappers
    // over the same options and steps, for callers written before `condition` / `Step`; they
    // go once those callers have moved.

    /// Predicts the motion (6,) in the common frame maximising the product of the experts'
    /// conditionals; expert e scores log p_e(log(L_e^-1 exp(x) L_e) | y_e).
    #[pyo3(signature = (ys, offsets, *, seed=None, popsize=90, max_generations=100,
                        tol=poe::DEFAULT_TOL, n_modes=1, d_max=None,
                        fallback="nearest", k_nearest=kde::DEFAULT_K_NEAREST,
                        max_samples=Some(poe::DEFAULT_MAX_SAMPLES), strategy="rand1bin", mutation=None,
                        recombination=0.7, threads=None, precision="f32", use_index=true,
                        search="newton", keep=false))]
    #[allow(clippy::too_many_arguments)]
    fn predict(
        &self,
        py: Python<'_>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        seed: Option<Bound<'_, PyAny>>,
        popsize: usize,
        max_generations: usize,
        tol: f64,
        n_modes: usize,
        d_max: Option<Bound<'_, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        strategy: &str,
        mutation: Option<Bound<'_, PyAny>>,
        recombination: f64,
        threads: Option<usize>,
        precision: &str,
        use_index: bool,
        search: &str,
        keep: bool,
    ) -> PyResult<PyPrediction> {
        let (ys, offsets) = self.read_step(ys, offsets)?;
        let opts = PredictOptions {
            seed: match &seed {
                Some(s) => read_seed(s)?,
                None => 0,
            },
            ..read_options(
                self.experts.len(),
                popsize,
                max_generations,
                tol,
                n_modes,
                d_max.as_ref(),
                fallback,
                k_nearest,
                max_samples,
                strategy,
                mutation.as_ref(),
                recombination,
                precision,
                use_index,
                search,
            )?
        };
        let kdes = self.kdes(py);
        let poe = self.product(kdes.clone())?;
        let inline = matches!(opts.search, SearchOptions::Newton(_)) && opts.cond.use_index;
        let (p, timings, prep) = py
            .detach(|| {
                with_threads_inline(threads, inline, || poe.predict_kept(&ys, &offsets, &opts))
            })?
            .map_err(poe_err)?;
        if keep {
            self.keep(vec![Kept {
                kdes: kdes.iter().map(Arc::downgrade).collect(),
                cond: opts.cond.clone(),
                ys,
                offsets,
                prep: Arc::new(prep),
            }]);
        }
        Ok(py_prediction(p, timings))
    }

    /// Many independent steps in parallel (rayon over the steps, the GIL released): step k
    /// has the conditioning vectors `ys[e][k]` (each `ys[e]` is (K, k_e)), the frame offsets
    /// `offsets[k]` (K, n_experts, 7) and the seed `seeds[k]` (default k). Each returned
    /// Prediction equals `predict` called alone with those inputs and seed, whatever the thread
    /// count. The other keywords are `predict`'s, shared by every step.
    #[pyo3(signature = (ys, offsets, *, seeds=None, popsize=90, max_generations=100,
                        tol=poe::DEFAULT_TOL, n_modes=1, d_max=None,
                        fallback="nearest", k_nearest=kde::DEFAULT_K_NEAREST,
                        max_samples=Some(poe::DEFAULT_MAX_SAMPLES), strategy="rand1bin",
                        mutation=None, recombination=0.7, threads=None, precision="f32",
                        use_index=true, search="newton", keep=false))]
    #[allow(clippy::too_many_arguments)]
    fn predict_batch(
        &self,
        py: Python<'_>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        seeds: Option<Vec<Bound<'_, PyAny>>>,
        popsize: usize,
        max_generations: usize,
        tol: f64,
        n_modes: usize,
        d_max: Option<Bound<'_, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        strategy: &str,
        mutation: Option<Bound<'_, PyAny>>,
        recombination: f64,
        threads: Option<usize>,
        precision: &str,
        use_index: bool,
        search: &str,
        keep: bool,
    ) -> PyResult<Vec<PyPrediction>> {
        let job = self.batch_job(
            py,
            ys,
            offsets,
            seeds,
            popsize,
            max_generations,
            tol,
            n_modes,
            d_max,
            fallback,
            k_nearest,
            max_samples,
            strategy,
            mutation,
            recombination,
            threads,
            precision,
            use_index,
            search,
            keep,
        )?;
        let (poe, step_ys, step_offsets, opts) =
            (job.poe.clone(), &job.ys, &job.offsets, &job.opts);
        let results = py
            .detach(|| {
                with_threads(job.threads, || {
                    batch_kept(&poe, step_ys, step_offsets, opts)
                })
            })?
            .map_err(poe_err)?;
        self.finish_batch(&job, results)
    }

    /// As `predict_batch`, started on a thread of its own: returns at once a PendingBatch
    /// whose `wait()` gives the predictions (the same ones). The inputs are read now; the
    /// steps run without the GIL, so the caller's Python runs meanwhile (a rollout finishes one
    /// group of trials while the next group's batch runs).
    #[pyo3(signature = (ys, offsets, *, seeds=None, popsize=90, max_generations=100,
                        tol=poe::DEFAULT_TOL, n_modes=1, d_max=None,
                        fallback="nearest", k_nearest=kde::DEFAULT_K_NEAREST,
                        max_samples=Some(poe::DEFAULT_MAX_SAMPLES), strategy="rand1bin",
                        mutation=None, recombination=0.7, threads=None, precision="f32",
                        use_index=true, search="newton", keep=false))]
    #[allow(clippy::too_many_arguments)]
    fn predict_batch_start(
        slf: &Bound<'_, Self>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        seeds: Option<Vec<Bound<'_, PyAny>>>,
        popsize: usize,
        max_generations: usize,
        tol: f64,
        n_modes: usize,
        d_max: Option<Bound<'_, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        strategy: &str,
        mutation: Option<Bound<'_, PyAny>>,
        recombination: f64,
        threads: Option<usize>,
        precision: &str,
        use_index: bool,
        search: &str,
        keep: bool,
    ) -> PyResult<PyPendingBatch> {
        let py = slf.py();
        let job = slf.get().batch_job(
            py,
            ys,
            offsets,
            seeds,
            popsize,
            max_generations,
            tol,
            n_modes,
            d_max,
            fallback,
            k_nearest,
            max_samples,
            strategy,
            mutation,
            recombination,
            threads,
            precision,
            use_index,
            search,
            keep,
        )?;
        let (poe, step_ys, step_offsets, opts, threads) = (
            job.poe.clone(),
            job.ys.clone(),
            job.offsets.clone(),
            job.opts.clone(),
            job.threads,
        );
        let owner = slf.clone().unbind();
        PyPendingBatch::start(
            threads,
            move || batch_kept(&poe, &step_ys, &step_offsets, &opts),
            Box::new(move |py, results| owner.bind(py).get().finish_batch(&job, results)),
        )
    }

    /// Log score (sum of the experts' conditional log densities) of motions x (M, 6) -> (M,).
    #[pyo3(signature = (ys, offsets, x, *, d_max=None, fallback="nearest",
                        k_nearest=kde::DEFAULT_K_NEAREST, max_samples=Some(poe::DEFAULT_MAX_SAMPLES),
                        threads=None, use_index=true))]
    #[allow(clippy::too_many_arguments)]
    fn log_score<'py>(
        &self,
        py: Python<'py>,
        ys: Vec<AnyArray>,
        offsets: AnyArray,
        x: AnyArray,
        d_max: Option<Bound<'py, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        threads: Option<usize>,
        use_index: bool,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (ys, offsets) = self.read_step(ys, offsets)?;
        let xr = read_rows(&x, "x", Some(6), true)?;
        let cond = PyCondOptions::read(
            d_max.as_ref(),
            Some(self.experts.len()),
            fallback,
            k_nearest,
            max_samples,
            use_index,
        )?
        .inner;
        let xs: Vec<se3::Motion> = xr
            .data
            .chunks_exact(6)
            .map(|c| std::array::from_fn(|j| c[j]))
            .collect();
        let kdes = self.kdes(py);
        if let Some(prep) = self.find_kept(&kdes, &ys, &offsets, &cond) {
            let out = py.detach(|| with_threads_inline(threads, true, || prep.log_score(&xs)))?;
            return Ok(out.into_pyarray(py));
        }
        let poe = self.product(kdes)?;
        let out = py
            .detach(|| {
                with_threads_inline(threads, use_index, || {
                    poe.log_score(&ys, &offsets, &xs, &cond)
                })
            })?
            .map_err(poe_err)?;
        Ok(out.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!("ProductOfExperts(n_experts={})", self.experts.len())
    }
}
