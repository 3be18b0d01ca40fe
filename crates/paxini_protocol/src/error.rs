//! Typed errors. `Config`/`Input` are the caller's to fix (Python `ValueError`), the rest are
//! I/O and port failures (`OSError`); crates/tacdex_py/src/errors.rs does that mapping.
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PaxiniError {
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Input(String),
    #[error("serial port {path}: {msg}")]
    Port { path: String, msg: String },
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
}

impl PaxiniError {
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        PaxiniError::Io { context: context.into(), source }
    }
}

pub type Result<T> = std::result::Result<T, PaxiniError>;
