//! Property tests: chunking invariance, recovery through garbage, no panics on anything.
use paxini_protocol::gen2::{encode_block, Gen2Block, Gen2Decoder, Part, FRAME_ORDER, TAG_PULP, TAXELS};
use paxini_protocol::gen3::{build_response, Gen3Parser, REG_DISTRIBUTED};
use proptest::prelude::*;

fn block_strategy(sanitized: bool) -> impl Strategy<Value = (bool, u8, [[i16; 3]; TAXELS], [u8; 2])> {
    (any::<bool>(), 0u8..2, prop::array::uniform15(prop::array::uniform3(any::<u8>())), prop::array::uniform2(any::<u8>())).prop_map(
        move |(tip, g, raw, tr)| {
            let mut c = [[0i16; 3]; TAXELS];
            for (i, t) in raw.iter().enumerate() {
                let fix = |b: u8| if sanitized && (b == 0xAA || b == 0xCC) { b - 1 } else { b };
                c[i] = [fix(t[0]) as i8 as i16, fix(t[1]) as i8 as i16, fix(t[2]) as i16];
            }
            let tr = if sanitized { [tr[0] & 0x7F, tr[1] & 0x7F] } else { tr };
            (tip, g, c, tr)
        },
    )
}

fn encode(b: &(bool, u8, [[i16; 3]; TAXELS], [u8; 2])) -> [u8; 50] {
    encode_block(if b.0 { Part::Tip } else { Part::Pulp }, b.1, 1, &b.2, b.3)
}

fn decode_chunked(data: &[u8], cuts: &[usize]) -> Vec<Gen2Block> {
    let mut d = Gen2Decoder::new();
    let mut out = Vec::new();
    let mut pos = 0;
    for &c in cuts {
        let end = (pos + c).min(data.len());
        d.push(&data[pos..end], &mut out);
        pos = end;
    }
    d.push(&data[pos..], &mut out);
    d.reset(&mut out);
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any chunking of a port stream (blocks in frame order, payloads arbitrary, even
    /// containing tag pairs) gives the same blocks, all of them, in order.
    #[test]
    fn any_chunking_same_blocks(blocks in prop::collection::vec(block_strategy(false), 1..20), phase in 0usize..4,
                                cuts in prop::collection::vec(0usize..120, 0..40)) {
        let data: Vec<u8> = blocks.iter().enumerate().flat_map(|(i, b)| {
            let (tag, g) = FRAME_ORDER[(phase + i) % 4];
            encode(&(tag != TAG_PULP, (g != FRAME_ORDER[0].1) as u8, b.2, b.3))
        }).collect();
        let whole = decode_chunked(&data, &[]);
        let chunked = decode_chunked(&data, &cuts);
        prop_assert_eq!(&whole, &chunked);
        prop_assert_eq!(whole.len(), blocks.len());
        for (g, b) in whole.iter().zip(&blocks) {
            prop_assert_eq!(g.counts, b.2);
        }
    }

    /// Blocks in any order (not a port stream: the decoder then cannot lean on the frame
    /// order, and a payload tag pair may cost a block): still the same result in any
    /// chunking.
    #[test]
    fn any_order_any_chunking_same_result(blocks in prop::collection::vec(block_strategy(false), 1..20),
                                          cuts in prop::collection::vec(0usize..120, 0..40)) {
        let data: Vec<u8> = blocks.iter().flat_map(|b| encode(b)).collect();
        prop_assert_eq!(decode_chunked(&data, &[]), decode_chunked(&data, &cuts));
    }

    /// Valid blocks interleaved with random garbage (which never contains a tag byte, as
    /// real garbage can't be told from a header otherwise) are all recovered.
    #[test]
    fn garbage_between_blocks_recovered(blocks in prop::collection::vec((block_strategy(true), prop::collection::vec(any::<u8>(), 0..40)), 1..20),
                                        cuts in prop::collection::vec(1usize..80, 0..30)) {
        let mut data = Vec::new();
        for (b, g) in &blocks {
            data.extend(g.iter().map(|&x| if x == 0xAA || x == 0xCC { 0x00 } else { x }));
            data.extend_from_slice(&encode(b));
        }
        let out = decode_chunked(&data, &cuts);
        prop_assert_eq!(out.len(), blocks.len());
        for (g, (b, _)) in out.iter().zip(&blocks) {
            prop_assert_eq!(g.counts, b.2);
        }
    }

    /// The issue-16 stream: blocks in port-frame order with arbitrary counts (so payloads
    /// hold tag pairs, even whole valid-looking headers), runs of garbage free of tag bytes
    /// between some blocks, any chunking: every block comes out, exactly, and none is
    /// counted as cut short.
    #[test]
    fn ordered_stream_with_garbage_decodes_exactly(
        phase in 0usize..4,
        blocks in prop::collection::vec((prop::array::uniform15(prop::array::uniform3(any::<u8>())), prop::array::uniform2(any::<u8>()),
                                         prop::option::weighted(0.3, prop::collection::vec(any::<u8>(), 1..24))), 1..40),
        planted in prop::collection::vec((any::<prop::sample::Index>(), 3usize..48, 0usize..4), 0..12),
        cuts in prop::collection::vec(1usize..120, 0..40)) {
        let mut data = Vec::new();
        let mut want = Vec::new();
        let mut raw: Vec<[u8; 50]> = Vec::new();
        for (i, (c, tr, _)) in blocks.iter().enumerate() {
            let (tag, g) = FRAME_ORDER[(phase + i) % 4];
            let part = if tag == TAG_PULP { Part::Pulp } else { Part::Tip };
            let mut counts = [[0i16; 3]; TAXELS];
            for (t, b) in counts.iter_mut().zip(c) {
                *t = [b[0] as i8 as i16, b[1] as i8 as i16, b[2] as i16];
            }
            raw.push(encode_block(part, (g != FRAME_ORDER[0].1) as u8, 1, &counts, *tr));
        }
        // Plant tag pairs inside some payloads (with a status byte that is not 0x01: a
        // valid header of the next position inside a payload, followed by garbage, reads
        // as well as a cut block followed by a whole one, and is left to the fuzz run's
        // random rate).
        for (which, off, h) in &planted {
            let b = &mut raw[which.index(blocks.len())];
            let (tag, g) = FRAME_ORDER[*h];
            b[*off] = tag;
            b[*off + 1] = g;
            if b[*off + 2] == 1 {
                b[*off + 2] = 0;
            }
        }
        // Garbage goes between blocks only: after the last one, a payload holding a valid
        // header of the next position k bytes in, then k bytes of garbage, then the end of
        // the stream reads exactly as a block cut at k followed by a whole one.
        for (i, (b, (_, _, garbage))) in raw.iter().zip(&blocks).enumerate() {
            data.extend_from_slice(b);
            want.push(paxini_protocol::gen2::decode_block(b));
            if let Some(g) = garbage.as_ref().filter(|_| i + 1 < blocks.len()) {
                data.extend(g.iter().map(|&x| if x == 0xAA || x == 0xCC { 0x00 } else { x }));
            }
        }
        let mut d = Gen2Decoder::new();
        let mut out = Vec::new();
        let mut pos = 0;
        for c in &cuts {
            let end = (pos + c).min(data.len());
            d.push(&data[pos..end], &mut out);
            pos = end;
        }
        d.push(&data[pos..], &mut out);
        d.reset(&mut out);
        prop_assert_eq!(d.stats().bad_length, 0);
        prop_assert_eq!(&out, &want);
    }

    /// Truncating any one block of a port stream costs exactly that block. (The blocks
    /// come in frame order, as on the wire: the decoder uses the order to tell a cut block
    /// from one whose payload holds a tag pair.)
    #[test]
    fn truncation_costs_one_block(blocks in prop::collection::vec(block_strategy(true), 2..10), phase in 0usize..4,
                                  which in any::<prop::sample::Index>(), cut in 1usize..50) {
        let w = which.index(blocks.len());
        let mut data = Vec::new();
        for (i, b) in blocks.iter().enumerate() {
            let (tag, g) = FRAME_ORDER[(phase + i) % 4];
            let e = encode(&(tag != TAG_PULP, (g != FRAME_ORDER[0].1) as u8, b.2, b.3));
            data.extend_from_slice(if i == w { &e[..cut] } else { &e[..] });
        }
        let out = decode_chunked(&data, &[]);
        prop_assert_eq!(out.len(), blocks.len() - 1);
    }

    /// Arbitrary bytes never panic, and the counters add up.
    #[test]
    fn arbitrary_bytes_never_panic(data in prop::collection::vec(any::<u8>(), 0..2000), cuts in prop::collection::vec(0usize..100, 0..20)) {
        let out = decode_chunked(&data, &cuts);
        prop_assert!(out.len() * 50 <= data.len());
        let mut p = Gen3Parser::new(15, true);
        let mut o = Vec::new();
        p.push(&data, &mut o);
        p.reset();
    }

    /// GEN3 responses survive any chunking with garbage between them.
    #[test]
    fn gen3_chunking(payloads in prop::collection::vec(prop::collection::vec(any::<u8>(), 45), 1..8), cuts in prop::collection::vec(1usize..40, 0..20)) {
        let mut data = vec![0x00, 0x13];
        for p in &payloads {
            data.extend(build_response(2, REG_DISTRIBUTED, p, true));
            data.push(0x42);
        }
        let mut parser = Gen3Parser::new(15, true);
        let mut out = Vec::new();
        let mut pos = 0;
        for c in cuts {
            let end = (pos + c).min(data.len());
            parser.push(&data[pos..end], &mut out);
            pos = end;
        }
        parser.push(&data[pos..], &mut out);
        prop_assert_eq!(out.len(), payloads.len());
    }
}
