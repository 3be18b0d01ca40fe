//! Serial port readers: one thread per port, the port kept open, every block stamped with
//! CLOCK_MONOTONIC and wall-clock time when the read that completed it returned, and a
//! per-port sequence number. A failed read (pulled cable) closes the port and reopens it
//! with exponential backoff while the caller keeps going; each reopen is counted.
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::{PaxiniError, Result};
use crate::gen2::{Gen2Block, Gen2Decoder, Gen2Stats, Part, TAXELS};
use crate::gen3::{self, Gen3Parser, Gen3Stats};
use crate::hand::{Gen3Module, Profile};
use crate::util::{mono_ns, wall_ns};

#[derive(Clone, Debug)]
pub struct PortConfig {
    pub path: String,
    pub index: usize,
    pub baud: u32,
    pub profile: Profile,
    /// GEN3 only: the module polled on this port and the poll rate.
    pub gen3: Option<Gen3Module>,
    pub gen3_poll_hz: f64,
    /// Longest wait between reconnect attempts.
    pub max_backoff: Duration,
}

impl PortConfig {
    pub fn gen2(path: &str, index: usize) -> Self {
        PortConfig {
            path: path.to_string(),
            index,
            baud: Profile::Gen2.default_baud(),
            profile: Profile::Gen2,
            gen3: None,
            gen3_poll_hz: 100.0,
            max_backoff: Duration::from_millis(500),
        }
    }
}

/// A decoded block with its arrival stamps (the port is its event's: one reader, one port).
#[derive(Clone, Debug)]
pub struct StampedBlock {
    pub seq: u64,
    pub mono_ns: u64,
    pub wall_ns: u64,
    pub part: Part,
    pub group: u8,
    pub status: u8,
    /// Taxel-major x, y, z raw counts.
    pub counts: Vec<i16>,
    pub trailer: Vec<u8>,
}

impl StampedBlock {
    fn from_gen2(seq: u64, mono: u64, wall: u64, b: &Gen2Block) -> Self {
        let mut counts = Vec::with_capacity(TAXELS * 3);
        for t in &b.counts {
            counts.extend_from_slice(t);
        }
        StampedBlock { seq, mono_ns: mono, wall_ns: wall, part: b.part, group: b.group, status: b.status, counts, trailer: b.trailer.to_vec() }
    }
}

#[derive(Clone, Debug)]
pub enum PortEvent {
    Blocks { port: usize, blocks: Vec<StampedBlock> },
    /// `kind`: "open", "disconnect", "reconnect", "error".
    Status { port: usize, path: String, kind: &'static str, detail: String, wall_ns: u64 },
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct PortStats {
    pub path: String,
    pub blocks: u64,
    pub bytes: u64,
    pub reconnects: u64,
    pub disconnects: u64,
    pub read_errors: u64,
    pub gen2: Gen2Stats,
    pub gen3: Gen3Stats,
    pub gen3_timeouts: u64,
}

/// Open a port with a message that names it and the cause.
pub fn open_port(path: &str, baud: u32, timeout: Duration) -> Result<serialport::TTYPort> {
    serialport::new(path, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(timeout)
        .open_native()
        .map_err(|e| {
            let hint = match e.kind {
                serialport::ErrorKind::NoDevice => " (no such device: is it plugged in?)",
                serialport::ErrorKind::Io(ErrorKind::NotFound) => " (not found: is it plugged in, is the path right?)",
                serialport::ErrorKind::Io(ErrorKind::PermissionDenied) => {
                    " (permission denied: add yourself to the 'dialout' group or fix the device's permissions)"
                }
                _ => "",
            };
            let msg = if std::path::Path::new(path).exists() || hint.is_empty() {
                format!("{}{hint}", e.description)
            } else {
                format!("{}{}", e.description, " (the path does not exist: is the device plugged in?)")
            };
            PaxiniError::Port { path: path.to_string(), msg }
        })
}

/// A running reader thread.
pub struct PortReader {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<PortStats>>,
    thread: Option<JoinHandle<()>>,
}

const IDLE_TIMEOUT: Duration = Duration::from_millis(50);
const LOOKAHEAD_TIMEOUT: Duration = Duration::from_millis(1);

impl PortReader {
    /// Open the port (errors here name the port), then read on a thread, handing every
    /// batch of blocks and every status change to `sink`.
    pub fn start(cfg: PortConfig, mut sink: impl FnMut(PortEvent) + Send + 'static) -> Result<Self> {
        let port = open_port(&cfg.path, cfg.baud, IDLE_TIMEOUT)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(PortStats { path: cfg.path.clone(), ..Default::default() }));
        sink(PortEvent::Status { port: cfg.index, path: cfg.path.clone(), kind: "open", detail: format!("{} baud", cfg.baud), wall_ns: wall_ns() });
        let (st, s2) = (stop.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name(format!("port-{}", cfg.index))
            .spawn(move || read_loop(cfg, port, st, s2, &mut sink))
            .map_err(|e| PaxiniError::io("spawn reader thread", e))?;
        Ok(PortReader { stop, stats, thread: Some(thread) })
    }

    pub fn stats(&self) -> PortStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    pub fn stop(&mut self) -> PortStats {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.stats()
    }
}

impl Drop for PortReader {
    fn drop(&mut self) {
        self.stop();
    }
}

enum Proto {
    Gen2(Gen2Decoder),
    Gen3 { parser: Gen3Parser, module: Gen3Module, request: [u8; 14], period: Duration, sent_at: Option<Instant>, next_at: Instant },
}

fn read_loop(cfg: PortConfig, port: serialport::TTYPort, stop: Arc<AtomicBool>, stats: Arc<Mutex<PortStats>>, sink: &mut dyn FnMut(PortEvent)) {
    let mut port = Some(port);
    let mut proto = match (cfg.profile, cfg.gen3) {
        (Profile::Gen3, m) => {
            let module = m.unwrap_or(Gen3Module { address: 1, taxels: 15 });
            Proto::Gen3 {
                parser: Gen3Parser::new(module.taxels as usize, false),
                module,
                request: gen3::distributed_force_request(module.address, module.taxels),
                period: Duration::from_secs_f64(1.0 / cfg.gen3_poll_hz.max(0.1)),
                sent_at: None,
                next_at: Instant::now(),
            }
        }
        _ => Proto::Gen2(Gen2Decoder::new()),
    };
    let mut buf = vec![0u8; 8192];
    let mut seq = 0u64;
    let mut backoff = Duration::from_millis(10);
    let mut g2out: Vec<Gen2Block> = Vec::new();
    let mut g3out = Vec::new();
    let status = |sink: &mut dyn FnMut(PortEvent), kind: &'static str, detail: String| {
        sink(PortEvent::Status { port: cfg.index, path: cfg.path.clone(), kind, detail, wall_ns: wall_ns() })
    };
    while !stop.load(Ordering::Relaxed) {
        let Some(p) = port.as_mut() else {
            // Disconnected: reopen with backoff, checking the stop flag often.
            let until = Instant::now() + backoff;
            while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(5));
            }
            if stop.load(Ordering::Relaxed) {
                break;
            }
            match open_port(&cfg.path, cfg.baud, IDLE_TIMEOUT) {
                Ok(np) => {
                    port = Some(np);
                    backoff = Duration::from_millis(10);
                    if let Ok(mut s) = stats.lock() {
                        s.reconnects += 1;
                    }
                    status(sink, "reconnect", String::new());
                }
                Err(_) => backoff = (backoff * 2).min(cfg.max_backoff),
            }
            continue;
        };
        // GEN3: send a request when due.
        if let Proto::Gen3 { request, period, sent_at, next_at, .. } = &mut proto {
            let now = Instant::now();
            if sent_at.is_some_and(|s| now.duration_since(s) > Duration::from_millis(100)) {
                *sent_at = None; // response timed out
                if let Ok(mut s) = stats.lock() {
                    s.gen3_timeouts += 1;
                }
            }
            if sent_at.is_none() && now >= *next_at {
                if p.write_all(&request[..]).is_err() {
                    port = None;
                    continue;
                }
                *sent_at = Some(now);
                *next_at = (*next_at + *period).max(now);
            }
        }
        let timeout = match &proto {
            Proto::Gen2(d) if d.has_ambiguous() => LOOKAHEAD_TIMEOUT,
            Proto::Gen3 { sent_at: None, next_at, .. } => next_at.saturating_duration_since(Instant::now()).max(Duration::from_micros(200)).min(IDLE_TIMEOUT),
            _ => IDLE_TIMEOUT,
        };
        let _ = serialport::SerialPort::set_timeout(p, timeout);
        match p.read(&mut buf) {
            Ok(0) => {
                // EOF: the device went away.
                disconnect(&mut port, &mut proto, &mut g2out, &stats, "end of file");
                status(sink, "disconnect", "end of file".into());
            }
            Ok(n) => {
                let (mono, wall) = (mono_ns(), wall_ns());
                let mut blocks = Vec::new();
                match &mut proto {
                    Proto::Gen2(d) => {
                        d.push(&buf[..n], &mut g2out);
                        for b in g2out.drain(..) {
                            blocks.push(StampedBlock::from_gen2(seq, mono, wall, &b));
                            seq += 1;
                        }
                    }
                    Proto::Gen3 { parser, module, sent_at, .. } => {
                        parser.push(&buf[..n], &mut g3out);
                        for r in g3out.drain(..) {
                            *sent_at = None;
                            let counts = r.counts.iter().flatten().copied().collect();
                            let _ = module;
                            blocks.push(StampedBlock { seq, mono_ns: mono, wall_ns: wall, part: Part::Tip, group: 0, status: 1, counts, trailer: vec![] });
                            seq += 1;
                        }
                    }
                }
                if let Ok(mut s) = stats.lock() {
                    s.bytes += n as u64;
                    s.blocks += blocks.len() as u64;
                    update_decoder_stats(&mut s, &proto);
                }
                if !blocks.is_empty() {
                    sink(PortEvent::Blocks { port: cfg.index, blocks });
                }
            }
            Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {
                // Idle line: a complete block held for lookahead is whole.
                if let Proto::Gen2(d) = &mut proto {
                    if d.has_ambiguous() {
                        d.flush(&mut g2out);
                        emit_gen2(&mut g2out, cfg.index, &mut seq, &stats, sink);
                    }
                }
            }
            Err(e) => {
                if let Ok(mut s) = stats.lock() {
                    s.read_errors += 1;
                }
                let detail = e.to_string();
                disconnect(&mut port, &mut proto, &mut g2out, &stats, &detail);
                status(sink, "disconnect", detail);
            }
        }
    }
    // Stream ends: count any partial block.
    if let Proto::Gen2(d) = &mut proto {
        d.reset(&mut g2out);
        emit_gen2(&mut g2out, cfg.index, &mut seq, &stats, sink);
    }
    if let Ok(mut s) = stats.lock() {
        update_decoder_stats(&mut s, &proto);
    }
}

/// Stamp (now) and hand over blocks decided without a read (idle flush, end of stream).
fn emit_gen2(out: &mut Vec<Gen2Block>, port: usize, seq: &mut u64, stats: &Mutex<PortStats>, sink: &mut dyn FnMut(PortEvent)) {
    if out.is_empty() {
        return;
    }
    let (mono, wall) = (mono_ns(), wall_ns());
    let blocks: Vec<_> = out
        .drain(..)
        .map(|b| {
            *seq += 1;
            StampedBlock::from_gen2(*seq - 1, mono, wall, &b)
        })
        .collect();
    if let Ok(mut s) = stats.lock() {
        s.blocks += blocks.len() as u64;
    }
    sink(PortEvent::Blocks { port, blocks });
}

fn update_decoder_stats(s: &mut PortStats, proto: &Proto) {
    match proto {
        Proto::Gen2(d) => s.gen2 = d.stats().clone(),
        Proto::Gen3 { parser, .. } => s.gen3 = parser.stats().clone(),
    }
}

fn disconnect(port: &mut Option<serialport::TTYPort>, proto: &mut Proto, out: &mut Vec<Gen2Block>, stats: &Arc<Mutex<PortStats>>, _why: &str) {
    *port = None;
    match proto {
        // Blocks cut by the disconnect are counted as bad_length; a complete one is kept.
        Proto::Gen2(d) => d.reset(out),
        Proto::Gen3 { parser, sent_at, .. } => {
            parser.reset();
            *sent_at = None;
        }
    }
    if let Ok(mut s) = stats.lock() {
        s.disconnects += 1;
    }
}
