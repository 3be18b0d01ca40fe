//! `tacdex-log emulate` stopped by SIGTERM: the CLI's signal flag ends the emulator's run,
//! which prints a summary and leaves a whole timing file.
use std::io::Read;
use std::os::unix::fs::OpenOptionsExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use paxini_protocol::emulator;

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
    assert!(emulator::wait_for_link(&link, Duration::from_secs(10)), "no pty link");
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
