//! Emulator -> pty -> PortReader, in one process: exactly the uncorrupted blocks arrive,
//! in order, and a disconnect costs nothing but one reconnect.
use std::sync::mpsc;
use std::time::Duration;

use paxini_protocol::emulator::{self, EmulatorConfig, Faults};
use paxini_protocol::hand::Profile;
use paxini_protocol::port::{PortConfig, PortEvent, PortReader};

fn run(faults: &str, disconnect_at: Vec<u64>, seed: u64) -> (emulator::EmulatorSummary, Vec<Vec<u8>>, u64) {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pax");
    let cfg = EmulatorConfig {
        profile: Profile::Gen2,
        link: link.clone(),
        rate_hz: 500.0,
        frames: 600,
        faults: Faults::parse(faults).unwrap(),
        seed,
        disconnect_at,
        reader_timeout: Duration::from_secs(20),
        timing: None,
        gen3_taxels: 15,
    };
    let em = std::thread::spawn(move || emulator::run(&cfg, |_| {}).unwrap());
    assert!(emulator::wait_for_link(&link, Duration::from_secs(10)), "no pty link");
    let (tx, rx) = mpsc::channel();
    let mut reader = PortReader::start(PortConfig::gen2(link.to_str().unwrap(), 0), move |e| {
        let _ = tx.send(e);
    })
    .unwrap();
    let summary = em.join().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let stats = reader.stop();
    drop(reader);
    let mut trailers = Vec::new();
    for e in rx.iter() {
        if let PortEvent::Blocks { blocks, .. } = e {
            trailers.extend(blocks.into_iter().map(|b| b.trailer));
        }
    }
    (summary, trailers, stats.reconnects)
}

fn expected(s: &emulator::EmulatorSummary) -> Vec<Vec<u8>> {
    (0..s.blocks_sent)
        .filter(|i| !s.corrupted_blocks.contains(i))
        .map(|i| vec![(i & 0x7F) as u8, ((i >> 7) & 0x7F) as u8])
        .collect()
}

#[test]
fn faults_lose_exactly_the_corrupted_blocks() {
    let (s, got, reconnects) = run("garbage=0.05,flip=0.03,truncate=0.04,status=0.03,pause=0.005", vec![], 99);
    assert!(s.blocks_corrupted > 20, "{s:?}");
    assert_eq!(got.len() as u64, s.blocks_sent - s.blocks_corrupted);
    assert_eq!(got, expected(&s));
    assert_eq!(reconnects, 0);
}

#[test]
fn disconnect_and_reappear_counts_one_reconnect() {
    let (s, got, reconnects) = run("", vec![300], 5);
    assert_eq!(s.disconnects, 1);
    assert_eq!(reconnects, 1);
    assert_eq!(got, expected(&s));
}
