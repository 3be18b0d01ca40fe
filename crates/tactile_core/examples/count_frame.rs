//! Featurise 10,000 frames serially (batches of 100 stay on one thread) so that
//! `valgrind --tool=callgrind` can count instructions per frame independent of load.
use tactile_core::{FeatureOptions, FeatureSet, FrameBatch, Hand};

fn main() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/tacdex/assets/hands/leap_paxini.toml");
    let hand = Hand::from_description_path(path, None).unwrap();
    let n = 100;
    let joints: Vec<f64> = (0..n * 16).map(|i| ((i * 7919) % 1000) as f64 / 1000.0 - 0.2).collect();
    let forces: Vec<i16> = (0..n * 360).map(|i| ((i * 104729) % 250) as i16 - 60).collect();
    let mut checksum = 0.0f32;
    for _ in 0..100 {
        let out = hand.featurize(FrameBatch::new(&joints, &forces, n), &FeatureOptions::default(), FeatureSet::default()).unwrap();
        checksum += out.net_force[0];
    }
    println!("{checksum}");
}
