//! PaXini tactile sensors on the wire: protocol decoders (GEN2 stream, GEN3
//! request/response) that resync on bad bytes, serial port readers that keep the port open
//! and survive a pulled cable, the driver wiring of a hand description, and a pty emulator
//! with fault injection. No logging here: the MCAP recorder and the `tacdex-log` CLI are the
//! `tacdex_log` crate's, built on this one.
pub mod emulator;
pub mod error;
pub mod gen2;
pub mod gen3;
pub mod hand;
pub mod port;
pub mod util;

pub use error::{PaxiniError, Result};
