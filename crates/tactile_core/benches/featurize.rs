//! Featurisation throughput of the shipped LEAP + PaXini hand: one frame, 1k and 100k
//! frames (all outputs), and FK alone.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use tactile_core::{FeatureOptions, FeatureSet, FrameBatch, Hand};

fn hand() -> Hand {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/tacdex/assets/hands/leap_paxini.toml");
    Hand::from_description_path(path, None).unwrap()
}

fn inputs(n: usize) -> (Vec<f64>, Vec<i16>) {
    let joints = (0..n * 16).map(|i| ((i * 7919) % 1000) as f64 / 1000.0 - 0.2).collect();
    let forces = (0..n * 360).map(|i| ((i * 104729) % 250) as i16 - 60).collect();
    (joints, forces)
}

fn featurize(c: &mut Criterion) {
    let hand = hand();
    let options = FeatureOptions::default();
    let mut group = c.benchmark_group("featurize");
    for n in [1usize, 1_000, 100_000] {
        let (joints, forces) = inputs(n);
        group.throughput(Throughput::Elements(n as u64));
        if n == 100_000 {
            group.sample_size(10);
        }
        group.bench_with_input(BenchmarkId::new("all_outputs", n), &n, |b, &n| {
            b.iter(|| hand.featurize(FrameBatch::new(&joints, &forces, n), &options, FeatureSet::default()).unwrap())
        });
    }
    let (joints, _) = inputs(1);
    group.throughput(Throughput::Elements(1));
    group.bench_function("fk_sensor_links_1", |b| b.iter(|| hand.sensor_link_poses(&joints)));
    group.finish();
}

criterion_group!(benches, featurize);
criterion_main!(benches);
