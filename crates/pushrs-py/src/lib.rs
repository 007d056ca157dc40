//! PyO3 bindings for pushrs: argument checks, array conversion, GIL release, error mapping.
//!
//! Every argument is checked here before Rust computes (shape, NaN/inf, unit quaternions, ...)
//! and a bad one raises `ValueError` naming it; domain failures raise `PushrsError`. Nothing in
//! this crate unwraps: a panic would reach Python as `PanicException`.

use de_opt::{DeError, DeOptions, Mutation, Strategy};
use kde::{BandwidthRule, Conditional, Fallback, KdeError, KernelDensity};
use nalgebra::Isometry3;
use numpy::ndarray::Array2;
use numpy::{AllowTypeChange, IntoPyArray, PyArray1, PyArrayLikeDyn, PyUntypedArrayMethods};
use poe::{CondOptions, DMax, EmptyPolicy, PoeError, PredictOptions, ProductOfExperts};
use poe::{Prediction, Search, Timings};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyString;
use std::sync::{Arc, Mutex};

/// The allocator of everything this extension's Rust code allocates (Python's and NumPy's own
/// objects keep theirs; an array made from a Rust buffer frees it through Rust). A step makes
/// and frees a hundred or so buffers, and glibc's malloc spent 4% of a step on them at N = 1e5
/// (and a fifth of a step on a small memory), largely merging freed chunks before the larger
/// requests; mimalloc's size-class pages do not: a step 0.93-0.96x in interleaved A/B runs, the
/// same bits. `local_dynamic_tls`, as its authors advise for a library loaded with `dlopen`
/// (a Python extension), costs nothing measurable here.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

pyo3::create_exception!(
    _core,
    PushrsError,
    pyo3::exceptions::PyException,
    "Domain failure inside the pushrs core."
);

type AnyArray<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

// Ceilings on the size arguments that reach an allocation or a loop. Each is far above any use
// (the paper's predictor: popsize 90, 100 generations, 1 mode, 32 nearest) and far below what
// overflows a size computation or exhausts memory, so an absurd value is a ValueError naming it
// rather than an aborted process (a failed allocation) or a panic (`capacity overflow`).

/// Largest differential-evolution population: 10^6 individuals of D values (48 MB at D = 6).
const MAX_POPSIZE: usize = 1_000_000;
/// Largest number of differential-evolution generations.
const MAX_GENERATIONS: usize = 10_000_000;
/// Largest number of modes asked of a prediction (each is a (6,) row; at most popsize exist).
const MAX_MODES: usize = MAX_POPSIZE;
/// Largest `k_nearest` of the "nearest" fallback (the selection holds k indices and distances).
const MAX_K_NEAREST: usize = 1 << 24;
/// Largest worker-thread count of a prediction's thread pool.
const MAX_THREADS: usize = 1024;
/// Largest array one call returns, in bytes (draws of `Conditional.sample`).
const MAX_OUTPUT_BYTES: usize = 1 << 32;

/// `value` if `1 <= value <= max`, else a ValueError naming `name`.
fn check_count(name: &str, value: usize, max: usize) -> PyResult<usize> {
    if value == 0 || value > max {
        return Err(value_err(format!(
            "{name}: expected an int in [1, {max}], got {value}"
        )));
    }
    Ok(value)
}

/// `value` if `value <= max`, else a ValueError naming `name`.
fn check_at_most(name: &str, value: usize, max: usize) -> PyResult<usize> {
    if value > max {
        return Err(value_err(format!(
            "{name}: expected an int in [0, {max}], got {value}"
        )));
    }
    Ok(value)
}

/// A checked row-major matrix read from an array argument.
struct Rows {
    data: Vec<f64>,
    rows: usize,
    cols: usize,
    one_d: bool,
}

fn shape_str(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// Reads `a` as (N, cols) or, if `allow_1d`, (cols,); `cols = None` accepts any width >= 1.
fn read_rows(a: &AnyArray, name: &str, cols: Option<usize>, allow_1d: bool) -> PyResult<Rows> {
    let view = a.as_array();
    let shape = a.shape().to_vec();
    let want = match cols {
        Some(c) if allow_1d => format!("shape (N, {c}) or ({c},)"),
        Some(c) => format!("shape (N, {c})"),
        None if allow_1d => "a 1-D or 2-D array".to_string(),
        None => "a 2-D array".to_string(),
    };
    let (rows, width, one_d) = match shape.as_slice() {
        [n] if allow_1d => (1, *n, true),
        [r, c] => (*r, *c, false),
        _ => {
            return Err(value_err(format!(
                "{name}: expected {want}, got shape {}",
                shape_str(&shape)
            )))
        }
    };
    if cols.is_some_and(|c| c != width) || width == 0 {
        return Err(value_err(format!(
            "{name}: expected {want}, got shape {}",
            shape_str(&shape)
        )));
    }
    let data: Vec<f64> = view.iter().copied().collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(value_err(format!(
            "{name}: expected finite values, got {} at row {}, column {}",
            data[i],
            i / width,
            i % width
        )));
    }
    Ok(Rows {
        data,
        rows,
        cols: width,
        one_d,
    })
}

fn read_vec(a: &AnyArray, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
    let shape = a.shape().to_vec();
    let ok = shape.len() == 1 && len.is_none_or(|l| l == shape[0]);
    if !ok {
        let want = len.map_or("a 1-D array".to_string(), |l| format!("shape ({l},)"));
        return Err(value_err(format!(
            "{name}: expected {want}, got shape {}",
            shape_str(&shape)
        )));
    }
    let data: Vec<f64> = a.as_array().iter().copied().collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(value_err(format!(
            "{name}: expected finite values, got {} at index {i}",
            data[i]
        )));
    }
    Ok(data)
}

fn to_poses(r: &Rows, name: &str) -> PyResult<Vec<Isometry3<f64>>> {
    r.data
        .chunks_exact(7)
        .enumerate()
        .map(|(i, p)| {
            let mut a = [0.0; 7];
            a.copy_from_slice(p);
            se3::pose_to_iso(&a).map_err(|e| {
                if r.one_d {
                    value_err(format!("{name}: {e}"))
                } else {
                    value_err(format!("{name}[{i}]: {e}"))
                }
            })
        })
        .collect()
}

fn out_rows<'py>(
    py: Python<'py>,
    data: Vec<f64>,
    cols: usize,
    one_d: bool,
) -> PyResult<Bound<'py, PyAny>> {
    if one_d {
        return Ok(data.into_pyarray(py).into_any());
    }
    let rows = data.len() / cols.max(1);
    let arr = Array2::from_shape_vec((rows, cols), data)
        .map_err(|e| PushrsError::new_err(format!("internal shape error: {e}")))?;
    Ok(arr.into_pyarray(py).into_any())
}

fn kde_err(e: KdeError) -> PyErr {
    match e {
        KdeError::EmptyConditional => PushrsError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

fn de_err(e: DeError) -> PyErr {
    match e {
        DeError::Aborted => PushrsError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

fn poe_err(e: PoeError) -> PyErr {
    match e {
        PoeError::EmptyConditional { .. } | PoeError::AllExpertsEmpty => {
            PushrsError::new_err(e.to_string())
        }
        PoeError::Kde {
            source: KdeError::EmptyConditional,
            ..
        } => PushrsError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

/// A seed from an int >= 0 or a `numpy.random.Generator` (one 63-bit draw).
fn read_seed(seed: &Bound<'_, PyAny>) -> PyResult<u64> {
    if let Ok(s) = seed.extract::<i128>() {
        return u64::try_from(s)
            .map_err(|_| value_err(format!("seed: expected an int in [0, 2**64), got {s}")));
    }
    if seed.hasattr("integers")? {
        let v: i64 = seed.call_method1("integers", (0i64, i64::MAX))?.extract()?;
        return u64::try_from(v).map_err(|_| value_err("seed: generator returned a negative int"));
    }
    Err(value_err(format!(
        "seed: expected an int >= 0 or a numpy.random.Generator, got {}",
        seed.get_type().name()?
    )))
}

fn read_dims(dims: &[i64], name: &str) -> PyResult<Vec<usize>> {
    dims.iter()
        .map(|&d| {
            usize::try_from(d)
                .map_err(|_| value_err(format!("{name}: expected indices >= 0, got {d}")))
        })
        .collect()
}

fn read_mutation(m: &Bound<'_, PyAny>) -> PyResult<Mutation> {
    if let Ok(f) = m.extract::<f64>() {
        return Ok(Mutation::Constant(f));
    }
    if let Ok((a, b)) = m.extract::<(f64, f64)>() {
        return Ok(Mutation::Dither(a, b));
    }
    Err(value_err(
        "mutation: expected a float F or a (min, max) tuple for dither",
    ))
}

fn read_strategy(s: &str) -> PyResult<Strategy> {
    Strategy::parse(s).map_err(|e| value_err(format!("strategy: {e}")))
}

// ---------------------------------------------------------------------------------------------
// se3

fn map_motions<F>(
    py: Python<'_>,
    v: AnyArray,
    name: &str,
    cin: usize,
    cout: usize,
    f: F,
) -> PyResult<Py<PyAny>>
where
    F: Fn(&[f64]) -> PyResult<Vec<f64>> + Send + Sync,
{
    let r = read_rows(&v, name, Some(cin), true)?;
    let out = py.detach(|| -> PyResult<Vec<f64>> {
        let mut out = Vec::with_capacity(r.rows * cout);
        for row in r.data.chunks_exact(cin) {
            out.extend(f(row)?);
        }
        Ok(out)
    })?;
    Ok(out_rows(py, out, cout, r.one_d)?.unbind())
}

/// Motions (N, 6) [t, rotvec] -> poses (N, 7) [x, y, z, qw, qx, qy, qz].
#[pyfunction]
fn se3_exp(py: Python<'_>, v: AnyArray) -> PyResult<Py<PyAny>> {
    map_motions(py, v, "v", 6, 7, |m| {
        let mut a = [0.0; 6];
        a.copy_from_slice(m);
        let t = se3::try_exp(&a).map_err(|e| value_err(format!("v: {e}")))?;
        Ok(se3::iso_to_pose(&t).to_vec())
    })
}

/// Poses (N, 7) -> motions (N, 6) with |r| <= pi.
#[pyfunction]
fn se3_log(py: Python<'_>, p: AnyArray) -> PyResult<Py<PyAny>> {
    let r = read_rows(&p, "p", Some(7), true)?;
    let poses = to_poses(&r, "p")?;
    let out: Vec<f64> = py.detach(|| poses.iter().flat_map(se3::log).collect());
    Ok(out_rows(py, out, 6, r.one_d)?.unbind())
}

/// Pairs rows of two pose arrays, broadcasting a single row.
fn binary_poses<F>(
    py: Python<'_>,
    a: AnyArray,
    b: AnyArray,
    names: (&str, &str),
    f: F,
) -> PyResult<Py<PyAny>>
where
    F: Fn(&Isometry3<f64>, &Isometry3<f64>) -> Isometry3<f64> + Send + Sync,
{
    let ra = read_rows(&a, names.0, Some(7), true)?;
    let rb = read_rows(&b, names.1, Some(7), true)?;
    if ra.rows != rb.rows && ra.rows != 1 && rb.rows != 1 {
        return Err(value_err(format!(
            "{}, {}: expected the same number of rows or one row, got {} and {}",
            names.0, names.1, ra.rows, rb.rows
        )));
    }
    let pa = to_poses(&ra, names.0)?;
    let pb = to_poses(&rb, names.1)?;
    let n = ra.rows.max(rb.rows);
    let out: Vec<f64> = py.detach(|| {
        (0..n)
            .flat_map(|i| {
                let x = &pa[if pa.len() == 1 { 0 } else { i }];
                let y = &pb[if pb.len() == 1 { 0 } else { i }];
                se3::iso_to_pose(&f(x, y))
            })
            .collect()
    });
    Ok(out_rows(py, out, 7, ra.one_d && rb.one_d)?.unbind())
}

/// Composition a b of poses (N, 7).
#[pyfunction]
fn se3_compose(py: Python<'_>, a: AnyArray, b: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, a, b, ("a", "b"), se3::compose)
}

/// Relative transform a^-1 b of poses (N, 7).
#[pyfunction]
fn se3_relative(py: Python<'_>, a: AnyArray, b: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, a, b, ("a", "b"), se3::relative)
}

/// Re-expresses motion poses m in frame l: l^-1 m l.
#[pyfunction]
fn se3_express(py: Python<'_>, m: AnyArray, l: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, m, l, ("m", "l"), se3::express)
}

/// Inverse of poses (N, 7).
#[pyfunction]
fn se3_inverse(py: Python<'_>, a: AnyArray) -> PyResult<Py<PyAny>> {
    let r = read_rows(&a, "a", Some(7), true)?;
    let poses = to_poses(&r, "a")?;
    let out: Vec<f64> = py.detach(|| {
        poses
            .iter()
            .flat_map(|p| se3::iso_to_pose(&se3::inverse(p)))
            .collect()
    });
    Ok(out_rows(py, out, 7, r.one_d)?.unbind())
}

/// Applies one pose (7,) to points (M, 3): R p + t.
#[pyfunction]
fn se3_transform_points(py: Python<'_>, pose: AnyArray, pts: AnyArray) -> PyResult<Py<PyAny>> {
    let pv = read_vec(&pose, "pose", Some(7))?;
    let pr = Rows {
        data: pv,
        rows: 1,
        cols: 7,
        one_d: true,
    };
    let t = to_poses(&pr, "pose")?;
    let pts = read_rows(&pts, "pts", Some(3), true)?;
    let t0 = t[0];
    let out: Vec<f64> = py.detach(|| {
        pts.data
            .chunks_exact(3)
            .flat_map(|p| se3::transform_point(&t0, &[p[0], p[1], p[2]]))
            .collect()
    });
    Ok(out_rows(py, out, 3, pts.one_d)?.unbind())
}

// ---------------------------------------------------------------------------------------------
// kde

/// Kernel density over joint samples (N, D) with diagonal Gaussian kernels.
#[pyclass(name = "KernelDensity", module = "pushrs._core")]
struct PyKde {
    inner: Arc<KernelDensity>,
}

fn read_bandwidth(bw: Option<&Bound<'_, PyAny>>) -> PyResult<BandwidthRule> {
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
struct PyConditional {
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

// ---------------------------------------------------------------------------------------------
// differential evolution

/// Result of `differential_evolution`.
#[pyclass(name = "DEResult", module = "pushrs._core", frozen, get_all)]
struct PyDeResult {
    x: Py<PyAny>,
    fun: f64,
    nfev: usize,
    nit: usize,
    converged: bool,
}

#[pymethods]
impl PyDeResult {
    fn __repr__(&self) -> String {
        format!(
            "DEResult(fun={}, nfev={}, nit={}, converged={})",
            self.fun, self.nfev, self.nit, self.converged
        )
    }
}

fn read_bounds(bounds: &AnyArray) -> PyResult<Vec<(f64, f64)>> {
    let r = read_rows(bounds, "bounds", Some(2), false)?;
    if r.rows == 0 {
        return Err(value_err(
            "bounds: expected shape (D, 2) with D >= 1, got (0, 2)",
        ));
    }
    let b: Vec<(f64, f64)> = r.data.chunks_exact(2).map(|p| (p[0], p[1])).collect();
    if let Some(i) = b.iter().position(|(lo, hi)| lo > hi) {
        return Err(value_err(format!(
            "bounds: expected low <= high, got [{}, {}] in row {i}",
            b[i].0, b[i].1
        )));
    }
    Ok(b)
}

/// Minimises `func(x: (D,)) -> float` over `bounds` (D, 2) by differential evolution; `func` is
/// called serially with the GIL held.
#[pyfunction]
#[pyo3(signature = (func, bounds, *, popsize=None, max_generations=1000, tol=1e-8, seed=None,
                    strategy="rand1bin", init=None, mutation=None, recombination=0.7))]
#[allow(clippy::too_many_arguments)]
fn differential_evolution(
    py: Python<'_>,
    func: Bound<'_, PyAny>,
    bounds: AnyArray,
    popsize: Option<usize>,
    max_generations: usize,
    tol: f64,
    seed: Option<Bound<'_, PyAny>>,
    strategy: &str,
    init: Option<AnyArray>,
    mutation: Option<Bound<'_, PyAny>>,
    recombination: f64,
) -> PyResult<PyDeResult> {
    if !func.is_callable() {
        return Err(value_err("func: expected a callable f(x: (D,)) -> float"));
    }
    let b = read_bounds(&bounds)?;
    let d = b.len();
    let strategy = read_strategy(strategy)?;
    let popsize = popsize.unwrap_or_else(|| d.saturating_mul(15).max(strategy.min_popsize()));
    check_count("popsize", popsize, MAX_POPSIZE)?;
    check_at_most("max_generations", max_generations, MAX_GENERATIONS)?;
    if popsize < strategy.min_popsize() {
        return Err(value_err(format!(
            "popsize: strategy {} needs at least {} individuals, got {popsize}",
            strategy.name(),
            strategy.min_popsize()
        )));
    }
    let init = match &init {
        Some(a) => {
            let r = read_rows(a, "init", Some(d), false)?;
            if r.rows > popsize {
                return Err(value_err(format!(
                    "init: expected at most popsize = {popsize} rows, got {}",
                    r.rows
                )));
            }
            Some(r.data)
        }
        None => None,
    };
    let mutation = match &mutation {
        Some(m) => read_mutation(m)?,
        None => Mutation::Dither(0.5, 1.0),
    };
    let seed = match &seed {
        Some(s) => read_seed(s)?,
        None => 0,
    };
    let opts = DeOptions {
        popsize,
        max_generations,
        tol,
        seed,
        strategy,
        mutation,
        recombination,
        init,
    };
    let mut failure: Option<PyErr> = None;
    let res = de_opt::minimize_batch(
        |xs: &[f64], out: &mut [f64]| {
            for (x, o) in xs.chunks_exact(d).zip(out.iter_mut()) {
                let arr = x.to_vec().into_pyarray(py);
                match func.call1((arr,)).and_then(|v| v.extract::<f64>()) {
                    Ok(v) => *o = v,
                    Err(e) => {
                        failure = Some(e);
                        return Err(DeError::Aborted);
                    }
                }
            }
            Ok(())
        },
        &b,
        &opts,
    );
    let res = match (res, failure) {
        (_, Some(e)) => return Err(e),
        (r, None) => r.map_err(de_err)?,
    };
    Ok(PyDeResult {
        x: res.x.into_pyarray(py).into_any().unbind(),
        fun: res.fun,
        nfev: res.nfev,
        nit: res.nit,
        converged: res.converged,
    })
}

// ---------------------------------------------------------------------------------------------
// product of experts

/// Product of experts over 6-D motions; expert e is a KernelDensity over [y_e, z_e].
///
/// `local_linear` (a positive prior weight for every expert, a list of one weight or None per
/// expert, or None for the paper's local constant conditionals): the expert's conditional moves
/// its samples of a moving object along their weighted linear trend to the step's conditioning
/// vector, the trend's slopes under a prior worth that many effective samples per coefficient
/// (docs/predictor.md, "Local linear conditionals").
#[pyclass(name = "ProductOfExperts", module = "pushrs._core", frozen)]
struct PyPoe {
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
const KEPT_CALLS: usize = 2;

/// A step's conditionals kept by `predict(..., keep=True)`, with what made them: `log_score`
/// of the same step (the same experts, conditioning vectors, offsets and conditioning options)
/// scores with them instead of conditioning again (the same numbers).
struct Kept {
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

/// The data of a Prediction's array field, made into its NumPy array on first read: a step's
/// Python overhead was mostly the nine arrays made for every result, and most callers read one
/// or two (a rollout the motion). Read again, the field is the same array object.
struct LazyArray {
    data: ArrayData,
    cell: pyo3::sync::PyOnceLock<Py<PyAny>>,
}

/// What a [`LazyArray`] holds: f64 values (rows of `cols` when `Some`), integers or flags.
enum ArrayData {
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
struct PyPrediction {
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

fn check_max_samples(max_samples: Option<usize>) -> PyResult<()> {
    if max_samples == Some(0) {
        return Err(value_err(
            "max_samples: expected None or an int >= 1, got 0",
        ));
    }
    Ok(())
}

/// `d_max`: one positive float for every expert, or a sequence of one per expert.
fn read_d_max(d_max: &Bound<'_, PyAny>, n_experts: usize) -> PyResult<DMax> {
    let bad = |v: f64, what: &str| {
        value_err(format!(
            "d_max: expected a positive finite number{what}, got {v}"
        ))
    };
    if let Ok(v) = d_max.extract::<f64>() {
        if !(v.is_finite() && v > 0.0) {
            return Err(bad(v, ""));
        }
        return Ok(DMax::All(v));
    }
    let Ok(vals) = d_max.extract::<Vec<f64>>() else {
        return Err(value_err(format!(
            "d_max: expected a float or a sequence of {n_experts} floats (one per expert), got {}",
            d_max.get_type().name()?
        )));
    };
    if vals.len() != n_experts {
        return Err(value_err(format!(
            "d_max: expected {n_experts} values (one per expert), got {}",
            vals.len()
        )));
    }
    if let Some(i) = vals.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(bad(vals[i], &format!(" for expert {i}")));
    }
    Ok(DMax::PerExpert(vals))
}

/// Runs `f` on a rayon pool of `threads` threads (cached per count), or on the global pool;
/// with `inline` and one thread, on the calling thread instead ([`poe::par::serial`]: the same
/// result without handing the work to the pool's thread and back). `inline` is for work whose
/// every parallel loop is the `poe` crate's (a Newton step, a log score with the index).
fn with_threads_inline<T: Send>(
    threads: Option<usize>,
    inline: bool,
    f: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    if inline && threads == Some(1) {
        return Ok(poe::par::serial(f));
    }
    with_threads(threads, f)
}

/// Runs `f` on a rayon pool of `threads` threads (cached per count), or on the global pool.
fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    static POOLS: Mutex<Vec<(usize, Arc<rayon::ThreadPool>)>> = Mutex::new(Vec::new());
    let Some(n) = threads else {
        return Ok(f());
    };
    if n == 0 || n > MAX_THREADS {
        return Err(value_err(format!(
            "threads: expected None or an int in [1, {MAX_THREADS}], got {n}"
        )));
    }
    let pool = {
        let mut pools = POOLS
            .lock()
            .map_err(|_| PushrsError::new_err("thread-pool cache poisoned"))?;
        match pools.iter().find(|(k, _)| *k == n) {
            Some((_, p)) => p.clone(),
            None => {
                let p = Arc::new(
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(n)
                        .build()
                        .map_err(|e| PushrsError::new_err(format!("thread pool: {e}")))?,
                );
                pools.push((n, p.clone()));
                p
            }
        }
    };
    Ok(pool.install(f))
}

fn read_policy(fallback: &str, k_nearest: usize) -> PyResult<EmptyPolicy> {
    match fallback {
        "nearest" => Ok(EmptyPolicy::Nearest(check_count(
            "k_nearest",
            k_nearest,
            MAX_K_NEAREST,
        )?)),
        "skip" => Ok(EmptyPolicy::Skip),
        "error" => Ok(EmptyPolicy::Error),
        other => Err(value_err(format!(
            "fallback: expected \"nearest\", \"skip\" or \"error\", got {other:?}"
        ))),
    }
}

/// A Prediction for Python.
/// The checked options of a prediction, shared by `predict` and `predict_batch` (the seed
/// is the caller's).
#[allow(clippy::too_many_arguments)]
fn read_options(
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
    let precision = poe::Precision::parse(precision).map_err(|e| value_err(e.to_string()))?;
    let search = Search::parse(search).map_err(|e| value_err(e.to_string()))?;
    let d_max = match d_max {
        Some(d) => read_d_max(d, n_experts)?,
        None => DMax::All(kde::DEFAULT_D_MAX),
    };
    check_max_samples(max_samples)?;
    let strategy = read_strategy(strategy)?;
    if popsize < strategy.min_popsize() {
        return Err(value_err(format!(
            "popsize: strategy {} needs at least {} individuals, got {popsize}",
            strategy.name(),
            strategy.min_popsize()
        )));
    }
    check_count("popsize", popsize, MAX_POPSIZE)?;
    check_at_most("max_generations", max_generations, MAX_GENERATIONS)?;
    check_count("n_modes", n_modes, MAX_MODES)?;
    Ok(PredictOptions {
        popsize,
        max_generations,
        tol,
        n_modes,
        d_max,
        fallback: read_policy(fallback, k_nearest)?,
        max_samples,
        use_index,
        strategy,
        mutation: match mutation {
            Some(m) => read_mutation(m)?,
            None => Mutation::Dither(0.5, 1.0),
        },
        recombination,
        precision,
        search,
        ..PredictOptions::default()
    })
}

/// `local_linear` (or the retired `balloon`, `what`) of `ProductOfExperts(...)`: None, one
/// positive value for all `n` experts, or a list of `n` values or Nones (the product checks the
/// values' ranges).
fn read_per_expert(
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

fn py_prediction(p: Prediction, timings: Timings) -> PyPrediction {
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

/// One step's result in a batch: the prediction, its timings and its conditionals.
type BatchResults = Vec<Result<(Prediction, Timings, poe::Prepared), PoeError>>;

/// `predict_batch`'s checked inputs.
struct BatchJob {
    poe: ProductOfExperts,
    kdes: Vec<Arc<KernelDensity>>,
    ys: Vec<Vec<Vec<f64>>>,
    offsets: Vec<Vec<Isometry3<f64>>>,
    opts: Vec<PredictOptions>,
    threads: Option<usize>,
    keep: bool,
}

/// A batch started by `ProductOfExperts.predict_batch_start`.
#[pyclass(name = "PendingBatch", module = "pushrs._core", frozen)]
struct PyPendingBatch {
    poe: Py<PyPoe>,
    /// The job and its thread until `wait` takes them.
    #[allow(clippy::type_complexity)]
    state: Mutex<
        Option<(
            BatchJob,
            std::thread::JoinHandle<PyResult<Result<BatchResults, PoeError>>>,
        )>,
    >,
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
        let Some((job, handle)) = taken else {
            return Err(PushrsError::new_err(
                "PendingBatch.wait: already waited for (a batch gives its predictions once)",
            ));
        };
        let joined = py.detach(|| handle.join());
        let results = joined
            .map_err(|_| PushrsError::new_err("predict_batch_start: the batch's thread failed"))??
            .map_err(poe_err)?;
        self.poe.get().finish_batch(&job, results)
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

/// One step's checked inputs: the experts' conditioning vectors and frame offsets.
type Step = (Vec<Vec<f64>>, Vec<Isometry3<f64>>);

impl PyPoe {
    fn kdes(&self, py: Python<'_>) -> Vec<Arc<KernelDensity>> {
        self.experts
            .iter()
            .map(|e| e.borrow(py).inner.clone())
            .collect()
    }

    fn build(&self, py: Python<'_>) -> PyResult<ProductOfExperts> {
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
        let seeds: Vec<u64> = match &seeds {
            Some(v) if v.len() != k => {
                return Err(value_err(format!(
                    "seeds: expected {k} seeds (one per step), got {}",
                    v.len()
                )))
            }
            Some(v) => v.iter().map(read_seed).collect::<PyResult<_>>()?,
            None => (0..k as u64).collect(),
        };
        let base = read_options(
            e,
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
            if job.keep {
                kept.push(Kept {
                    kdes: job.kdes.iter().map(Arc::downgrade).collect(),
                    ys: job.ys[s].clone(),
                    offsets: job.offsets[s].clone(),
                    cond: job.opts[s].cond(),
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
    fn n_experts(&self) -> usize {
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
        let inline = opts.search == Search::Newton && opts.use_index;
        let (p, timings, prep) = py
            .detach(|| {
                with_threads_inline(threads, inline, || poe.predict_kept(&ys, &offsets, &opts))
            })?
            .map_err(poe_err)?;
        if keep {
            self.keep(vec![Kept {
                kdes: kdes.iter().map(Arc::downgrade).collect(),
                cond: opts.cond(),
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
                    poe.predict_batch_kept(step_ys, step_offsets, opts)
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
        let handle = std::thread::Builder::new()
            .name("pushrs-batch".into())
            .spawn(move || {
                with_threads(threads, || {
                    poe.predict_batch_kept(&step_ys, &step_offsets, &opts)
                })
            })
            .map_err(|e| PushrsError::new_err(format!("predict_batch_start: no thread: {e}")))?;
        Ok(PyPendingBatch {
            poe: slf.clone().unbind(),
            state: Mutex::new(Some((job, handle))),
        })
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
        let d_max = match &d_max {
            Some(d) => read_d_max(d, self.experts.len())?,
            None => DMax::All(kde::DEFAULT_D_MAX),
        };
        check_max_samples(max_samples)?;
        let cond = CondOptions {
            d_max,
            fallback: read_policy(fallback, k_nearest)?,
            max_samples,
            use_index,
        };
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("PushrsError", m.py().get_type::<PushrsError>())?;
    m.add("MIN_BANDWIDTH", kde::MIN_BANDWIDTH)?;
    m.add("DEFAULT_D_MAX", kde::DEFAULT_D_MAX)?;
    m.add("DEFAULT_K_NEAREST", kde::DEFAULT_K_NEAREST)?;
    m.add("DEFAULT_TOL", poe::DEFAULT_TOL)?;
    m.add("DEFAULT_MAX_SAMPLES", poe::DEFAULT_MAX_SAMPLES)?;
    m.add("REST_TRANSLATION", poe::REST_TRANSLATION)?;
    m.add("REST_ROTATION", poe::REST_ROTATION)?;
    m.add("QUAT_NORM_TOL", se3::QUAT_NORM_TOL)?;
    m.add("MAX_ROTATION_NORM", se3::MAX_ROTATION_NORM)?;
    m.add("MAX_POPSIZE", MAX_POPSIZE)?;
    m.add("MAX_GENERATIONS", MAX_GENERATIONS)?;
    m.add("MAX_MODES", MAX_MODES)?;
    m.add("MAX_K_NEAREST", MAX_K_NEAREST)?;
    m.add("MAX_THREADS", MAX_THREADS)?;
    m.add("MAX_OUTPUT_BYTES", MAX_OUTPUT_BYTES)?;
    m.add_class::<PyKde>()?;
    m.add_class::<PyConditional>()?;
    m.add_class::<PyDeResult>()?;
    m.add_class::<PyPoe>()?;
    m.add_class::<PyPrediction>()?;
    m.add_class::<PyPendingBatch>()?;
    m.add_function(wrap_pyfunction!(differential_evolution, m)?)?;
    for f in [
        wrap_pyfunction!(se3_exp, m)?,
        wrap_pyfunction!(se3_log, m)?,
        wrap_pyfunction!(se3_compose, m)?,
        wrap_pyfunction!(se3_inverse, m)?,
        wrap_pyfunction!(se3_relative, m)?,
        wrap_pyfunction!(se3_express, m)?,
        wrap_pyfunction!(se3_transform_points, m)?,
        wrap_pyfunction!(step_features::step_features, m)?,
        wrap_pyfunction!(rollout::rollouts, m)?,
        wrap_pyfunction!(rollout::box_proximity, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}

mod rollout;
mod step_features;

#[cfg(test)]
mod panic_tests;
