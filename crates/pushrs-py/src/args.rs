//! Argument readers shared by every binding: arrays read and checked into rows, seeds, counts
//! and their ceilings, the conditionals' options, and the thread pools a call runs on.

use crate::errors::{value_err, PushrsError};
use nalgebra::Isometry3;
use numpy::ndarray::Array2;
use numpy::{AllowTypeChange, IntoPyArray, PyArrayLikeDyn, PyUntypedArrayMethods};
use poe::{DMax, EmptyPolicy};
use pyo3::prelude::*;
use std::sync::{Arc, Mutex};

pub(crate) type AnyArray<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

// Ceilings on the size arguments that reach an allocation or a loop. Each is far above any use
// (the paper's predictor: popsize 90, 100 generations, 1 mode, 32 nearest) and far below what
// overflows a size computation or exhausts memory, so an absurd value is a ValueError naming it
// rather than an aborted process (a failed allocation) or a panic (`capacity overflow`).

/// Largest differential-evolution population: 10^6 individuals of D values (48 MB at D = 6).
pub(crate) const MAX_POPSIZE: usize = 1_000_000;
/// Largest number of differential-evolution generations.
pub(crate) const MAX_GENERATIONS: usize = 10_000_000;
/// Largest number of modes asked of a prediction (each is a (6,) row; at most popsize exist).
pub(crate) const MAX_MODES: usize = MAX_POPSIZE;
/// Largest `k_nearest` of the "nearest" fallback (the selection holds k indices and distances).
pub(crate) const MAX_K_NEAREST: usize = 1 << 24;
/// Largest worker-thread count of a prediction's thread pool.
pub(crate) const MAX_THREADS: usize = 1024;
/// Largest array one call returns, in bytes (draws of `Conditional.sample`).
pub(crate) const MAX_OUTPUT_BYTES: usize = 1 << 32;

/// `value` if `1 <= value <= max`, else a ValueError naming `name`.
pub(crate) fn check_count(name: &str, value: usize, max: usize) -> PyResult<usize> {
    if value == 0 || value > max {
        return Err(value_err(format!(
            "{name}: expected an int in [1, {max}], got {value}"
        )));
    }
    Ok(value)
}

/// `value` if `value <= max`, else a ValueError naming `name`.
pub(crate) fn check_at_most(name: &str, value: usize, max: usize) -> PyResult<usize> {
    if value > max {
        return Err(value_err(format!(
            "{name}: expected an int in [0, {max}], got {value}"
        )));
    }
    Ok(value)
}

/// A checked row-major matrix read from an array argument.
pub(crate) struct Rows {
    pub(crate) data: Vec<f64>,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) one_d: bool,
}

pub(crate) fn shape_str(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// Reads `a` as (N, cols) or, if `allow_1d`, (cols,); `cols = None` accepts any width >= 1.
pub(crate) fn read_rows(
    a: &AnyArray,
    name: &str,
    cols: Option<usize>,
    allow_1d: bool,
) -> PyResult<Rows> {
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

pub(crate) fn read_vec(a: &AnyArray, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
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

pub(crate) fn to_poses(r: &Rows, name: &str) -> PyResult<Vec<Isometry3<f64>>> {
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

pub(crate) fn out_rows<'py>(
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

/// A seed from an int >= 0 or a `numpy.random.Generator` (one 63-bit draw).
pub(crate) fn read_seed(seed: &Bound<'_, PyAny>) -> PyResult<u64> {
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

pub(crate) fn read_dims(dims: &[i64], name: &str) -> PyResult<Vec<usize>> {
    dims.iter()
        .map(|&d| {
            usize::try_from(d)
                .map_err(|_| value_err(format!("{name}: expected indices >= 0, got {d}")))
        })
        .collect()
}

pub(crate) fn check_max_samples(max_samples: Option<usize>) -> PyResult<()> {
    if max_samples == Some(0) {
        return Err(value_err(
            "max_samples: expected None or an int >= 1, got 0",
        ));
    }
    Ok(())
}

/// `d_max`: one positive float for every expert, or a sequence of one per expert (of
/// `n_experts` values when given, else of any length >= 1, checked against the product later).
pub(crate) fn read_d_max(d_max: &Bound<'_, PyAny>, n_experts: Option<usize>) -> PyResult<DMax> {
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
    let count = n_experts.map_or(String::new(), |n| format!("{n} "));
    let Ok(vals) = d_max.extract::<Vec<f64>>() else {
        return Err(value_err(format!(
            "d_max: expected a float or a sequence of {count}floats (one per expert), got {}",
            d_max.get_type().name()?
        )));
    };
    if n_experts.map_or(vals.is_empty(), |n| vals.len() != n) {
        let want = n_experts.map_or("at least one value".to_string(), |n| format!("{n} values"));
        return Err(value_err(format!(
            "d_max: expected {want} (one per expert), got {}",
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
pub(crate) fn with_threads_inline<T: Send>(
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
pub(crate) fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> T + Send,
) -> PyResult<T> {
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

pub(crate) fn read_policy(fallback: &str, k_nearest: usize) -> PyResult<EmptyPolicy> {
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
