//! Damaged logs, as a failed disk, cable or power cut leaves them: random truncations, bit
//! flips, zeroed ranges, appended garbage, a flipped length field, non-MCAP files. Every
//! call must return within a time bound without aborting; `recover` must keep every
//! message of every chunk the damage did not touch, and invent none. The seeded run
//! (`seeded_mutants_keep_every_intact_chunk`) is issue 35's bar: a few hundred mutants of
//! every kind at once, each judged by which chunks it still holds whole.
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use paxini_protocol::gen2::Part;
use tacdex_log::mcapfile;
use paxini_protocol::port::StampedBlock;
use tacdex_log::recorder::{Msg, Recorder, RecorderOptions, TactileMsg};
use paxini_protocol::util::Rng;

/// (topic, sequence, log_time, payload): what identifies a message across files.
type Key = (String, u32, u64, Vec<u8>);

struct Original {
    bytes: Vec<u8>,
    /// Byte range of each chunk record, and the messages in it.
    chunks: Vec<(std::ops::Range<usize>, Vec<Key>)>,
    all: BTreeSet<Key>,
}

fn record_original(dir: &Path) -> Original {
    // Small chunks, so that a file of a few hundred kB has dozens of them.
    record(dir, 4000, 16 << 10)
}

/// `frames` tactile blocks (and a joint state every 10) in chunks of `chunk_bytes`.
fn record(dir: &Path, frames: u64, chunk_bytes: u64) -> Original {
    let path = dir.join("orig.mcap");
    let opts = RecorderOptions { chunk_bytes, chunk_ms: 60_000, ..Default::default() };
    let mut rec = Recorder::create(&path, opts).unwrap();
    let sensors: Vec<Arc<str>> = ["thumb_tip", "thumb_pulp", "index_tip", "index_pulp"].iter().map(|s| Arc::from(*s)).collect();
    let mut rng = Rng::new(5);
    rec.send(Msg::Metadata { name: "episode".into(), map: BTreeMap::from([("task".to_string(), "corruption".to_string())]) }).unwrap();
    for i in 0..frames {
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

/// Longer than any call takes on a debug build; a call that runs past it is taken as a hang.
const DEADLINE: Duration = Duration::from_secs(20);

/// Run `f` on another thread: `Err` says that it panicked (and with what), or gave no answer
/// within [`DEADLINE`]. (A hung thread is left running: nothing can stop it from outside.)
fn guarded<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    });
    match rx.recv_timeout(DEADLINE) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => {
            let msg = p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned());
            Err(format!("panicked: {}", msg.unwrap_or_default()))
        }
        Err(_) => Err(format!("no answer within {} s (a hang)", DEADLINE.as_secs())),
    }
}

/// [`guarded`], where a panic or a hang fails the test at once.
fn bounded<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    guarded(f).unwrap_or_else(|e| panic!("{what}: {e}"))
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
    assert!(!leftovers(dir, ""), "{name}: a temporary file was left behind");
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

/// A temporary file of `recover` in `dir` (of an output whose name starts with `of`).
fn leftovers(dir: &Path, of: &str) -> bool {
    std::fs::read_dir(dir).unwrap().any(|e| {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        name.starts_with(of) && name.contains(".partial")
    })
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
        assert!(!out.exists() && !leftovers(dir.path(), ""), "{name}: output or temporary file left behind");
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

/// The seed of [`seeded_mutants_keep_every_intact_chunk`]; `MCAP_MUTANT_SEED` runs another
/// (and `MCAP_MUTANTS` another count) when hunting for new failures.
const MUTANT_SEED: u64 = 35;
const MUTANTS: usize = 240;

/// One damaged copy of the original: its kind (for the tally), what was done (for a failure
/// message), and its bytes.
struct Mutant {
    kind: &'static str,
    what: String,
    bytes: Vec<u8>,
}

/// A log damaged in one of the ways disks, cables, copies and power cuts damage files. Each
/// kind aims at the places a scanner must not trust: length fields, opcodes, the chunk fields
/// that delimit a chunk, record boundaries, the file's start and its summary.
fn mutate(orig: &Original, records: &[(u8, std::ops::Range<usize>)], rng: &mut Rng) -> Mutant {
    let b = &orig.bytes;
    let n = b.len();
    let mut pick = |len: usize| rng.range(0, len as u64 - 1) as usize;
    let record = records[pick(records.len())].clone();
    let chunk = orig.chunks[pick(orig.chunks.len())].0.clone();
    let boundary = records[pick(records.len())].1.start;
    let (at, bit, len) = (pick(n), pick(8), 1 + pick(8192).min(pick(8192))); // short ranges more often than long
    let mut m = b.clone();
    let (kind, what) = match pick(12) {
        0 => {
            m[at] ^= 1 << bit;
            ("bit flip anywhere", format!("bit {bit} of byte {at}"))
        }
        1 => {
            let byte = record.1.start + 1 + pick(8);
            m[byte] ^= 1 << bit;
            ("bit flip in a length field", format!("bit {bit} of byte {byte}, in the length of record {:#04x} at {}", record.0, record.1.start))
        }
        2 => {
            m[record.1.start] ^= 1 << bit;
            ("bit flip in an opcode", format!("bit {bit} of the opcode {:#04x} at {}", record.0, record.1.start))
        }
        3 => {
            // Past the opcode and length: the two times, the uncompressed size and CRC, the
            // compression's name and the data's length (the chunk's own fields).
            let byte = chunk.start + 9 + pick(8 + 8 + 8 + 4 + 4 + 4 + 8);
            m[byte] ^= 1 << bit;
            ("bit flip in a chunk's fields", format!("bit {bit} of byte {byte}, in the fields of the chunk at {}", chunk.start))
        }
        4 => {
            let cut = if pick(2) == 0 { 1 + pick(n - 1) } else { (boundary + pick(24)).saturating_sub(12).clamp(1, n - 1) };
            m.truncate(cut);
            ("truncation", format!("cut to {cut} bytes"))
        }
        5 => {
            let end = (at + len).min(n);
            m[at..end].fill(0);
            ("zeroed range", format!("bytes {at}..{end} zeroed"))
        }
        6 => {
            // What a reused block or an interrupted copy leaves: random bytes, the first part
            // of another chunk (its length claiming the whole), or a slice of this file.
            let at = if pick(2) == 0 { at } else { boundary };
            let (src, stale): (&str, Vec<u8>) = match pick(3) {
                0 => ("random bytes", (0..len).map(|_| rng.next_u64() as u8).collect()),
                1 => ("the first part of a chunk", b[chunk.start..chunk.start + len.min(chunk.len() - 1)].to_vec()),
                _ => {
                    let from = pick(n);
                    ("a copy of the file's bytes", b[from..(from + len).min(n)].to_vec())
                }
            };
            let what = format!("{} bytes inserted at {at}: {src}", stale.len());
            m.splice(at..at, stale);
            ("inserted stale bytes", what)
        }
        7 => {
            m.splice(boundary..boundary, b[chunk.clone()].to_vec());
            ("duplicated chunk", format!("the chunk at {} inserted again at {boundary}", chunk.start))
        }
        8 => {
            m.drain(chunk.clone());
            ("removed chunk", format!("the chunk at {}..{} removed", chunk.start, chunk.end))
        }
        9 => {
            // The summary's chunk index: some entries zeroed, bodies or whole records.
            let index: Vec<_> = records.iter().filter(|(op, _)| *op == 0x08).map(|(_, r)| r.clone()).collect();
            let (first, count, whole) = (pick(index.len()), 1 + pick(4), pick(2) == 0);
            for r in index.iter().skip(first).take(count) {
                m[if whole { r.start } else { r.start + 9 }..r.end].fill(0);
            }
            let part = if whole { "whole records" } else { "bodies" };
            ("zeroed summary index entries", format!("chunk index entries {first}..{} zeroed ({part})", (first + count).min(index.len())))
        }
        10 => {
            let end = 1 + pick(64);
            m[..end].fill(0);
            ("damaged file start", format!("bytes 0..{end} zeroed"))
        }
        _ => {
            // A burst: several flips close together, as a failing sector or cable gives.
            let flips = 2 + pick(7);
            for _ in 0..flips {
                m[(at + pick(64)).min(n - 1)] ^= 1 << pick(8);
            }
            ("burst of bit flips", format!("{flips} flips in bytes {at}..{}", at + 64))
        }
    };
    Mutant { kind, what, bytes: m }
}

/// The original chunks whose opcode and fields are all in `mutant`, at any offset (bytes
/// inserted or removed before a chunk move it). The record's length field may differ: the
/// chunk's own fields and CRC prove it without that.
fn intact_chunks(orig: &Original, mutant: &[u8]) -> Vec<usize> {
    let body = |i: usize| &orig.bytes[orig.chunks[i].0.start + 9..orig.chunks[i].0.end];
    // Each chunk's body starts with its first and last message times, which tell the
    // chunks apart: a lookup, not a search, at each 0x06 byte.
    let mut by_times: HashMap<&[u8], Vec<usize>> = HashMap::new();
    for i in 0..orig.chunks.len() {
        by_times.entry(&body(i)[..16]).or_default().push(i);
    }
    let mut found = BTreeSet::new();
    for q in (0..mutant.len().saturating_sub(9 + 16)).filter(|&q| mutant[q] == 0x06) {
        for &i in by_times.get(&mutant[q + 9..q + 25]).into_iter().flatten() {
            if mutant.get(q + 9..q + 9 + body(i).len()) == Some(body(i)) {
                found.insert(i);
            }
        }
    }
    found.into_iter().collect()
}

/// Messages of intact chunks kept, of those there were; or what went wrong.
type Verdict = Result<(usize, usize), String>;

fn check_mutant(dir: &Path, index: usize, orig: &Original, bytes: &[u8]) -> Verdict {
    let input = dir.join(format!("mutant{index}.mcap"));
    let output = dir.join(format!("mutant{index}.fixed.mcap"));
    std::fs::write(&input, bytes).unwrap();
    let (i1, i2, o2) = (input.clone(), input.clone(), output.clone());
    let info = guarded(move || mcapfile::info(&i1).map(|i| i.messages)).map_err(|e| format!("info {e}"))?;
    let recovered = guarded(move || mcapfile::recover(&i2, &o2)).map_err(|e| format!("recover {e}"))?;
    if leftovers(dir, &format!("mutant{index}.")) {
        return Err("recover left a temporary file behind".into());
    }
    let intact = intact_chunks(orig, bytes);
    let expected: usize = intact.iter().map(|&i| orig.chunks[i].1.len()).sum();
    let summary = match (recovered, info) {
        (Ok(s), Ok(n)) if n == s.messages => s,
        (Ok(s), Ok(n)) => return Err(format!("info counts {n} messages, recover {}", s.messages)),
        // Nothing left to keep: an error naming the file is the answer.
        (Err(e), Err(_)) if intact.is_empty() && !output.exists() && e.to_string().contains(&input.display().to_string()) => {
            std::fs::remove_file(&input).unwrap();
            return Ok((0, 0));
        }
        (Err(e), _) => return Err(format!("recover failed with {} intact chunks: {e}", intact.len())),
        (Ok(_), Err(e)) => return Err(format!("info failed where recover did not: {e}")),
    };
    let fixed = std::fs::read(&output).unwrap();
    let mut got = Vec::new();
    for m in mcap::MessageStream::new(&fixed).map_err(|e| format!("the recovered file does not open: {e}"))? {
        got.push(key(&m.map_err(|e| format!("the recovered file does not read: {e}"))?));
    }
    if got.len() != summary.messages as usize {
        return Err(format!("the recovered file holds {} messages, its summary says {}", got.len(), summary.messages));
    }
    if let Some(k) = got.iter().find(|k| !orig.all.contains(*k)) {
        return Err(format!("recover produced a message the original does not have ({} seq {})", k.0, k.1));
    }
    let got: BTreeSet<Key> = got.into_iter().collect();
    let kept: usize = intact.iter().map(|&i| orig.chunks[i].1.iter().filter(|k| got.contains(*k)).count()).sum();
    if kept != expected {
        let lost: Vec<usize> = intact.iter().copied().filter(|&i| orig.chunks[i].1.iter().any(|k| !got.contains(k))).collect();
        return Err(format!("kept {kept} of {expected} messages of intact chunks (chunks {lost:?} lost); {:?}", summary.problems));
    }
    // Whatever is lost is said. (Not always as a count of chunks: damage that takes a chunk
    // and its entries in the summary's index leaves nothing to count it by, only the bytes
    // skipped.)
    if got.len() < orig.all.len() && summary.problems.is_empty() && !summary.truncated {
        return Err(format!("{} messages lost without a word", orig.all.len() - got.len()));
    }
    std::fs::remove_file(&input).unwrap();
    std::fs::remove_file(&output).unwrap();
    Ok((kept, expected))
}

/// Issue 35's bar for `recover`: a seeded run of damaged copies of a recording, of every kind
/// in [`mutate`], ends each time, without a panic, with every message of every intact chunk
/// kept byte for byte, no message invented, and `info` counting what `recover` keeps.
#[test]
fn seeded_mutants_keep_every_intact_chunk() {
    let env = |name: &str| std::env::var(name).ok().and_then(|v| v.parse::<u64>().ok());
    let seed = env("MCAP_MUTANT_SEED").unwrap_or(MUTANT_SEED);
    let count = env("MCAP_MUTANTS").map_or(MUTANTS, |n| n as usize);
    let dir = tempfile::tempdir().unwrap();
    // A failing mutant stays in its file (mutant<N>.mcap) until the directory goes: in
    // `MCAP_MUTANT_DIR`, where given, for tacdex-log to look at.
    let dir = std::env::var_os("MCAP_MUTANT_DIR").map_or(dir.path().to_path_buf(), std::path::PathBuf::from);
    let t0 = std::time::Instant::now();
    // Dozens of chunks in a file small enough that a mutant takes milliseconds.
    let orig = record(&dir, 400, 3 << 10);
    let records = top_records(&orig.bytes);
    let mut rng = Rng::new(seed);
    let mutants: Vec<Mutant> = (0..count).map(|_| mutate(&orig, &records, &mut rng)).collect();
    // A few at a time: each waits on its files (recover syncs its output) as much as it computes.
    let workers = 4;
    let mut outcomes: Vec<(usize, Verdict)> = std::thread::scope(|s| {
        let (orig, dir, mutants) = (&orig, &dir, &mutants);
        let handles: Vec<_> = (0..workers)
            .map(|w| s.spawn(move || (w..count).step_by(workers).map(|i| (i, check_mutant(dir, i, orig, &mutants[i].bytes))).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("a checker thread")).collect()
    });
    outcomes.sort_by_key(|(i, _)| *i);
    let mut tally: BTreeMap<&str, (usize, usize, usize)> = BTreeMap::new();
    let mut failures = Vec::new();
    for (index, outcome) in outcomes {
        let m = &mutants[index];
        match outcome {
            Ok((kept, intact)) => {
                let t = tally.entry(m.kind).or_default();
                *t = (t.0 + 1, t.1 + kept, t.2 + intact);
            }
            Err(e) => failures.push(format!("mutant {index} ({}: {}): {e}", m.kind, m.what)),
        }
    }
    eprintln!("{} bytes, {} chunks, {} messages; {count} mutants of seed {seed} in {:?}", orig.bytes.len(), orig.chunks.len(), orig.all.len(), t0.elapsed());
    for (kind, (cases, kept, intact)) in &tally {
        eprintln!("{kind}: {cases} mutants passed, {kept} of {intact} messages of intact chunks kept");
    }
    assert!(
        failures.is_empty(),
        "seed {seed}: {} of {count} mutants failed (MCAP_MUTANT_SEED={seed} runs them again):\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// What the seeded run found, each as one mutant built on purpose: every intact chunk kept,
/// no message invented.
#[test]
fn damage_the_seeded_run_found() {
    let dir = tempfile::tempdir().unwrap();
    let orig = record(dir.path(), 400, 3 << 10);
    let b = &orig.bytes;
    let records = top_records(b);
    let chunk_at = |k: usize| orig.chunks[k].0.clone();
    // The message index records after chunk `k`.
    let indexes_after = |k: usize| -> Vec<std::ops::Range<usize>> {
        let (after, before) = (chunk_at(k).end, chunk_at(k + 1).start);
        records.iter().filter(|(op, r)| *op == 0x07 && after <= r.start && r.start < before).map(|(_, r)| r.clone()).collect()
    };
    let first_index = |k: usize| indexes_after(k)[0].clone();
    let inserted = |at: usize, stale: &[u8]| [&b[..at], stale, &b[at..]].concat();
    let mut cases: Vec<(&str, Vec<u8>)> = Vec::new();
    // A message index's opcode 0x07 flipped to 0x05 parsed as a message on a real channel.
    let mut m = b.clone();
    m[first_index(10).start] ^= 0x02;
    cases.push(("a message index read as a message", m));
    // Stale bytes that end halfway through a message index: its length fields, whole,
    // covered the start of the intact chunk after them.
    let (from, cut) = (chunk_at(3).start, indexes_after(3).last().unwrap().clone());
    cases.push(("stale bytes ending inside a record", inserted(chunk_at(20).start, &b[from..cut.start + cut.len() / 2])));
    // A copy of the file's end (summary offsets, footer, magic) mid-file ended the scan there.
    let tail = records.iter().find(|(op, _)| *op == 0x0E).unwrap().1.start;
    cases.push(("a copy of the file's end mid-file", inserted(chunk_at(20).start, &b[tail..])));
    // A grown length that ends where a record starts swallowed the chunks it covers.
    let (grown, to) = (first_index(10), first_index(13));
    let mut m = b.clone();
    m[grown.start + 1..grown.start + 9].copy_from_slice(&((to.start - grown.start - 9) as u64).to_le_bytes());
    cases.push(("a length grown to end at a record", m));
    let failed: Vec<String> = cases
        .iter()
        .enumerate()
        .filter_map(|(i, (what, m))| match check_mutant(dir.path(), i, &orig, m) {
            Ok((_, intact)) if intact < orig.all.len() * 8 / 10 => Some(format!("{what}: only {intact} messages in intact chunks")),
            Ok(_) => None,
            Err(e) => Some(format!("{what}: {e}")),
        })
        .collect();
    assert!(failed.is_empty(), "{}", failed.join("\n"));
}
