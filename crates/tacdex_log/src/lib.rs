//! tacdex's logs: the MCAP recorder whose writes never block (with an optional Foxglove view
//! of the taxels), `info` and `recover` for damaged files, and the `tacdex-log` CLI
//! ([`cli`]: record, emulate, info, recover). The sensors themselves (decoders, ports,
//! wiring, emulator) are the `paxini_protocol` crate's; the format is docs/log_format.md.
pub mod cli;
pub mod error;
pub mod foxglove;
pub mod mcapfile;
pub mod record;
pub mod recorder;
pub mod util;

pub use error::{LogError, Result};
