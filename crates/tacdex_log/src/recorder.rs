//! MCAP recorder: callers send messages over a channel (never blocking); a background
//! thread serialises them to JSON, writes zstd chunks, closes a chunk at least every
//! `chunk_ms` and flushes it to the OS, and splits files on request.
//! Format: docs/log_format.md.
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::{LogError, Result};
use crate::foxglove::{self, SceneFrame, SceneOptions, TaxelScene};
use paxini_protocol::port::StampedBlock;
use crate::util::base64;

pub const SCHEMA_TACTILE: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"tacdex.TactileBlock","description":"One tactile sensor block: raw counts, 15 taxels x (x,y,z) in layout order","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}},"sensor":{"type":"string"},"port":{"type":"integer"},"seq":{"type":"integer"},"part":{"type":"string","enum":["tip","pulp"]},"group":{"type":"integer"},"status":{"type":"integer"},"mono_ns":{"type":"integer"},"wall_ns":{"type":"integer"},"counts":{"type":"array","items":{"type":"integer"},"description":"taxel-major x0,y0,z0,x1,... raw counts"},"trailer":{"type":"array","items":{"type":"integer"}}},"required":["timestamp","sensor","counts"]}"#;
pub const SCHEMA_JOINTS: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"tacdex.JointState","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"name":{"type":"array","items":{"type":"string"}},"position":{"type":"array","items":{"type":"number"}},"velocity":{"type":"array","items":{"type":"number"}},"effort":{"type":"array","items":{"type":"number"}}},"required":["timestamp","name","position"]}"#;
pub const SCHEMA_ACTION: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"tacdex.Action","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"values":{"type":"array","items":{"type":"number"}},"names":{"type":"array","items":{"type":"string"}}},"required":["timestamp","values"]}"#;
pub const SCHEMA_IMAGE: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"foxglove.CompressedImage","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}},"required":["timestamp","data","format"]}"#;
pub const SCHEMA_EVENT: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"tacdex.DriverEvent","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"port":{"type":"integer"},"path":{"type":"string"},"kind":{"type":"string"},"detail":{"type":"string"}},"required":["timestamp","kind"]}"#;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Tactile,
    Joints,
    Action,
    Image,
    Event,
    SceneUpdate,
    FrameTransforms,
    NetForce,
}

impl Kind {
    fn schema(self) -> (&'static str, &'static str) {
        match self {
            Kind::Tactile => ("tacdex.TactileBlock", SCHEMA_TACTILE),
            Kind::Joints => ("tacdex.JointState", SCHEMA_JOINTS),
            Kind::Action => ("tacdex.Action", SCHEMA_ACTION),
            Kind::Image => ("foxglove.CompressedImage", SCHEMA_IMAGE),
            Kind::Event => ("tacdex.DriverEvent", SCHEMA_EVENT),
            Kind::SceneUpdate => ("foxglove.SceneUpdate", foxglove::schema::scene_update()),
            Kind::FrameTransforms => ("foxglove.FrameTransforms", foxglove::schema::frame_transforms()),
            Kind::NetForce => ("tacdex.NetForce", foxglove::schema::net_force()),
        }
    }
}

/// A `/camera/<name>` or `/depth/<name>` message (foxglove.CompressedImage; a depth image
/// adds its metres per unit).
#[derive(Serialize)]
struct ImageJson<'a> {
    timestamp: Stamp,
    frame_id: &'a str,
    data: String,
    format: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    scale_m: Option<f64>,
}

/// Every message's `timestamp`: Foxglove's `time`, the same for tacdex's channels.
type Stamp = foxglove::scene::Time;
fn stamp(t: u64) -> Stamp {
    Stamp::from_ns(t)
}

/// One tactile block to log, under its sensor's name.
#[derive(Clone, Debug)]
pub struct TactileMsg {
    pub sensor: Arc<str>,
    /// The reader's port; -1 for blocks that came through none (pushed from Python).
    pub port: i32,
    pub block: StampedBlock,
}

#[derive(Clone, Debug)]
pub enum ImageData {
    /// Already encoded; format is "jpeg" or "png".
    Encoded { format: String, data: Vec<u8> },
    /// Raw RGB8, encoded as PNG on the writer thread.
    Rgb8 { width: u32, height: u32, pixels: Vec<u8> },
}

#[derive(Clone, Debug)]
pub enum Msg {
    Tactile(TactileMsg),
    Joints { topic: String, t_ns: u64, name: Vec<String>, position: Vec<f64>, velocity: Vec<f64>, effort: Vec<f64> },
    Action { topic: String, t_ns: u64, values: Vec<f64>, names: Vec<String> },
    Image { camera: String, t_ns: u64, image: ImageData },
    /// A depth image aligned to `camera`'s colour: `units` (height x width, row-major), each
    /// `scale_m` metres, 0 where the camera has no reading; encoded as a 16-bit grey PNG on
    /// the writer thread and logged on `/depth/<camera>`.
    Depth { camera: String, t_ns: u64, width: u32, height: u32, units: Vec<u16>, scale_m: f64 },
    Event { t_ns: u64, port: i32, path: String, kind: String, detail: String },
    Metadata { name: String, map: BTreeMap<String, String> },
    /// Close the current chunk now and reply once it is on the OS.
    Flush(Sender<()>),
}

#[derive(Clone, Debug)]
pub struct RecorderOptions {
    pub chunk_ms: u64,
    pub chunk_bytes: u64,
    pub split_bytes: Option<u64>,
    pub split_seconds: Option<f64>,
    pub zstd_level: u32,
    /// Also draw the hand for Foxglove (docs/foxglove.md): `/foxglove/taxels`,
    /// `/foxglove/transforms` and `/foxglove/net_force`, from the tactile blocks and
    /// `/joint_states` written.
    pub foxglove_scene: Option<SceneOptions>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            chunk_ms: 500,
            chunk_bytes: 1 << 20,
            split_bytes: None,
            split_seconds: None,
            zstd_level: 3,
            foxglove_scene: None,
        }
    }
}

/// The joint topic the scene follows (the one tacdex.io reads as the hand's joints).
const JOINT_STATES: &str = "/joint_states";

/// What the writer thread did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RecorderSummary {
    pub files: Vec<String>,
    pub messages: u64,
    pub per_topic: BTreeMap<String, u64>,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// Messages that could not be written (the error is in `error`).
    pub dropped: u64,
    pub error: Option<String>,
}

pub struct Recorder {
    tx: Option<Sender<Msg>>,
    thread: Option<JoinHandle<RecorderSummary>>,
}

impl Recorder {
    /// Create the output file now (errors are reported here), then write in the background.
    pub fn create(path: &Path, opts: RecorderOptions) -> Result<Self> {
        let mut w = FileWriter::new(path.to_path_buf(), opts)?;
        let (tx, rx) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || w.run(rx))
            .map_err(|e| LogError::io("spawn writer thread", e))?;
        Ok(Recorder { tx: Some(tx), thread: Some(thread) })
    }

    pub fn sender(&self) -> Sender<Msg> {
        self.tx.clone().expect("recorder is open")
    }

    /// Queue a message; never blocks. Fails only when the writer thread has stopped.
    pub fn send(&self, m: Msg) -> Result<()> {
        match &self.tx {
            Some(tx) => tx.send(m).map_err(|_| LogError::Mcap("the recorder's writer thread has stopped (see close() for the error)".into())),
            None => Err(LogError::Input("recorder is closed".into())),
        }
    }

    /// Wait until everything sent so far is in a closed chunk on the OS.
    pub fn flush(&self) -> Result<()> {
        let (tx, rx) = mpsc::channel();
        self.send(Msg::Flush(tx))?;
        rx.recv().map_err(|_| LogError::Mcap("writer thread stopped during flush".into()))
    }

    pub fn is_open(&self) -> bool {
        self.tx.is_some()
    }

    /// Finish the file(s): summary, indexes, footer. Other senders must be dropped first.
    pub fn close(&mut self) -> Result<RecorderSummary> {
        self.tx = None;
        match self.thread.take() {
            Some(t) => {
                let s = t.join().map_err(|_| LogError::Mcap("writer thread panicked".into()))?;
                match &s.error {
                    Some(e) => Err(LogError::Mcap(format!("recording failed: {e} (files: {:?})", s.files))),
                    None => Ok(s),
                }
            }
            None => Err(LogError::Input("recorder is already closed".into())),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.close();
        }
    }
}

type McapW = mcap::Writer<BufWriter<File>>;

struct FileWriter {
    base: PathBuf,
    opts: RecorderOptions,
    w: Option<McapW>,
    part: usize,
    channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    seqs: HashMap<u16, u32>,
    chunk_started: Option<Instant>,
    file_started: Instant,
    file_first_ns: Option<u64>,
    bytes_in_file: u64,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    summary: RecorderSummary,
    scratch: Vec<u8>,
    scene: Option<TaxelScene>,
}

fn split_name(base: &Path, part: usize) -> PathBuf {
    let stem = base.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "log".into());
    let ext = base.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mcap".into());
    base.with_file_name(format!("{stem}_{part:03}.{ext}"))
}

impl FileWriter {
    fn new(base: PathBuf, opts: RecorderOptions) -> Result<Self> {
        let scene = opts.foxglove_scene.clone().map(TaxelScene::new).transpose()?;
        let mut fw = FileWriter {
            base,
            opts,
            w: None,
            part: 0,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            seqs: HashMap::new(),
            chunk_started: None,
            file_started: Instant::now(),
            file_first_ns: None,
            bytes_in_file: 0,
            metadata: Vec::new(),
            summary: RecorderSummary::default(),
            scratch: Vec::with_capacity(4096),
            scene,
        };
        fw.open_next()?;
        Ok(fw)
    }

    fn splitting(&self) -> bool {
        self.opts.split_bytes.is_some() || self.opts.split_seconds.is_some()
    }

    fn open_next(&mut self) -> Result<()> {
        let path = if self.splitting() { split_name(&self.base, self.part) } else { self.base.clone() };
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() && !dir.exists() {
                return Err(LogError::io(
                    format!("cannot create {}", path.display()),
                    std::io::Error::new(std::io::ErrorKind::NotFound, format!("output directory {} does not exist", dir.display())),
                ));
            }
        }
        let f = File::create(&path).map_err(|e| LogError::io(format!("cannot create {}", path.display()), e))?;
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(self.opts.zstd_level)
            .chunk_size(Some(self.opts.chunk_bytes))
            .library(format!("tacdex tacdex_log {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 16, f))?;
        self.w = Some(w);
        self.part += 1;
        self.channels.clear();
        self.schemas.clear();
        self.seqs.clear();
        self.chunk_started = None;
        self.file_started = Instant::now();
        self.file_first_ns = None;
        self.bytes_in_file = 0;
        self.summary.files.push(path.to_string_lossy().into_owned());
        let md = std::mem::take(&mut self.metadata);
        for (name, map) in &md {
            self.w.as_mut().expect("open").write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: map.clone() })?;
        }
        self.metadata = md;
        Ok(())
    }

    fn finish_file(&mut self) -> Result<()> {
        if let Some(mut w) = self.w.take() {
            w.finish()?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner).map_err(|e| LogError::io("flush", e))?;
            inner.get_ref().sync_data().map_err(|e| LogError::io("sync", e))?;
        }
        Ok(())
    }

    fn channel(&mut self, topic: &str, kind: Kind, meta: impl FnOnce() -> BTreeMap<String, String>) -> Result<u16> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        let w = self.w.as_mut().expect("open");
        let (sname, sdata) = kind.schema();
        let sid = match self.schemas.get(sname) {
            Some(&s) => s,
            None => {
                let s = w.add_schema(sname, "jsonschema", sdata.as_bytes())?;
                self.schemas.insert(sname, s);
                s
            }
        };
        let c = w.add_channel(sid, topic, "json", &meta())?;
        self.channels.insert(topic.to_string(), c);
        Ok(c)
    }

    fn write(&mut self, m: Msg) -> Result<()> {
        self.feed_scene(&m)?;
        self.write_record(m)
    }

    /// Give the scene what it draws from, first drawing the scene the message completes.
    fn feed_scene(&mut self, m: &Msg) -> Result<()> {
        let Some(scene) = self.scene.as_mut() else { return Ok(()) };
        let t = match m {
            Msg::Tactile(b) => b.block.wall_ns,
            Msg::Joints { topic, t_ns, .. } if topic == JOINT_STATES => *t_ns,
            _ => return Ok(()),
        };
        if let Some(at) = scene.due_before(t) {
            let frame = scene.frame(at)?;
            self.write_scene(frame)?;
        }
        let scene = self.scene.as_mut().expect("checked above");
        match m {
            Msg::Tactile(b) => {
                scene.update_tactile(t, &b.sensor, &b.block.counts);
            }
            Msg::Joints { name, position, .. } => scene.update_joints(t, name, position),
            _ => {}
        }
        Ok(())
    }

    /// The scene still owed for the last state, before the file is finished.
    fn finish_scene(&mut self) -> Result<()> {
        let Some(scene) = self.scene.as_mut() else { return Ok(()) };
        match scene.due_at_end() {
            Some(at) => {
                let frame = scene.frame(at)?;
                self.write_scene(frame)
            }
            None => Ok(()),
        }
    }

    fn write_scene(&mut self, frame: SceneFrame) -> Result<()> {
        // the frame tree first: a reader going in file order has the links placed before
        // the scene drawn among them
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, &frame.transforms).map_err(|e| LogError::Mcap(e.to_string()))?;
        let c = self.channel(foxglove::TRANSFORMS_TOPIC, Kind::FrameTransforms, BTreeMap::new)?;
        self.put(foxglove::TRANSFORMS_TOPIC.to_string(), frame.t_ns, c)?;
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, &frame.scene).map_err(|e| LogError::Mcap(e.to_string()))?;
        let c = self.channel(foxglove::SCENE_TOPIC, Kind::SceneUpdate, BTreeMap::new)?;
        self.put(foxglove::SCENE_TOPIC.to_string(), frame.t_ns, c)?;
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, &frame.net_force).map_err(|e| LogError::Mcap(e.to_string()))?;
        let c = self.channel(foxglove::NET_FORCE_TOPIC, Kind::NetForce, BTreeMap::new)?;
        self.put(foxglove::NET_FORCE_TOPIC.to_string(), frame.t_ns, c)
    }

    fn write_record(&mut self, m: Msg) -> Result<()> {
        self.scratch.clear();
        let (topic, t, chan) = match m {
            Msg::Tactile(TactileMsg { sensor, port, block: b }) => {
                #[derive(Serialize)]
                struct J<'a> {
                    timestamp: Stamp,
                    sensor: &'a str,
                    port: i32,
                    seq: u64,
                    part: &'a str,
                    group: u8,
                    status: u8,
                    mono_ns: u64,
                    wall_ns: u64,
                    counts: &'a [i16],
                    trailer: &'a [u8],
                }
                let topic = format!("/tactile/{sensor}");
                let n = b.counts.len() / 3;
                let c = self.channel(&topic, Kind::Tactile, || {
                    BTreeMap::from([
                        ("sensor".to_string(), sensor.to_string()),
                        ("taxels".to_string(), n.to_string()),
                        ("units".to_string(), "raw counts".to_string()),
                    ])
                })?;
                let j = J {
                    timestamp: stamp(b.wall_ns),
                    sensor: &sensor,
                    port,
                    seq: b.seq,
                    part: b.part.as_str(),
                    group: b.group,
                    status: b.status,
                    mono_ns: b.mono_ns,
                    wall_ns: b.wall_ns,
                    counts: &b.counts,
                    trailer: &b.trailer,
                };
                serde_json::to_writer(&mut self.scratch, &j).map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, b.wall_ns, c)
            }
            Msg::Joints { topic, t_ns, name, position, velocity, effort } => {
                #[derive(Serialize)]
                struct J<'a> {
                    timestamp: Stamp,
                    name: &'a [String],
                    position: &'a [f64],
                    velocity: &'a [f64],
                    effort: &'a [f64],
                }
                let c = self.channel(&topic, Kind::Joints, BTreeMap::new)?;
                let j = J { timestamp: stamp(t_ns), name: &name, position: &position, velocity: &velocity, effort: &effort };
                serde_json::to_writer(&mut self.scratch, &j).map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, t_ns, c)
            }
            Msg::Action { topic, t_ns, values, names } => {
                #[derive(Serialize)]
                struct J<'a> {
                    timestamp: Stamp,
                    values: &'a [f64],
                    names: &'a [String],
                }
                let c = self.channel(&topic, Kind::Action, BTreeMap::new)?;
                serde_json::to_writer(&mut self.scratch, &J { timestamp: stamp(t_ns), values: &values, names: &names })
                    .map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, t_ns, c)
            }
            Msg::Image { camera, t_ns, image } => {
                let topic = format!("/camera/{camera}");
                let c = self.channel(&topic, Kind::Image, BTreeMap::new)?;
                let (format, data) = match image {
                    ImageData::Encoded { format, data } => (format, data),
                    ImageData::Rgb8 { width, height, pixels } => ("png".to_string(), encode_png(width, height, &pixels)?),
                };
                serde_json::to_writer(&mut self.scratch, &ImageJson { timestamp: stamp(t_ns), frame_id: &camera, data: base64(&data), format: &format, scale_m: None })
                    .map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, t_ns, c)
            }
            Msg::Depth { camera, t_ns, width, height, units, scale_m } => {
                let topic = format!("/depth/{camera}");
                let c = self.channel(&topic, Kind::Image, || {
                    BTreeMap::from([
                        ("units".to_string(), "png 16-bit grey: value x scale_m = metres; 0 = no reading".to_string()),
                        ("scale_m".to_string(), format!("{scale_m}")),
                    ])
                })?;
                let data = encode_png16(width, height, &units)?;
                serde_json::to_writer(&mut self.scratch, &ImageJson { timestamp: stamp(t_ns), frame_id: &camera, data: base64(&data), format: "png", scale_m: Some(scale_m) })
                    .map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, t_ns, c)
            }
            Msg::Event { t_ns, port, path, kind, detail } => {
                #[derive(Serialize)]
                struct J<'a> {
                    timestamp: Stamp,
                    port: i32,
                    path: &'a str,
                    kind: &'a str,
                    detail: &'a str,
                }
                let topic = "/driver/events".to_string();
                let c = self.channel(&topic, Kind::Event, BTreeMap::new)?;
                serde_json::to_writer(&mut self.scratch, &J { timestamp: stamp(t_ns), port, path: &path, kind: &kind, detail: &detail })
                    .map_err(|e| LogError::Mcap(e.to_string()))?;
                (topic, t_ns, c)
            }
            Msg::Metadata { name, map } => {
                self.w.as_mut().expect("open").write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: map.clone() })?;
                self.metadata.retain(|(n, _)| *n != name);
                self.metadata.push((name, map));
                return Ok(());
            }
            Msg::Flush(reply) => {
                self.close_chunk()?;
                let _ = reply.send(());
                return Ok(());
            }
        };
        self.put(topic, t, chan)
    }

    /// Write `self.scratch` as the next message of `chan`.
    fn put(&mut self, topic: String, t: u64, chan: u16) -> Result<()> {
        let seq = self.seqs.entry(chan).or_insert(0);
        let header = mcap::records::MessageHeader { channel_id: chan, sequence: *seq, log_time: t, publish_time: t };
        *seq = seq.wrapping_add(1);
        self.w.as_mut().expect("open").write_to_known_channel(&header, &self.scratch)?;
        self.bytes_in_file += self.scratch.len() as u64 + 31;
        self.chunk_started.get_or_insert_with(Instant::now);
        self.file_first_ns.get_or_insert(t);
        self.summary.messages += 1;
        *self.summary.per_topic.entry(topic).or_insert(0) += 1;
        self.summary.first_ns = Some(self.summary.first_ns.map_or(t, |f| f.min(t)));
        self.summary.last_ns = Some(self.summary.last_ns.map_or(t, |l| l.max(t)));
        Ok(())
    }

    fn close_chunk(&mut self) -> Result<()> {
        if let Some(w) = self.w.as_mut() {
            w.flush()?;
        }
        self.chunk_started = None;
        Ok(())
    }

    fn maybe_rotate(&mut self) -> Result<()> {
        let by_size = self.opts.split_bytes.is_some_and(|b| self.bytes_in_file >= b);
        let by_time = self.opts.split_seconds.is_some_and(|s| self.file_started.elapsed().as_secs_f64() >= s);
        if (by_size || by_time) && self.summary.messages > 0 && self.file_first_ns.is_some() {
            self.finish_file()?;
            self.open_next()?;
        }
        Ok(())
    }

    fn step(&mut self, m: Option<Msg>) -> Result<()> {
        if let Some(m) = m {
            self.write(m)?;
        }
        if self.chunk_started.is_some_and(|s| s.elapsed() >= Duration::from_millis(self.opts.chunk_ms)) {
            self.close_chunk()?;
        }
        self.maybe_rotate()
    }

    fn run(&mut self, rx: Receiver<Msg>) -> RecorderSummary {
        let tick = Duration::from_millis((self.opts.chunk_ms / 4).clamp(5, 100));
        loop {
            let r = match rx.recv_timeout(tick) {
                Ok(m) => self.step(Some(m)),
                Err(RecvTimeoutError::Timeout) => self.step(None),
                Err(RecvTimeoutError::Disconnected) => break,
            };
            if let Err(e) = r {
                self.summary.error = Some(e.to_string());
                // Keep draining so senders never block or fail mid-loop; count what is lost.
                for _ in rx.iter() {
                    self.summary.dropped += 1;
                }
                let _ = self.finish_file();
                return std::mem::take(&mut self.summary);
            }
        }
        if let Err(e) = self.finish_scene().and_then(|()| self.finish_file()) {
            self.summary.error = Some(e.to_string());
        }
        std::mem::take(&mut self.summary)
    }
}

/// Encode RGB8 pixels as PNG.
pub fn encode_png(width: u32, height: u32, pixels: &[u8]) -> Result<Vec<u8>> {
    if pixels.len() as u64 != width as u64 * height as u64 * 3 {
        return Err(LogError::Input(format!("image of {width}x{height}x3 needs {} bytes, got {}", width as u64 * height as u64 * 3, pixels.len())));
    }
    png_bytes(width, height, png::ColorType::Rgb, png::BitDepth::Eight, pixels)
}

/// Encode 16-bit grey pixels (a depth image's units) as PNG (big-endian samples, as PNG
/// stores them).
pub fn encode_png16(width: u32, height: u32, pixels: &[u16]) -> Result<Vec<u8>> {
    if pixels.len() as u64 != width as u64 * height as u64 {
        return Err(LogError::Input(format!("depth image of {width}x{height} needs {} pixels, got {}", width as u64 * height as u64, pixels.len())));
    }
    let bytes: Vec<u8> = pixels.iter().flat_map(|v| v.to_be_bytes()).collect();
    png_bytes(width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &bytes)
}

fn png_bytes(width: u32, height: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| LogError::Input(format!("png: {e}")))?;
        w.write_image_data(data).map_err(|e| LogError::Input(format!("png: {e}")))?;
    }
    Ok(out)
}
