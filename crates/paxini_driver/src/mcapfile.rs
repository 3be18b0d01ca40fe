//! `info` and `recover` on MCAP files, damaged ones included.
//!
//! Both read the file with one scanner of their own rather than the `mcap` crate's
//! readers: those stop at the first bad record (or loop on it), trust length fields
//! enough to allocate what a flipped bit asks for, and never check chunk CRCs. The
//! scanner checks every length against the bytes that are there, every chunk's CRC and
//! decompressed size, and after a bad record resynchronises on the next offset where a
//! well-formed record starts and is followed by another (or by the end of the file).
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{DriverError, Result};

pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
    /// The highest opcode the MCAP spec defines.
    pub const LAST: u8 = 0x0F;
}

/// A chunk claiming to decompress to more than this is taken as damaged (writers close
/// chunks at a few MB; ours at 1 MiB).
const MAX_CHUNK_BYTES: u64 = 1 << 30;
/// Problems listed in a summary; the rest are counted.
const MAX_PROBLEMS_LISTED: usize = 50;

/// Pages of a mapped log handed back to the OS at a time, once the scan is past them.
const RELEASE_BYTES: usize = 64 << 20;

/// A log's bytes: a regular file is mapped, so that a long log costs a window of pages
/// rather than its size in memory; anything else (a pipe, a device) is read whole, as
/// before. An empty file is not a log.
pub enum LogBytes {
    Mapped(memmap2::Mmap),
    Read(Vec<u8>),
}

impl LogBytes {
    pub fn open(path: &Path) -> Result<LogBytes> {
        let cannot = |e| DriverError::io(format!("cannot read {}", path.display()), e);
        let file = std::fs::File::open(path).map_err(cannot)?;
        let regular = file.metadata().map_err(cannot)?.is_file();
        let bytes = if regular {
            // SAFETY: the map is only read, and no tacdex writer changes a log's bytes in
            // place: the recorder appends (pages past the mapped length are never seen) and
            // `recover` writes a temporary file that it renames. A file cut shorter by
            // another process while it is being scanned would fault (SIGBUS) instead of
            // reading as cut; that is the price of not copying the file into memory.
            let map = unsafe { memmap2::Mmap::map(&file) }.map_err(cannot)?;
            // The scan reads front to back: ask for read-ahead.
            let _ = map.advise(memmap2::Advice::Sequential);
            LogBytes::Mapped(map)
        } else {
            let mut buf = Vec::new();
            (&file).read_to_end(&mut buf).map_err(cannot)?;
            LogBytes::Read(buf)
        };
        if bytes.is_empty() {
            return Err(DriverError::Input(format!("{}: empty file (0 bytes), not an MCAP log", path.display())));
        }
        Ok(bytes)
    }

    /// The scan will not come back to `range` (whole `RELEASE_BYTES` blocks): drop those
    /// pages from this process. They stay in the page cache, and a later read would fault
    /// them in again from the file with the same bytes.
    fn release(&self, range: std::ops::Range<usize>) -> std::io::Result<()> {
        #[cfg(unix)]
        if let LogBytes::Mapped(map) = self {
            // SAFETY: DontNeed on a read-only shared file mapping discards no data: the
            // pages are clean, and reading them again reads the file. (It is unsafe in
            // general only for private writable maps, whose changes it would drop.)
            return unsafe { map.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, range.start, range.len()) };
        }
        let _ = range;
        Ok(())
    }
}

impl std::ops::Deref for LogBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            LogBytes::Mapped(map) => map,
            LogBytes::Read(buf) => buf,
        }
    }
}

/// Little-endian reads that fail (instead of panicking or allocating) past the end.
struct Cur<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cur<'a> {
    fn new(b: &'a [u8]) -> Self {
        Cur { b, pos: 0 }
    }
    fn take(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n).ok()?;
        let end = self.pos.checked_add(n)?;
        let s = self.b.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|s| u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4).map(|s| u32::from_le_bytes(s.try_into().expect("4 bytes")))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")))
    }
    fn string(&mut self) -> Option<String> {
        let n = self.u32()?;
        String::from_utf8(self.take(n as u64)?.to_vec()).ok()
    }
    fn map(&mut self) -> Option<BTreeMap<String, String>> {
        let n = self.u32()?;
        let mut inner = Cur::new(self.take(n as u64)?);
        let mut m = BTreeMap::new();
        while inner.pos < inner.b.len() {
            let k = inner.string()?;
            let v = inner.string()?;
            m.insert(k, v);
        }
        Some(m)
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.pos..];
        self.pos = self.b.len();
        s
    }
}

#[derive(Clone, Debug)]
pub struct ChannelDef {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Clone, Copy, Debug)]
pub struct MessageHead {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
}

/// What the scanner hands over, in file order.
pub enum Item<'a> {
    Schema { id: u16, name: String, encoding: String, data: &'a [u8] },
    Channel(ChannelDef),
    Message { head: MessageHead, data: &'a [u8] },
    Metadata { name: String, map: BTreeMap<String, String> },
}

/// What could not be read, and where.
#[derive(Clone, Debug, Serialize)]
pub struct Problem {
    pub offset: u64,
    pub what: String,
}

/// The scanner's account of a file.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ScanReport {
    pub chunks: u64,
    pub chunks_dropped: u64,
    pub records_dropped: u64,
    pub bytes_skipped: u64,
    /// A footer was found (the writer finished the file).
    pub footer: bool,
    /// The footer points to a summary section.
    pub summary: bool,
    pub problems: Vec<Problem>,
}

impl ScanReport {
    fn problem(&mut self, offset: usize, what: String) {
        self.problems.push(Problem { offset: offset as u64, what });
    }

    /// One line per problem (the first [`MAX_PROBLEMS_LISTED`]), for summaries.
    pub fn problem_lines(&self) -> Vec<String> {
        let mut v: Vec<String> = self.problems.iter().take(MAX_PROBLEMS_LISTED).map(|p| format!("at byte {}: {}", p.offset, p.what)).collect();
        if self.problems.len() > MAX_PROBLEMS_LISTED {
            v.push(format!("... and {} more", self.problems.len() - MAX_PROBLEMS_LISTED));
        }
        v
    }
}

/// A record's opcode and body at `pos`, if its length fits in `b`.
fn frame_at(b: &[u8], pos: usize) -> Option<(u8, &[u8], usize)> {
    let op = *b.get(pos)?;
    if op == 0 || op > op::LAST {
        return None;
    }
    let len = u64::from_le_bytes(b.get(pos + 1..pos + 9)?.try_into().ok()?);
    let start = pos + 9;
    let end = start.checked_add(usize::try_from(len).ok()?)?;
    Some((op, b.get(start..end)?, end))
}

/// True where a well-formed record starts at `pos` and is followed by another record
/// start, the closing magic, or the end of `b`: random bytes pass this with a chance of
/// about 2^-40 (the high bytes of the length must be zero), so resynchronisation is safe.
fn plausible_at(b: &[u8], pos: usize) -> bool {
    let Some((op, body, end)) = frame_at(b, pos) else { return false };
    if !body_parses(op, body) {
        return false;
    }
    end == b.len() || b[end..].starts_with(MAGIC) || frame_at(b, end).is_some()
}

fn body_parses(op: u8, body: &[u8]) -> bool {
    match op {
        op::SCHEMA => parse_schema(body).is_some(),
        op::CHANNEL => parse_channel(body).is_some(),
        op::MESSAGE => parse_message(body).is_some(),
        op::CHUNK => parse_chunk_header(body).is_some(),
        op::METADATA => parse_metadata(body).is_some(),
        op::FOOTER => body.len() == 20,
        _ => true,
    }
}

fn parse_schema(body: &[u8]) -> Option<Item<'_>> {
    let mut c = Cur::new(body);
    let id = c.u16()?;
    let name = c.string()?;
    let encoding = c.string()?;
    let n = c.u32()?;
    let data = c.take(n as u64)?;
    Some(Item::Schema { id, name, encoding, data })
}

fn parse_channel(body: &[u8]) -> Option<ChannelDef> {
    let mut c = Cur::new(body);
    Some(ChannelDef { id: c.u16()?, schema_id: c.u16()?, topic: c.string()?, message_encoding: c.string()?, metadata: c.map()? })
}

fn parse_message(body: &[u8]) -> Option<(MessageHead, &[u8])> {
    let mut c = Cur::new(body);
    let head = MessageHead { channel_id: c.u16()?, sequence: c.u32()?, log_time: c.u64()?, publish_time: c.u64()? };
    Some((head, c.rest()))
}

fn parse_metadata(body: &[u8]) -> Option<(String, BTreeMap<String, String>)> {
    let mut c = Cur::new(body);
    Some((c.string()?, c.map()?))
}

struct ChunkHead<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: String,
    data: &'a [u8],
}

fn parse_chunk_header(body: &[u8]) -> Option<ChunkHead<'_>> {
    let mut c = Cur::new(body);
    let _start = c.u64()?;
    let _end = c.u64()?;
    let uncompressed_size = c.u64()?;
    let uncompressed_crc = c.u32()?;
    let compression = c.string()?;
    let n = c.u64()?;
    let data = c.take(n)?;
    Some(ChunkHead { uncompressed_size, uncompressed_crc, compression, data })
}

/// Decompress a chunk and check its size and CRC; the error says what is wrong.
fn open_chunk(h: &ChunkHead) -> std::result::Result<Vec<u8>, String> {
    if h.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!("chunk claims {} bytes uncompressed (damaged size field)", h.uncompressed_size));
    }
    let n = h.uncompressed_size as usize;
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| format!("cannot allocate {n} bytes for a chunk"))?;
    match h.compression.as_str() {
        "" => out.extend_from_slice(h.data),
        "zstd" => {
            // Bounded: a stream that decodes to more than the header says is damaged.
            let mut d = zstd::stream::read::Decoder::new(h.data).map_err(|e| format!("zstd: {e}"))?;
            (&mut d).take(n as u64 + 1).read_to_end(&mut out).map_err(|e| format!("zstd: {e}"))?;
        }
        "lz4" => {
            let mut d = lz4::Decoder::new(h.data).map_err(|e| format!("lz4: {e}"))?;
            (&mut d).take(n as u64 + 1).read_to_end(&mut out).map_err(|e| format!("lz4: {e}"))?;
        }
        other => return Err(format!("unknown chunk compression '{other}'")),
    }
    if out.len() != n {
        return Err(format!("chunk decompresses to {} bytes, its header says {n}", out.len()));
    }
    if h.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != h.uncompressed_crc {
            return Err(format!("chunk CRC mismatch (stored {:#010x}, computed {crc:#010x})", h.uncompressed_crc));
        }
    }
    Ok(out)
}

/// Scan `log` (a whole MCAP file), handing every readable schema, channel, message and
/// metadata record to `sink` in file order. Errors only when `log` is not an MCAP file
/// at all, or when `sink` fails; damage is reported in the returned [`ScanReport`].
pub fn scan(log: &LogBytes, what: &str, sink: &mut dyn FnMut(Item<'_>) -> Result<()>) -> Result<ScanReport> {
    scan_releasing(log, what, RELEASE_BYTES, sink)
}

/// [`scan`], handing the mapped pages back `block` bytes (a multiple of the page size) at
/// a time.
fn scan_releasing(log: &LogBytes, what: &str, block: usize, sink: &mut dyn FnMut(Item<'_>) -> Result<()>) -> Result<ScanReport> {
    let buf: &[u8] = log;
    let mut r = ScanReport::default();
    let magic_ok = buf.starts_with(MAGIC);
    if !magic_ok {
        // A flipped bit in the magic should not lose a recording: go on if records follow.
        if buf.len() < MAGIC.len() || !plausible_at(buf, MAGIC.len()) {
            return Err(DriverError::Input(format!("{what}: not an MCAP file (no MCAP magic at the start, {} bytes)", buf.len())));
        }
        r.problem(0, "damaged magic bytes at the start".into());
    }
    // The scan only moves forward (a resynchronisation searches ahead), so every block
    // behind the current record is done with.
    let mut released = 0;
    let progress: &mut dyn FnMut(usize) = &mut |pos| {
        while pos - released >= block {
            // Only a hint: where it fails, the pages stay until the map is dropped.
            let _ = log.release(released..released + block);
            released += block;
        }
    };
    scan_records(buf, MAGIC.len(), Some(progress), &mut r, sink)?;
    Ok(r)
}

/// The records of `buf` from `start`: the file's top level when `progress` is given (it is
/// told each offset the scan has passed), else the inside of a chunk.
fn scan_records(
    buf: &[u8],
    start: usize,
    mut progress: Option<&mut dyn FnMut(usize)>,
    r: &mut ScanReport,
    sink: &mut dyn FnMut(Item<'_>) -> Result<()>,
) -> Result<()> {
    let top = progress.is_some();
    let mut pos = start;
    while pos < buf.len() {
        if let Some(p) = progress.as_mut() {
            p(pos);
        }
        if top && r.footer && buf[pos..].starts_with(MAGIC) {
            return Ok(());
        }
        let rec = frame_at(buf, pos).filter(|(op, body, _)| body_parses(*op, body));
        let Some((opc, body, end)) = rec else {
            // Damaged here: find the next offset where records start again.
            let next = (pos + 1..buf.len()).find(|&q| plausible_at(buf, q));
            let stop = next.unwrap_or(buf.len());
            let what = match next {
                None => format!("the file ends inside a damaged or cut record ({} bytes dropped)", stop - pos),
                Some(_) => format!("damaged record; {} bytes skipped to the next record", stop - pos),
            };
            r.problem(pos, what);
            r.records_dropped += 1;
            r.bytes_skipped += (stop - pos) as u64;
            pos = stop;
            continue;
        };
        match opc {
            op::SCHEMA => {
                if let Some(item) = parse_schema(body) {
                    sink(item)?;
                }
            }
            op::CHANNEL => {
                if let Some(c) = parse_channel(body) {
                    sink(Item::Channel(c))?;
                }
            }
            op::MESSAGE => {
                if let Some((head, data)) = parse_message(body) {
                    sink(Item::Message { head, data })?;
                }
            }
            op::METADATA => {
                if let Some((name, map)) = parse_metadata(body) {
                    sink(Item::Metadata { name, map })?;
                }
            }
            op::CHUNK if top => {
                let h = parse_chunk_header(body).expect("checked by body_parses");
                match open_chunk(&h) {
                    Ok(records) => {
                        r.chunks += 1;
                        // A chunk that passes its CRC holds what the writer wrote; anything
                        // unreadable inside it is the writer's, and is skipped the same way.
                        let mut inner = ScanReport::default();
                        scan_records(&records, 0, None, &mut inner, sink)?;
                        for p in inner.problems {
                            r.problems.push(Problem { offset: pos as u64, what: format!("inside the chunk: {}", p.what) });
                        }
                        r.records_dropped += inner.records_dropped;
                    }
                    Err(e) => {
                        r.chunks_dropped += 1;
                        r.problem(pos, format!("{e}; chunk of {} bytes dropped", end - pos));
                    }
                }
            }
            op::FOOTER if top => {
                r.footer = true;
                r.summary = u64::from_le_bytes(body[..8].try_into().expect("20 bytes")) != 0;
            }
            op::HEADER | op::DATA_END => {}
            _ => {}
        }
        pos = end;
    }
    Ok(())
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_ns: u64,
    pub last_ns: u64,
    pub rate_hz: f64,
    pub median_gap_ms: f64,
    pub max_gap_ms: f64,
    /// Gaps longer than 3x the median period.
    pub long_gaps: u64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct FileInfo {
    pub path: String,
    pub messages: u64,
    pub duration_s: f64,
    pub first_ns: u64,
    pub last_ns: u64,
    pub channels: Vec<ChannelInfo>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub has_summary: bool,
    /// The file is damaged (or unfinished): what could not be read. `recover` rebuilds it.
    pub problems: Vec<String>,
    /// Messages whose channel is defined nowhere readable in the file.
    pub orphan_messages: u64,
}

pub fn info(path: &Path) -> Result<FileInfo> {
    let log = LogBytes::open(path)?;
    let what = path.display().to_string();
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, ChannelDef> = HashMap::new();
    let mut times: BTreeMap<String, (String, Vec<u64>)> = BTreeMap::new();
    let mut orphans: Vec<(u16, u64)> = Vec::new();
    let mut metadata = BTreeMap::new();
    let report = scan(&log, &what, &mut |item| {
        match item {
            Item::Schema { id, name, .. } => {
                schemas.entry(id).or_insert(name);
            }
            Item::Channel(c) => {
                channels.entry(c.id).or_insert(c);
            }
            Item::Message { head, .. } => match channels.get(&head.channel_id) {
                Some(c) => {
                    let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    times.entry(c.topic.clone()).or_insert_with(|| (schema, Vec::new())).1.push(head.log_time);
                }
                None => orphans.push((head.channel_id, head.log_time)),
            },
            Item::Metadata { name, map } => {
                metadata.insert(name, map);
            }
        }
        Ok(())
    })?;
    // Channels defined after their first messages (e.g. only in the summary section).
    let mut orphan_messages = 0;
    for (cid, t) in orphans {
        match channels.get(&cid) {
            Some(c) => {
                let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                times.entry(c.topic.clone()).or_insert_with(|| (schema, Vec::new())).1.push(t);
            }
            None => orphan_messages += 1,
        }
    }
    let mut problems = report.problem_lines();
    if !report.footer {
        problems.push("no footer: the writer did not finish the file (killed, or the file was cut)".into());
    }
    if orphan_messages > 0 {
        problems.push(format!("{orphan_messages} messages on channels defined nowhere readable"));
    }
    let mut fi = FileInfo { path: what, has_summary: report.summary, metadata, problems, orphan_messages, ..Default::default() };
    let mut first = u64::MAX;
    let mut last = 0;
    for (topic, (schema, mut t)) in times {
        t.sort_unstable();
        let n = t.len() as u64;
        let (f, l) = (t[0], *t.last().expect("non-empty"));
        first = first.min(f);
        last = last.max(l);
        let mut gaps: Vec<u64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_unstable();
        let median = gaps.get(gaps.len() / 2).copied().unwrap_or(0);
        let max = gaps.last().copied().unwrap_or(0);
        let long = gaps.iter().filter(|&&g| median > 0 && g > 3 * median).count() as u64;
        fi.messages += n;
        fi.channels.push(ChannelInfo {
            topic,
            schema,
            messages: n,
            first_ns: f,
            last_ns: l,
            rate_hz: if l > f { (n - 1) as f64 / ((l - f) as f64 * 1e-9) } else { 0.0 },
            median_gap_ms: median as f64 * 1e-6,
            max_gap_ms: max as f64 * 1e-6,
            long_gaps: long,
        });
    }
    if fi.messages > 0 {
        fi.first_ns = first;
        fi.last_ns = last;
        fi.duration_s = (last - first) as f64 * 1e-9;
    }
    Ok(fi)
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RecoverSummary {
    pub messages: u64,
    pub channels: u64,
    pub metadata: u64,
    /// The input ended (or broke) before its footer.
    pub truncated: bool,
    /// Chunks copied, and chunks dropped (CRC mismatch, undecodable, damaged header).
    pub chunks: u64,
    pub chunks_dropped: u64,
    /// Damaged records skipped outside chunks, and the bytes skipped to resynchronise.
    pub records_dropped: u64,
    pub bytes_skipped: u64,
    /// Messages dropped because their channel is defined nowhere readable.
    pub orphan_messages: u64,
    /// What was dropped, and where.
    pub problems: Vec<String>,
    /// The first problem, if any (kept for callers of earlier versions).
    pub error: Option<String>,
    pub last_ns: Option<u64>,
}

/// Removes a temporary file unless it was renamed into place.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

type OutWriter = mcap::Writer<BufWriter<std::fs::File>>;

/// The output side of `recover`: ids in the new file, and what waits for a definition.
#[derive(Default)]
struct Rebuild {
    schema_defs: HashMap<u16, (String, String, Vec<u8>)>,
    schemas: HashMap<u16, u16>,
    channel_defs: HashMap<u16, ChannelDef>,
    channels: HashMap<u16, u16>,
    /// Messages seen before their channel (owned copies; normally none).
    waiting: Vec<(MessageHead, Vec<u8>)>,
    meta_seen: HashSet<(String, String)>,
}

impl Rebuild {
    fn channel(&mut self, w: &mut OutWriter, s: &mut RecoverSummary, cid: u16) -> Result<Option<u16>> {
        if let Some(&c) = self.channels.get(&cid) {
            return Ok(Some(c));
        }
        let Some(c) = self.channel_defs.get(&cid).cloned() else { return Ok(None) };
        let sid = match (self.schemas.get(&c.schema_id), self.schema_defs.get(&c.schema_id)) {
            (Some(&sid), _) => sid,
            (None, Some((name, enc, data))) => {
                let sid = w.add_schema(name, enc, data)?;
                self.schemas.insert(c.schema_id, sid);
                sid
            }
            // Schema 0 is "no schema"; a lost schema keeps the messages readable as JSON.
            (None, None) => 0,
        };
        let new = w.add_channel(sid, &c.topic, &c.message_encoding, &c.metadata)?;
        self.channels.insert(cid, new);
        s.channels += 1;
        Ok(Some(new))
    }

    fn message(&mut self, w: &mut OutWriter, s: &mut RecoverSummary, head: MessageHead, data: &[u8]) -> Result<bool> {
        let Some(c) = self.channel(w, s, head.channel_id)? else { return Ok(false) };
        let h = mcap::records::MessageHeader { channel_id: c, sequence: head.sequence, log_time: head.log_time, publish_time: head.publish_time };
        w.write_to_known_channel(&h, data)?;
        s.messages += 1;
        s.last_ns = Some(s.last_ns.map_or(head.log_time, |l| l.max(head.log_time)));
        Ok(true)
    }
}

/// Copy every readable schema, channel, message and metadata record of `input` into a new,
/// complete `output` (written to a temporary file, then renamed; nothing is left behind
/// on error). Damaged chunks and records are skipped and listed in the summary.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverSummary> {
    let log = LogBytes::open(input)?;
    let what = input.display().to_string();
    let mut name = output.file_name().map(|n| n.to_os_string()).unwrap_or_else(|| "recovered.mcap".into());
    name.push(format!(".partial{}", std::process::id()));
    let tmp = TempFile(output.with_file_name(name));
    let f = std::fs::File::create(&tmp.0).map_err(|e| DriverError::io(format!("cannot create {}", tmp.0.display()), e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(format!("tacdex-log recover {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(f))?;
    let mut s = RecoverSummary::default();
    let mut rb = Rebuild::default();
    let report = scan(&log, &what, &mut |item| {
        match item {
            Item::Schema { id, name, encoding, data } => {
                rb.schema_defs.entry(id).or_insert_with(|| (name, encoding, data.to_vec()));
            }
            Item::Channel(c) => {
                rb.channel_defs.entry(c.id).or_insert(c);
            }
            Item::Message { head, data } => {
                if !rb.message(&mut w, &mut s, head, data)? {
                    rb.waiting.push((head, data.to_vec()));
                }
            }
            Item::Metadata { name, map } => {
                // Split files repeat metadata; keep one copy of each.
                if rb.meta_seen.insert((name.clone(), format!("{map:?}"))) {
                    w.write_metadata(&mcap::records::Metadata { name, metadata: map })?;
                    s.metadata += 1;
                }
            }
        }
        Ok(())
    })?;
    for (head, data) in std::mem::take(&mut rb.waiting) {
        if !rb.message(&mut w, &mut s, head, &data)? {
            s.orphan_messages += 1;
        }
    }
    s.truncated = !report.footer;
    s.chunks = report.chunks;
    s.chunks_dropped = report.chunks_dropped;
    s.records_dropped = report.records_dropped;
    s.bytes_skipped = report.bytes_skipped;
    s.problems = report.problem_lines();
    if s.orphan_messages > 0 {
        s.problems.push(format!("{} messages dropped: their channel is defined nowhere readable", s.orphan_messages));
    }
    s.error = s.problems.first().cloned();
    w.finish()?;
    let inner = w.into_inner();
    let file = inner.into_inner().map_err(|e| DriverError::io(format!("cannot write {}", tmp.0.display()), e.into_error()))?;
    file.sync_data().map_err(|e| DriverError::io(format!("cannot write {}", tmp.0.display()), e))?;
    std::fs::rename(&tmp.0, output).map_err(|e| DriverError::io(format!("cannot rename to {}", output.display()), e))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::gen2::Part;
    use crate::port::StampedBlock;
    use crate::recorder::{Msg, Recorder, RecorderOptions, TactileMsg};

    /// (channel, sequence, log time, payload) of every message a scan hands over.
    fn messages(log: &LogBytes, block: usize) -> Vec<(u16, u32, u64, Vec<u8>)> {
        let mut out = Vec::new();
        scan_releasing(log, "test", block, &mut |item| {
            if let Item::Message { head, data } = item {
                out.push((head.channel_id, head.sequence, head.log_time, data.to_vec()));
            }
            Ok(())
        })
        .unwrap();
        out
    }

    #[test]
    fn pages_released_behind_the_scan_read_back_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.mcap");
        let opts = RecorderOptions { chunk_bytes: 16 << 10, chunk_ms: 60_000, ..Default::default() };
        let mut rec = Recorder::create(&path, opts).unwrap();
        let sensor: Arc<str> = Arc::from("thumb_tip");
        let mut rng = crate::util::Rng::new(3);
        for i in 0..6000u64 {
            let counts = (0..45).map(|_| rng.range(0, 200) as i16).collect();
            let block = StampedBlock { seq: i, part: Part::Tip, group: 0, status: 1, mono_ns: i, wall_ns: i + 1, counts, trailer: vec![0, 0] };
            let m = TactileMsg { sensor: sensor.clone(), port: 0, block };
            rec.send(Msg::Tactile(m)).unwrap();
        }
        rec.close().unwrap();
        let read = LogBytes::Read(std::fs::read(&path).unwrap());
        let mapped = LogBytes::open(&path).unwrap();
        assert!(matches!(mapped, LogBytes::Mapped(_)));
        // 64 KiB: a multiple of every page size Linux uses, and many blocks in this file.
        let block = 64 << 10;
        assert!(mapped.len() > 4 * block, "{} bytes", mapped.len());
        mapped.release(0..block).unwrap();
        let all = messages(&read, RELEASE_BYTES);
        assert_eq!(all.len(), 6000);
        assert_eq!(messages(&mapped, block), all);
        // Released pages are still the file's bytes.
        assert_eq!(&mapped[..], &read[..]);
    }
}
