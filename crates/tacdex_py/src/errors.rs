//! Rust errors as Python exceptions: I/O problems are OSError, everything else the
//! caller can fix is ValueError.
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::PyErr;
use tactile_core::TactileError;

pub fn to_py(err: TactileError) -> PyErr {
    match err {
        TactileError::Io { .. } => PyOSError::new_err(err.to_string()),
        _ => PyValueError::new_err(err.to_string()),
    }
}

pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
