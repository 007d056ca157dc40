//! Binding of the `de_opt` crate: `differential_evolution` of a Python function, its result,
//! and the readers of DE's settings.

use crate::args::{
    check_at_most, check_count, read_rows, read_seed, AnyArray, MAX_GENERATIONS, MAX_POPSIZE,
};
use crate::errors::{de_err, value_err};
use de_opt::{DeError, DeOptions, Mutation, Strategy};
use numpy::IntoPyArray;
use pyo3::prelude::*;

pub(crate) fn read_mutation(m: &Bound<'_, PyAny>) -> PyResult<Mutation> {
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

pub(crate) fn read_strategy(s: &str) -> PyResult<Strategy> {
    Strategy::parse(s).map_err(|e| value_err(format!("strategy: {e}")))
}

/// Result of `differential_evolution`.
#[pyclass(name = "DEResult", module = "pushrs._core", frozen, get_all)]
pub(crate) struct PyDeResult {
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

pub(crate) fn read_bounds(bounds: &AnyArray) -> PyResult<Vec<(f64, f64)>> {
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
pub(crate) fn differential_evolution(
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
