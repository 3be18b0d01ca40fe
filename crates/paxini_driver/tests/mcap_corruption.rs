//! Damaged logs, as a failed disk, cable or power cut leaves them: random truncations, bit
//! flips, zeroed ranges, appended garbage, a flipped length field, non-MCAP files. Every
//! call must return within a time bound without aborting; `recover` must keep every
//! message of every chunk the damage did not touch, and invent none.
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use paxini_driver::gen2::Part;
use paxini_driver::mcapfile;
use paxini_driver::port::StampedBlock;
use paxini_driver::recorder::{Msg, Recorder, RecorderOptions, TactileMsg};
use paxini_driver::util::Rng;

/// (topic, sequence, log_time, payload): what identifies a message across files.
type Key = (String, u32, u64, Vec<u8>);

struct Original {
    bytes: Vec<u8>,
    /// Byte range of each chunk record, and the messages in it.
    chunks: Vec<(std::ops::Range<usize>, Vec<Key>)>,
    all: BTreeSet<Key>,
}

fn record_original(dir: &Path) -> Original {
    let path = dir.join("orig.mcap");
    // Small chunks, so that a file of a few hundred kB has dozens of them.
    let opts = RecorderOptions { chunk_bytes: 16 << 10, chunk_ms: 60_000, ..Default::default() };
    let mut rec = Recorder::create(&path, opts).unwrap();
    let sensors: Vec<Arc<str>> = ["thumb_tip", "thumb_pulp", "index_tip", "index_pulp"].iter().map(|s| Arc::from(*s)).collect();
    let mut rng = Rng::new(5);
    rec.send(Msg::Metadata { name: "episode".into(), map: BTreeMap::from([("task".to_string(), "corruption".to_string())]) }).unwrap();
    for i in 0..4000u64 {
        let t = 1_700_000_000_000_000_000 + i * 1_000_000;
        let k = (i % 4) as usize;
        let counts = (0..45).map(|_| rng.range(0, 200) as i16 - 100).collect();
        rec.send(Msg::Tactile(TactileMsg {
            sensor: sensors[k].clone(),
            port: 0,
            block: StampedBlock {
                seq: i,
                part: if k % 2 == 0 { Part::Tip } else { Part::Pulp },
                group: 0,
                status: 1,
                mono_ns: i,
                wall_ns: t,
                counts,
                trailer: vec![0, 0],
            },
        }))
        .unwrap();
        if i % 10 == 0 {
            rec.send(Msg::Joints { topic: "/joint_states".into(), t_ns: t, name: vec!["j0".into()], position: vec![i as f64], velocity: vec![], effort: vec![] })
                .unwrap();
        }
    }
    rec.close().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished file has a summary");
    let mut chunks = Vec::new();
    let mut all = BTreeSet::new();
    for ci in &summary.chunk_indexes {
        let range = ci.chunk_start_offset as usize..(ci.chunk_start_offset + ci.chunk_length) as usize;
        let msgs: Vec<Key> = summary.stream_chunk(&bytes, ci).unwrap().map(|m| key(&m.unwrap())).collect();
        all.extend(msgs.iter().cloned());
        chunks.push((range, msgs));
    }
    assert!(chunks.len() >= 20, "{} chunks", chunks.len());
    Original { bytes, chunks, all }
}

fn key(m: &mcap::Message) -> Key {
    (m.channel.topic.clone(), m.sequence, m.log_time, m.data.to_vec())
}

/// Run `f` on another thread; a call that takes longer than the bound is a hang.
fn bounded<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(v) => v,
        Err(_) => panic!("{what}: no answer within 20 s (hang)"),
    }
}

struct Outcome {
    intact: usize,
    kept: usize,
}

/// Damage `orig` into `bytes` (touching `damaged`), then info + recover it and check.
fn check(dir: &Path, name: &str, orig: &Original, bytes: Vec<u8>, damaged: std::ops::Range<usize>) -> Outcome {
    let input = dir.join(format!("{name}.mcap"));
    let output = dir.join(format!("{name}.fixed.mcap"));
    std::fs::write(&input, &bytes).unwrap();
    let (i1, i2, o2) = (input.clone(), input.clone(), output.clone());
    let _ = bounded(&format!("{name}: info"), move || mcapfile::info(&i1).map(|i| i.messages));
    let r = bounded(&format!("{name}: recover"), move || mcapfile::recover(&i2, &o2));
    let summary = r.unwrap_or_else(|e| panic!("{name}: recover failed: {e}"));
    assert!(!leftovers(dir), "{name}: a temporary file was left behind");
    let fixed = std::fs::read(&output).unwrap();
    let got: BTreeSet<Key> = mcap::MessageStream::new(&fixed).unwrap().map(|m| key(&m.unwrap())).collect();
    assert!(got.is_subset(&orig.all), "{name}: recover produced messages the original does not have");
    assert_eq!(summary.messages as usize, got.len(), "{name}: summary count");
    let mut intact = 0;
    let mut kept = 0;
    for (range, msgs) in &orig.chunks {
        let touched = range.start < damaged.end && damaged.start < range.end;
        let whole = range.end <= bytes.len();
        if !touched && whole {
            intact += msgs.len();
            kept += msgs.iter().filter(|m| got.contains(*m)).count();
        }
    }
    assert_eq!(kept, intact, "{name}: recover kept {kept} of {intact} messages of intact chunks ({:?})", summary.problems);
    // Damage to a chunk is always seen (CRC); damage to an index record, which recover
    // rebuilds anyway, may not be.
    let hit_chunk = orig.chunks.iter().any(|(r, _)| r.start < damaged.end && damaged.start < r.end && r.start < bytes.len());
    if hit_chunk && bytes != orig.bytes {
        assert!(!summary.problems.is_empty(), "{name}: damage to a chunk went unreported");
    }
    std::fs::remove_file(&input).unwrap();
    std::fs::remove_file(&output).unwrap();
    Outcome { intact, kept }
}

fn leftovers(dir: &Path) -> bool {
    std::fs::read_dir(dir).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().contains(".partial"))
}

#[test]
fn truncations_flips_and_zeroed_ranges() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let n = orig.bytes.len();
    let mut rng = Rng::new(16);
    let mut totals: BTreeMap<&str, (usize, usize, usize)> = BTreeMap::new();
    for case in 0..25 {
        let cut = rng.range(1, n as u64 - 1) as usize;
        let o = check(dir.path(), &format!("cut{case}"), &orig, orig.bytes[..cut].to_vec(), cut..usize::MAX);
        let t = totals.entry("truncation").or_default();
        *t = (t.0 + 1, t.1 + o.kept, t.2 + o.intact);
    }
    for case in 0..40 {
        let at = rng.range(0, n as u64 - 1) as usize;
        let mut b = orig.bytes.clone();
        b[at] ^= 1 << rng.range(0, 7);
        let o = check(dir.path(), &format!("flip{case}"), &orig, b, at..at + 1);
        let t = totals.entry("bit flip").or_default();
        *t = (t.0 + 1, t.1 + o.kept, t.2 + o.intact);
    }
    for case in 0..20 {
        let len = rng.range(1, 8192) as usize;
        let at = rng.range(0, (n - 1) as u64) as usize;
        let end = (at + len).min(n);
        let mut b = orig.bytes.clone();
        b[at..end].fill(0);
        let o = check(dir.path(), &format!("zero{case}"), &orig, b, at..end);
        let t = totals.entry("zeroed range").or_default();
        *t = (t.0 + 1, t.1 + o.kept, t.2 + o.intact);
    }
    {
        // 4 KB zeroed in the middle: everything after it must survive.
        let mut b = orig.bytes.clone();
        b[n / 2..n / 2 + 4096].fill(0);
        check(dir.path(), "zero4k", &orig, b, n / 2..n / 2 + 4096);
    }
    {
        let mut b = orig.bytes.clone();
        b.extend((0..5000).map(|_| rng.next_u64() as u8));
        check(dir.path(), "appended", &orig, b, n..n + 5000);
    }
    for (kind, (cases, kept, intact)) in &totals {
        eprintln!("{kind}: {cases} cases, recover kept {kept} of {intact} messages of intact chunks");
    }
}

/// A flipped high bit in a chunk's length field asks for ~2^63 bytes: no abort, no huge
/// allocation, the chunk alone is lost.
#[test]
fn flipped_length_fields() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    for (k, which) in [0, orig.chunks.len() / 2, orig.chunks.len() - 1].into_iter().enumerate() {
        let start = orig.chunks[which].0.start;
        for (j, byte) in [8usize, 6, 3].into_iter().enumerate() {
            let mut b = orig.bytes.clone();
            b[start + byte] ^= 0x80; // record length, little-endian u64 at start + 1
            check(dir.path(), &format!("len{k}_{j}"), &orig, b, start..start + 9);
        }
        // The chunk's own uncompressed-size field (after two u64 times).
        let mut b = orig.bytes.clone();
        b[start + 9 + 16 + 7] ^= 0x80;
        check(dir.path(), &format!("usize{k}"), &orig, b, start..orig.chunks[which].0.end);
    }
}

#[test]
fn not_mcap_files_are_errors_not_hangs() {
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes) in [("empty", b"".to_vec()), ("text", b"hello\n".to_vec()), ("random", (0..100_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect())] {
        let p = dir.path().join(name);
        std::fs::write(&p, &bytes).unwrap();
        let (p1, p2) = (p.clone(), p.clone());
        let out = dir.path().join(format!("{name}.out.mcap"));
        let e = bounded(name, move || mcapfile::info(&p1).map(|i| i.messages)).expect_err(name);
        assert!(e.to_string().contains("MCAP") || e.to_string().contains("empty"), "{name}: {e}");
        let o2 = out.clone();
        let e = bounded(name, move || mcapfile::recover(&p2, &o2).map(|s| s.messages)).expect_err(name);
        assert!(e.to_string().contains(&p.display().to_string()), "{name}: the error names the file: {e}");
        assert!(!out.exists() && !leftovers(dir.path()), "{name}: output or temporary file left behind");
    }
}

/// A finished file reads the same through `info` as through the mcap crate.
#[test]
fn info_on_a_clean_file_counts_everything() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let p = dir.path().join("orig.mcap");
    let i = mcapfile::info(&p).unwrap();
    assert_eq!(i.messages as usize, orig.all.len());
    assert!(i.has_summary);
    assert!(i.problems.is_empty(), "{:?}", i.problems);
    assert_eq!(i.metadata["episode"]["task"], "corruption");
}
