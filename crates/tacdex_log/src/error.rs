//! Typed errors of the logs. `Config`/`Input` are the caller's to fix (Python `ValueError`),
//! `Io` and `Mcap` (the MCAP writer or reader, the writer thread) are I/O failures
//! (`OSError`); what the sensors' side raises (a port, the emulator, a hand's `[driver]`
//! table) comes whole as `Sensor`. crates/tacdex_py/src/errors.rs does that mapping.
use paxini_protocol::PaxiniError;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum LogError {
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Input(String),
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    #[error("mcap: {0}")]
    Mcap(String),
    #[error(transparent)]
    Sensor(#[from] PaxiniError),
}

impl LogError {
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        LogError::Io { context: context.into(), source }
    }
}

impl From<mcap::McapError> for LogError {
    fn from(e: mcap::McapError) -> Self {
        LogError::Mcap(e.to_string())
    }
}

pub type Result<T> = std::result::Result<T, LogError>;
