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
//! (the block cut to 1..49 bytes), `status` (an invalid status byte), `pause` (up to 100 ms
//! of silence before the block), `disconnect` (per frame: after it, the pty vanishes for up
//! to 1 s and reappears at the path). flip, truncate and status make their block
//! unacceptable to any decoder; the others leave every block acceptable.
use std::collections::BTreeMap;
use std::ffi::CStr;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::{DriverError, Result};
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
                .ok_or_else(|| DriverError::Config(format!("fault '{item}': expected kind=probability")))?;
            if !FAULT_KINDS.contains(&k) {
                return Err(DriverError::Config(format!("unknown fault kind '{k}'; expected one of {}", FAULT_KINDS.join(", "))));
            }
            let v: f64 = v.parse().map_err(|_| DriverError::Config(format!("fault '{k}': '{v}' is not a number")))?;
            if !(0.0..=1.0).contains(&v) {
                return Err(DriverError::Config(format!("fault '{k}': probability {v} is not in [0, 1]")));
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
}

struct Pty {
    master: OwnedFd,
}

fn errno_err(what: &str) -> DriverError {
    DriverError::io(what.to_string(), std::io::Error::last_os_error())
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
            let tmp = link.with_extension(format!("tmp{}", std::process::id()));
            let _ = std::fs::remove_file(&tmp);
            std::os::unix::fs::symlink(&slave_name, &tmp).map_err(|e| DriverError::io(format!("symlink {}", tmp.display()), e))?;
            std::fs::rename(&tmp, link).map_err(|e| DriverError::io(format!("link {}", link.display()), e))?;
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

    fn wait_reader(&self, timeout: Duration) -> Result<()> {
        let t0 = Instant::now();
        while self.hung_up() {
            if t0.elapsed() > timeout {
                return Err(DriverError::Io {
                    context: "emulator".into(),
                    source: std::io::Error::new(std::io::ErrorKind::TimedOut, format!("no reader opened the pty within {:.1} s", timeout.as_secs_f64())),
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        // Let the reader finish configuring the port (termios) before data flows.
        std::thread::sleep(Duration::from_millis(20));
        Ok(())
    }

    fn write_all(&self, mut data: &[u8]) -> Result<()> {
        while !data.is_empty() {
            // SAFETY: writing from a live slice to our fd.
            let n = unsafe { libc::write(self.master.as_raw_fd(), data.as_ptr().cast(), data.len()) };
            if n < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(DriverError::io("emulator write", e));
            }
            data = &data[n as usize..];
        }
        Ok(())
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

pub fn run(cfg: &EmulatorConfig, mut log: impl FnMut(&str)) -> Result<EmulatorSummary> {
    if cfg.rate_hz <= 0.0 || !cfg.rate_hz.is_finite() {
        return Err(DriverError::Config(format!("--rate must be > 0, got {}", cfg.rate_hz)));
    }
    let mut rng = Rng::new(cfg.seed);
    let mut sims: Vec<SensorSim> = (0..4).map(|_| SensorSim::new(&mut rng)).collect();
    let mut s = EmulatorSummary { profile: cfg.profile.as_str().into(), ..Default::default() };
    for k in FAULT_KINDS {
        s.faults.insert(k.to_string(), 0);
    }
    let mut timing = match &cfg.timing {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(|e| DriverError::io(format!("create {}", p.display()), e))?)),
        None => None,
    };
    let mut pty = Pty::create(&cfg.link)?;
    log(&format!("emulator: {} pty linked at {}, waiting for a reader", cfg.profile.as_str(), cfg.link.display()));
    pty.wait_reader(cfg.reader_timeout)?;
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let dt = 1.0 / cfg.rate_hz;
    let t0 = Instant::now();
    let mut next = Instant::now();
    let mut block_index = 0u64;
    let mut gen3_buf = Vec::new();
    // The previous block was truncated: the next must start with an intact header right
    // away (no garbage, no header flip), or no decoder could tell where the cut was.
    let mut after_truncate = false;
    let mut rbuf = [0u8; 512];
    let bump = |s: &mut EmulatorSummary, k: &str| *s.faults.get_mut(k).expect("kind") += 1;
    for frame in 0..cfg.frames {
        match cfg.profile {
            Profile::Gen2 => {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                next += period;
                let mut out: Vec<u8> = Vec::with_capacity(256);
                for (k, (tag, g)) in FRAME_ORDER.iter().enumerate() {
                    let part = if *tag == TAG_PULP { Part::Pulp } else { Part::Tip };
                    let counts = sims[k].counts(&mut rng, dt);
                    let idx = block_index;
                    block_index += 1;
                    let trailer = [(idx & 0x7F) as u8, ((idx >> 7) & 0x7F) as u8];
                    let mut b = encode_block(part, (*g == GROUP_SECOND) as u8, 1, &counts, trailer).to_vec();
                    // pause: silence before this block
                    if rng.f64() < cfg.faults.get("pause") {
                        bump(&mut s, "pause");
                        pty.write_all(&out)?;
                        s.bytes_sent += out.len() as u64;
                        out.clear();
                        std::thread::sleep(Duration::from_micros(rng.range(1, 100_000)));
                    }
                    if rng.f64() < cfg.faults.get("garbage") && !after_truncate {
                        bump(&mut s, "garbage");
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
                    if rng.f64() < cfg.faults.get("status") {
                        bump(&mut s, "status");
                        let mut v = rng.range(0, 0x7F) as u8;
                        if v == 1 {
                            v = 0;
                        }
                        b[2] = v;
                        corrupted = true;
                    }
                    if rng.f64() < cfg.faults.get("flip") {
                        bump(&mut s, "flip");
                        let byte = if after_truncate { 2 } else { rng.range(0, 2) as usize };
                        let bit = rng.range(0, 7);
                        b[byte] ^= 1 << bit;
                        corrupted = true;
                    }
                    after_truncate = false;
                    if rng.f64() < cfg.faults.get("truncate") {
                        bump(&mut s, "truncate");
                        b.truncate(rng.range(1, 49) as usize);
                        corrupted = true;
                        after_truncate = true;
                    }
                    if corrupted {
                        s.blocks_corrupted += 1;
                        s.corrupted_blocks.push(idx);
                    }
                    out.extend_from_slice(&b);
                    s.blocks_sent += 1;
                }
                pty.write_all(&out)?;
                let t = mono_ns();
                s.bytes_sent += out.len() as u64;
                s.frames_sent += 1;
                if frame == 0 {
                    s.first_frame_mono_ns = t;
                }
                s.last_frame_mono_ns = t;
                if let Some(w) = timing.as_mut() {
                    use std::io::Write;
                    let _ = writeln!(w, "{frame} {t}");
                }
            }
            Profile::Gen3 => {
                // Answer one read request per frame.
                let deadline = Instant::now() + Duration::from_secs(5);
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
                    if Instant::now() > deadline {
                        break None;
                    }
                    let n = pty.read_some(&mut rbuf, 20);
                    gen3_buf.extend_from_slice(&rbuf[..n]);
                };
                let Some((addr, reg, count)) = req else {
                    return Err(DriverError::Io {
                        context: "emulator".into(),
                        source: std::io::Error::new(std::io::ErrorKind::TimedOut, "gen3: no read request from the reader within 5 s"),
                    });
                };
                let taxels = (count as usize / 3).max(1);
                let mut payload = Vec::with_capacity(taxels * 3);
                let c = sims[0].counts(&mut rng, dt);
                for i in 0..taxels {
                    let t = c[i % TAXELS];
                    payload.extend_from_slice(&[t[0] as i8 as u8, t[1] as i8 as u8, t[2] as u8]);
                }
                let resp = gen3::build_response(addr, reg, &payload, false);
                pty.write_all(&resp)?;
                s.bytes_sent += resp.len() as u64;
                s.blocks_sent += 1;
                s.frames_sent += 1;
                let t = mono_ns();
                if frame == 0 {
                    s.first_frame_mono_ns = t;
                }
                s.last_frame_mono_ns = t;
            }
        }
        let last = frame + 1 == cfg.frames;
        if !last && (cfg.disconnect_at.contains(&(frame + 1)) || rng.f64() < cfg.faults.get("disconnect")) {
            bump(&mut s, "disconnect");
            s.disconnects += 1;
            after_truncate = false; // the reader resets its decoder on reconnect
            // Give the reader time to drain what was written, then vanish.
            std::thread::sleep(Duration::from_millis(150));
            drop(pty);
            let _ = std::fs::remove_file(&cfg.link);
            let gone = Duration::from_millis(rng.range(200, 1000));
            log(&format!("emulator: disconnected after frame {} for {} ms", frame + 1, gone.as_millis()));
            std::thread::sleep(gone);
            pty = Pty::create(&cfg.link)?;
            pty.wait_reader(cfg.reader_timeout)?;
            next = Instant::now();
        }
    }
    if let Some(mut w) = timing {
        use std::io::Write;
        let _ = w.flush();
    }
    // Let the reader drain before the pty goes away.
    let t_end = Instant::now();
    while t_end.elapsed() < Duration::from_millis(300) && !pty.hung_up() {
        std::thread::sleep(Duration::from_millis(20));
    }
    s.elapsed_s = t0.elapsed().as_secs_f64();
    drop(pty);
    let _ = std::fs::remove_file(&cfg.link);
    Ok(s)
}
