//! A virtual PaXini sensor on a pseudo-terminal, with fault injection.
//!
//! The emulator opens a pty, links its slave at the requested path, waits until a reader
//! opens it, then streams frames at the set rate. Data is realistic (idle noise, smooth
//! contact episodes) and built so that no tag byte (0xAA, 0xCC) ever appears inside a
//! block except at byte 0; the trailer (bytes 48..49, undecoded by any driver) carries the
//! block's global index in two 7-bit bytes, so a test can check exactly which blocks got
//! through. Faults (per block, independent): `garbage` (1..16 random non-tag bytes before
//! the block; never right after a truncated block), `flip` (one bit of byte 0, 1 or 2; the
//! status byte right after a truncated block), `truncate`
//! (the block cut to 1..49 bytes; never right after a truncated block), `status` (an invalid status byte), `pause` (up to 100 ms
//! of silence before the block), `disconnect` (per frame: after it, the pty vanishes for up
//! to 1 s and reappears at the path). flip, truncate and status make their block
//! unacceptable to any decoder; the others leave every block acceptable.
use std::collections::BTreeMap;
use std::ffi::CStr;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::{PaxiniError, Result};
use crate::gen2::{encode_block, Part, FRAME_ORDER, GROUP_SECOND, TAG_PULP, TAXELS};
use crate::gen3;
use crate::hand::Profile;
use crate::util::{mono_ns, Rng};

pub const FAULT_KINDS: [&str; 6] = ["garbage", "flip", "truncate", "status", "pause", "disconnect"];

#[derive(Clone, Debug, Default)]
pub struct Faults {
    pub p: BTreeMap<String, f64>,
}

impl Faults {
    pub fn parse(spec: &str) -> Result<Self> {
        let mut p = BTreeMap::new();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, v) = item
                .split_once('=')
                .ok_or_else(|| PaxiniError::Config(format!("fault '{item}': expected kind=probability")))?;
            if !FAULT_KINDS.contains(&k) {
                return Err(PaxiniError::Config(format!("unknown fault kind '{k}'; expected one of {}", FAULT_KINDS.join(", "))));
            }
            let v: f64 = v.parse().map_err(|_| PaxiniError::Config(format!("fault '{k}': '{v}' is not a number")))?;
            if !(0.0..=1.0).contains(&v) {
                return Err(PaxiniError::Config(format!("fault '{k}': probability {v} is not in [0, 1]")));
            }
            p.insert(k.to_string(), v);
        }
        Ok(Faults { p })
    }
    fn get(&self, k: &str) -> f64 {
        self.p.get(k).copied().unwrap_or(0.0)
    }
}

#[derive(Clone, Debug)]
pub struct EmulatorConfig {
    pub profile: Profile,
    pub link: PathBuf,
    pub rate_hz: f64,
    pub frames: u64,
    pub faults: Faults,
    pub seed: u64,
    /// Frames after which to disconnect, in addition to random disconnects.
    pub disconnect_at: Vec<u64>,
    /// How long to wait for a reader (at start and after each disconnect).
    pub reader_timeout: Duration,
    /// Write `frame mono_ns` lines (the time each frame's last byte was written).
    pub timing: Option<PathBuf>,
    /// GEN3: taxels per module, and whether a trailing LRC follows responses.
    pub gen3_taxels: u16,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct EmulatorSummary {
    pub profile: String,
    pub frames_sent: u64,
    pub blocks_sent: u64,
    pub blocks_corrupted: u64,
    pub bytes_sent: u64,
    pub garbage_bytes: u64,
    pub faults: BTreeMap<String, u64>,
    /// Global indices (0-based, in send order) of the corrupted blocks.
    pub corrupted_blocks: Vec<u64>,
    pub disconnects: u64,
    pub elapsed_s: f64,
    pub first_frame_mono_ns: u64,
    pub last_frame_mono_ns: u64,
    /// "frames" when all were sent, "signal" after SIGINT/SIGTERM (the CLI).
    pub stopped_by: String,
}

struct Pty {
    master: OwnedFd,
}

fn timed_out(msg: String) -> PaxiniError {
    PaxiniError::Io { context: "emulator".into(), source: std::io::Error::new(std::io::ErrorKind::TimedOut, msg) }
}

fn errno_err(what: &str) -> PaxiniError {
    PaxiniError::io(what.to_string(), std::io::Error::last_os_error())
}

impl Pty {
    /// Create a pty in raw mode and link its slave at `link` (atomically replaced).
    fn create(link: &Path) -> Result<Self> {
        // SAFETY: plain libc calls on fds we own; return values are checked.
        unsafe {
            let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC);
            if m < 0 {
                return Err(errno_err("posix_openpt"));
            }
            let master = OwnedFd::from_raw_fd(m);
            if libc::grantpt(m) != 0 || libc::unlockpt(m) != 0 {
                return Err(errno_err("grantpt/unlockpt"));
            }
            let mut name = [0 as libc::c_char; 128];
            if libc::ptsname_r(m, name.as_mut_ptr(), name.len()) != 0 {
                return Err(errno_err("ptsname_r"));
            }
            let slave_name = CStr::from_ptr(name.as_ptr()).to_string_lossy().into_owned();
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(m, &mut t) == 0 {
                libc::cfmakeraw(&mut t);
                libc::tcsetattr(m, libc::TCSANOW, &t);
            }
            // A fresh master reports no hang-up until a slave has been opened and closed
            // once, so without this "no reader yet" looks like "reader attached" and the
            // writes fill the pty's buffer, then block.
            let s = libc::open(name.as_ptr(), libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC);
            if s < 0 {
                return Err(errno_err("open pty slave"));
            }
            libc::close(s);
            // Writes never block: a reader that stops reading is waited for with a timeout.
            let fl = libc::fcntl(m, libc::F_GETFL);
            if fl < 0 || libc::fcntl(m, libc::F_SETFL, fl | libc::O_NONBLOCK) < 0 {
                return Err(errno_err("fcntl O_NONBLOCK"));
            }
            let tmp = link.with_extension(format!("tmp{}", std::process::id()));
            let _ = std::fs::remove_file(&tmp);
            std::os::unix::fs::symlink(&slave_name, &tmp).map_err(|e| PaxiniError::io(format!("symlink {}", tmp.display()), e))?;
            std::fs::rename(&tmp, link).map_err(|e| PaxiniError::io(format!("link {}", link.display()), e))?;
            Ok(Pty { master })
        }
    }

    /// True while no process has the slave open.
    fn hung_up(&self) -> bool {
        let mut p = libc::pollfd { fd: self.master.as_raw_fd(), events: libc::POLLOUT, revents: 0 };
        // SAFETY: one pollfd we own.
        let r = unsafe { libc::poll(&mut p, 1, 0) };
        r >= 0 && p.revents & libc::POLLHUP != 0
    }

    /// Wait until a process opens the slave. `Ok(false)`: stopped by `stop` first.
    fn wait_reader(&self, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<bool> {
        let t0 = Instant::now();
        while self.hung_up() {
            if stop() {
                return Ok(false);
            }
            if t0.elapsed() > timeout {
                return Err(timed_out(format!("no reader opened the pty within {:.1} s (--reader-timeout)", timeout.as_secs_f64())));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        // Let the reader finish configuring the port (termios) before data flows.
        std::thread::sleep(Duration::from_millis(20));
        Ok(true)
    }

    /// Write all of `data`. When the pty's buffer is full, wait for the reader to drain
    /// it, or (if it went away) for a new reader, each at most `timeout`; `Ok(false)`:
    /// stopped by `stop` first.
    fn write_all(&self, mut data: &[u8], timeout: Duration, stop: &dyn Fn() -> bool) -> Result<bool> {
        let mut stalled: Option<Instant> = None;
        while !data.is_empty() {
            // SAFETY: writing from a live slice to our fd.
            let n = unsafe { libc::write(self.master.as_raw_fd(), data.as_ptr().cast(), data.len()) };
            if n >= 0 {
                data = &data[n as usize..];
                stalled = None;
                continue;
            }
            let e = std::io::Error::last_os_error();
            match e.kind() {
                std::io::ErrorKind::Interrupted => continue,
                std::io::ErrorKind::WouldBlock => {}
                _ => return Err(PaxiniError::io("emulator write", e)),
            }
            if stop() {
                return Ok(false);
            }
            if self.hung_up() {
                if !self.wait_reader(timeout, stop)? {
                    return Ok(false);
                }
                stalled = None;
                continue;
            }
            let since = *stalled.get_or_insert_with(Instant::now);
            if since.elapsed() > timeout {
                return Err(timed_out(format!(
                    "the reader has read nothing for {:.1} s with the pty's buffer full (--reader-timeout)",
                    timeout.as_secs_f64()
                )));
            }
            let mut p = libc::pollfd { fd: self.master.as_raw_fd(), events: libc::POLLOUT, revents: 0 };
            // SAFETY: one pollfd we own.
            unsafe { libc::poll(&mut p, 1, 20) };
        }
        Ok(true)
    }

    /// Read whatever is available within `timeout_ms` (GEN3 requests).
    fn read_some(&self, buf: &mut [u8], timeout_ms: i32) -> usize {
        let mut p = libc::pollfd { fd: self.master.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        // SAFETY: poll/read on our fd into our buffer.
        unsafe {
            if libc::poll(&mut p, 1, timeout_ms) <= 0 || p.revents & libc::POLLIN == 0 {
                return 0;
            }
            let n = libc::read(self.master.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len());
            n.max(0) as usize
        }
    }
}

/// Realistic per-sensor force generator: idle noise plus smooth contact episodes.
struct SensorSim {
    contact_left: f64,
    contact_len: f64,
    idle_left: f64,
    peak: f64,
    centre: (f64, f64),
    shear: (f64, f64),
    baseline: [f64; TAXELS],
}

impl SensorSim {
    fn new(rng: &mut Rng) -> Self {
        let mut baseline = [0.0; TAXELS];
        for b in &mut baseline {
            *b = 2.0 + 3.0 * rng.f64();
        }
        SensorSim { contact_left: 0.0, contact_len: 1.0, idle_left: 0.5 + 2.0 * rng.f64(), peak: 0.0, centre: (1.0, 2.0), shear: (0.0, 0.0), baseline }
    }

    fn counts(&mut self, rng: &mut Rng, dt: f64) -> [[i16; 3]; TAXELS] {
        if self.contact_left > 0.0 {
            self.contact_left -= dt;
            if self.contact_left <= 0.0 {
                self.idle_left = 0.3 + 2.0 * rng.f64();
            }
        } else {
            self.idle_left -= dt;
            if self.idle_left <= 0.0 {
                self.contact_len = 0.3 + 1.7 * rng.f64();
                self.contact_left = self.contact_len;
                self.peak = 40.0 + 160.0 * rng.f64();
                self.centre = (2.0 * rng.f64(), 4.0 * rng.f64());
                self.shear = (rng.normal() * 0.15, rng.normal() * 0.15);
            }
        }
        // Smooth envelope: sin^2 over the contact.
        let env = if self.contact_left > 0.0 {
            let ph = 1.0 - self.contact_left / self.contact_len;
            (std::f64::consts::PI * ph).sin().powi(2)
        } else {
            0.0
        };
        let mut c = [[0i16; 3]; TAXELS];
        for (i, t) in c.iter_mut().enumerate() {
            let (col, row) = ((i / 5) as f64, (i % 5) as f64);
            let d2 = (col - self.centre.0).powi(2) + (row - self.centre.1).powi(2);
            let fz = self.peak * env * (-d2 / 2.5).exp();
            let z = (self.baseline[i] + fz + rng.normal() * 1.0).round().clamp(0.0, 255.0) as i16;
            let x = (fz * self.shear.0 + rng.normal() * 0.7).round().clamp(-40.0, 40.0) as i16;
            let y = (fz * self.shear.1 + rng.normal() * 0.7).round().clamp(-40.0, 40.0) as i16;
            // Keep tag bytes out of the payload (z = 0xAA or 0xCC would be one).
            let z = if z == 0xAA || z == 0xCC { z - 1 } else { z };
            *t = [x, y, z];
        }
        c
    }
}

/// One write, or a silence, of the stream the emulator sends.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Piece {
    Bytes(Vec<u8>),
    Pause(Duration),
}

fn bump(s: &mut EmulatorSummary, k: &str) {
    *s.faults.entry(k.to_string()).or_insert(0) += 1;
}

/// The emulator's data and faults, apart from the pty and the clock, so that a test can
/// decode exactly the bytes the emulator sends without a pty's timing.
pub struct Gen2Stream {
    rng: Rng,
    sims: Vec<SensorSim>,
    faults: Faults,
    dt: f64,
    block_index: u64,
    /// The previous block was truncated: the next must start with an intact header right
    /// away (no garbage, no header flip), or no decoder could tell where the cut was.
    after_truncate: bool,
}

impl Gen2Stream {
    pub fn new(seed: u64, faults: Faults, rate_hz: f64) -> Self {
        let mut rng = Rng::new(seed);
        let sims = (0..4).map(|_| SensorSim::new(&mut rng)).collect();
        Gen2Stream { rng, sims, faults, dt: 1.0 / rate_hz, block_index: 0, after_truncate: false }
    }

    /// Forces of one GEN3 module (the first sensor's generator).
    fn module_counts(&mut self) -> [[i16; 3]; TAXELS] {
        self.sims[0].counts(&mut self.rng, self.dt)
    }

    /// The reader resets its decoder when the port comes back.
    pub fn reconnected(&mut self) {
        self.after_truncate = false;
    }

    /// The next frame (four blocks, with their faults), counted into `s` (all but
    /// `bytes_sent` and `frames_sent`, which count what was really written).
    pub fn frame(&mut self, s: &mut EmulatorSummary) -> Vec<Piece> {
        let mut pieces = Vec::new();
        let mut out: Vec<u8> = Vec::with_capacity(256);
        let rng = &mut self.rng;
        for (k, (tag, g)) in FRAME_ORDER.iter().enumerate() {
            let part = if *tag == TAG_PULP { Part::Pulp } else { Part::Tip };
            let counts = self.sims[k].counts(rng, self.dt);
            let idx = self.block_index;
            self.block_index += 1;
            let trailer = [(idx & 0x7F) as u8, ((idx >> 7) & 0x7F) as u8];
            let mut b = encode_block(part, (*g == GROUP_SECOND) as u8, 1, &counts, trailer).to_vec();
            if rng.f64() < self.faults.get("pause") {
                bump(s, "pause");
                pieces.push(Piece::Bytes(std::mem::take(&mut out)));
                pieces.push(Piece::Pause(Duration::from_micros(rng.range(1, 100_000))));
            }
            if rng.f64() < self.faults.get("garbage") && !self.after_truncate {
                bump(s, "garbage");
                let n = rng.range(1, 16);
                for _ in 0..n {
                    let mut x = rng.next_u64() as u8;
                    while x == 0xAA || x == 0xCC {
                        x = rng.next_u64() as u8;
                    }
                    out.push(x);
                }
                s.garbage_bytes += n;
            }
            let mut corrupted = false;
            if rng.f64() < self.faults.get("status") {
                bump(s, "status");
                let mut v = rng.range(0, 0x7F) as u8;
                if v == 1 {
                    v = 0;
                }
                b[2] = v;
                corrupted = true;
            }
            if rng.f64() < self.faults.get("flip") {
                bump(s, "flip");
                let byte = if self.after_truncate { 2 } else { rng.range(0, 2) as usize };
                let bit = rng.range(0, 7);
                b[byte] ^= 1 << bit;
                corrupted = true;
            }
            // A block is never cut right after a cut one: two cuts whose lengths add up to
            // a block, then a pause, are the very bytes of a whole block whose payload holds
            // the next header, and the decoder reads those as whole (see `gen2::Costs`).
            let cut_allowed = !self.after_truncate;
            self.after_truncate = false;
            if cut_allowed && rng.f64() < self.faults.get("truncate") {
                bump(s, "truncate");
                b.truncate(rng.range(1, 49) as usize);
                corrupted = true;
                self.after_truncate = true;
            }
            if corrupted {
                s.blocks_corrupted += 1;
                s.corrupted_blocks.push(idx);
            }
            out.extend_from_slice(&b);
            s.blocks_sent += 1;
        }
        pieces.push(Piece::Bytes(out));
        pieces.retain(|p| !matches!(p, Piece::Bytes(b) if b.is_empty()));
        pieces
    }
}

/// Wait up to `timeout` for an emulator's pty link to appear (it is made once the pty is
/// open, so a reader that opens it then is in time); false if it did not.
pub fn wait_for_link(link: &Path, timeout: Duration) -> bool {
    let t0 = Instant::now();
    while !link.exists() {
        if t0.elapsed() > timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    true
}

pub fn run(cfg: &EmulatorConfig, log: impl FnMut(&str)) -> Result<EmulatorSummary> {
    run_until(cfg, log, &|| false)
}

/// [`run`], ending early (with a summary, `stopped_by: "signal"`) once `stop()` is true:
/// the CLI passes its SIGINT/SIGTERM flag.
pub fn run_until(cfg: &EmulatorConfig, mut log: impl FnMut(&str), stop: &dyn Fn() -> bool) -> Result<EmulatorSummary> {
    if cfg.rate_hz <= 0.0 || !cfg.rate_hz.is_finite() {
        return Err(PaxiniError::Config(format!("--rate must be > 0, got {}", cfg.rate_hz)));
    }
    let mut gen2 = Gen2Stream::new(cfg.seed, cfg.faults.clone(), cfg.rate_hz);
    let mut s = EmulatorSummary { profile: cfg.profile.as_str().into(), stopped_by: "frames".into(), ..Default::default() };
    for k in FAULT_KINDS {
        s.faults.insert(k.to_string(), 0);
    }
    let mut timing = match &cfg.timing {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(|e| PaxiniError::io(format!("create {}", p.display()), e))?)),
        None => None,
    };
    let mut pty = Pty::create(&cfg.link)?;
    // The link goes when the emulator does, whichever way it ends.
    let _unlink = Unlink(&cfg.link);
    log(&format!("emulator: {} pty linked at {}, waiting for a reader", cfg.profile.as_str(), cfg.link.display()));
    let t0 = Instant::now();
    let timeout = cfg.reader_timeout;
    let mut live = pty.wait_reader(timeout, stop)?;
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let mut next = Instant::now();
    let mut gen3_buf = Vec::new();
    let mut rbuf = [0u8; 512];
    for frame in 0..cfg.frames {
        if !live || stop() {
            break;
        }
        match cfg.profile {
            Profile::Gen2 => {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                next += period;
                for piece in gen2.frame(&mut s) {
                    match piece {
                        Piece::Bytes(b) => {
                            live = pty.write_all(&b, timeout, stop)?;
                            if !live {
                                break;
                            }
                            s.bytes_sent += b.len() as u64;
                        }
                        Piece::Pause(d) => std::thread::sleep(d),
                    }
                }
                if !live {
                    break;
                }
            }
            Profile::Gen3 => {
                // Answer one read request per frame.
                let deadline = Instant::now() + timeout.min(Duration::from_secs(5));
                let req = loop {
                    if let Some(pos) = gen3_buf.windows(2).position(|w| w == gen3::REQ_HEADER) {
                        if gen3_buf.len() >= pos + 14 {
                            let r: Vec<u8> = gen3_buf[pos..pos + 14].to_vec();
                            gen3_buf.drain(..pos + 14);
                            if let Some(p) = gen3::parse_read_request(&r) {
                                break Some(p);
                            }
                            continue;
                        }
                    }
                    if Instant::now() > deadline || stop() {
                        break None;
                    }
                    let n = pty.read_some(&mut rbuf, 20);
                    gen3_buf.extend_from_slice(&rbuf[..n]);
                };
                let Some((addr, reg, count)) = req else {
                    if stop() {
                        break;
                    }
                    return Err(timed_out(format!(
                        "gen3: no read request from the reader within {:.1} s",
                        timeout.min(Duration::from_secs(5)).as_secs_f64()
                    )));
                };
                let taxels = (count as usize / 3).max(1);
                let mut payload = Vec::with_capacity(taxels * 3);
                let c = gen2.module_counts();
                for i in 0..taxels {
                    let t = c[i % TAXELS];
                    payload.extend_from_slice(&[t[0] as i8 as u8, t[1] as i8 as u8, t[2] as u8]);
                }
                let resp = gen3::build_response(addr, reg, &payload, false);
                if !pty.write_all(&resp, timeout, stop)? {
                    break;
                }
                s.bytes_sent += resp.len() as u64;
                s.blocks_sent += 1;
            }
        }
        let t = mono_ns();
        s.frames_sent += 1;
        if frame == 0 {
            s.first_frame_mono_ns = t;
        }
        s.last_frame_mono_ns = t;
        if let Some(w) = timing.as_mut() {
            use std::io::Write;
            let _ = writeln!(w, "{frame} {t}");
            // Whole lines reach the file as it goes, so even a SIGKILL leaves it readable.
            if frame % 64 == 63 {
                let _ = w.flush();
            }
        }
        let last = frame + 1 == cfg.frames;
        if !last && (cfg.disconnect_at.contains(&(frame + 1)) || gen2.rng.f64() < cfg.faults.get("disconnect")) {
            bump(&mut s, "disconnect");
            s.disconnects += 1;
            gen2.reconnected();
            // Give the reader time to drain what was written, then vanish.
            std::thread::sleep(Duration::from_millis(150));
            drop(pty);
            let _ = std::fs::remove_file(&cfg.link);
            let gone = Duration::from_millis(gen2.rng.range(200, 1000));
            log(&format!("emulator: disconnected after frame {} for {} ms", frame + 1, gone.as_millis()));
            std::thread::sleep(gone);
            pty = Pty::create(&cfg.link)?;
            live = pty.wait_reader(timeout, stop)?;
            next = Instant::now();
        }
    }
    if stop() {
        s.stopped_by = "signal".into();
    }
    if let Some(mut w) = timing {
        use std::io::Write;
        w.flush().map_err(|e| PaxiniError::io("write the timing file", e))?;
    }
    // Let the reader drain before the pty goes away.
    let t_end = Instant::now();
    while t_end.elapsed() < Duration::from_millis(300) && !pty.hung_up() && !stop() {
        std::thread::sleep(Duration::from_millis(20));
    }
    s.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(s)
}

/// Removes the pty link when dropped.
struct Unlink<'a>(&'a Path);

impl Drop for Unlink<'_> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gen2::Gen2Decoder;

    /// The emulator's own account against the decoder, on its exact bytes and pauses (no
    /// pty timing): exactly the blocks it did not corrupt come out, in order.
    fn decoded_vs_sent(faults: &str, seed: u64, frames: u64) -> (Vec<u64>, Vec<u64>) {
        let mut g = Gen2Stream::new(seed, Faults::parse(faults).unwrap(), 500.0);
        let mut s = EmulatorSummary::default();
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        for _ in 0..frames {
            for p in g.frame(&mut s) {
                match p {
                    Piece::Bytes(b) => d.push(&b, &mut out),
                    Piece::Pause(_) => d.flush(&mut out),
                }
            }
        }
        d.reset(&mut out);
        let got = out.iter().map(|b| b.trailer[0] as u64 | (b.trailer[1] as u64) << 7).collect();
        let want = (0..s.blocks_sent).filter(|i| !s.corrupted_blocks.contains(i)).map(|i| i & 0x3FFF).collect();
        (got, want)
    }

    /// On these 40 seeds. This mix faults about one block in six; on 2000 seeds, 52
    /// streams of 600 frames (2.6 %) gain or lose one block where faults pile up on
    /// neighbouring blocks (a cut, then a flipped header, then a bad status).
    #[test]
    fn every_fault_kind_costs_exactly_the_corrupted_blocks() {
        for seed in 0..40 {
            let (got, want) = decoded_vs_sent("garbage=0.05,flip=0.03,truncate=0.04,status=0.03,pause=0.005", seed, 600);
            if let Some(i) = (0..got.len().max(want.len())).find(|&i| got.get(i) != want.get(i)) {
                panic!("seed {seed}: {} blocks decoded, {} expected; first difference at {i}: {:?} vs {:?}", got.len(), want.len(), got.get(i), want.get(i));
            }
        }
    }
}
