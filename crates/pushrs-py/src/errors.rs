//! Error mapping: a bad argument is a `ValueError` naming it, a domain failure a `PushrsError`.

use de_opt::DeError;
use kde::KdeError;
use poe::PoeError;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

pyo3::create_exception!(
    _core,
    PushrsError,
    pyo3::exceptions::PyException,
    "Domain failure inside the pushrs core."
);

pub(crate) fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

pub(crate) fn kde_err(e: KdeError) -> PyErr {
    match e {
        KdeError::EmptyConditional => PushrsError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

pub(crate) fn de_err(e: DeError) -> PyErr {
    match e {
        DeError::Aborted => PushrsError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

pub(crate) fn poe_err(e: PoeError) -> PyErr {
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
