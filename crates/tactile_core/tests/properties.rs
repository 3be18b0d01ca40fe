//! Property tests of kinematics and features.
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use tactile_core::{canonical_coordinates, FeatureOptions, FeatureSet, FrameBatch, Hand, Robot};

fn shipped_hand() -> Hand {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/tacdex/assets/hands/leap_paxini.toml");
    Hand::from_description_path(path, None).expect("shipped description loads")
}

#[derive(Debug, Clone)]
struct ChainJoint {
    prismatic: bool,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    q: f64,
}

fn chain_joint() -> impl Strategy<Value = ChainJoint> {
    (
        any::<bool>(),
        prop::array::uniform3(-0.5f64..0.5),
        prop::array::uniform3(-3.0f64..3.0),
        prop::array::uniform3(-1.0f64..1.0).prop_filter("non-zero axis", |a| a.iter().map(|v| v * v).sum::<f64>() > 0.01),
        -3.0f64..3.0,
    )
        .prop_map(|(prismatic, xyz, rpy, axis, q)| ChainJoint { prismatic, xyz, rpy, axis, q })
}

fn chain_urdf(joints: &[ChainJoint]) -> String {
    let mut text = String::from("<robot name=\"chain\"><link name=\"l0\"/>");
    for (i, j) in joints.iter().enumerate() {
        let kind = if j.prismatic { "prismatic" } else { "revolute" };
        text += &format!(
            "<link name=\"l{}\"/><joint name=\"j{i}\" type=\"{kind}\"><parent link=\"l{i}\"/><child link=\"l{}\"/>\
             <origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/><axis xyz=\"{} {} {}\"/>\
             <limit lower=\"-3\" upper=\"3\" effort=\"1\" velocity=\"1\"/></joint>",
            i + 1,
            i + 1,
            j.xyz[0], j.xyz[1], j.xyz[2], j.rpy[0], j.rpy[1], j.rpy[2], j.axis[0], j.axis[1], j.axis[2]
        );
    }
    text + "</robot>"
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// FK of a random serial chain equals the product of its joint transforms.
    #[test]
    fn fk_composes_chains(joints in prop::collection::vec(chain_joint(), 1..8)) {
        let robot = Robot::from_urdf_str(&chain_urdf(&joints)).unwrap();
        let q: Vec<f64> = joints.iter().map(|j| j.q).collect();
        let program = robot.program(0, None);
        let mut poses = vec![tactile_core::Pose::IDENTITY; program.num_slots()];
        program.run(&q, &mut poses);
        let mut expected = Isometry3::identity();
        for (i, j) in joints.iter().enumerate() {
            let origin = Isometry3::from_parts(
                Translation3::from(Vector3::from(j.xyz)),
                UnitQuaternion::from_euler_angles(j.rpy[0], j.rpy[1], j.rpy[2]),
            );
            let axis = nalgebra::Unit::new_normalize(Vector3::from(j.axis));
            let motion = if j.prismatic {
                Isometry3::from_parts(Translation3::from(axis.into_inner() * j.q), UnitQuaternion::identity())
            } else {
                Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&axis, j.q))
            };
            expected = expected * origin * motion;
            let slot = program.slot(robot.link_id(&format!("l{}", i + 1)).unwrap()).unwrap();
            let got = poses[slot].to_matrix();
            prop_assert!((got - expected.to_homogeneous()).abs().max() < 1e-9);
        }
    }

    /// FK from any link as the base equals inv(T_base) * T_link from the root.
    #[test]
    fn rerooting_matches_inverse(joints in prop::collection::vec(chain_joint(), 2..7), base_pick in 0usize..100) {
        let robot = Robot::from_urdf_str(&chain_urdf(&joints)).unwrap();
        let q: Vec<f64> = joints.iter().map(|j| j.q).collect();
        let base = base_pick % robot.link_names().len();
        let from_root = robot.program(0, None);
        let from_base = robot.program(base, None);
        let mut a = vec![tactile_core::Pose::IDENTITY; from_root.num_slots()];
        let mut b = vec![tactile_core::Pose::IDENTITY; from_base.num_slots()];
        from_root.run(&q, &mut a);
        from_base.run(&q, &mut b);
        let base_inv = a[from_root.slot(base).unwrap()].inverse();
        for link in 0..robot.link_names().len() {
            let expected = base_inv.compose(&a[from_root.slot(link).unwrap()]);
            let got = b[from_base.slot(link).unwrap()];
            prop_assert!((got.to_matrix() - expected.to_matrix()).abs().max() < 1e-9);
        }
    }

    /// Canonical coordinates lie in [-1, 1] and their bounding box has diagonal 2.
    #[test]
    fn canonical_in_unit_box(points in prop::collection::vec(prop::array::uniform3(-50.0f64..50.0), 2..40)) {
        let points: Vec<Vector3<f64>> = points.into_iter().map(Vector3::from).collect();
        let lo = points.iter().fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(p));
        let hi = points.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(p));
        prop_assume!((hi - lo).norm() > 1e-6);
        let c = canonical_coordinates(&points);
        prop_assert!(c.iter().all(|p| p.iter().all(|v| v.abs() <= 1.0 + 1e-12)));
        let clo = c.iter().fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(p));
        let chi = c.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(p));
        prop_assert!(((chi - clo).norm() - 2.0).abs() < 1e-9);
        prop_assert!((chi + clo).norm() < 1e-9);
    }

    /// The net force does not depend on which taxel of a sensor carries which force, and
    /// it turns with the base frame.
    #[test]
    fn net_force_permutation_invariant_and_rotation_equivariant(
        q in prop::collection::vec(-0.3f64..1.0, 16),
        forces in prop::collection::vec(-100i16..200, 360),
        shift in 1usize..15,
        rpy in prop::array::uniform3(-3.0f64..3.0),
    ) {
        let hand = shipped_hand();
        let opts = FeatureOptions::default();
        let keys = FeatureSet::default();
        let base = hand.featurize(FrameBatch::new(&q, &forces, 1), &opts, keys).unwrap();
        // Rotate the taxels of every sensor by `shift` places.
        let mut permuted = forces.clone();
        for s in 0..8 {
            for k in 0..15 {
                let from = (s * 15 + k) * 3;
                let to = (s * 15 + (k + shift) % 15) * 3;
                permuted[to..to + 3].copy_from_slice(&forces[from..from + 3]);
            }
        }
        let p = hand.featurize(FrameBatch::new(&q, &permuted, 1), &opts, keys).unwrap();
        for i in 0..3 {
            prop_assert!((p.net_force[i] - base.net_force[i]).abs() < 1e-3);
        }
        let r: Matrix3<f64> = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).into_inner();
        let rot: Vec<f64> = (0..9).map(|k| r[(k / 3, k % 3)]).collect();
        let turned = hand.featurize(FrameBatch::new(&q, &forces, 1).with_base_rotation(Some(&rot)), &opts, keys).unwrap();
        let f = Vector3::new(base.net_force[0] as f64, base.net_force[1] as f64, base.net_force[2] as f64);
        let expected = r * f;
        for i in 0..3 {
            prop_assert!((turned.net_force[i] as f64 - expected[i]).abs() < 1e-3 * (1.0 + f.norm()));
        }
    }

    /// Arbitrary lengths never panic: a wrong shape is an error.
    #[test]
    fn wrong_lengths_are_errors(nj in 0usize..40, nf in 0usize..400, frames in 0usize..3) {
        let hand = shipped_hand();
        let joints = vec![0.1; nj];
        let forces = vec![1.0f32; nf];
        let result = hand.featurize(FrameBatch::new(&joints, &forces, frames), &FeatureOptions::default(), FeatureSet::default());
        prop_assert_eq!(result.is_ok(), nj == 16 * frames && nf == 360 * frames);
    }
}

#[test]
fn batched_equals_frame_by_frame() {
    let hand = shipped_hand();
    let n = 300; // spans several parallel blocks
    let joints: Vec<f64> = (0..n * 16).map(|i| ((i * 37) % 100) as f64 / 100.0).collect();
    let forces: Vec<i16> = (0..n * 360).map(|i| ((i * 11) % 200) as i16 - 50).collect();
    let opts = FeatureOptions::default();
    let all = hand.featurize(FrameBatch::new(&joints, &forces, n), &opts, FeatureSet::default()).unwrap();
    for f in [0, 63, 64, 150, 299] {
        let one = hand
            .featurize(FrameBatch::new(&joints[f * 16..(f + 1) * 16], &forces[f * 360..(f + 1) * 360], 1), &opts, FeatureSet::default())
            .unwrap();
        assert_eq!(&all.canonical[f * 1440..(f + 1) * 1440], &one.canonical[..]);
        assert_eq!(&all.net_torque[f * 3..(f + 1) * 3], &one.net_torque[..]);
    }
}

#[test]
fn published_graph_size() {
    let hand = shipped_hand();
    let edges = hand.edges(&tactile_core::GraphOptions::default()).unwrap();
    assert_eq!(edges.len(), 448);
    assert_eq!(edges[..3], [(0, 0), (0, 1), (0, 5)]);
}

/// The named column ranges tile each feature row, and the columns they name hold what
/// featurize writes there (force = flat_force, raw position = taxel_xyz, canonical taxel =
/// the canonical coordinates), for every rotation and pose option.
#[test]
fn column_layout_names_what_featurize_writes() {
    let hand = shipped_hand();
    let t = hand.num_taxels();
    let joints = vec![0.3; hand.num_joints()];
    let forces: Vec<f64> = (0..t * 3).map(|i| (i % 17) as f64 - 8.0).collect();
    for rotation in ["euler", "quat", "rot6d"] {
        for pose in ["sensor", "taxel"] {
            let options = FeatureOptions {
                rotation: tactile_core::RotationRepr::parse(rotation).unwrap(),
                pose: tactile_core::PoseSource::parse(pose).unwrap(),
            };
            let f = hand.featurize(FrameBatch::new(&joints, &forces, 1), &options, FeatureSet::default()).unwrap();
            for (columns, dim) in [
                (options.canonical_columns().to_vec(), options.canonical_dim()),
                (options.raw_columns().to_vec(), options.raw_dim()),
            ] {
                let mut next = 0;
                for (_, range) in &columns {
                    assert_eq!(range.start, next, "{rotation}/{pose}: columns leave a gap");
                    next = range.end;
                }
                assert_eq!(next, dim, "{rotation}/{pose}: columns do not cover the row");
            }
            let column = |data: &[f32], dim: usize, range: &std::ops::Range<usize>, k: usize| data[k * dim + range.start..k * dim + range.end].to_vec();
            let (cdim, rdim) = (options.canonical_dim(), options.raw_dim());
            let c = options.canonical_columns();
            let r = options.raw_columns();
            let canonical_taxels: Vec<f32> = hand
                .sensors()
                .iter()
                .flat_map(|s| hand.layouts()[s.layout].canonical.iter().map(|v| [v.x as f32, v.y as f32, v.z as f32]))
                .flatten()
                .collect();
            for k in 0..t {
                let three = |data: &[f32]| data[k * 3..k * 3 + 3].to_vec();
                assert_eq!(column(&f.canonical, cdim, &c[3].1, k), three(&f.flat_force));
                assert_eq!(column(&f.raw9, rdim, &r[2].1, k), three(&f.flat_force));
                assert_eq!(column(&f.raw9, rdim, &r[0].1, k), three(&f.taxel_xyz));
                assert_eq!(column(&f.canonical, cdim, &c[2].1, k), three(&canonical_taxels));
                assert_eq!(column(&f.canonical, cdim, &c[1].1, k), column(&f.raw9, rdim, &r[1].1, k));
            }
        }
    }
}
