//! The emulator's life without a well-behaved reader: none attached, or one that stops
//! reading. It must end (within `--reader-timeout`) and say why. (Stopped by SIGTERM, it
//! leaves a summary and a whole timing file: tacdex_log's tests/emulate_cli.rs, through the
//! CLI, which owns the signal.)
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::time::{Duration, Instant};

use paxini_protocol::emulator::{self, EmulatorConfig, Faults};
use paxini_protocol::hand::Profile;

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
    assert!(emulator::wait_for_link(&link, Duration::from_secs(10)), "no pty link");
    // Open the port and never read it.
    let held = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOCTTY).open(&link).unwrap();
    let t0 = Instant::now();
    let r = em.join().unwrap();
    drop(held);
    let e = r.expect_err("the reader never read");
    assert!(t0.elapsed() < Duration::from_secs(10), "took {:?}", t0.elapsed());
    assert!(e.to_string().contains("read nothing"), "{e}");
}
