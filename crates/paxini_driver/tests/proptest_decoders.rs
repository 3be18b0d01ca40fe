//! Property tests: chunking invariance, recovery through garbage, no panics on anything.
use paxini_driver::gen2::{encode_block, Gen2Block, Gen2Decoder, Part, TAXELS};
use paxini_driver::gen3::{build_response, Gen3Parser, REG_DISTRIBUTED};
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

    /// Any chunking of a valid stream (payloads arbitrary, even containing tag pairs)
    /// gives the same blocks, all of them, in order.
    #[test]
    fn any_chunking_same_blocks(blocks in prop::collection::vec(block_strategy(false), 1..20),
                                cuts in prop::collection::vec(0usize..120, 0..40)) {
        let data: Vec<u8> = blocks.iter().flat_map(|b| encode(b)).collect();
        let whole = decode_chunked(&data, &[]);
        let chunked = decode_chunked(&data, &cuts);
        prop_assert_eq!(&whole, &chunked);
        prop_assert_eq!(whole.len(), blocks.len());
        for (g, b) in whole.iter().zip(&blocks) {
            prop_assert_eq!(g.counts, b.2);
        }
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

    /// Truncating any one block costs exactly that block.
    #[test]
    fn truncation_costs_one_block(blocks in prop::collection::vec(block_strategy(true), 2..10), which in any::<prop::sample::Index>(), cut in 1usize..50) {
        let w = which.index(blocks.len());
        let mut data = Vec::new();
        for (i, b) in blocks.iter().enumerate() {
            let e = encode(b);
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
