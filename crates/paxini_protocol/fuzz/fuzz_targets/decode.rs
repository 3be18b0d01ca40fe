#![no_main]
//! Arbitrary bytes in arbitrary chunks through both decoders: must never panic, and the
//! GEN2 decoder must never hold more than one block plus lookahead.
use libfuzzer_sys::fuzz_target;
use paxini_protocol::gen2::Gen2Decoder;
use paxini_protocol::gen3::Gen3Parser;

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    let step = (data[0] as usize % 64) + 1;
    let mut d = Gen2Decoder::new();
    let mut p = Gen3Parser::new(15, data[0] & 1 == 1);
    let mut out = Vec::new();
    let mut o3 = Vec::new();
    for c in data[1..].chunks(step) {
        d.push(c, &mut out);
        assert!(d.pending_len() < 50 + 2 + 64);
        p.push(c, &mut o3);
    }
    d.flush(&mut out);
    d.reset(&mut out);
    assert_eq!(d.pending_len(), 0);
});
