//! `record`: ports -> decoders -> MCAP, until a duration, SIGINT or SIGTERM.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::{LogError, Result};
use paxini_protocol::hand::{HandWiring, Profile};
use paxini_protocol::port::{PortConfig, PortEvent, PortReader, PortStats};
use crate::recorder::{Msg, Recorder, RecorderOptions, TactileMsg};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// SIGINT/SIGTERM set a flag while this guard lives; the previous handlers come back on drop
/// (so running in-process from Python leaves Python's handlers as they were).
pub struct SignalGuard {
    old: [(libc::c_int, libc::sigaction); 2],
}

impl SignalGuard {
    pub fn install() -> Self {
        STOP.store(false, Ordering::SeqCst);
        // SAFETY: installing an async-signal-safe handler (it only stores an atomic).
        unsafe {
            let mut old: [(libc::c_int, libc::sigaction); 2] = std::mem::zeroed();
            for (k, sig) in [libc::SIGINT, libc::SIGTERM].into_iter().enumerate() {
                let mut sa: libc::sigaction = std::mem::zeroed();
                sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
                libc::sigemptyset(&mut sa.sa_mask);
                old[k].0 = sig;
                libc::sigaction(sig, &sa, &mut old[k].1);
            }
            SignalGuard { old }
        }
    }
    pub fn stopped(&self) -> bool {
        STOP.load(Ordering::SeqCst)
    }
}

impl Drop for SignalGuard {
    fn drop(&mut self) {
        for (sig, sa) in &self.old {
            // SAFETY: restoring the handler we saved.
            unsafe { libc::sigaction(*sig, sa, std::ptr::null_mut()) };
        }
    }
}

#[derive(Clone, Debug)]
pub struct RecordConfig {
    pub hand: HandWiring,
    pub ports: Vec<String>,
    pub out: PathBuf,
    pub duration: Option<f64>,
    pub recorder: RecorderOptions,
    pub metadata: BTreeMap<String, String>,
    pub gen3_poll_hz: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RecordSummary {
    pub blocks_recorded: u64,
    pub per_sensor: BTreeMap<String, u64>,
    pub errors: BTreeMap<String, u64>,
    pub resyncs: u64,
    pub reconnects: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    pub duration_s: f64,
    pub stopped_by: String,
    pub files: Vec<String>,
    pub ports: Vec<PortStats>,
    pub unmapped_blocks: u64,
}

#[derive(Default)]
struct Shared {
    per_sensor: BTreeMap<String, u64>,
    unmapped: u64,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
}

pub fn record(cfg: &RecordConfig, log: &mut dyn FnMut(&str)) -> Result<RecordSummary> {
    if cfg.ports.is_empty() {
        return Err(LogError::Config("at least one --port is needed".into()));
    }
    if cfg.hand.profile == Profile::Gen2 && cfg.ports.len() > cfg.hand.ports.len() {
        return Err(LogError::Config(format!(
            "{} ports given but the hand description maps {} ([driver] ports)",
            cfg.ports.len(),
            cfg.hand.ports.len()
        )));
    }
    let guard = SignalGuard::install();
    let mut rec = Recorder::create(&cfg.out, cfg.recorder.clone())?;
    let mut meta = BTreeMap::new();
    meta.insert("hand".to_string(), cfg.hand.name.clone());
    meta.insert("sensors".to_string(), cfg.hand.sensors.join(","));
    meta.insert("ports".to_string(), cfg.ports.join(","));
    meta.insert("profile".to_string(), cfg.hand.profile.as_str().to_string());
    meta.insert("baud".to_string(), cfg.hand.baud.to_string());
    rec.send(Msg::Metadata { name: "tacdex.recording".into(), map: meta })?;
    if !cfg.metadata.is_empty() {
        rec.send(Msg::Metadata { name: "episode".into(), map: cfg.metadata.clone() })?;
    }
    let names: Arc<Vec<Arc<str>>> = Arc::new(cfg.hand.sensors.iter().map(|s| Arc::from(s.as_str())).collect());
    let shared = Arc::new(Mutex::new(Shared::default()));
    let mut readers = Vec::new();
    for (i, path) in cfg.ports.iter().enumerate() {
        let tx = rec.sender();
        let wiring = cfg.hand.clone();
        let names = names.clone();
        let shared = shared.clone();
        let pc = PortConfig {
            path: path.clone(),
            index: i,
            baud: cfg.hand.baud,
            profile: cfg.hand.profile,
            gen3: cfg.hand.gen3.get(i).copied(),
            gen3_poll_hz: cfg.gen3_poll_hz,
            max_backoff: Duration::from_millis(500),
        };
        let sink = move |ev: PortEvent| match ev {
            PortEvent::Blocks { port, blocks } => {
                let mut sh = shared.lock().ok();
                for b in blocks {
                    let sensor = match wiring.profile {
                        Profile::Gen2 => wiring.sensor_for(port, b.part, b.group),
                        Profile::Gen3 => Some(port).filter(|&p| p < names.len()),
                    };
                    let Some(si) = sensor else {
                        if let Some(s) = sh.as_mut() {
                            s.unmapped += 1;
                        }
                        continue;
                    };
                    let name = names[si].clone();
                    if let Some(s) = sh.as_mut() {
                        *s.per_sensor.entry(name.to_string()).or_insert(0) += 1;
                        s.first_ns = Some(s.first_ns.map_or(b.wall_ns, |f| f.min(b.wall_ns)));
                        s.last_ns = Some(s.last_ns.map_or(b.wall_ns, |l| l.max(b.wall_ns)));
                    }
                    let _ = tx.send(Msg::Tactile(TactileMsg { sensor: name, port: port as i32, block: b }));
                }
            }
            PortEvent::Status { port, path, kind, detail, wall_ns } => {
                let _ = tx.send(Msg::Event { t_ns: wall_ns, port: port as i32, path, kind: kind.to_string(), detail });
            }
        };
        match PortReader::start(pc, sink) {
            Ok(r) => readers.push(r),
            Err(e) => {
                for mut r in readers {
                    r.stop();
                }
                let _ = rec.close();
                let _ = std::fs::remove_file(&cfg.out);
                return Err(e.into());
            }
        }
    }
    log(&format!("recording {} port(s) to {}", cfg.ports.len(), cfg.out.display()));
    let t0 = Instant::now();
    let stopped_by = loop {
        if guard.stopped() {
            break "signal";
        }
        if cfg.duration.is_some_and(|d| t0.elapsed().as_secs_f64() >= d) {
            break "duration";
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let ports: Vec<PortStats> = readers.iter_mut().map(|r| r.stop()).collect();
    drop(readers);
    let mut s = RecordSummary { stopped_by: stopped_by.into(), duration_s: t0.elapsed().as_secs_f64(), ..Default::default() };
    {
        let sh = shared.lock().map_err(|_| LogError::Mcap("poisoned".into()))?;
        s.per_sensor = sh.per_sensor.clone();
        s.unmapped_blocks = sh.unmapped;
        s.first_ns = sh.first_ns;
        s.last_ns = sh.last_ns;
    }
    s.blocks_recorded = s.per_sensor.values().sum();
    for k in ["bytes_skipped", "invalid_status", "bad_length", "bad_checksum", "read_errors", "timeouts"] {
        s.errors.insert(k.into(), 0);
    }
    for p in &ports {
        *s.errors.get_mut("bytes_skipped").expect("k") += p.gen2.bytes_skipped + p.gen3.bytes_skipped;
        *s.errors.get_mut("invalid_status").expect("k") += p.gen2.invalid_status;
        *s.errors.get_mut("bad_length").expect("k") += p.gen2.bad_length + p.gen3.bad_length;
        *s.errors.get_mut("bad_checksum").expect("k") += p.gen3.bad_checksum;
        *s.errors.get_mut("read_errors").expect("k") += p.read_errors;
        *s.errors.get_mut("timeouts").expect("k") += p.gen3_timeouts;
        s.resyncs += p.gen2.resyncs + p.gen3.resyncs;
        s.reconnects += p.reconnects;
    }
    s.ports = ports;
    let mut summary_json = serde_json::to_value(&s).map_err(|e| LogError::Mcap(e.to_string()))?;
    if let Some(o) = summary_json.as_object_mut() {
        o.remove("ports");
    }
    rec.send(Msg::Metadata { name: "tacdex.stats".into(), map: BTreeMap::from([("summary".to_string(), summary_json.to_string())]) })?;
    let rs = rec.close()?;
    s.files = rs.files;
    Ok(s)
}
