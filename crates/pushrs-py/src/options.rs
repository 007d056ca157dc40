//! A step's options as small frozen objects that wrap the `poe` crate's structs:
//! `CondOptions` (how each expert's conditional is built) and the searches with their own
//! settings, `Newton()` and `DE(...)`. Each is checked once, when it is made.

use crate::args::{
    check_at_most, check_count, check_max_samples, read_d_max, read_policy, MAX_GENERATIONS,
    MAX_POPSIZE,
};
use crate::de::{read_mutation, read_strategy};
use crate::errors::{poe_err, value_err};
use de_opt::Mutation;
use poe::{CondOptions, DMax, DeSettings, EmptyPolicy, NewtonSettings, Precision, SearchOptions};
use pyo3::prelude::*;

/// How each expert's conditional is built for a step: `d_max` (one float for every expert or one
/// per expert), the `fallback` of an expert with no sample within it ("nearest" with its
/// `k_nearest` samples, "skip" or "error"), the cap `max_samples` (None: all within `d_max`) and
/// whether the samples are chosen through the expert's k-d index (`use_index`).
#[pyclass(name = "CondOptions", module = "pushrs._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PyCondOptions {
    pub(crate) inner: CondOptions,
    /// As given, also under a fallback that does not read it.
    k_nearest: usize,
}

#[pymethods]
impl PyCondOptions {
    #[new]
    #[pyo3(signature = (d_max=None, fallback="nearest", k_nearest=kde::DEFAULT_K_NEAREST,
                        max_samples=Some(poe::DEFAULT_MAX_SAMPLES), use_index=true))]
    fn new(
        d_max: Option<Bound<'_, PyAny>>,
        fallback: &str,
        k_nearest: usize,
        max_samples: Option<usize>,
        use_index: bool,
    ) -> PyResult<Self> {
        let d_max = match &d_max {
            Some(d) => read_d_max(d, None)?,
            None => DMax::All(kde::DEFAULT_D_MAX),
        };
        check_max_samples(max_samples)?;
        Ok(Self {
            inner: CondOptions {
                d_max,
                fallback: read_policy(fallback, k_nearest)?,
                max_samples,
                use_index,
            },
            k_nearest,
        })
    }

    /// A float for every expert, or a list of one per expert.
    #[getter]
    fn d_max(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        Ok(match &self.inner.d_max {
            DMax::All(v) => v.into_pyobject(py)?.into_any().unbind(),
            DMax::PerExpert(v) => v.clone().into_pyobject(py)?.into_any().unbind(),
        })
    }

    #[getter]
    fn fallback(&self) -> &'static str {
        match self.inner.fallback {
            EmptyPolicy::Nearest(_) => "nearest",
            EmptyPolicy::Skip => "skip",
            EmptyPolicy::Error => "error",
        }
    }

    #[getter]
    fn k_nearest(&self) -> usize {
        self.k_nearest
    }

    #[getter]
    fn max_samples(&self) -> Option<usize> {
        self.inner.max_samples
    }

    #[getter]
    fn use_index(&self) -> bool {
        self.inner.use_index
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "CondOptions(d_max={}, fallback={:?}, k_nearest={}, max_samples={}, use_index={})",
            self.d_max(py)?.bind(py).repr()?,
            self.fallback(),
            self.k_nearest,
            self.inner
                .max_samples
                .map_or("None".to_string(), |m| m.to_string()),
            if self.inner.use_index {
                "True"
            } else {
                "False"
            }
        ))
    }
}

/// The multi-start Newton search (the default); its constants are the core's
/// (`poe::search::newton`), so it takes no settings.
#[pyclass(name = "Newton", module = "pushrs._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PyNewton;

#[pymethods]
impl PyNewton {
    #[new]
    fn new() -> Self {
        Self
    }

    fn __repr__(&self) -> &'static str {
        "Newton()"
    }
}

/// Differential evolution over the box of the selected samples (the paper's search): its
/// population, generations, tolerance on the std of the population's log scores, strategy,
/// mutation (a float F or a (min, max) dither), recombination and the arithmetic of its
/// objective ("f32" or "f64"; reported scores are always f64).
#[pyclass(name = "DE", module = "pushrs._core", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PyDe {
    pub(crate) inner: DeSettings,
}

#[pymethods]
impl PyDe {
    #[new]
    #[pyo3(signature = (popsize=90, max_generations=100, tol=poe::DEFAULT_TOL,
                        strategy="rand1bin", mutation=None, recombination=0.7, precision="f32"))]
    fn new(
        popsize: usize,
        max_generations: usize,
        tol: f64,
        strategy: &str,
        mutation: Option<Bound<'_, PyAny>>,
        recombination: f64,
        precision: &str,
    ) -> PyResult<Self> {
        let precision = Precision::parse(precision).map_err(|e| value_err(e.to_string()))?;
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
        let inner = DeSettings {
            popsize,
            max_generations,
            tol,
            strategy,
            mutation: match &mutation {
                Some(m) => read_mutation(m)?,
                None => Mutation::Dither(0.5, 1.0),
            },
            recombination,
            precision,
            ..DeSettings::default()
        };
        poe::search::de::check_options(&inner).map_err(poe_err)?;
        Ok(Self { inner })
    }

    #[getter]
    fn popsize(&self) -> usize {
        self.inner.popsize
    }

    #[getter]
    fn max_generations(&self) -> usize {
        self.inner.max_generations
    }

    #[getter]
    fn tol(&self) -> f64 {
        self.inner.tol
    }

    #[getter]
    fn strategy(&self) -> &'static str {
        self.inner.strategy.name()
    }

    /// A float F, or a (min, max) tuple for dither.
    #[getter]
    fn mutation(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        Ok(match self.inner.mutation {
            Mutation::Constant(f) => f.into_pyobject(py)?.into_any().unbind(),
            Mutation::Dither(a, b) => (a, b).into_pyobject(py)?.into_any().unbind(),
        })
    }

    #[getter]
    fn recombination(&self) -> f64 {
        self.inner.recombination
    }

    #[getter]
    fn precision(&self) -> &'static str {
        match self.inner.precision {
            Precision::F32 => "f32",
            Precision::F64 => "f64",
        }
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "DE(popsize={}, max_generations={}, tol={}, strategy={:?}, mutation={}, \
             recombination={}, precision={:?})",
            self.inner.popsize,
            self.inner.max_generations,
            self.inner.tol,
            self.strategy(),
            self.mutation(py)?.bind(py).repr()?,
            self.inner.recombination,
            self.precision()
        ))
    }
}

/// `search`: a `Newton()` or a `DE(...)` (None: `Newton()`, the default).
pub(crate) fn read_search(search: Option<&Bound<'_, PyAny>>) -> PyResult<SearchOptions> {
    let Some(s) = search.filter(|s| !s.is_none()) else {
        return Ok(SearchOptions::Newton(NewtonSettings));
    };
    if let Ok(de) = s.cast::<PyDe>() {
        return Ok(SearchOptions::De(de.get().inner.clone()));
    }
    if s.cast::<PyNewton>().is_ok() {
        return Ok(SearchOptions::Newton(NewtonSettings));
    }
    Err(value_err(format!(
        "search: expected Newton() or DE(...), got {}",
        s.get_type().name()?
    )))
}

/// `cond`: a `CondOptions` (None: `CondOptions()`), its per-expert `d_max` checked against
/// `n_experts`.
pub(crate) fn read_cond(
    cond: Option<&Bound<'_, PyAny>>,
    n_experts: usize,
) -> PyResult<CondOptions> {
    let inner = match cond.filter(|c| !c.is_none()) {
        None => CondOptions::default(),
        Some(c) => match c.cast::<PyCondOptions>() {
            Ok(c) => c.get().inner.clone(),
            Err(_) => {
                return Err(value_err(format!(
                    "cond: expected CondOptions(...), got {}",
                    c.get_type().name()?
                )))
            }
        },
    };
    if let DMax::PerExpert(v) = &inner.d_max {
        if v.len() != n_experts {
            return Err(value_err(format!(
                "cond: d_max has {} values, expected {n_experts} (one per expert)",
                v.len()
            )));
        }
    }
    Ok(inner)
}
