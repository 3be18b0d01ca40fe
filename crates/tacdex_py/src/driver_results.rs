//! What the driver bindings return: frozen classes with typed, read-only attributes and a
//! `__repr__` that lists them, in place of dicts (`block.counts`, not `block["counts"]`).
//! The blocks' counts are int16 (taxels, 3) arrays that cannot be written to either.
//!
//! - `Gen2Block`: a block from `Gen2Decoder.push/flush/reset`;
//! - `StampedBlock`: a block with its port and arrival stamps, from `PortReader.read`
//!   (constructible, for stand-ins of the reader);
//! - `Gen2Stats`, `Gen3Stats`, `PortStats`: the decoders' and a port's counters;
//! - `RecorderSummary`: what `Recorder.close` wrote;
//! - `HandWiring`: `Hand.wiring`, the description's `[driver]` table.
use std::collections::BTreeMap;

use numpy::PyArray1;
use numpy::PyArrayMethods;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use paxini_protocol::gen2::{Gen2Block, Gen2Stats, Part};
use paxini_protocol::gen3::Gen3Stats;
use paxini_protocol::hand::HandWiring;
use paxini_protocol::port::{PortStats, StampedBlock};
use tacdex_log::recorder::RecorderSummary;

use crate::errors::value_error;

/// `Name(field=repr(field), ...)` of a record, its fields in `fields`' order.
fn record_repr(obj: &Bound<'_, PyAny>, fields: &[&str]) -> PyResult<String> {
    let mut parts = Vec::with_capacity(fields.len());
    for f in fields {
        parts.push(format!("{f}={}", obj.getattr(*f)?.repr()?));
    }
    Ok(format!("{}({})", obj.get_type().name()?, parts.join(", ")))
}

/// Taxel-major x, y, z counts as a read-only int16 (taxels, 3) array.
pub fn frozen_counts(py: Python<'_>, flat: Vec<i16>) -> PyResult<Py<PyAny>> {
    let n = flat.len() / 3;
    let a = PyArray1::from_vec(py, flat).reshape([n, 3])?.into_any();
    a.call_method1("setflags", (false,))?;
    Ok(a.unbind())
}

/// One valid GEN2 block, as the decoder cut it from the stream.
#[pyclass(name = "Gen2Block", module = "tacdex_core", frozen, get_all)]
pub struct PyGen2Block {
    /// "tip" or "pulp".
    part: &'static str,
    /// 0: the port's first finger (0xEE), 1: its second (0xFF).
    group: u8,
    status: u8,
    /// int16 (15, 3) raw counts in layout order.
    counts: Py<PyAny>,
    /// The block's last two bytes, undecoded.
    trailer: Py<PyBytes>,
}

impl PyGen2Block {
    pub fn new(py: Python<'_>, b: &Gen2Block) -> PyResult<Self> {
        Ok(PyGen2Block {
            part: b.part.as_str(),
            group: b.group,
            status: b.status,
            counts: frozen_counts(py, b.counts.iter().flatten().copied().collect())?,
            trailer: PyBytes::new(py, &b.trailer).unbind(),
        })
    }
}

#[pymethods]
impl PyGen2Block {
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        record_repr(slf.as_any(), &["part", "group", "status", "counts", "trailer"])
    }
}

/// A block from a serial port with its arrival stamps: `port` (the reader's index), `seq`
/// (per port, from 0), `mono_ns` (CLOCK_MONOTONIC when the read that completed it returned)
/// and `wall_ns` (ns since the Unix epoch). `StampedBlock(part, group, counts, mono_ns, ...)`
/// makes one (stand-ins of `PortReader` in tests).
#[pyclass(name = "StampedBlock", module = "tacdex_core", frozen, get_all)]
pub struct PyStampedBlock {
    port: usize,
    seq: u64,
    mono_ns: u64,
    wall_ns: u64,
    part: &'static str,
    group: u8,
    status: u8,
    /// int16 (taxels, 3) raw counts (GEN2: 15 taxels in layout order).
    counts: Py<PyAny>,
    trailer: Py<PyBytes>,
}

impl PyStampedBlock {
    pub fn from_port(py: Python<'_>, port: usize, b: StampedBlock) -> PyResult<Self> {
        Ok(PyStampedBlock {
            port,
            seq: b.seq,
            mono_ns: b.mono_ns,
            wall_ns: b.wall_ns,
            part: b.part.as_str(),
            group: b.group,
            status: b.status,
            counts: frozen_counts(py, b.counts)?,
            trailer: PyBytes::new(py, &b.trailer).unbind(),
        })
    }
}

#[pymethods]
impl PyStampedBlock {
    #[new]
    #[pyo3(signature = (part, group, counts, mono_ns, wall_ns=0, seq=0, port=0, status=1, trailer=Vec::new()))]
    #[pyo3(text_signature = "(part, group, counts, mono_ns, wall_ns=0, seq=0, port=0, status=1, trailer=b'')")]
    #[allow(clippy::too_many_arguments)] // Python keywords, each with its default
    fn py_new(
        py: Python<'_>,
        part: &str,
        group: u8,
        counts: &Bound<'_, PyAny>,
        mono_ns: u64,
        wall_ns: u64,
        seq: u64,
        port: usize,
        status: u8,
        trailer: Vec<u8>,
    ) -> PyResult<Self> {
        let part = match part {
            "tip" => Part::Tip,
            "pulp" => Part::Pulp,
            _ => return Err(value_error(format!("part must be 'tip' or 'pulp', got '{part}'"))),
        };
        if group > 1 {
            return Err(value_error(format!("group must be 0 or 1, got {group}")));
        }
        let (flat, shape) = crate::driver::int_counts(counts)?;
        if shape.len() != 2 || shape[1] != 3 {
            return Err(value_error(format!("counts must have shape (taxels, 3), got {shape:?}")));
        }
        let block = StampedBlock { seq, mono_ns, wall_ns, part, group, status, counts: flat, trailer };
        Self::from_port(py, port, block)
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        record_repr(slf.as_any(), &["port", "seq", "mono_ns", "wall_ns", "part", "group", "status", "counts", "trailer"])
    }
}

/// A frozen class of the u64 counters of the Rust stats struct `$src`, copied field by
/// field: equal when its counters are, its repr listing them.
macro_rules! counters_class {
    ($(#[$doc:meta])* $py:ident, $name:literal, $src:ty, [$($field:ident),+ $(,)?]) => {
        $(#[$doc])*
        #[pyclass(name = $name, module = "tacdex_core", frozen, get_all, eq)]
        #[derive(Clone, PartialEq)]
        pub struct $py {
            $($field: u64),+
        }

        impl From<&$src> for $py {
            fn from(s: &$src) -> Self {
                $py { $($field: s.$field),+ }
            }
        }

        #[pymethods]
        impl $py {
            fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
                record_repr(slf.as_any(), &[$(stringify!($field)),+])
            }
        }
    };
}

counters_class!(
    /// A GEN2 decoder's counters, cumulative since it was made: bytes that belonged to no
    /// block (`bytes_skipped`), losses of sync (`resyncs`), complete blocks whose status
    /// byte was not 0x01 (`invalid_status`), blocks cut short (`bad_length`).
    PyGen2Stats, "Gen2Stats", Gen2Stats, [bytes_in, blocks_ok, bytes_skipped, resyncs, invalid_status, bad_length]
);

counters_class!(
    /// A GEN3 parser's counters, cumulative since it was made.
    PyGen3Stats, "Gen3Stats", Gen3Stats, [bytes_in, responses_ok, bytes_skipped, resyncs, bad_checksum, bad_length]
);

/// One port's counters: blocks and bytes read, reconnects and disconnects, read errors,
/// its decoder's (`gen2`, or `gen3` and `gen3_timeouts` for polled modules).
#[pyclass(name = "PortStats", module = "tacdex_core", frozen, get_all)]
pub struct PyPortStats {
    path: String,
    blocks: u64,
    bytes: u64,
    reconnects: u64,
    disconnects: u64,
    read_errors: u64,
    gen2: Py<PyGen2Stats>,
    gen3: Py<PyGen3Stats>,
    gen3_timeouts: u64,
}

impl PyPortStats {
    pub fn new(py: Python<'_>, s: &PortStats) -> PyResult<Self> {
        Ok(PyPortStats {
            path: s.path.clone(),
            blocks: s.blocks,
            bytes: s.bytes,
            reconnects: s.reconnects,
            disconnects: s.disconnects,
            read_errors: s.read_errors,
            gen2: Py::new(py, PyGen2Stats::from(&s.gen2))?,
            gen3: Py::new(py, PyGen3Stats::from(&s.gen3))?,
            gen3_timeouts: s.gen3_timeouts,
        })
    }
}

#[pymethods]
impl PyPortStats {
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let fields = ["path", "blocks", "bytes", "reconnects", "disconnects", "read_errors", "gen2", "gen3", "gen3_timeouts"];
        record_repr(slf.as_any(), &fields)
    }
}

/// What a closed `Recorder` wrote: its `files` (more than one when split), `messages` in
/// all and `per_topic`, the first and last log times (ns since the Unix epoch; None when
/// nothing was written), and the messages `dropped` after an `error`.
#[pyclass(name = "RecorderSummary", module = "tacdex_core", frozen, get_all)]
pub struct PyRecorderSummary {
    files: Vec<String>,
    messages: u64,
    per_topic: BTreeMap<String, u64>,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
    dropped: u64,
    error: Option<String>,
}

impl From<RecorderSummary> for PyRecorderSummary {
    fn from(s: RecorderSummary) -> Self {
        let RecorderSummary { files, messages, per_topic, first_ns, last_ns, dropped, error } = s;
        PyRecorderSummary { files, messages, per_topic, first_ns, last_ns, dropped, error }
    }
}

#[pymethods]
impl PyRecorderSummary {
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        record_repr(slf.as_any(), &["files", "messages", "per_topic", "first_ns", "last_ns", "dropped", "error"])
    }
}

/// The driver's wiring from a hand description's `[driver]` table, as tacdex-log reads it:
/// `profile` ("gen2" or "gen3"), `baud`, `ports` (GEN2: per port the sensor names of its
/// [first pulp, first tip, second pulp, second tip]) and `gen3` ((address, taxels) per
/// polled module).
#[pyclass(name = "HandWiring", module = "tacdex_core", frozen, get_all)]
pub struct PyHandWiring {
    profile: &'static str,
    baud: u32,
    ports: Vec<Vec<String>>,
    gen3: Vec<(u8, u16)>,
}

impl From<&HandWiring> for PyHandWiring {
    fn from(w: &HandWiring) -> Self {
        let names = &w.sensors;
        PyHandWiring {
            profile: w.profile.as_str(),
            baud: w.baud,
            ports: w.ports.iter().map(|p| p.iter().map(|&i| names[i].clone()).collect()).collect(),
            gen3: w.gen3.iter().map(|m| (m.address, m.taxels)).collect(),
        }
    }
}

#[pymethods]
impl PyHandWiring {
    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        record_repr(slf.as_any(), &["profile", "baud", "ports", "gen3"])
    }
}

/// The record classes, for the module (and its `__all__`).
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGen2Block>()?;
    m.add_class::<PyStampedBlock>()?;
    m.add_class::<PyGen2Stats>()?;
    m.add_class::<PyGen3Stats>()?;
    m.add_class::<PyPortStats>()?;
    m.add_class::<PyRecorderSummary>()?;
    m.add_class::<PyHandWiring>()?;
    Ok(())
}
