//! Typed errors. `Config`/`Input` are the caller's to fix (Python `ValueError`), the rest are
//! I/O and port failures (`OSError`); crates/tacdex_py/src/errors.rs does that mapping.
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DriverError {
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Input(String),
    #[error("serial port {path}: {msg}")]
    Port { path: String, msg: String },
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    #[error("mcap: {0}")]
    Mcap(String),
}

impl DriverError {
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        DriverError::Io { context: context.into(), source }
    }
}

impl From<mcap::McapError> for DriverError {
    fn from(e: mcap::McapError) -> Self {
        DriverError::Mcap(e.to_string())
    }
}

pub type Result<T> = std::result::Result<T, DriverError>;
