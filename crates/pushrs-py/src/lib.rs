//! PyO3 bindings for pushrs: argument checks, array conversion, GIL release, error mapping.
//!
//! Every argument is checked here before Rust computes (shape, NaN/inf, unit quaternions, ...)
//! and a bad one raises `ValueError` naming it; domain failures raise `PushrsError`. Nothing in
//! this crate unwraps: a panic would reach Python as `PanicException`.
//!
//! One module per domain: `args` (argument readers, size ceilings, thread pools), `errors`,
//! `se3`, `kde`, `de`, `options` (a step's options as objects), `poe` and `prediction`, `rollout`
//! and `step_features`; this file only registers them.

mod args;
mod de;
mod errors;
mod kde;
mod options;
mod poe;
mod prediction;
mod rollout;
mod se3;
mod step_features;

#[cfg(test)]
mod panic_tests;

use pyo3::prelude::*;

/// The allocator of everything this extension's Rust code allocates (Python's and NumPy's own
/// objects keep theirs; an array made from a Rust buffer frees it through Rust). A step makes
/// and frees a hundred or so buffers, and glibc's malloc spent 4% of a step on them at N = 1e5
/// (and a fifth of a step on a small memory), largely merging freed chunks before the larger
/// requests; mimalloc's size-class pages do not: a step 0.93-0.96x in interleaved A/B runs, the
/// same bits. `local_dynamic_tls`, as its authors advise for a library loaded with `dlopen`
/// (a Python extension), costs nothing measurable here.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("PushrsError", m.py().get_type::<errors::PushrsError>())?;
    m.add("MIN_BANDWIDTH", ::kde::MIN_BANDWIDTH)?;
    m.add("DEFAULT_D_MAX", ::kde::DEFAULT_D_MAX)?;
    m.add("DEFAULT_K_NEAREST", ::kde::DEFAULT_K_NEAREST)?;
    m.add("DEFAULT_TOL", ::poe::DEFAULT_TOL)?;
    m.add("DEFAULT_MAX_SAMPLES", ::poe::DEFAULT_MAX_SAMPLES)?;
    m.add("REST_TRANSLATION", ::poe::REST_TRANSLATION)?;
    m.add("REST_ROTATION", ::poe::REST_ROTATION)?;
    m.add("QUAT_NORM_TOL", ::se3::QUAT_NORM_TOL)?;
    m.add("MAX_ROTATION_NORM", ::se3::MAX_ROTATION_NORM)?;
    m.add("MAX_POPSIZE", args::MAX_POPSIZE)?;
    m.add("MAX_GENERATIONS", args::MAX_GENERATIONS)?;
    m.add("MAX_MODES", args::MAX_MODES)?;
    m.add("MAX_K_NEAREST", args::MAX_K_NEAREST)?;
    m.add("MAX_THREADS", args::MAX_THREADS)?;
    m.add("MAX_OUTPUT_BYTES", args::MAX_OUTPUT_BYTES)?;
    m.add_class::<kde::PyKde>()?;
    m.add_class::<kde::PyConditional>()?;
    m.add_class::<de::PyDeResult>()?;
    m.add_class::<poe::PyPoe>()?;
    m.add_class::<prediction::PyPrediction>()?;
    m.add_class::<poe::PyPendingBatch>()?;
    m.add_class::<poe::PyStep>()?;
    m.add_class::<options::PyCondOptions>()?;
    m.add_class::<options::PyNewton>()?;
    m.add_class::<options::PyDe>()?;
    m.add_class::<rollout::PyRolloutConfig>()?;
    m.add_function(wrap_pyfunction!(de::differential_evolution, m)?)?;
    for f in [
        wrap_pyfunction!(se3::se3_exp, m)?,
        wrap_pyfunction!(se3::se3_log, m)?,
        wrap_pyfunction!(se3::se3_compose, m)?,
        wrap_pyfunction!(se3::se3_inverse, m)?,
        wrap_pyfunction!(se3::se3_relative, m)?,
        wrap_pyfunction!(se3::se3_express, m)?,
        wrap_pyfunction!(se3::se3_transform_points, m)?,
        wrap_pyfunction!(step_features::step_features, m)?,
        wrap_pyfunction!(rollout::rollouts, m)?,
        wrap_pyfunction!(rollout::box_proximity, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}
