//! The one place where errors become Python exceptions. Every Rust error type that crosses
//! into Python (`TactileError` from the core, `PaxiniError` from the sensors' protocol,
//! `LogError` from the logs) implements
//! [`ToPyErr`], and the bindings convert with `.map_err(to_py)`; the bindings' own checks of
//! their arguments raise through [`value_error`]. The mapping, as DESIGN.md's conventions
//! state it:
//!
//! - a missing file is `FileNotFoundError`, a refused one `PermissionError`, a directory
//!   where a file belongs `IsADirectoryError`; other I/O and serial-port problems `OSError`;
//! - a request too large for the memory there is `MemoryError` (never an abort of the
//!   interpreter);
//! - everything else the caller can fix (a bad shape, value, name or file content) is
//!   `ValueError`.
use std::io::ErrorKind;

use paxini_protocol::PaxiniError;
use pyo3::exceptions::{PyFileNotFoundError, PyIsADirectoryError, PyMemoryError, PyOSError, PyPermissionError, PyValueError};
use pyo3::PyErr;
use tacdex_log::LogError;
use tactile_core::TactileError;

/// A Rust error that can reach Python.
pub trait ToPyErr {
    fn to_py_err(self) -> PyErr;
}

/// For `.map_err(to_py)` on any error type above.
pub fn to_py(err: impl ToPyErr) -> PyErr {
    err.to_py_err()
}

impl ToPyErr for TactileError {
    fn to_py_err(self) -> PyErr {
        match &self {
            TactileError::Io { source, .. } => io_error(source.kind(), self.to_string()),
            TactileError::OutOfMemory { .. } => PyMemoryError::new_err(self.to_string()),
            _ => PyValueError::new_err(self.to_string()),
        }
    }
}

impl ToPyErr for PaxiniError {
    fn to_py_err(self) -> PyErr {
        match &self {
            PaxiniError::Config(_) | PaxiniError::Input(_) => PyValueError::new_err(self.to_string()),
            PaxiniError::Io { source, .. } => io_error(source.kind(), self.to_string()),
            PaxiniError::Port { .. } => PyOSError::new_err(self.to_string()),
        }
    }
}

impl ToPyErr for LogError {
    fn to_py_err(self) -> PyErr {
        match self {
            LogError::Sensor(e) => e.to_py_err(),
            LogError::Config(_) | LogError::Input(_) => PyValueError::new_err(self.to_string()),
            LogError::Io { ref source, .. } => io_error(source.kind(), self.to_string()),
            LogError::Mcap(_) => PyOSError::new_err(self.to_string()),
        }
    }
}

/// The OSError subclass Python itself would raise for this kind of failure, so that callers
/// can catch `FileNotFoundError` as they would from `open()`. The message is the Rust one,
/// which names the file and what was being done with it.
fn io_error(kind: ErrorKind, message: String) -> PyErr {
    match kind {
        ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
        ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
        ErrorKind::IsADirectory => PyIsADirectoryError::new_err(message),
        _ => PyOSError::new_err(message),
    }
}

/// A bad argument, found by the bindings' own checks: ValueError with `message`, which names
/// the argument and what it must be.
pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// MemoryError unless `bytes` (None: more than a 64-bit size) can be had. Called before
/// inputs are copied, so a huge request fails before anything large is allocated.
pub fn ensure_memory(what: &str, bytes: Option<u64>) -> pyo3::PyResult<()> {
    tactile_core::alloc::ensure(what, bytes).map_err(to_py)
}
