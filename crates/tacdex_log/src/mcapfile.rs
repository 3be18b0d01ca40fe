//! `info` and `recover` on MCAP files, damaged ones included.
//!
//! Both read the file with one scanner of their own rather than the `mcap` crate's
//! readers: those stop at the first bad record (or loop on it), trust length fields
//! enough to allocate what a flipped bit asks for, and never check chunk CRCs. The
//! scanner trusts no length it has not checked: a record's length must agree with the
//! lengths inside it (or, for a message, another record must follow it), and a chunk is
//! delimited by its own fields and proven by its CRC and decompressed size, which outweighs
//! the evidence for any other record: a record over the start of such a chunk stands only
//! where its length agrees with its fields and another record follows it, and a message
//! outside a chunk whose body is exactly a record of an opcode one bit away (a message
//! index, a channel) is that record with a flipped opcode. A chunk found after summary
//! records or a footer shows those to be stale copies, not this file's end. After damage
//! it resynchronises byte by byte, from just after the damaged record's opcode, on the
//! next offset where a chunk proves itself or a record checks and is followed by another.
//! Neither the magic at the start nor the summary is required; the summary's chunk index,
//! where it is readable, counts the chunks lost in skipped bytes.
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{LogError, Result};

pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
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
        let cannot = |e| LogError::io(format!("cannot read {}", path.display()), e);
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
            return Err(LogError::Input(format!("{}: empty file (0 bytes), not an MCAP log", path.display())));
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
    /// A string's bytes, checked as UTF-8 but not copied (layout checks, see `layout`).
    fn skip_string(&mut self) -> Option<()> {
        let n = self.u32()?;
        std::str::from_utf8(self.take(n as u64)?).ok().map(|_| ())
    }
    fn skip_map(&mut self) -> Option<()> {
        let n = self.u32()?;
        let mut inner = Cur::new(self.take(n as u64)?);
        while inner.pos < inner.b.len() {
            inner.skip_string()?;
            inner.skip_string()?;
        }
        Some(())
    }
    /// An array of fixed-size entries, prefixed by its length in bytes.
    fn array(&mut self, entry: u32) -> Option<()> {
        let n = self.u32()?;
        if n % entry != 0 {
            return None;
        }
        self.take(n as u64).map(|_| ())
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
    /// Top-level records whose lengths checked (a chunk counts as one, its data readable or
    /// not): none at all, and no magic either, is not an MCAP file.
    pub records_found: u64,
    /// Chunk index records read in the summary, and the offset of the first.
    pub indexed_chunks: u64,
    pub chunk_index_at: Option<usize>,
    pub problems: Vec<Problem>,
}

impl ScanReport {
    fn problem(&mut self, offset: usize, what: String) {
        self.problems.push(Problem { offset: offset as u64, what });
    }

    /// A chunk comes after summary records or a footer: those were a copy of some file's
    /// end left among stale bytes, not this file's (its summary and footer follow every
    /// chunk), and say nothing of how many chunks it has or whether it was finished.
    fn forget_stale_summary(&mut self) {
        (self.footer, self.summary, self.indexed_chunks, self.chunk_index_at) = (false, false, 0, None);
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

/// How a record's body matches the field layout of its opcode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fit {
    /// The fields take the body exactly: the record's length field agrees with the lengths
    /// inside it, which is what proves it.
    Exact,
    /// The fields parse and bytes are left over: a message's payload (any length fits), or
    /// fields a later MCAP version appended. Only the record that follows proves the length.
    Prefix,
    /// The fields do not parse (a length inside runs past the body, a string is not UTF-8).
    No,
}

/// Walk the fields of record `op` (the MCAP spec's layouts) without copying them.
fn layout(op: u8, c: &mut Cur) -> Option<()> {
    match op {
        op::HEADER => {
            c.skip_string()?;
            c.skip_string()?;
        }
        op::FOOTER => {
            c.take(20)?;
        }
        op::SCHEMA => {
            c.u16()?;
            c.skip_string()?;
            c.skip_string()?;
            let n = c.u32()?;
            c.take(n as u64)?;
        }
        op::CHANNEL => {
            c.take(4)?;
            c.skip_string()?;
            c.skip_string()?;
            c.skip_map()?;
        }
        op::MESSAGE => {
            c.take(22)?;
            c.rest();
        }
        op::CHUNK => {
            chunk_head(c)?;
        }
        op::MESSAGE_INDEX => {
            c.u16()?;
            c.array(16)?;
        }
        op::CHUNK_INDEX => {
            c.take(32)?;
            c.array(10)?;
            c.u64()?;
            c.skip_string()?;
            c.take(16)?;
        }
        op::ATTACHMENT => {
            c.take(16)?;
            c.skip_string()?;
            c.skip_string()?;
            let n = c.u64()?;
            c.take(n)?;
            c.u32()?;
        }
        op::ATTACHMENT_INDEX => {
            c.take(40)?;
            c.skip_string()?;
            c.skip_string()?;
        }
        op::STATISTICS => {
            c.take(42)?;
            c.array(10)?;
        }
        op::METADATA => {
            c.skip_string()?;
            c.skip_map()?;
        }
        op::METADATA_INDEX => {
            c.take(16)?;
            c.skip_string()?;
        }
        op::SUMMARY_OFFSET => {
            c.take(17)?;
        }
        op::DATA_END => {
            c.u32()?;
        }
        _ => return None,
    }
    Some(())
}

fn body_fit(op: u8, body: &[u8]) -> Fit {
    let mut c = Cur::new(body);
    match layout(op, &mut c) {
        None => Fit::No,
        // A message's payload is the rest of its body: nothing inside bounds it.
        Some(()) if op == op::MESSAGE || c.pos < body.len() => Fit::Prefix,
        Some(()) => Fit::Exact,
    }
}

/// True where `end` is the end of `b`, the closing magic, or the start of a record whose
/// fields parse (its own length unproven: this is evidence for the record before it).
fn record_follows(b: &[u8], end: usize) -> bool {
    end == b.len()
        || b[end..].starts_with(MAGIC)
        || chunk_at(b, end).is_some()
        || frame_at(b, end).is_some_and(|(op, body, _)| body_fit(op, body) != Fit::No)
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
    compression: &'a str,
    data: &'a [u8],
}

/// Compression names are short ("zstd", "lz4"); a longer one is a damaged field (and is
/// not copied or checked, which a resynchronisation would do at every 0x06 byte).
const MAX_COMPRESSION_NAME: u32 = 64;

fn chunk_head<'a>(c: &mut Cur<'a>) -> Option<ChunkHead<'a>> {
    let _start = c.u64()?;
    let _end = c.u64()?;
    let uncompressed_size = c.u64()?;
    let uncompressed_crc = c.u32()?;
    let n = c.u32()?;
    if n > MAX_COMPRESSION_NAME {
        return None;
    }
    let compression = std::str::from_utf8(c.take(n as u64)?).ok()?;
    let n = c.u64()?;
    let data = c.take(n)?;
    Some(ChunkHead { uncompressed_size, uncompressed_crc, compression, data })
}

/// A chunk record at `pos`, its fields read from the bytes after its opcode and length
/// rather than from the body its length field claims, so that a damaged length field does
/// not hide an intact chunk. `end`: where its fields say it ends; `claimed_end`: where its
/// length field says (None: past the end of the file).
struct ChunkAt<'a> {
    head: ChunkHead<'a>,
    end: usize,
    claimed_end: Option<usize>,
}

fn chunk_at(b: &[u8], pos: usize) -> Option<ChunkAt<'_>> {
    if *b.get(pos)? != op::CHUNK {
        return None;
    }
    let start = pos.checked_add(9)?;
    let claimed = u64::from_le_bytes(b.get(pos + 1..start)?.try_into().ok()?);
    let mut c = Cur::new(b.get(start..)?);
    let head = chunk_head(&mut c)?;
    let end = start + c.pos;
    let claimed_end = usize::try_from(claimed).ok().and_then(|n| start.checked_add(n)).filter(|&e| e <= b.len());
    Some(ChunkAt { head, end, claimed_end })
}

/// Decompress a chunk and check its size and CRC; the error says what is wrong.
fn open_chunk(h: &ChunkHead) -> std::result::Result<Vec<u8>, String> {
    if h.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!("chunk claims {} bytes uncompressed (damaged size field)", h.uncompressed_size));
    }
    let n = h.uncompressed_size as usize;
    if h.compression.is_empty() && h.data.len() != n {
        // Checked before reserving: a resynchronisation tries every chunk-like offset.
        return Err(format!("chunk decompresses to {} bytes, its header says {n}", h.data.len()));
    }
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| format!("cannot allocate {n} bytes for a chunk"))?;
    match h.compression {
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

/// What starts at an offset, as far as its own bytes prove it.
enum At<'a> {
    /// A record whose fields take its body exactly, or whose end is followed by another
    /// record (a message, whose payload nothing else bounds).
    Record { op: u8, body: &'a [u8], end: usize },
    /// A chunk whose data decompresses to the size and CRC its fields give (without a CRC:
    /// whose length field agrees and which another record follows): its records.
    /// `length_note`: its length field disagrees with its fields, which the CRC proves.
    Chunk { records: Vec<u8>, end: usize, length_note: Option<String> },
    /// A chunk whose length field and fields agree but whose data fails its checks.
    BadChunk { why: String, end: usize },
    Nothing,
}

/// Classify the bytes at `pos`; chunks only at the top level (`top`), not inside one.
fn classify(b: &[u8], pos: usize, top: bool) -> At<'_> {
    if top {
        if let Some(ch) = chunk_at(b, pos) {
            return classify_chunk(b, pos, ch);
        }
    }
    let Some((op, body, end)) = frame_at(b, pos) else { return At::Nothing };
    if top && op == op::CHUNK {
        return At::Nothing; // its fields do not parse
    }
    match body_fit(op, body) {
        Fit::Exact if !top || record_follows(b, end) || !covers_a_chunk(b, pos, end) => At::Record { op, body, end },
        Fit::Prefix
            if record_follows(b, end) && !(top && (op == op::MESSAGE && flipped_opcode(body) || covers_a_chunk(b, pos, end))) =>
        {
            At::Record { op, body, end }
        }
        _ => At::Nothing,
    }
}

/// True where a chunk that proves itself starts inside the record at `pos`: a chunk's CRC
/// is stronger evidence than what proves the record, wherever that can be had by chance.
/// Stale bytes that stop partway through a record leave its length fields whole, so that
/// it fits exactly over what comes after the cut (and no record follows its end); a
/// length grown by a flipped bit can end where a record happens to start.
fn covers_a_chunk(b: &[u8], pos: usize, end: usize) -> bool {
    (pos + 1..end)
        .filter(|&q| b[q] == op::CHUNK)
        .any(|q| chunk_at(b, q).is_some_and(|ch| matches!(classify_chunk(b, q, ch), At::Chunk { .. })))
}

/// True where a message's body is, exactly, a record of an opcode one bit away (a message
/// index, a channel): its opcode is the damage. A message outside a chunk has nothing but
/// its framing to prove it, and its payload takes whatever length it is given.
fn flipped_opcode(body: &[u8]) -> bool {
    (0..8).map(|bit| op::MESSAGE ^ (1 << bit)).any(|other| other <= op::LAST && body_fit(other, body) == Fit::Exact)
}

fn classify_chunk<'a>(b: &'a [u8], pos: usize, ch: ChunkAt<'a>) -> At<'a> {
    let agrees = ch.claimed_end == Some(ch.end);
    match open_chunk(&ch.head) {
        // The CRC proves the data, and with it the fields that delimit the chunk.
        Ok(records) if ch.head.uncompressed_crc != 0 || agrees && record_follows(b, ch.end) => {
            let length_note = (!agrees).then(|| {
                let claimed = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes"));
                format!("damaged chunk length field ({claimed}; the chunk's own fields and CRC give {}): chunk kept", ch.end - pos - 9)
            });
            At::Chunk { records, end: ch.end, length_note }
        }
        Ok(_) => At::Nothing,
        Err(why) if agrees => At::BadChunk { why, end: ch.end },
        Err(_) => At::Nothing,
    }
}

/// True where the scan may start again at `q` after damage: a chunk (proven, or damaged
/// with agreeing lengths, to be counted as dropped), a record that checks and is followed
/// by another, or the closing magic. Where `chunks_only` (inside the claimed extent of a
/// damaged chunk), only chunks: the records of a chunk stored uncompressed are not the
/// file's own and may carry the damage.
fn resync_point(b: &[u8], q: usize, top: bool, chunks_only: bool) -> bool {
    match classify(b, q, top) {
        At::Chunk { .. } | At::BadChunk { .. } => true,
        At::Record { end, .. } => !chunks_only && record_follows(b, end),
        At::Nothing => !chunks_only && b[q..] == MAGIC[..],
    }
}

/// The first offset from `from` where the scan may start again (see [`resync_point`]); below
/// `floor`, only chunks.
fn resync(b: &[u8], from: usize, floor: usize, top: bool) -> Option<usize> {
    (from..b.len()).find(|&q| resync_point(b, q, top, q < floor))
}

/// Resynchronise after the damaged record at `pos` (`what` it was): its length is not to be
/// trusted, so the search starts right after its opcode, not at its claimed end. Reports
/// the skip; returns where the scan goes on.
fn skip(b: &[u8], pos: usize, floor: usize, top: bool, what: &str, r: &mut ScanReport) -> usize {
    let next = resync(b, pos + 1, floor, top);
    let stop = next.unwrap_or(b.len());
    let n = stop - pos;
    let line = match next {
        None => format!("{what}; the file ends inside it or in damaged bytes after it ({n} bytes dropped)"),
        Some(_) => format!("{what}; {n} bytes skipped to the next record that checks"),
    };
    r.problem(pos, line);
    r.bytes_skipped += n as u64;
    stop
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
    let mut start = MAGIC.len();
    if !magic_ok {
        // Damaged magic (and perhaps the Header after it) should not lose a recording: the
        // scan starts at the first record that can be proven, wherever it is.
        start = resync(buf, 0, 0, true).unwrap_or(buf.len());
        let line = if start == buf.len() {
            "damaged magic bytes at the start, and no record that checks after them".to_string()
        } else {
            format!("damaged magic bytes at the start; {start} bytes skipped to the first record that checks")
        };
        r.problem(0, line);
        r.bytes_skipped += start as u64;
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
    scan_records(buf, start, Some(progress), &mut r, sink)?;
    if !magic_ok && r.records_found == 0 && !buf.ends_with(MAGIC) {
        return Err(LogError::Input(format!(
            "{what}: not an MCAP file (no MCAP magic at either end, and no record in its {} bytes checks)",
            buf.len()
        )));
    }
    count_unseen_chunks(&mut r);
    Ok(r)
}

/// The summary's chunk index names each chunk the writer wrote: those the scan neither read
/// nor found damaged were lost in skipped bytes, and count as dropped. (Counts, not offsets:
/// bytes inserted or removed mid-file shift every offset after them.)
fn count_unseen_chunks(r: &mut ScanReport) {
    let seen = r.chunks + r.chunks_dropped;
    let Some(at) = r.chunk_index_at else { return };
    if r.indexed_chunks > seen {
        let lost = r.indexed_chunks - seen;
        r.chunks_dropped += lost;
        let line = format!(
            "the summary indexes {} chunks; {} were read and {} found damaged: {lost} more were lost in skipped bytes",
            r.indexed_chunks, r.chunks, seen - r.chunks
        );
        r.problem(at, line);
    }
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
        if top && buf[pos..] == MAGIC[..] {
            return Ok(());
        }
        if top && r.footer && buf[pos..].starts_with(MAGIC) {
            // A closing magic with bytes after it: a file appended, garbage, or the copy of
            // a file's end that stale bytes left mid-file. Whatever checks after it is kept.
            pos += MAGIC.len();
            continue;
        }
        pos = match classify(buf, pos, top) {
            At::Record { op, body, end } => {
                r.records_found += 1;
                take_record(op, body, pos, top, r, sink)?;
                end
            }
            At::Chunk { records, end, length_note } => {
                r.records_found += 1;
                r.chunks += 1;
                r.forget_stale_summary();
                if let Some(line) = length_note {
                    r.problem(pos, line);
                }
                // A chunk that passes its CRC holds what the writer wrote; anything
                // unreadable inside it is the writer's, and is skipped the same way.
                let mut inner = ScanReport::default();
                scan_records(&records, 0, None, &mut inner, sink)?;
                for p in inner.problems {
                    r.problems.push(Problem { offset: pos as u64, what: format!("inside the chunk: {}", p.what) });
                }
                r.records_dropped += inner.records_dropped;
                end
            }
            At::BadChunk { why, end } => {
                r.records_found += 1;
                r.chunks_dropped += 1;
                r.forget_stale_summary();
                skip(buf, pos, end, top, &format!("{why}; chunk dropped"), r)
            }
            // Where the previous record ended, a chunk opcode is a chunk, damaged past its
            // fields; its length field bounds where only chunks may be found again.
            At::Nothing if top && buf[pos] == op::CHUNK => {
                r.chunks_dropped += 1;
                let floor = frame_at(buf, pos).map_or(pos + 1, |(_, _, end)| end);
                skip(buf, pos, floor, top, "chunk with damaged fields dropped", r)
            }
            At::Nothing => {
                r.records_dropped += 1;
                skip(buf, pos, pos + 1, top, "damaged record", r)
            }
        };
    }
    Ok(())
}

/// Hand a record that checks to `sink`, or note what it tells of the file.
fn take_record(op: u8, body: &[u8], pos: usize, top: bool, r: &mut ScanReport, sink: &mut dyn FnMut(Item<'_>) -> Result<()>) -> Result<()> {
    match op {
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
        op::FOOTER if top => {
            r.footer = true;
            r.summary = u64::from_le_bytes(body[..8].try_into().expect("20 bytes")) != 0;
        }
        op::CHUNK_INDEX if top => {
            r.indexed_chunks += 1;
            r.chunk_index_at.get_or_insert(pos);
        }
        _ => {}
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
    /// Chunks copied, and chunks dropped (CRC mismatch, undecodable, damaged header, or
    /// lost in skipped bytes: those the summary's chunk index lists beyond the ones seen).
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
    let f = std::fs::File::create(&tmp.0).map_err(|e| LogError::io(format!("cannot create {}", tmp.0.display()), e))?;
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
    let file = inner.into_inner().map_err(|e| LogError::io(format!("cannot write {}", tmp.0.display()), e.into_error()))?;
    file.sync_data().map_err(|e| LogError::io(format!("cannot write {}", tmp.0.display()), e))?;
    std::fs::rename(&tmp.0, output).map_err(|e| LogError::io(format!("cannot rename to {}", output.display()), e))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use paxini_protocol::gen2::Part;
    use paxini_protocol::port::StampedBlock;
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
        let mut rng = paxini_protocol::util::Rng::new(3);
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
