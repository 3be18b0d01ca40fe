//! A time-bounded randomised fuzz run of the decoders that works on stable Rust, so it runs
//! in every `cargo test`. Each case is built from a seed printed on failure; rerun one with
//! `TACDEX_FUZZ_SEED=<seed> cargo test -p paxini_protocol --release --test fuzz_decoders`.
//! `TACDEX_FUZZ_SECS` sets the time budget per test (default 2 s).
use std::collections::HashSet;
use std::time::{Duration, Instant};

use paxini_protocol::gen2::{decode_block, encode_block, Gen2Block, Gen2Decoder, Part, BLOCK_LEN, FRAME_ORDER, MAX_PENDING, TAG_PULP, TAXELS};
use paxini_protocol::gen3::Gen3Parser;
use paxini_protocol::util::Rng;

fn budget() -> Duration {
    let s = std::env::var("TACDEX_FUZZ_SECS").ok().and_then(|v| v.parse::<f64>().ok()).unwrap_or(2.0);
    Duration::from_secs_f64(s.max(0.0))
}

/// Run `case(seed)` on fresh seeds until the time budget is spent (at least 50 cases).
fn fuzz(name: &str, mut case: impl FnMut(u64)) {
    if let Some(seed) = std::env::var("TACDEX_FUZZ_SEED").ok().and_then(|v| v.parse().ok()) {
        case(seed);
        return;
    }
    let base = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(1);
    let t0 = Instant::now();
    let mut n = 0u64;
    while n < 50 || t0.elapsed() < budget() {
        let seed = base.wrapping_add(n.wrapping_mul(0x9E37_79B9));
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| case(seed)));
        if r.is_err() {
            panic!("{name}: case failed; rerun with TACDEX_FUZZ_SEED={seed}");
        }
        n += 1;
    }
    eprintln!("{name}: {n} cases in {:.1} s", t0.elapsed().as_secs_f64());
}

fn random_block(rng: &mut Rng, frame_pos: usize, sanitized: bool) -> [u8; BLOCK_LEN] {
    let (tag, g) = FRAME_ORDER[frame_pos % 4];
    let part = if tag == TAG_PULP { Part::Pulp } else { Part::Tip };
    let mut byte = || {
        let b = rng.next_u64() as u8;
        if sanitized && (b == 0xAA || b == 0xCC) {
            b - 1
        } else {
            b
        }
    };
    let mut c = [[0i16; 3]; TAXELS];
    for t in &mut c {
        *t = [byte() as i8 as i16, byte() as i8 as i16, byte() as i16];
    }
    let trailer = [byte(), byte()];
    encode_block(part, (g != FRAME_ORDER[0].1) as u8, 1, &c, trailer)
}

fn tagless_garbage(rng: &mut Rng, out: &mut Vec<u8>) {
    for _ in 0..rng.range(1, 30) {
        let b = rng.next_u64() as u8;
        out.push(if b == 0xAA || b == 0xCC { 0x5A } else { b });
    }
}

/// Equal block lists, or a short account of the first difference (not thousands of counts).
fn assert_same(got: &[Gen2Block], want: &[Gen2Block], what: &str) {
    if let Some(i) = (0..got.len().max(want.len())).find(|&i| got.get(i) != want.get(i)) {
        let brief = |b: Option<&Gen2Block>| b.map(|b| format!("{:?} group {} trailer {:?}", b.part, b.group, b.trailer));
        panic!("{what}: {} blocks, {} expected; first difference at {i}: got {:?}, expected {:?}", got.len(), want.len(), brief(got.get(i)), brief(want.get(i)));
    }
}

/// Push `data` in random pieces, never flushing, then end the stream.
fn decode_in_pieces(rng: &mut Rng, data: &[u8]) -> (Vec<Gen2Block>, Gen2Decoder) {
    let mut d = Gen2Decoder::new();
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < data.len() {
        let end = (pos + rng.range(1, 160) as usize).min(data.len());
        d.push(&data[pos..end], &mut out);
        // Bounded memory, whatever arrives.
        assert!(d.pending_len() <= MAX_PENDING, "pending {} bytes", d.pending_len());
        pos = end;
    }
    d.reset(&mut out);
    (out, d)
}

/// Anything at all (valid blocks, tag-laden garbage, cuts, bit flips, zeroed runs): no
/// panic, bounded memory, the same blocks in any chunking, counters that agree with the
/// output, and every block returned is 50 bytes that really are in the stream.
#[test]
fn gen2_hostile_streams() {
    fuzz("gen2_hostile_streams", |seed| {
        let mut rng = Rng::new(seed);
        let mut data = Vec::new();
        let mut pos = rng.range(0, 3) as usize;
        for _ in 0..rng.range(1, 60) {
            let sanitized = rng.f64() < 0.5;
            let mut b = random_block(&mut rng, pos, sanitized).to_vec();
            pos += 1;
            match rng.range(0, 9) {
                0 => b.truncate(rng.range(1, 49) as usize),
                1 => {
                    let i = rng.range(0, 49) as usize;
                    b[i] ^= 1 << rng.range(0, 7);
                }
                2 => {
                    let (i, j) = (rng.range(0, 49) as usize, rng.range(0, 49) as usize);
                    b[i.min(j)..i.max(j)].fill(0);
                }
                3 => data.extend((0..rng.range(1, 80)).map(|_| rng.next_u64() as u8)),
                4 => data.extend(std::iter::repeat_n(if rng.f64() < 0.5 { 0xAA } else { 0xCC }, rng.range(1, 5) as usize)),
                _ => {}
            }
            data.extend(b);
        }
        let (whole, d) = decode_in_pieces(&mut rng, &data);
        let mut one = Gen2Decoder::new();
        let mut out = Vec::new();
        one.push(&data, &mut out);
        one.reset(&mut out);
        assert_same(&whole, &out, "chunking changed the result");
        let st = d.stats();
        assert_eq!(st.bytes_in, data.len() as u64);
        assert_eq!(st.blocks_ok, whole.len() as u64);
        assert!((st.blocks_ok + st.invalid_status) * BLOCK_LEN as u64 + st.bytes_skipped <= st.bytes_in);
        let windows: HashSet<&[u8]> = data.windows(BLOCK_LEN).collect();
        for b in &whole {
            let bytes = encode_block(b.part, b.group, b.status, &b.counts, b.trailer);
            assert!(windows.contains(&bytes[..]), "a returned block is not in the stream");
        }
    });
}

/// The stream issue 16 describes, at random: blocks in frame order with arbitrary counts,
/// tag-free garbage between some of them, any chunking: every block exactly.
#[test]
fn gen2_ordered_streams_with_garbage_exact() {
    fuzz("gen2_ordered_streams_with_garbage_exact", |seed| {
        let mut rng = Rng::new(seed);
        let mut data = Vec::new();
        let mut want = Vec::new();
        let phase = rng.range(0, 3) as usize;
        let n = rng.range(1, 400) as usize;
        for i in 0..n {
            let b = random_block(&mut rng, phase + i, false);
            data.extend_from_slice(&b);
            want.push(decode_block(&b));
            // Between blocks only (see the property test for why not after the last).
            if i + 1 < n && rng.f64() < 0.2 {
                tagless_garbage(&mut rng, &mut data);
            }
        }
        let (out, d) = decode_in_pieces(&mut rng, &data);
        assert_eq!(d.stats().bad_length, 0, "a whole block was taken for a cut one");
        assert_same(&out, &want, "decoded");
    });
}

/// Blocks with tag-free payloads (as the emulator makes them) in frame order; some cut
/// short, garbage between others: exactly the intact blocks come out, and each cut costs
/// one `bad_length`.
#[test]
fn gen2_truncations_cost_only_themselves() {
    fuzz("gen2_truncations_cost_only_themselves", |seed| {
        let mut rng = Rng::new(seed);
        let mut data = Vec::new();
        let mut want = Vec::new();
        let mut cuts = 0;
        let mut after_cut = false;
        let phase = rng.range(0, 3) as usize;
        for i in 0..rng.range(1, 200) as usize {
            let b = random_block(&mut rng, phase + i, true);
            // As in the emulator: no garbage right after a cut block, else no decoder could
            // tell where the cut was; a block is not cut twice in a row.
            if !after_cut && rng.f64() < 0.15 {
                tagless_garbage(&mut rng, &mut data);
            }
            if !after_cut && rng.f64() < 0.1 {
                // (A lone tag byte is no header: it counts as skipped, not as a cut block.)
                data.extend_from_slice(&b[..rng.range(2, 49) as usize]);
                cuts += 1;
                after_cut = true;
            } else {
                data.extend_from_slice(&b);
                want.push(decode_block(&b));
                after_cut = false;
            }
        }
        let (out, d) = decode_in_pieces(&mut rng, &data);
        assert_same(&out, &want, "decoded");
        assert_eq!(d.stats().bad_length, cuts);
    });
}

/// The GEN3 parser on arbitrary bytes and chunking: no panic.
#[test]
fn gen3_arbitrary_bytes() {
    fuzz("gen3_arbitrary_bytes", |seed| {
        let mut rng = Rng::new(seed);
        let data: Vec<u8> = (0..rng.range(0, 3000)).map(|_| if rng.f64() < 0.1 { 0xAA } else { rng.next_u64() as u8 }).collect();
        let mut p = Gen3Parser::new(rng.range(1, 239) as usize, rng.f64() < 0.5);
        let mut out = Vec::new();
        let mut pos = 0;
        while pos < data.len() {
            let end = (pos + rng.range(1, 200) as usize).min(data.len());
            p.push(&data[pos..end], &mut out);
            pos = end;
        }
        p.reset();
    });
}
