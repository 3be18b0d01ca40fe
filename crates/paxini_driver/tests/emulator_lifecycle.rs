//! The emulator's life without a well-behaved reader: none attached, one that stops
//! reading, and SIGTERM. It must end (within `--reader-timeout`), say why, and leave a
//! summary and a whole timing file when stopped by a signal.
use std::io::Read;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use paxini_driver::emulator::{self, EmulatorConfig, Faults};
use paxini_driver::hand::Profile;

fn config(link: &Path, frames: u64, reader_timeout: f64) -> EmulatorConfig {
    EmulatorConfig {
        profile: Profile::Gen2,
        link: link.to_path_buf(),
        rate_hz: 2000.0,
        frames,
        faults: Faults::default(),
        seed: 1,
        disconnect_at: vec![],
        reader_timeout: Duration::from_secs_f64(reader_timeout),
        timing: None,
        gen3_taxels: 15,
    }
}

fn wait_for(link: &Path) {
    let t0 = Instant::now();
    while !link.exists() {
        assert!(t0.elapsed() < Duration::from_secs(10), "no pty link");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn no_reader_times_out() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pax");
    let t0 = Instant::now();
    let e = emulator::run(&config(&link, 100, 0.5), |_| {}).expect_err("no reader ever came");
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(5), "took {took:?} with --reader-timeout 0.5");
    assert!(e.to_string().contains("no reader") && e.to_string().contains("reader-timeout"), "{e}");
    assert!(!link.exists(), "the pty link outlived the emulator");
}

#[test]
fn reader_that_stops_reading_times_out() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pax");
    let l2 = link.clone();
    // 100k frames of 200 bytes fill any pty buffer long before they are sent.
    let em = std::thread::spawn(move || emulator::run(&config(&l2, 100_000, 0.5), |_| {}));
    wait_for(&link);
    // Open the port and never read it.
    let held = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOCTTY).open(&link).unwrap();
    let t0 = Instant::now();
    let r = em.join().unwrap();
    drop(held);
    let e = r.expect_err("the reader never read");
    assert!(t0.elapsed() < Duration::from_secs(10), "took {:?}", t0.elapsed());
    assert!(e.to_string().contains("read nothing"), "{e}");
}

#[test]
fn sigterm_prints_a_summary_and_finishes_the_timing_file() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pax");
    let timing = dir.path().join("timing.txt");
    let mut child = Command::new(env!("CARGO_BIN_EXE_tacdex-log"))
        .args(["emulate", "--link", link.to_str().unwrap(), "--rate", "500", "--frames", "1000000", "--timing", timing.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(&link);
    let mut port = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK).open(&link).unwrap();
    let t0 = Instant::now();
    let mut buf = vec![0u8; 1 << 16];
    while t0.elapsed() < Duration::from_millis(700) {
        let _ = port.read(&mut buf);
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: signalling the child we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_secs(5) {
        let _ = port.read(&mut buf);
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = child.wait().unwrap();
    let mut out = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    assert!(status.success(), "exit {status:?}");
    let s: serde_json::Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("no JSON summary ({e}): {out:?}"));
    assert_eq!(s["stopped_by"], "signal");
    let frames = s["frames_sent"].as_u64().unwrap();
    assert!(frames > 50, "{s}");
    let text = std::fs::read_to_string(&timing).unwrap();
    assert!(text.ends_with('\n'), "timing file cut mid-line");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() as u64, frames, "one line per frame sent");
    assert_eq!(lines.last().unwrap().split(' ').next().unwrap(), (frames - 1).to_string());
}
