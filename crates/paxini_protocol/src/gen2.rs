//! GEN2 stream decoder: 50-byte blocks `[part, group, status, 15 x (x:i8, y:i8, z:u8), t0, t1]`.
//!
//! The decoder is incremental: push bytes in any chunking, get the blocks those bytes
//! complete. It never panics and keeps memory bounded ([`MAX_PENDING`] bytes of lookahead).
//!
//! Resynchronisation rule. A *header* is a part tag (0xAA pulp, 0xCC tip) followed by a
//! group tag (0xEE first finger, 0xFF second); a *valid* header also has the status byte
//! 0x01. Bytes before a header are skipped and counted. Once 50 bytes follow a header the
//! candidate block is decided:
//! - if no other header starts inside it (offsets 2..=49), it is accepted at once when its
//!   status is 0x01, or counted as `invalid_status` (all 50 bytes consumed);
//! - if a header starts inside it at offset k, the candidate is either a block whose
//!   payload happens to contain the tag pair (real counts often do: z = 0xCC then
//!   x = -1 is 0xCC 0xFF), or a block truncated to k bytes followed by a new block. Two
//!   bytes cannot tell these apart, so the decoder reads the next [`MAX_PENDING`] bytes
//!   every way they can be read as blocks (whole, or cut where a header starts inside
//!   them) and tag-free garbage, scores each reading by what it has to assume (a cut, a
//!   garbage run and its length, a status byte other than 0x01, a block out of the port
//!   frame's order `AA EE, CC EE, AA FF, CC FF`, a valid header inside a payload), and
//!   takes the first step of the cheapest; a tie keeps the block whole. A truncated
//!   block costs only itself (`bad_length`), and decoding resumes at offset k. When the
//!   stream goes idle (`flush`, or the serial reader's read timeout) the bytes held so
//!   far are read the same way, silence counting as a block's end. One case stays
//!   ambiguous: a payload holding a valid header, then garbage, can read as well as a
//!   cut block followed by a whole one.

use serde::Serialize;

pub const BLOCK_LEN: usize = 50;
pub const TAXELS: usize = 15;
pub const TAG_PULP: u8 = 0xAA;
pub const TAG_TIP: u8 = 0xCC;
pub const GROUP_FIRST: u8 = 0xEE;
pub const GROUP_SECOND: u8 = 0xFF;
pub const STATUS_VALID: u8 = 0x01;
/// Pulp blocks arrive permuted: layout taxel `i` is wire taxel `PULP_WIRE_OF_LAYOUT[i]`.
pub const PULP_WIRE_OF_LAYOUT: [usize; TAXELS] = [4, 13, 1, 2, 3, 12, 14, 7, 8, 0, 11, 6, 5, 9, 10];
/// Wire order of the four blocks of one port frame: (part tag, group tag).
pub const FRAME_ORDER: [(u8, u8); 4] = [
    (TAG_PULP, GROUP_FIRST),
    (TAG_TIP, GROUP_FIRST),
    (TAG_PULP, GROUP_SECOND),
    (TAG_TIP, GROUP_SECOND),
];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Pulp,
    Tip,
}

impl Part {
    pub fn as_str(self) -> &'static str {
        match self {
            Part::Pulp => "pulp",
            Part::Tip => "tip",
        }
    }
    pub fn tag(self) -> u8 {
        match self {
            Part::Pulp => TAG_PULP,
            Part::Tip => TAG_TIP,
        }
    }
}

#[inline]
pub fn is_tag(b: u8) -> bool {
    b == TAG_PULP || b == TAG_TIP
}
#[inline]
pub fn is_group(b: u8) -> bool {
    b == GROUP_FIRST || b == GROUP_SECOND
}

/// One decoded, valid sensor block.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gen2Block {
    pub part: Part,
    /// 0 = first finger of the port (0xEE), 1 = second (0xFF).
    pub group: u8,
    pub status: u8,
    /// Raw counts per taxel `[x, y, z]` in layout order (pulp permutation undone).
    pub counts: [[i16; 3]; TAXELS],
    /// Bytes 48..49, undecoded.
    pub trailer: [u8; 2],
}

/// Counters, all cumulative since the decoder was made.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Gen2Stats {
    pub bytes_in: u64,
    pub blocks_ok: u64,
    /// Bytes that belonged to no block (garbage, or the rest of a block whose header was damaged).
    pub bytes_skipped: u64,
    /// Number of times the decoder lost sync and had to search for a header.
    pub resyncs: u64,
    /// Complete blocks whose status byte was not 0x01.
    pub invalid_status: u64,
    /// Blocks cut short (a new header started inside them, or the stream ended / was reset).
    pub bad_length: u64,
}

/// Decode a full 50-byte block (header and status are not checked here).
pub fn decode_block(b: &[u8; BLOCK_LEN]) -> Gen2Block {
    let part = if b[0] == TAG_PULP { Part::Pulp } else { Part::Tip };
    let group = if b[1] == GROUP_FIRST { 0 } else { 1 };
    let mut counts = [[0i16; 3]; TAXELS];
    for (i, c) in counts.iter_mut().enumerate() {
        let w = if part == Part::Pulp { PULP_WIRE_OF_LAYOUT[i] } else { i };
        let o = 3 + 3 * w;
        *c = [b[o] as i8 as i16, b[o + 1] as i8 as i16, b[o + 2] as i16];
    }
    Gen2Block { part, group, status: b[2], counts, trailer: [b[48], b[49]] }
}

/// Encode a block as it appears on the wire (counts in layout order; pulp permuted).
/// Counts are truncated to a byte (x, y as i8, z as u8).
pub fn encode_block(part: Part, group: u8, status: u8, counts: &[[i16; 3]; TAXELS], trailer: [u8; 2]) -> [u8; BLOCK_LEN] {
    let mut b = [0u8; BLOCK_LEN];
    b[0] = part.tag();
    b[1] = if group == 0 { GROUP_FIRST } else { GROUP_SECOND };
    b[2] = status;
    for (i, c) in counts.iter().enumerate() {
        let w = if part == Part::Pulp { PULP_WIRE_OF_LAYOUT[i] } else { i };
        let o = 3 + 3 * w;
        b[o] = c[0] as i8 as u8;
        b[o + 1] = c[1] as i8 as u8;
        b[o + 2] = c[2] as u8;
    }
    b[48] = trailer[0];
    b[49] = trailer[1];
    b
}

#[derive(Default)]
pub struct Gen2Decoder {
    buf: Vec<u8>,
    stats: Gen2Stats,
    /// True while skipping bytes (so one run of garbage counts as one resync).
    skipping: bool,
}

/// Outcome of looking at the buffer once.
enum Step {
    /// Need more bytes.
    Wait,
    /// Consumed this many bytes (and maybe produced a block); look again.
    Consumed(usize),
}

impl Gen2Decoder {
    pub fn new() -> Self {
        Self::default()
    }


    pub fn stats(&self) -> &Gen2Stats {
        &self.stats
    }

    /// Bytes held back, waiting for the rest of a block or for lookahead.
    pub fn pending_len(&self) -> usize {
        self.buf.len()
    }

    /// True when a complete block is held back only for lookahead: the serial reader then
    /// uses a short read timeout and calls [`flush`](Self::flush) when the line goes idle.
    pub fn has_ambiguous(&self) -> bool {
        self.buf.len() >= BLOCK_LEN && is_tag(self.buf[0]) && is_group(self.buf[1])
    }

    /// Push bytes; decoded valid blocks are appended to `out`.
    pub fn push(&mut self, data: &[u8], out: &mut Vec<Gen2Block>) {
        self.stats.bytes_in += data.len() as u64;
        if self.buf.is_empty() {
            // Fast path: decode straight from the caller's slice, keep only the tail.
            let used = self.run(data, false, out);
            self.buf.extend_from_slice(&data[used..]);
        } else {
            self.buf.extend_from_slice(data);
            self.process(false, out);
        }
    }

    /// The stream is idle (or the caller knows a block boundary was reached): decide a
    /// candidate held back only for lookahead. Incomplete blocks stay pending.
    pub fn flush(&mut self, out: &mut Vec<Gen2Block>) {
        self.process(true, out);
    }

    /// The stream ended or the port was reopened: decide what can be decided, then count
    /// any incomplete block as `bad_length` and drop the rest.
    pub fn reset(&mut self, out: &mut Vec<Gen2Block>) {
        self.process(true, out);
        if !self.buf.is_empty() {
            if self.buf.len() >= 2 && is_tag(self.buf[0]) && is_group(self.buf[1]) {
                self.stats.bad_length += 1;
            } else {
                self.stats.bytes_skipped += self.buf.len() as u64;
            }
            self.buf.clear();
        }
        self.skipping = false;
    }

    fn process(&mut self, idle: bool, out: &mut Vec<Gen2Block>) {
        let buf = std::mem::take(&mut self.buf);
        let used = self.run(&buf, idle, out);
        self.buf = buf;
        self.buf.drain(..used);
    }

    /// Decode as much of `data` as possible; returns the number of bytes consumed.
    fn run(&mut self, data: &[u8], idle: bool, out: &mut Vec<Gen2Block>) -> usize {
        let mut pos = 0;
        while pos < data.len() {
            match self.step(&data[pos..], idle, out) {
                Step::Wait => break,
                Step::Consumed(n) => pos += n,
            }
        }
        pos
    }

    fn skip(&mut self, n: usize) {
        if n > 0 {
            if !self.skipping {
                self.stats.resyncs += 1;
                self.skipping = true;
            }
            self.stats.bytes_skipped += n as u64;
        }
    }

    fn step(&mut self, a: &[u8], idle: bool, out: &mut Vec<Gen2Block>) -> Step {
        // 1. Find a header (a lone trailing tag byte may be the start of one).
        let mut i = 0;
        while i < a.len() {
            if is_tag(a[i]) && (i + 1 == a.len() || is_group(a[i + 1])) {
                break;
            }
            i += 1;
        }
        if i > 0 {
            self.skip(i);
            return Step::Consumed(i);
        }
        if a.len() < BLOCK_LEN {
            return Step::Wait;
        }
        // 2. A complete candidate at a[0..50]: whole, or cut short by a block inside it?
        let cut = match truncated_at(a, idle, &COSTS) {
            Some(c) => c,
            None => return Step::Wait,
        };
        self.skipping = false;
        if let Some(k) = cut {
            self.stats.bad_length += 1;
            return Step::Consumed(k);
        }
        let block: &[u8; BLOCK_LEN] = a[..BLOCK_LEN].try_into().expect("50 bytes");
        if block[2] == STATUS_VALID {
            self.stats.blocks_ok += 1;
            out.push(decode_block(block));
        } else {
            self.stats.invalid_status += 1;
        }
        Step::Consumed(BLOCK_LEN)
    }
}

/// The longest garbage run looked across before a decision (real garbage comes in short runs).
const MAX_GAP: usize = 64;
/// How far an ambiguous block's decision looks: past a block cut short, the block after
/// it and a gap, to the header that follows.
const HORIZON: usize = 2 * BLOCK_LEN + MAX_GAP + 3;
/// The most bytes the decoder holds back between pushes.
pub const MAX_PENDING: usize = HORIZON;

/// What a reading of the stream has to assume, in points (think: minus log-odds). The
/// weights were chosen on three models at once: the emulator's faults (payloads free of
/// tag bytes; truncations, flips, bad status, garbage, pauses), ordered streams with
/// arbitrary counts and tag-free garbage (issue 16), and the same with valid headers
/// planted in 10% of payloads (the one reading that stays ambiguous; 1.3% of such
/// streams lose a block). Garbage is paid per byte, so a reading never wins by
/// swallowing a valid block into garbage; a valid header inside a payload is paid for,
/// so a block cut short followed by a valid block reads as cut.
#[derive(Clone, Copy, Debug)]
struct Costs {
    pub truncation: u32,
    /// A garbage run costs this, plus `garbage_per_8_bytes` for every 8 bytes.
    pub garbage_run: u32,
    pub garbage_per_8_bytes: u32,
    /// Garbage, then silence (idle): a pause follows a complete block, not garbage.
    pub idle_after_garbage: u32,
    /// The stream went idle in the middle of a block. Above `header_in_payload -
    /// truncation`: a frame's last block whose payload holds the next valid header, then
    /// silence, is one coincidence, where the cut reading needs a cut and a pause at once.
    pub pause_in_block: u32,
    pub bad_status: u32,
    /// A whole block whose payload holds a valid header (tag, group, 0x01).
    pub header_in_payload: u32,
    /// A tag byte not followed by a group byte where a block should start.
    pub broken_header: u32,
    pub out_of_order: u32,
}

const COSTS: Costs = Costs {
    truncation: 3,
    garbage_run: 2,
    garbage_per_8_bytes: 4,
    idle_after_garbage: 4,
    pause_in_block: 6,
    bad_status: 3,
    header_in_payload: 8,
    broken_header: 6,
    out_of_order: 36,
};

/// Position of a header in the port frame ([`FRAME_ORDER`]).
fn frame_pos(tag: u8, group: u8) -> usize {
    FRAME_ORDER.iter().position(|&h| h == (tag, group)).unwrap_or(0)
}

/// The first step of a reading of the stream: the block at 0 is whole, or cut at k.
#[derive(Clone, Copy, PartialEq, Eq)]
enum First {
    Whole,
    Cut(usize),
}

/// The cheapest reading found so far, to some point; ties go to the reading that keeps
/// the block at 0 whole (and then to the earlier one found), so the result never depends
/// on the order the readings are tried in beyond that.
#[derive(Clone, Copy)]
struct Reading {
    cost: u32,
    first: First,
}

fn better(new: Reading, old: Option<Reading>) -> bool {
    match old {
        None => true,
        Some(o) => new.cost < o.cost || (new.cost == o.cost && new.first == First::Whole && o.first != First::Whole),
    }
}

fn keep(slot: &mut Option<Reading>, r: Reading) {
    if better(r, *slot) {
        *slot = Some(r);
    }
}

fn gap_cost(c: &Costs, len: usize) -> u32 {
    match len {
        0 => 0,
        n => c.garbage_run + (n as u32 * c.garbage_per_8_bytes).div_ceil(8),
    }
}

/// Decide the candidate at `a[0..50]` (a header at 0): `Some(None)` whole, `Some(Some(k))`
/// truncated to its first k bytes, `None` undecidable until more bytes arrive.
///
/// Without a header inside it the block is whole. Otherwise every reading of the next
/// [`HORIZON`] bytes as blocks (whole, or cut short where a header starts inside them)
/// and tag-free garbage is scored, cheapest first step wins: a shortest path over the
/// header positions, as each reading only goes forward. The window is fixed (or ends
/// where the stream went idle), so any chunking of the same bytes decides the same way.
fn truncated_at(a: &[u8], idle: bool, c: &Costs) -> Option<Option<usize>> {
    let inner = |k: usize| is_tag(a[k]) && (k + 1 >= a.len() || is_group(a[k + 1]));
    if !(2..BLOCK_LEN).any(inner) {
        return Some(None);
    }
    if a.len() < HORIZON && !idle {
        return None;
    }
    let w = &a[..a.len().min(HORIZON)];
    let n = w.len();
    // The window ends in silence (idle before the horizon), or is cut by the horizon,
    // where nothing past it is held against a reading.
    let silent = n < HORIZON;
    let pause = if silent { c.pause_in_block } else { 0 };
    let order = |from: usize, to: usize| if to == (from + 1) % FRAME_ORDER.len() { 0 } else { c.out_of_order };
    let mut at: [Option<Reading>; HORIZON] = [None; HORIZON];
    at[0] = Some(Reading { cost: 0, first: First::Whole });
    let mut done: Option<Reading> = None;
    for p in 0..n {
        let Some(r) = at[p] else { continue };
        let here = frame_pos(w[p], w[p + 1]);
        let status = if p + 2 < n && w[p + 2] != STATUS_VALID { c.bad_status } else { 0 };
        // Cut short where another header starts inside it.
        for q in (p + 2..(p + BLOCK_LEN).min(n)).filter(|&q| is_tag(w[q])) {
            let first = if p == 0 { First::Cut(q) } else { r.first };
            let cost = r.cost + c.truncation + if q > p + 2 { status } else { 0 };
            if q + 1 >= n {
                keep(&mut done, Reading { cost: cost + pause, first });
            } else if is_group(w[q + 1]) {
                keep(&mut at[q], Reading { cost: cost + order(here, frame_pos(w[q], w[q + 1])), first });
            }
        }
        // Whole, then tag-free garbage (and tag bytes that open no header) to the next header.
        let first = if p == 0 { First::Whole } else { r.first };
        let valid_inside = (p + 2..(p + BLOCK_LEN - 2).min(n.saturating_sub(2)))
            .filter(|&q| is_tag(w[q]) && is_group(w[q + 1]) && w[q + 2] == STATUS_VALID)
            .count() as u32;
        let cost = r.cost + status + valid_inside * c.header_in_payload;
        let end = p + BLOCK_LEN;
        if end > n {
            keep(&mut done, Reading { cost: cost + pause, first });
            continue;
        }
        let mut broken = 0;
        let mut j = end;
        loop {
            while j < n && !is_tag(w[j]) {
                j += 1;
            }
            let gap = broken + gap_cost(c, j - end);
            if j >= n {
                let tail = if silent && j > end { gap + c.idle_after_garbage } else { gap };
                keep(&mut done, Reading { cost: cost + tail, first });
                break;
            }
            if j + 1 >= n {
                keep(&mut done, Reading { cost: cost + gap + pause, first });
                break;
            }
            if is_group(w[j + 1]) {
                keep(&mut at[j], Reading { cost: cost + gap + order(here, frame_pos(w[j], w[j + 1])), first });
                break;
            }
            broken += c.broken_header;
            j += 1;
        }
    }
    Some(match done.map(|r| r.first) {
        Some(First::Cut(k)) => Some(k),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(seed: i16) -> [[i16; 3]; TAXELS] {
        let mut c = [[0i16; 3]; TAXELS];
        for (i, t) in c.iter_mut().enumerate() {
            let i = i as i16;
            *t = [(seed + i) % 50 - 25, (seed * 3 + i) % 40 - 20, (seed + 7 * i) % 200];
        }
        c
    }

    fn frame(seed: i16) -> Vec<u8> {
        let mut v = Vec::new();
        for (k, (tag, g)) in FRAME_ORDER.iter().enumerate() {
            let part = if *tag == TAG_PULP { Part::Pulp } else { Part::Tip };
            v.extend_from_slice(&encode_block(part, (*g == GROUP_SECOND) as u8, 1, &counts(seed + k as i16), [0, 0]));
        }
        v
    }

    fn decode_all(data: &[u8]) -> (Vec<Gen2Block>, Gen2Stats) {
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        d.push(data, &mut out);
        d.reset(&mut out);
        (out, d.stats().clone())
    }

    #[test]
    fn roundtrip_and_pulp_permutation() {
        let c = counts(3);
        let b = encode_block(Part::Pulp, 0, 1, &c, [9, 8]);
        // layout taxel 0 is wire taxel 4
        assert_eq!(b[3 + 12] as i8 as i16, c[0][0]);
        let d = decode_block(&b);
        assert_eq!(d.counts, c);
        assert_eq!(d.part, Part::Pulp);
        assert_eq!(d.trailer, [9, 8]);
        let t = encode_block(Part::Tip, 1, 1, &c, [0, 0]);
        assert_eq!(t[3] as i8 as i16, c[0][0]);
        assert_eq!(decode_block(&t).group, 1);
    }

    #[test]
    fn signedness() {
        let mut b = encode_block(Part::Tip, 0, 1, &[[0; 3]; TAXELS], [0, 0]);
        b[3] = 0xFF;
        b[4] = 0x80;
        b[5] = 0xFF;
        let d = decode_block(&b);
        assert_eq!(d.counts[0], [-1, -128, 255]);
    }

    #[test]
    fn complete_block_is_returned_at_once() {
        let f = frame(1);
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        d.push(&f[..50], &mut out);
        assert_eq!(out.len(), 1, "a complete block must not wait for the next");
        d.push(&f[50..], &mut out);
        assert_eq!(out.len(), 4);
        assert_eq!(d.pending_len(), 0);
    }

    #[test]
    fn garbage_is_skipped_and_counted() {
        let mut s = vec![1u8, 2, 3, 0xEE, 0x55];
        s.extend(frame(2));
        s.extend([7u8; 11]);
        s.extend(frame(3));
        let (out, st) = decode_all(&s);
        assert_eq!(out.len(), 8);
        assert_eq!(st.bytes_skipped, 16);
        assert_eq!(st.resyncs, 2);
    }

    #[test]
    fn invalid_status_counted_not_returned() {
        let mut s = frame(4);
        s[50 + 2] = 0x00;
        let (out, st) = decode_all(&s);
        assert_eq!(out.len(), 3);
        assert_eq!(st.invalid_status, 1);
        assert_eq!(st.bytes_skipped, 0);
    }

    #[test]
    fn truncated_block_costs_only_itself() {
        for cut in 1..BLOCK_LEN {
            let f = frame(5);
            let mut s = f[..cut].to_vec();
            s.extend_from_slice(&f[50..]);
            s.extend(frame(6));
            let (out, _st) = decode_all(&s);
            assert_eq!(out.len(), 7, "cut at {cut}");
            assert_eq!(out[0].part, Part::Tip);
        }
    }

    #[test]
    fn truncated_block_then_pause_then_next_frame() {
        let f = frame(5);
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        d.push(&f[..150], &mut out);
        d.push(&f[150..170], &mut out); // last block cut at 20 bytes
        d.flush(&mut out); // idle: nothing to decide yet
        assert_eq!(out.len(), 3);
        d.push(&frame(6), &mut out);
        assert_eq!(out.len(), 7);
        assert_eq!(d.stats().bad_length, 1);
    }

    #[test]
    fn payload_containing_header_pair_is_kept() {
        let mut c = counts(1);
        c[4] = [0xCC_u8 as i8 as i16, 0xEE_u8 as i8 as i16, 1];
        let b = encode_block(Part::Tip, 0, 1, &c, [0, 0]);
        let mut s = b.to_vec();
        s.extend(frame(2));
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        d.push(&b, &mut out);
        assert_eq!(out.len(), 0, "ambiguous: held for lookahead");
        d.flush(&mut out);
        assert_eq!(out.len(), 1, "idle decides it whole");
        let (out, st) = decode_all(&s);
        assert_eq!(out.len(), 5);
        assert_eq!(out[0].counts, c);
        assert_eq!(st.bad_length, 0);
    }

    /// The issue-16 case: a payload holding `CC EE` / `CC FF`, then garbage before the
    /// next frame. Two bytes after the block are garbage, not a header, yet the block is
    /// whole: the next tag byte opens the block that follows it in the frame.
    #[test]
    fn payload_header_pair_then_garbage_is_kept() {
        for (group, status) in [(0xEE_u8, 0x01_u8), (0xFF, 0x01), (0xEE, 0x07)] {
            for taxel in 0..TAXELS {
                let mut s = frame(3);
                // The frame's last block (CC FF) gets the pair at its taxel's z, x.
                let mut c = counts(6);
                c[taxel][2] = 0xCC;
                if taxel + 1 < TAXELS {
                    c[taxel + 1] = [group as i8 as i16, status as i16, c[taxel + 1][2]];
                }
                s.truncate(150);
                s.extend_from_slice(&encode_block(Part::Tip, 1, 1, &c, [0, 0]));
                s.extend([0x10u8, 0x20, 0x30, 0xEE, 0xFF, 0x01, 0x42]);
                s.extend(frame(4));
                let (out, st) = decode_all(&s);
                assert_eq!(st.bad_length, 0, "taxel {taxel} group {group:#x} status {status}");
                assert_eq!(out.len(), 8, "taxel {taxel}");
                assert_eq!(out[3].counts, c);
            }
        }
    }

    /// A frame's last block whose payload holds the valid header that comes next in the
    /// frame order (`AA EE 01` inside `CC FF`), then silence: the block is whole. Read as
    /// cut, it would need two faults at once (a cut, and a pause inside the block after
    /// it) against one coincidence in the payload. The fuzz run found this case.
    #[test]
    fn payload_holding_next_valid_header_then_idle_is_kept() {
        for q in 3..=BLOCK_LEN - 3 {
            let mut s = frame(3);
            s[150 + q..150 + q + 3].copy_from_slice(&[TAG_PULP, GROUP_FIRST, STATUS_VALID]);
            let want = decode_block(s[150..200].try_into().unwrap());
            let (out, st) = decode_all(&s);
            assert_eq!((out.len(), st.bad_length), (4, 0), "header at {q}");
            assert_eq!(out[3], want, "header at {q}");
            let mut d = Gen2Decoder::new();
            let mut out = Vec::new();
            d.push(&s, &mut out);
            d.flush(&mut out);
            assert_eq!((out.len(), d.stats().bad_length), (4, 0), "flushed, header at {q}");
        }
    }

    /// A truncated block followed by a block with a damaged status byte (what the
    /// emulator sends for `truncate` then `flip`) is still cut, never taken whole.
    #[test]
    fn truncated_then_bad_status_is_cut() {
        for cut in 2..BLOCK_LEN {
            let f = frame(5);
            let mut s = f[..cut].to_vec();
            let mut rest = f[50..].to_vec();
            rest[2] = 0x00;
            s.extend(rest);
            s.extend(frame(6));
            let (out, st) = decode_all(&s);
            assert_eq!(out.len(), 6, "cut at {cut}");
            assert_eq!((st.bad_length, st.invalid_status), (1, 1), "cut at {cut}");
        }
    }

    /// A truncated block whose successor ends the burst: idle decides it cut, because the
    /// successor explains every byte held.
    #[test]
    fn truncated_then_idle_is_cut() {
        let f = frame(5);
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        d.push(&f[..30], &mut out);
        d.push(&f[50..100], &mut out);
        assert!(out.is_empty());
        d.flush(&mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].part, Part::Tip);
        assert_eq!(d.stats().bad_length, 1);
    }

    #[test]
    fn bit_flip_in_header_loses_one_block() {
        for bit in 0..8 {
            for byte in 0..3 {
                let mut s = frame(7);
                s[50 + byte] ^= 1 << bit;
                s.extend(frame(8));
                let (out, _) = decode_all(&s);
                assert_eq!(out.len(), 7, "byte {byte} bit {bit}");
            }
        }
    }
}
