//! PyO3 bindings for pushrs: argument checks, array conversion, GIL release, error mapping.
use pyo3::prelude::*;

pyo3::create_exception!(_core, PushrsError, pyo3::exceptions::PyException, "Domain failure inside the pushrs core.");

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("PushrsError", m.py().get_type::<PushrsError>())?;
    Ok(())
}
