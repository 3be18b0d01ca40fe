//! Decoder throughput (MB/s, blocks/s) vs the wire rate at 460800 baud.
use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use paxini_protocol::gen2::{encode_block, Gen2Decoder, Part, TAXELS};

fn stream(frames: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(frames * 200);
    for f in 0..frames {
        for (k, (part, g)) in [(Part::Pulp, 0), (Part::Tip, 0), (Part::Pulp, 1), (Part::Tip, 1)].iter().enumerate() {
            let mut c = [[0i16; 3]; TAXELS];
            for (i, t) in c.iter_mut().enumerate() {
                *t = [((f + i) % 30) as i16 - 15, ((f * 3 + k) % 20) as i16 - 10, ((f + 7 * i) % 160) as i16];
            }
            v.extend_from_slice(&encode_block(*part, *g, 1, &c, [(f & 0x7F) as u8, 0]));
        }
    }
    v
}

fn bench(c: &mut Criterion) {
    let data = stream(20_000); // 4 MB
    let mut g = c.benchmark_group("gen2");
    g.throughput(Throughput::Bytes(data.len() as u64));
    for chunk in [64usize, 4096] {
        g.bench_function(format!("decode_chunks_of_{chunk}"), |b| {
            b.iter(|| {
                let mut d = Gen2Decoder::new();
                let mut out = Vec::with_capacity(1024);
                let mut n = 0;
                for c in data.chunks(chunk) {
                    d.push(c, &mut out);
                    n += out.len();
                    out.clear();
                }
                black_box(n)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
