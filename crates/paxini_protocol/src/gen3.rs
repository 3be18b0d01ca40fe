//! GEN3 (PX-6AX) request/response protocol.
//!
//! Request: `55 AA len_lo len_hi addr 00 cmd reg_lo reg_hi 00 00 cnt_lo cnt_hi LRC`,
//! `LRC = -(sum of preceding bytes) & 0xFF`. Response: `AA 55`, a 14-byte prefix (header
//! included), then `cnt` payload bytes: per taxel `x:i8, y:i8, z:u8`. Whether an LRC byte
//! follows the payload is not publicly confirmed, so the parser takes it as an option
//! (`trailing_lrc`); with it, a mismatch is counted as `bad_checksum`.
use serde::Serialize;

pub const REQ_HEADER: [u8; 2] = [0x55, 0xAA];
pub const RESP_HEADER: [u8; 2] = [0xAA, 0x55];
pub const RESP_PREFIX_LEN: usize = 14;
pub const CMD_READ: u8 = 0xFB;
pub const REG_DISTRIBUTED: u16 = 0x040E;
pub const REG_RESULTANT: u16 = 0x03F0;

/// `(-(sum of bytes)) & 0xFF`.
pub fn lrc(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |a, &b| a.wrapping_add(b)).wrapping_neg()
}

/// Read request for `count` bytes at register `reg` of module `module_id` (address = id + 1).
pub fn read_request(address: u8, reg: u16, count: u16) -> [u8; 14] {
    let mut r = [0u8; 14];
    r[..2].copy_from_slice(&REQ_HEADER);
    r[2] = 0x09;
    r[3] = 0x00;
    r[4] = address;
    r[5] = 0x00;
    r[6] = CMD_READ;
    r[7..9].copy_from_slice(&reg.to_le_bytes());
    r[9] = 0;
    r[10] = 0;
    r[11..13].copy_from_slice(&count.to_le_bytes());
    r[13] = lrc(&r[..13]);
    r
}

/// Distributed-force read for a module with `taxels` taxels.
pub fn distributed_force_request(address: u8, taxels: u16) -> [u8; 14] {
    read_request(address, REG_DISTRIBUTED, taxels.saturating_mul(3))
}

/// Zero-point calibration request.
pub fn calibrate_request(address: u8) -> [u8; 15] {
    let mut r = [0x55, 0xAA, 0x0A, 0x00, address, 0x00, 0x79, 0x03, 0x00, 0x00, 0x00, 0x01, 0x00, 0x01, 0];
    r[14] = lrc(&r[..14]);
    r
}

/// Parse a request frame (used by the emulator). Returns (address, reg, count) when the
/// frame is a well-formed read request with a correct LRC.
pub fn parse_read_request(r: &[u8]) -> Option<(u8, u16, u16)> {
    if r.len() != 14 || r[..2] != REQ_HEADER || r[6] != CMD_READ || lrc(&r[..13]) != r[13] {
        return None;
    }
    Some((r[4], u16::from_le_bytes([r[7], r[8]]), u16::from_le_bytes([r[11], r[12]])))
}

/// Build a response as the emulator sends it: prefix echoes the request fields.
pub fn build_response(address: u8, reg: u16, payload: &[u8], trailing_lrc: bool) -> Vec<u8> {
    let mut v = Vec::with_capacity(RESP_PREFIX_LEN + payload.len() + 1);
    v.extend_from_slice(&RESP_HEADER);
    let len = (payload.len() + 9) as u16;
    v.extend_from_slice(&len.to_le_bytes());
    v.push(address);
    v.push(0);
    v.push(CMD_READ);
    v.extend_from_slice(&reg.to_le_bytes());
    v.extend_from_slice(&[0, 0]);
    v.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    v.push(0); // status
    v.extend_from_slice(payload);
    if trailing_lrc {
        v.push(lrc(&v));
    }
    v
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gen3Response {
    pub prefix: [u8; RESP_PREFIX_LEN],
    /// Raw counts per taxel `[x, y, z]`.
    pub counts: Vec<[i16; 3]>,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Gen3Stats {
    pub bytes_in: u64,
    pub responses_ok: u64,
    pub bytes_skipped: u64,
    pub resyncs: u64,
    pub bad_checksum: u64,
    pub bad_length: u64,
}

/// Incremental response parser for responses of a known payload length.
pub struct Gen3Parser {
    payload_len: usize,
    trailing_lrc: bool,
    buf: Vec<u8>,
    stats: Gen3Stats,
    skipping: bool,
}

impl Gen3Parser {
    /// `taxels`: taxels per response; `trailing_lrc`: an LRC byte follows the payload.
    pub fn new(taxels: usize, trailing_lrc: bool) -> Self {
        Self { payload_len: taxels * 3, trailing_lrc, buf: Vec::new(), stats: Gen3Stats::default(), skipping: false }
    }

    pub fn stats(&self) -> &Gen3Stats {
        &self.stats
    }

    fn frame_len(&self) -> usize {
        RESP_PREFIX_LEN + self.payload_len + self.trailing_lrc as usize
    }

    pub fn push(&mut self, data: &[u8], out: &mut Vec<Gen3Response>) {
        self.stats.bytes_in += data.len() as u64;
        self.buf.extend_from_slice(data);
        let n = self.frame_len();
        let mut pos = 0;
        loop {
            let a = &self.buf[pos..];
            let i = (0..a.len()).find(|&i| a[i] == RESP_HEADER[0] && (i + 1 == a.len() || a[i + 1] == RESP_HEADER[1]));
            let i = i.unwrap_or(a.len());
            if i > 0 {
                if !self.skipping {
                    self.skipping = true;
                    self.stats.resyncs += 1;
                }
                self.stats.bytes_skipped += i as u64;
                pos += i;
                continue;
            }
            if a.len() < n {
                break;
            }
            self.skipping = false;
            let f = &a[..n];
            // The prefix's length field (bytes 11..13, as in the request) must match.
            let cnt = u16::from_le_bytes([f[11], f[12]]) as usize;
            if cnt != self.payload_len {
                self.stats.bad_length += 1;
                pos += 1;
                continue;
            }
            if self.trailing_lrc && lrc(&f[..n - 1]) != f[n - 1] {
                self.stats.bad_checksum += 1;
                pos += 1;
                continue;
            }
            let p = &f[RESP_PREFIX_LEN..RESP_PREFIX_LEN + self.payload_len];
            let counts = p.chunks_exact(3).map(|t| [t[0] as i8 as i16, t[1] as i8 as i16, t[2] as i16]).collect();
            out.push(Gen3Response { prefix: f[..RESP_PREFIX_LEN].try_into().expect("14"), counts });
            self.stats.responses_ok += 1;
            pos += n;
        }
        self.buf.drain(..pos);
    }

    /// Drop a partial response (timeout or reconnect), counting it.
    pub fn reset(&mut self) {
        if !self.buf.is_empty() {
            self.stats.bad_length += 1;
            self.buf.clear();
        }
        self.skipping = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lrc_of_request_sums_to_zero() {
        let r = distributed_force_request(1, 15);
        assert_eq!(&r[..13], &[0x55, 0xAA, 0x09, 0x00, 0x01, 0x00, 0xFB, 0x0E, 0x04, 0, 0, 45, 0]);
        assert_eq!(r.iter().fold(0u8, |a, &b| a.wrapping_add(b)), 0);
        assert_eq!(parse_read_request(&r), Some((1, 0x040E, 45)));
        let c = calibrate_request(2);
        assert_eq!(c.iter().fold(0u8, |a, &b| a.wrapping_add(b)), 0);
    }

    #[test]
    fn parses_in_any_chunking_and_resyncs() {
        let payload: Vec<u8> = (0..45u8).map(|i| i.wrapping_mul(37)).collect();
        let resp = build_response(1, REG_DISTRIBUTED, &payload, true);
        let mut stream = vec![1, 2, 0xAA, 3];
        stream.extend(&resp);
        let mut bad = resp.clone();
        bad[20] ^= 0x10;
        stream.extend(&bad);
        stream.extend(&resp);
        for chunk in [1, 3, 7, 64] {
            let mut p = Gen3Parser::new(15, true);
            let mut out = Vec::new();
            for c in stream.chunks(chunk) {
                p.push(c, &mut out);
            }
            assert_eq!(out.len(), 2, "chunk {chunk}");
            assert_eq!(p.stats().bad_checksum, 1, "{:?}", p.stats());
            assert_eq!(out[0].counts[1], [111, -108, 185]);
        }
    }
}
