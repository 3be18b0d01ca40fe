//! The recorder's Foxglove scene, end to end: blocks and joints in, `/foxglove/taxels`,
//! `/foxglove/transforms` and `/foxglove/net_force` out, each scene drawn once every block
//! of its instant is in.
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use tacdex_log::foxglove::{SceneOptions, NET_FORCE_TOPIC, SCENE_TOPIC, TRANSFORMS_TOPIC};
use paxini_protocol::gen2::Part;
use paxini_protocol::port::StampedBlock;
use tacdex_log::recorder::{Msg, Recorder, RecorderOptions, TactileMsg};

const T0: u64 = 1_700_000_000_000_000_000;
const STEP: u64 = 10_000_000; // 100 Hz frames

fn block(sensor: &str, t: u64, z: i16) -> Msg {
    let mut counts = vec![0i16; 45];
    counts[2] = z;
    let block = StampedBlock { seq: 0, part: Part::Tip, group: 0, status: 1, mono_ns: 0, wall_ns: t, counts, trailer: vec![] };
    Msg::Tactile(TactileMsg { sensor: Arc::from(sensor), port: -1, block })
}

#[test]
fn scenes_follow_blocks_and_joints() {
    let description = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/tacdex/assets/hands/leap_paxini.toml");
    if !description.exists() {
        return; // the shipped hand is owned elsewhere; nothing to draw without it
    }
    let hand = Arc::new(tactile_core::Hand::from_description_path(&description, None).unwrap());
    let sensors: Vec<String> = hand.sensor_names().iter().map(|s| s.to_string()).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.mcap");
    let opts = RecorderOptions { foxglove_scene: Some(SceneOptions::new(hand.clone())), ..Default::default() };
    let mut rec = Recorder::create(&path, opts).unwrap();
    let frames = 20u64;
    for i in 0..frames {
        let t = T0 + i * STEP;
        for (k, s) in sensors.iter().enumerate() {
            // frame i presses sensor k with i + k counts: a scene mixing frames would show it
            rec.send(block(s, t, (i + k as u64) as i16)).unwrap();
        }
        let names = hand.joint_names().to_vec();
        rec.send(Msg::Joints { topic: "/joint_states".into(), t_ns: t, name: names, position: vec![0.1; 16], velocity: vec![], effort: vec![] })
            .unwrap();
    }
    let summary = rec.close().unwrap();
    // 100 Hz frames drawn at <= 30 Hz: frames 0, 4, 8, 12, 16, and nothing owed at the end
    // (frame 19 is within a period of frame 16)
    assert_eq!(summary.per_topic.get(SCENE_TOPIC), Some(&5), "{:?}", summary.per_topic);
    assert_eq!(summary.per_topic.get(NET_FORCE_TOPIC), Some(&5));
    assert_eq!(summary.per_topic.get(TRANSFORMS_TOPIC), Some(&5));

    let bytes = std::fs::read(&path).unwrap();
    let mut schemas = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        schemas.insert(m.channel.topic.clone(), schema.name.clone());
        assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), ("json", "jsonschema"));
        if m.channel.topic == TRANSFORMS_TOPIC {
            // one transform per URDF joint, each child a link of the URDF
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let links = hand.robot().link_names();
            let transforms = v["transforms"].as_array().unwrap();
            assert_eq!(transforms.len(), links.len() - 1);
            for t in transforms {
                assert!(links.iter().any(|l| *l == t["child_frame_id"]) && links.iter().any(|l| *l == t["parent_frame_id"]), "{t}");
            }
        }
        if m.channel.topic == NET_FORCE_TOPIC {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let frame = (m.log_time - T0) / STEP;
            assert_eq!(frame % 4, 0);
            for (k, s) in v["sensors"].as_array().unwrap().iter().enumerate() {
                // 0.1 N per count, every block of the scene's own frame
                let expected = 0.1 * (frame + k as u64) as f64;
                assert!((s["normal"].as_f64().unwrap() - expected).abs() < 1e-9, "frame {frame} sensor {k}: {s}");
            }
        }
    }
    assert_eq!(schemas[SCENE_TOPIC], "foxglove.SceneUpdate");
    assert_eq!(schemas[NET_FORCE_TOPIC], "tacdex.NetForce");
    assert_eq!(schemas[TRANSFORMS_TOPIC], "foxglove.FrameTransforms");
}
