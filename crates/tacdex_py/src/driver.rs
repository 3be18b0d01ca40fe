//! Python bindings for the sensors (paxini_protocol: `Gen2Decoder`, `Gen3Parser`,
//! `gen3_read_request`, `PortReader`, live blocks from a serial port) and the logs
//! (tacdex_log: `Recorder`, the MCAP writer whose writes never block, and `log_main`, the
//! `tacdex-log` CLI run in-process). Their results are the typed records of
//! [`crate::driver_results`].
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use numpy::{PyArray1, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyList};

use paxini_protocol::gen2::{self, Gen2Block, Part};
use paxini_protocol::gen3;
use paxini_protocol::hand::Profile;
use paxini_protocol::port::{PortConfig, PortEvent, PortReader as RsPortReader, StampedBlock};
use paxini_protocol::util::wall_ns;
use tacdex_log::foxglove::SceneOptions;
use tacdex_log::recorder::{ImageData, Msg, Recorder as RsRecorder, RecorderOptions, TactileMsg};

use crate::driver_results::{self, PyGen2Block, PyGen2Stats, PyGen3Stats, PyPortStats, PyRecorderSummary, PyStampedBlock};
use crate::errors::{to_py, value_error};
use crate::hand::PyHand;

const NAMES: [&str; 6] = ["Gen2Decoder", "Gen3Parser", "gen3_read_request", "PortReader", "Recorder", "log_main"];

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGen2Decoder>()?;
    m.add_class::<PyGen3Parser>()?;
    m.add_class::<PyPortReader>()?;
    m.add_class::<PyRecorder>()?;
    m.add_function(wrap_pyfunction!(gen3_read_request, m)?)?;
    m.add_function(wrap_pyfunction!(log_main, m)?)?;
    driver_results::register(m)?;
    let all = match m.getattr("__all__") {
        Ok(a) => a.downcast_into::<PyList>()?,
        Err(_) => {
            let l = PyList::empty(m.py());
            m.add("__all__", &l)?;
            l
        }
    };
    for n in NAMES {
        if !all.contains(n)? {
            all.append(n)?;
        }
    }
    Ok(())
}

fn counts_array<'py>(py: Python<'py>, flat: Vec<i16>) -> PyResult<Bound<'py, PyAny>> {
    let n = flat.len() / 3;
    Ok(PyArray1::from_vec(py, flat).reshape([n, 3])?.into_any())
}

/// Incremental GEN2 stream decoder.
///
/// `push(data)` returns the valid blocks completed by `data`, each a `Gen2Block` (part
/// "tip"|"pulp", group 0|1, status, counts int16 (15, 3), trailer bytes).
/// A complete block that has another header inside it is held back until two more bytes
/// arrive (or `flush()` says the line is idle): that is how a truncated block followed by a
/// new one costs only itself. Invalid blocks are counted in `stats()`, never returned.
#[pyclass(name = "Gen2Decoder", module = "tacdex_core")]
pub struct PyGen2Decoder {
    inner: gen2::Gen2Decoder,
    out: Vec<Gen2Block>,
}

impl PyGen2Decoder {
    fn drain<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let l = PyList::empty(py);
        for b in self.out.drain(..) {
            l.append(PyGen2Block::new(py, &b)?)?;
        }
        Ok(l)
    }
}

#[pymethods]
impl PyGen2Decoder {
    #[new]
    fn new() -> Self {
        PyGen2Decoder { inner: gen2::Gen2Decoder::new(), out: Vec::new() }
    }

    /// Push bytes (bytes, bytearray or memoryview); returns the blocks they complete.
    fn push<'py>(&mut self, py: Python<'py>, data: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyList>> {
        let bytes: Vec<u8> = if let Ok(b) = data.downcast::<PyBytes>() {
            b.as_bytes().to_vec()
        } else {
            data.extract::<Vec<u8>>().map_err(|_| {
                value_error(format!("push() needs bytes, bytearray or memoryview, got {}", crate::arrays::type_name(data)))
            })?
        };
        self.inner.push(&bytes, &mut self.out);
        self.drain(py)
    }

    /// The line is idle: decide a complete block held back for lookahead.
    fn flush<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        self.inner.flush(&mut self.out);
        self.drain(py)
    }

    /// End of stream: flush, then count an incomplete block as bad_length and drop it.
    fn reset<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        self.inner.reset(&mut self.out);
        self.drain(py)
    }

    /// Counters (a `Gen2Stats`): bytes_in, blocks_ok, bytes_skipped, resyncs, invalid_status, bad_length.
    fn stats(&self) -> PyGen2Stats {
        self.inner.stats().into()
    }

    /// Bytes held back (partial block or lookahead).
    fn pending(&self) -> usize {
        self.inner.pending_len()
    }
}

/// GEN3 response parser for responses of `taxels` taxels.
#[pyclass(name = "Gen3Parser", module = "tacdex_core")]
pub struct PyGen3Parser {
    inner: gen3::Gen3Parser,
}

#[pymethods]
impl PyGen3Parser {
    #[new]
    #[pyo3(signature = (taxels, trailing_lrc=false))]
    fn new(taxels: usize, trailing_lrc: bool) -> PyResult<Self> {
        if taxels == 0 || taxels > 21845 {
            return Err(value_error(format!("taxels must be in 1..=21845, got {taxels}")));
        }
        Ok(PyGen3Parser { inner: gen3::Gen3Parser::new(taxels, trailing_lrc) })
    }

    /// Push bytes; returns the completed responses' counts, each int16 (taxels, 3).
    fn push<'py>(&mut self, py: Python<'py>, data: Vec<u8>) -> PyResult<Bound<'py, PyList>> {
        let mut out = Vec::new();
        self.inner.push(&data, &mut out);
        let l = PyList::empty(py);
        for r in out {
            l.append(counts_array(py, r.counts.iter().flatten().copied().collect())?)?;
        }
        Ok(l)
    }

    /// Counters (a `Gen3Stats`): bytes_in, responses_ok, bytes_skipped, resyncs, bad_checksum, bad_length.
    fn stats(&self) -> PyGen3Stats {
        self.inner.stats().into()
    }
}

/// GEN3 distributed-force read request (with LRC) for module `address` with `taxels` taxels.
#[pyfunction]
fn gen3_read_request<'py>(py: Python<'py>, address: u8, taxels: u16) -> Bound<'py, PyBytes> {
    PyBytes::new(py, &gen3::distributed_force_request(address, taxels))
}

/// Live blocks from one serial port, read by a background thread that keeps the port open
/// and reconnects after a pulled cable. `read(timeout)` returns the blocks that arrived,
/// each a `StampedBlock` (port, seq, mono_ns, wall_ns, part, group, status, counts, trailer).
#[pyclass(name = "PortReader", module = "tacdex_core")]
pub struct PyPortReader {
    reader: Option<RsPortReader>,
    rx: Mutex<Receiver<PortEvent>>,
    events: Vec<(String, String)>,
}

#[pymethods]
impl PyPortReader {
    #[new]
    #[pyo3(signature = (path, profile="gen2", baud=None, index=0))]
    fn new(py: Python<'_>, path: String, profile: &str, baud: Option<u32>, index: usize) -> PyResult<Self> {
        let profile = Profile::parse(profile).map_err(to_py)?;
        let mut cfg = PortConfig::gen2(&path, index);
        cfg.profile = profile;
        cfg.baud = baud.unwrap_or(profile.default_baud());
        let (tx, rx) = mpsc::channel();
        let reader = py
            .allow_threads(|| RsPortReader::start(cfg, move |ev| {
                let _ = tx.send(ev);
            }))
            .map_err(to_py)?;
        Ok(PyPortReader { reader: Some(reader), rx: Mutex::new(rx), events: Vec::new() })
    }

    /// Wait up to `timeout` seconds for blocks; returns all that are available (maybe []).
    #[pyo3(signature = (timeout=1.0))]
    fn read<'py>(&mut self, py: Python<'py>, timeout: f64) -> PyResult<Bound<'py, PyList>> {
        if !(timeout >= 0.0 && timeout.is_finite()) {
            return Err(value_error(format!("timeout must be a finite number >= 0, got {timeout}")));
        }
        let rx = &self.rx;
        let mut got: Vec<PortEvent> = py.allow_threads(|| {
            let mut v = Vec::new();
            let Ok(rx) = rx.lock() else { return v };
            match rx.recv_timeout(Duration::from_secs_f64(timeout)) {
                Ok(e) => v.push(e),
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => return v,
            }
            while let Ok(e) = rx.try_recv() {
                v.push(e);
            }
            v
        });
        let l = PyList::empty(py);
        for e in got.drain(..) {
            match e {
                PortEvent::Blocks { port, blocks } => {
                    for b in blocks {
                        l.append(PyStampedBlock::from_port(py, port, b)?)?;
                    }
                }
                PortEvent::Status { kind, detail, .. } => self.events.push((kind.to_string(), detail)),
            }
        }
        Ok(l)
    }

    /// Port status changes seen so far: list of (kind, detail), kind in open/disconnect/reconnect.
    fn events(&self) -> Vec<(String, String)> {
        self.events.clone()
    }

    /// Counters (a `PortStats`: blocks, bytes, reconnects, the decoder's stats).
    fn stats(&self, py: Python<'_>) -> PyResult<PyPortStats> {
        let s = self.reader.as_ref().map(|r| r.stats()).unwrap_or_default();
        PyPortStats::new(py, &s)
    }

    fn close(&mut self, py: Python<'_>) {
        if let Some(mut r) = self.reader.take() {
            py.allow_threads(|| {
                r.stop();
            });
        }
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    fn __exit__(&mut self, py: Python<'_>, _a: PyObject, _b: PyObject, _c: PyObject) {
        self.close(py)
    }
}

fn t_or_now(t_ns: Option<i64>) -> PyResult<u64> {
    match t_ns {
        None => Ok(wall_ns()),
        Some(t) if t >= 0 => Ok(t as u64),
        Some(t) => Err(value_error(format!("t_ns must be >= 0 (ns since the Unix epoch), got {t}"))),
    }
}

/// Read an integer numpy array (any integer dtype) as i16 values plus its shape.
pub fn int_counts(a: &Bound<'_, PyAny>) -> PyResult<(Vec<i16>, Vec<usize>)> {
    let arr = a
        .downcast::<PyUntypedArray>()
        .map_err(|_| value_error("counts must be a numpy integer array of shape (taxels, 3)"))?;
    let kind = arr.dtype().kind();
    if kind != b'i' && kind != b'u' {
        return Err(value_error(format!("counts must have an integer dtype (raw sensor counts), got {}", arr.dtype())));
    }
    let shape = arr.shape().to_vec();
    let np = a.py().import("numpy")?;
    let flat = np.call_method1("ascontiguousarray", (a, "int64"))?.call_method0("ravel")?;
    let v: Vec<i64> = flat.extract()?;
    let mut out = Vec::with_capacity(v.len());
    for x in v {
        out.push(i16::try_from(x).map_err(|_| value_error(format!("count {x} does not fit in int16")))?);
    }
    Ok((out, shape))
}

fn finite(what: &str, v: &[f64], names: Option<&[String]>) -> PyResult<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        let label = names.and_then(|n| n.get(i)).map(|n| format!(" ('{n}')")).unwrap_or_default();
        return Err(value_error(format!("{what}[{i}]{label} is {} (must be finite)", v[i])));
    }
    Ok(())
}

/// MCAP recorder (format: docs/log_format.md). Every write copies its data and queues it
/// for a background thread, so it never blocks the caller's control loop on I/O.
///
/// `Recorder(path, sensor_names=None, metadata=None, chunk_ms=500, split_bytes=None,
/// split_seconds=None, sensor_taxels=None, foxglove_scene=None, scene_hz=30.0,
/// scene_full_scale=None)`; `sensor_names` (the hand description's order) is needed to
/// write a whole hand at once, `sensor_taxels` (`Hand.taxels_per_sensor`) for sensors of
/// other than 15 taxels. `foxglove_scene` (a `Hand`) also writes the taxels as a Foxglove
/// 3D scene, the hand's link frames and the net force, from the tactile and `/joint_states`
/// writes (docs/foxglove.md). Timestamps are ns since the Unix epoch (`t_ns=None`:
/// now). Use as a context manager or call `close()`, which returns a `RecorderSummary`.
#[pyclass(name = "Recorder", module = "tacdex_core")]
pub struct PyRecorder {
    inner: Option<RsRecorder>,
    sensors: Vec<Arc<str>>,
    /// Taxel count of each of `sensors` (`Hand.taxels_per_sensor`; GEN2's 15 by default).
    taxels: Vec<usize>,
    seqs: BTreeMap<String, u64>,
    /// Each depth camera's scale (m per unit), fixed by its first image.
    depth_scales: BTreeMap<String, f64>,
    path: PathBuf,
}

impl PyRecorder {
    fn rec(&self) -> PyResult<&RsRecorder> {
        self.inner.as_ref().ok_or_else(|| value_error(format!("recorder for {} is closed", self.path.display())))
    }
    fn send(&self, m: Msg) -> PyResult<()> {
        self.rec()?.send(m).map_err(to_py)
    }
    fn tactile(&mut self, sensor: Arc<str>, counts: Vec<i16>, t: u64) -> PyResult<()> {
        let seq = self.seqs.entry(sensor.to_string()).or_insert(0);
        let s = *seq;
        *seq += 1;
        let part = if sensor.ends_with("pulp") { Part::Pulp } else { Part::Tip };
        let block = StampedBlock { seq: s, part, group: 0, status: 1, mono_ns: 0, wall_ns: t, counts, trailer: vec![] };
        self.send(Msg::Tactile(TactileMsg { sensor, port: -1, block }))
    }
}

#[pymethods]
impl PyRecorder {
    #[new]
    #[pyo3(signature = (path, sensor_names=None, metadata=None, chunk_ms=500, split_bytes=None, split_seconds=None, sensor_taxels=None, foxglove_scene=None, scene_hz=30.0, scene_full_scale=None))]
    #[allow(clippy::too_many_arguments)] // Python keywords, each with its default
    fn new(
        path: PathBuf,
        sensor_names: Option<Vec<String>>,
        metadata: Option<BTreeMap<String, String>>,
        chunk_ms: u64,
        split_bytes: Option<u64>,
        split_seconds: Option<f64>,
        sensor_taxels: Option<Vec<usize>>,
        foxglove_scene: Option<PyRef<'_, PyHand>>,
        scene_hz: f64,
        scene_full_scale: Option<f64>,
    ) -> PyResult<Self> {
        if chunk_ms == 0 {
            return Err(value_error("chunk_ms must be > 0"));
        }
        if split_seconds.is_some_and(|s| !(s > 0.0)) {
            return Err(value_error("split_seconds must be > 0"));
        }
        let sensor_names = sensor_names.unwrap_or_default();
        let taxels = match sensor_taxels {
            None => vec![gen2::TAXELS; sensor_names.len()],
            Some(t) if t.len() != sensor_names.len() => {
                return Err(value_error(format!(
                    "sensor_taxels has {} counts for {} sensor_names",
                    t.len(),
                    sensor_names.len()
                )))
            }
            Some(t) if t.contains(&0) => return Err(value_error("sensor_taxels must all be > 0")),
            Some(t) => t,
        };
        let foxglove_scene = foxglove_scene.map(|hand| SceneOptions {
            rate_hz: scene_hz,
            full_scale: scene_full_scale,
            ..SceneOptions::new(hand.shared())
        });
        let opts = RecorderOptions { chunk_ms, split_bytes, split_seconds, foxglove_scene, ..Default::default() };
        let rec = RsRecorder::create(&path, opts).map_err(to_py)?;
        if let Some(md) = metadata {
            rec.send(Msg::Metadata { name: "episode".into(), map: md }).map_err(to_py)?;
        }
        let sensors = sensor_names.iter().map(|s| Arc::from(s.as_str())).collect();
        Ok(PyRecorder { inner: Some(rec), sensors, taxels, seqs: BTreeMap::new(), depth_scales: BTreeMap::new(), path })
    }

    /// Raw counts for one sensor (`sensor` = name, counts (its taxels, 3)) or the whole
    /// hand (`sensor=None`, counts (sum(sensor_taxels), 3), split in sensor_names order).
    #[pyo3(signature = (sensor, counts, t_ns=None))]
    fn write_tactile(&mut self, sensor: Option<String>, counts: &Bound<'_, PyAny>, t_ns: Option<i64>) -> PyResult<()> {
        let t = t_or_now(t_ns)?;
        let (flat, shape) = int_counts(counts)?;
        if shape.len() != 2 || shape[1] != 3 {
            return Err(value_error(format!("counts must have shape (taxels, 3), got {shape:?}")));
        }
        match sensor {
            Some(name) => {
                if name.is_empty() || name.contains('/') {
                    return Err(value_error(format!("sensor name '{name}' must be non-empty and contain no '/'")));
                }
                let index = self.sensors.iter().position(|s| **s == *name);
                if !self.sensors.is_empty() && index.is_none() {
                    return Err(value_error(format!("unknown sensor '{name}'; sensor_names are {:?}", self.sensors)));
                }
                let expected = index.map_or(gen2::TAXELS, |i| self.taxels[i]);
                if shape[0] != expected {
                    return Err(value_error(format!(
                        "sensor '{name}' has {expected} taxels: its counts must be ({expected}, 3), got {shape:?}"
                    )));
                }
                self.tactile(Arc::from(name.as_str()), flat, t)
            }
            None => {
                let n = self.sensors.len();
                if n == 0 {
                    return Err(value_error("writing a whole hand (sensor=None) needs Recorder(..., sensor_names=[...])"));
                }
                let total: usize = self.taxels.iter().sum();
                if shape[0] != total {
                    return Err(value_error(format!(
                        "whole-hand counts must be ({total}, 3) for sensors of {:?} taxels, got {shape:?}",
                        self.taxels
                    )));
                }
                let mut first = 0;
                for i in 0..n {
                    let end = first + self.taxels[i] * 3;
                    let name = self.sensors[i].clone();
                    self.tactile(name, flat[first..end].to_vec(), t)?;
                    first = end;
                }
                Ok(())
            }
        }
    }

    /// Joint positions (driver order), optional velocities/efforts, on `topic`.
    #[pyo3(signature = (names, positions, t_ns=None, velocity=None, effort=None, topic="/joint_states"))]
    fn write_joints(
        &self,
        names: Vec<String>,
        positions: Vec<f64>,
        t_ns: Option<i64>,
        velocity: Option<Vec<f64>>,
        effort: Option<Vec<f64>>,
        topic: &str,
    ) -> PyResult<()> {
        let t = t_or_now(t_ns)?;
        if names.len() != positions.len() {
            return Err(value_error(format!("{} joint names but {} positions", names.len(), positions.len())));
        }
        finite("positions", &positions, Some(&names))?;
        let velocity = velocity.unwrap_or_default();
        let effort = effort.unwrap_or_default();
        for (what, v) in [("velocity", &velocity), ("effort", &effort)] {
            if !v.is_empty() && v.len() != names.len() {
                return Err(value_error(format!("{what} has {} values for {} joints", v.len(), names.len())));
            }
            finite(what, v, Some(&names))?;
        }
        if !topic.starts_with('/') {
            return Err(value_error(format!("topic '{topic}' must start with '/'")));
        }
        self.send(Msg::Joints { topic: topic.to_string(), t_ns: t, name: names, position: positions, velocity, effort })
    }

    /// An action vector (any length), with optional labels.
    #[pyo3(signature = (values, t_ns=None, names=None, topic="/action"))]
    fn write_action(&self, values: Vec<f64>, t_ns: Option<i64>, names: Option<Vec<String>>, topic: &str) -> PyResult<()> {
        let t = t_or_now(t_ns)?;
        let names = names.unwrap_or_default();
        if !names.is_empty() && names.len() != values.len() {
            return Err(value_error(format!("{} action names for {} values", names.len(), values.len())));
        }
        finite("action", &values, Some(&names))?;
        if !topic.starts_with('/') {
            return Err(value_error(format!("topic '{topic}' must start with '/'")));
        }
        self.send(Msg::Action { topic: topic.to_string(), t_ns: t, values, names })
    }

    /// A camera image: encoded JPEG/PNG bytes, or a uint8 (H, W, 3) RGB array (encoded as
    /// PNG on the writer thread). Logged on `/camera/<camera>`.
    #[pyo3(signature = (camera, image, t_ns=None))]
    fn write_image(&self, camera: &str, image: &Bound<'_, PyAny>, t_ns: Option<i64>) -> PyResult<()> {
        let t = t_or_now(t_ns)?;
        if camera.is_empty() || camera.contains('/') {
            return Err(value_error(format!("camera name '{camera}' must be non-empty and contain no '/'")));
        }
        let data = if let Ok(b) = image.downcast::<PyBytes>() {
            let d = b.as_bytes();
            let format = if d.starts_with(&[0xFF, 0xD8, 0xFF]) {
                "jpeg"
            } else if d.starts_with(b"\x89PNG\r\n\x1a\n") {
                "png"
            } else {
                return Err(value_error("image bytes are neither JPEG nor PNG (pass encoded bytes or a uint8 (H, W, 3) array)"));
            };
            ImageData::Encoded { format: format.into(), data: d.to_vec() }
        } else if let Ok(arr) = image.downcast::<PyUntypedArray>() {
            let shape = arr.shape().to_vec();
            if arr.dtype().to_string() != "uint8" || shape.len() != 3 || shape[2] != 3 || shape[0] == 0 || shape[1] == 0 {
                return Err(value_error(format!("image array must be uint8 (H, W, 3), got {} {shape:?}", arr.dtype())));
            }
            let np = image.py().import("numpy")?;
            let c = np.call_method1("ascontiguousarray", (image,))?;
            let pixels: Vec<u8> = c.call_method0("tobytes")?.downcast::<PyBytes>()?.as_bytes().to_vec();
            ImageData::Rgb8 { width: shape[1] as u32, height: shape[0] as u32, pixels }
        } else {
            return Err(value_error("image must be JPEG/PNG bytes or a uint8 (H, W, 3) numpy array"));
        };
        self.send(Msg::Image { camera: camera.to_string(), t_ns: t, image: data })
    }

    /// A depth image aligned to `camera`'s colour, logged on `/depth/<camera>` as a 16-bit
    /// grey PNG (encoded on the writer thread) of units of `scale_m` metres: a float (H, W)
    /// array in metres (rounded to the unit; NaN, infinite, 0 or less, or past 65535 units
    /// is 0, no reading) or a uint16 (H, W) array of units as the camera gave them. A
    /// camera's scale is the one its first image gave.
    #[pyo3(signature = (camera, depth, t_ns=None, scale_m=0.001))]
    fn write_depth(&mut self, camera: &str, depth: &Bound<'_, PyAny>, t_ns: Option<i64>, scale_m: f64) -> PyResult<()> {
        let t = t_or_now(t_ns)?;
        if camera.is_empty() || camera.contains('/') {
            return Err(value_error(format!("camera name '{camera}' must be non-empty and contain no '/'")));
        }
        if !(scale_m.is_finite() && scale_m > 0.0) {
            return Err(value_error(format!("scale_m must be finite and > 0, got {scale_m}")));
        }
        if let Some(&first) = self.depth_scales.get(camera) {
            if first != scale_m {
                return Err(value_error(format!("depth camera '{camera}' was logged at scale_m {first}; got {scale_m}")));
            }
        }
        let arr = depth
            .downcast::<PyUntypedArray>()
            .map_err(|_| value_error("depth must be a numpy (H, W) array: float metres or uint16 units"))?;
        let shape = arr.shape().to_vec();
        let dtype = arr.dtype().to_string();
        if shape.len() != 2 || shape[0] == 0 || shape[1] == 0 {
            return Err(value_error(format!("depth must have shape (H, W), got {shape:?}")));
        }
        let np = depth.py().import("numpy")?;
        let units: Vec<u16> = if dtype == "uint16" {
            let c = np.call_method1("ascontiguousarray", (depth,))?;
            let b = c.call_method0("tobytes")?;
            b.downcast::<PyBytes>()?.as_bytes().chunks_exact(2).map(|x| u16::from_ne_bytes([x[0], x[1]])).collect()
        } else if dtype.starts_with("float") {
            let c = np.call_method1("ascontiguousarray", (depth, "float64"))?;
            let b = c.call_method0("tobytes")?;
            b.downcast::<PyBytes>()?
                .as_bytes()
                .chunks_exact(8)
                .map(|x| {
                    let u = (f64::from_ne_bytes(x.try_into().expect("8 bytes")) / scale_m).round();
                    if u.is_finite() && u > 0.0 && u <= u16::MAX as f64 { u as u16 } else { 0 }
                })
                .collect()
        } else {
            return Err(value_error(format!("depth must be float metres or uint16 units, got {dtype}")));
        };
        self.depth_scales.insert(camera.to_string(), scale_m);
        self.send(Msg::Depth { camera: camera.to_string(), t_ns: t, width: shape[1] as u32, height: shape[0] as u32, units, scale_m })
    }

    /// Write an MCAP metadata record (string map), e.g. name="episode".
    fn set_metadata(&self, name: String, metadata: BTreeMap<String, String>) -> PyResult<()> {
        self.send(Msg::Metadata { name, map: metadata })
    }

    /// Block until everything written so far is in a closed chunk on the OS.
    fn flush(&self, py: Python<'_>) -> PyResult<()> {
        let r = self.rec()?;
        py.allow_threads(|| r.flush()).map_err(to_py)
    }

    /// Finish the file (summary, indexes); returns a `RecorderSummary` (files, messages,
    /// per_topic, first_ns, last_ns, dropped, error).
    fn close(&mut self, py: Python<'_>) -> PyResult<PyRecorderSummary> {
        let mut r = self.inner.take().ok_or_else(|| value_error(format!("recorder for {} is already closed", self.path.display())))?;
        let s = py.allow_threads(|| r.close()).map_err(to_py)?;
        Ok(s.into())
    }

    #[getter]
    fn closed(&self) -> bool {
        self.inner.is_none()
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    fn __exit__(&mut self, py: Python<'_>, _a: PyObject, _b: PyObject, _c: PyObject) -> PyResult<()> {
        if self.inner.is_some() {
            self.close(py)?;
        }
        Ok(())
    }
}

/// Run the `tacdex-log` CLI in this process (GIL released); returns its exit code.
#[pyfunction]
fn log_main(py: Python<'_>, argv: Vec<String>) -> i32 {
    py.allow_threads(|| {
        std::panic::catch_unwind(|| tacdex_log::cli::main_with_args(argv)).unwrap_or_else(|_| {
            eprintln!("tacdex-log: internal error (panic)");
            101
        })
    })
}
