//! Rust errors as Python exceptions: I/O problems are OSError, a request too large for
//! the memory there is MemoryError (never an abort of the interpreter), everything else
//! the caller can fix is ValueError.
use pyo3::exceptions::{PyMemoryError, PyOSError, PyValueError};
use pyo3::PyErr;
use tactile_core::TactileError;

pub fn to_py(err: TactileError) -> PyErr {
    match err {
        TactileError::Io { .. } => PyOSError::new_err(err.to_string()),
        TactileError::OutOfMemory { .. } => PyMemoryError::new_err(err.to_string()),
        _ => PyValueError::new_err(err.to_string()),
    }
}

pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// MemoryError unless `bytes` (None: more than a 64-bit size) can be had. Called before
/// inputs are copied, so a huge request fails before anything large is allocated.
pub fn ensure_memory(what: &str, bytes: Option<u64>) -> pyo3::PyResult<()> {
    tactile_core::alloc::ensure(what, bytes).map_err(to_py)
}
