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
    summary: mcapfile::RecoverSummary,
}

/// Damage `orig` into `bytes` (touching `damaged`), then info + recover it and check.
fn check(dir: &Path, name: &str, orig: &Original, bytes: Vec<u8>, damaged: std::ops::Range<usize>) -> Outcome {
    let input = dir.join(format!("{name}.mcap"));
    let output = dir.join(format!("{name}.fixed.mcap"));
    std::fs::write(&input, &bytes).unwrap();
    let (i1, i2, o2) = (input.clone(), input.clone(), output.clone());
    let info = bounded(&format!("{name}: info"), move || mcapfile::info(&i1).map(|i| i.messages));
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
    // What recover can read, info can count.
    match info {
        Ok(n) => assert_eq!(n, summary.messages, "{name}: info and recover disagree"),
        Err(e) => panic!("{name}: info failed where recover did not: {e}"),
    }
    std::fs::remove_file(&input).unwrap();
    std::fs::remove_file(&output).unwrap();
    Outcome { intact, kept, summary }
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

/// (opcode, byte range) of each top-level record of an intact file, in file order.
fn top_records(bytes: &[u8]) -> Vec<(u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((bytes[pos], pos..pos + 9 + len));
        pos += 9 + len;
    }
    out
}

/// Issue 35, item 4: zeroed magic, Header opcode and length (bytes 3-32) leave every chunk
/// readable, and `recover` and `info` read them instead of refusing the file.
#[test]
fn damaged_file_start_keeps_every_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let mut b = orig.bytes.clone();
    b[3..32].fill(0);
    let o = check(dir.path(), "start", &orig, b, 3..32);
    assert_eq!(o.kept, orig.all.len(), "{:?}", o.summary.problems);
    assert_eq!((o.summary.chunks as usize, o.summary.chunks_dropped), (orig.chunks.len(), 0));
    assert!(o.summary.problems.iter().any(|p| p.contains("magic")), "{:?}", o.summary.problems);
}

/// Issue 35, item 5: a length field outside the chunks that grows or shrinks by one bit and
/// still fits in the file (the Header's, the Metadata's, a MessageIndex's, DataEnd's) costs
/// that record alone: every chunk is kept, and the summary says so.
#[test]
fn a_flipped_length_that_fits_loses_no_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let n = orig.bytes.len();
    let records = top_records(&orig.bytes);
    let first = |op: u8| records.iter().find(|(o, _)| *o == op).unwrap_or_else(|| panic!("no record {op:#04x}")).1.clone();
    let mut cases = 0;
    for (what, range) in [("header", first(0x01)), ("metadata", first(0x0C)), ("message index", first(0x07)), ("data end", first(0x0F))] {
        let len = (range.end - range.start - 9) as u64;
        for bit in 0..64 {
            let flipped = len ^ (1 << bit);
            if range.start + 9 + flipped as usize > n {
                continue; // a length past the end of the file: the old scanner caught those
            }
            let mut b = orig.bytes.clone();
            b[range.start + 1..range.start + 9].copy_from_slice(&flipped.to_le_bytes());
            let o = check(dir.path(), &format!("{what} bit {bit}"), &orig, b, range.start..range.start + 9);
            assert_eq!(o.kept, orig.all.len(), "{what}, bit {bit}: {:?}", o.summary.problems);
            assert_eq!((o.summary.chunks as usize, o.summary.chunks_dropped), (orig.chunks.len(), 0), "{what}, bit {bit}");
            assert!(!o.summary.problems.is_empty(), "{what}, bit {bit}: the damaged record went unreported");
            cases += 1;
        }
    }
    assert!(cases >= 40, "{cases} cases");
}

/// Issue 35, item 6: stale bytes inserted mid-file (the first half of an old chunk, whose
/// length claims its whole size) fail their CRC and claim part of the next chunk: the scan
/// resynchronises inside them and keeps that chunk.
#[test]
fn a_stale_chunk_fragment_loses_no_intact_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let stale = orig.chunks[1].0.clone();
    let fragment = &orig.bytes[stale.start..stale.start + stale.len() / 2];
    let next = orig.chunks[orig.chunks.len() / 2].0.clone();
    // The fragment's claimed end falls inside the chunk it is inserted before.
    assert!(stale.len() - fragment.len() < next.len());
    let mut b = orig.bytes[..next.start].to_vec();
    b.extend_from_slice(fragment);
    b.extend_from_slice(&orig.bytes[next.start..]);
    let input = dir.path().join("stale.mcap");
    let output = dir.path().join("stale.fixed.mcap");
    std::fs::write(&input, &b).unwrap();
    let s = mcapfile::recover(&input, &output).unwrap();
    let fixed = std::fs::read(&output).unwrap();
    let got: BTreeSet<Key> = mcap::MessageStream::new(&fixed).unwrap().map(|m| key(&m.unwrap())).collect();
    assert_eq!(got, orig.all, "{:?}", s.problems);
    assert_eq!((s.chunks as usize, s.chunks_dropped), (orig.chunks.len(), 1), "{:?}", s.problems);
    assert_eq!(mcapfile::info(&input).unwrap().messages, s.messages);
}

/// A chunk damaged past recognition (its header zeroed) is still counted as a dropped chunk:
/// the summary's chunk index says how many there were.
#[test]
fn an_unrecognisable_chunk_is_counted_as_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record_original(dir.path());
    let gone = orig.chunks[3].0.clone();
    let mut b = orig.bytes.clone();
    b[gone.start..gone.start + 64].fill(0);
    let o = check(dir.path(), "header0", &orig, b, gone.start..gone.start + 64);
    assert_eq!(o.kept, o.intact);
    assert_eq!((o.summary.chunks as usize, o.summary.chunks_dropped), (orig.chunks.len() - 1, 1), "{:?}", o.summary.problems);
}
