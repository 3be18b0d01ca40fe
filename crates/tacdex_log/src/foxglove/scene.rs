//! The taxel scene: the latest raw counts of every sensor and the latest joints, turned
//! into a `foxglove.SceneUpdate` (a sphere per taxel, coloured and sized by its normal
//! force, and an arrow per sensor for its net force), a `foxglove.FrameTransforms` (every
//! URDF joint's parent-to-child link transform, so Foxglove's 3D panel has the hand's frame
//! tree and draws its links) and a `tacdex.NetForce`.
//!
//! Every position comes from the hand description through tactile_core: taxel layouts,
//! sensor origins and the URDF's forward kinematics at the logged joints (`Hand::featurize`
//! for the taxels, the robot's FK program for the links), so a scene is drawn in the hand's
//! base frame exactly as the features see it. Forces follow
//! tacdex.view: newtons where every sensor type gives `newtons_per_count`, else raw /
//! `force_divisor`; a taxel's normal force is its raw z count.
use std::collections::HashMap;
use std::sync::Arc;

use serde::Serialize;
use tactile_core::{FeatureOptions, FeatureSet, FkProgram, FrameBatch, Hand, Pose as LinkPose};

use crate::error::{LogError, Result};

/// How the recorder draws the scene.
#[derive(Clone, Debug)]
pub struct SceneOptions {
    pub hand: Arc<Hand>,
    /// Scenes per second of log time, at most (one per tactile block would be 8x the
    /// block rate of data for a view that cannot show more than the screen's frame rate).
    pub rate_hz: f64,
    /// Normal force drawn at the top of the colour map, in the scene's force unit; None:
    /// 100 raw counts' worth (10 N on PaXini GEN2's 0.1 N per count).
    pub full_scale: Option<f64>,
    /// Diameter of an unloaded taxel's sphere (m); a taxel at full scale is twice as big.
    pub taxel_diameter_m: f64,
    /// Length of a sensor's force arrow per force unit (m).
    pub arrow_m_per_unit: f64,
}

impl SceneOptions {
    pub fn new(hand: Arc<Hand>) -> Self {
        SceneOptions { hand, rate_hz: 30.0, full_scale: None, taxel_diameter_m: 0.002, arrow_m_per_unit: 0.004 }
    }
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

impl Time {
    pub fn from_ns(t: u64) -> Self {
        Time { sec: t / 1_000_000_000, nsec: t % 1_000_000_000 }
    }
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SpherePrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub color: Color,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct ArrowPrimitive {
    pub pose: Pose,
    pub shaft_length: f64,
    pub shaft_diameter: f64,
    pub head_length: f64,
    pub head_diameter: f64,
    pub color: Color,
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct Point3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

// The primitives below are never drawn: they type the lists Foxglove's SceneEntity has and
// tacdex writes empty, so that each message carries every list its schema names.

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct CubePrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub color: Color,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct CylinderPrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub bottom_scale: f64,
    pub top_scale: f64,
    pub color: Color,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct LinePrimitive {
    /// `foxglove.LineType`: 0 strip, 1 loop, 2 list.
    #[serde(rename = "type")]
    pub kind: u32,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Point3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct TriangleListPrimitive {
    pub pose: Pose,
    pub points: Vec<Point3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct TextPrimitive {
    pub pose: Pose,
    pub billboard: bool,
    pub font_size: f64,
    pub scale_invariant: bool,
    pub color: Color,
    pub text: String,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct ModelPrimitive {
    pub pose: Pose,
    pub scale: Vector3,
    pub color: Color,
    pub override_color: bool,
    pub url: String,
    pub media_type: String,
    /// base64 of the embedded model.
    pub data: String,
}

/// Foxglove's SceneEntity, every list of it: the published schema names them all, and a
/// reader that takes the schema at its word (Foxglove's other encodings of this type have
/// no optional fields) finds each one, empty where tacdex draws nothing of that kind.
#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<ArrowPrimitive>,
    pub cubes: Vec<CubePrimitive>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<CylinderPrimitive>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<TriangleListPrimitive>,
    pub texts: Vec<TextPrimitive>,
    pub models: Vec<ModelPrimitive>,
}

impl SceneEntity {
    /// An entity of arrows and spheres, the other lists empty.
    pub fn new(header: EntityHeader, arrows: Vec<ArrowPrimitive>, spheres: Vec<SpherePrimitive>) -> Self {
        let EntityHeader { timestamp, frame_id, id, metadata } = header;
        SceneEntity {
            timestamp,
            frame_id,
            id,
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked: false,
            metadata,
            arrows,
            cubes: Vec::new(),
            spheres,
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// What identifies an entity (`SceneEntity::new`).
#[derive(Clone, Debug, PartialEq)]
pub struct EntityHeader {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub metadata: Vec<KeyValuePair>,
}

/// Never written (each entity replaces the last of its id), declared for the schema's
/// required `deletions` list.
#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    #[serde(rename = "type")]
    pub kind: u32,
    pub id: String,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SceneUpdate {
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct SensorForce {
    pub name: String,
    pub force: Vector3,
    pub normal: f64,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct NetForce {
    pub timestamp: Time,
    pub frame_id: String,
    pub units: &'static str,
    pub net: Vector3,
    pub net_norm: f64,
    pub sensors: Vec<SensorForce>,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct FrameTransforms {
    pub transforms: Vec<FrameTransform>,
}

/// One drawing of the hand: all three messages share `t_ns`.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneFrame {
    pub t_ns: u64,
    pub scene: SceneUpdate,
    pub transforms: FrameTransforms,
    pub net_force: NetForce,
}

const IDENTITY: Quaternion = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };
const MAX_ARROW_M: f64 = 0.06;
const ARROW_COLOR: Color = Color { r: 0.1, g: 0.45, b: 0.9, a: 1.0 };
/// Light grey (no load) through yellow and orange to dark red (full scale): the colours of
/// tacdex view, so a taxel reads the same in both viewers.
const COLOR_STOPS: [(f64, [f64; 3]); 4] =
    [(0.0, [0.8, 0.8, 0.8]), (0.33, [1.0, 0.85, 0.2]), (0.66, [1.0, 0.5, 0.0]), (1.0, [140.0 / 255.0, 0.0, 60.0 / 255.0])];

/// The colour of a load `level` in [0, 1].
pub fn load_color(level: f64) -> Color {
    let level = if level.is_finite() { level.clamp(0.0, 1.0) } else { 0.0 };
    let k = COLOR_STOPS.iter().position(|(at, _)| *at >= level).unwrap_or(COLOR_STOPS.len() - 1).max(1);
    let ((a, ca), (b, cb)) = (COLOR_STOPS[k - 1], COLOR_STOPS[k]);
    let s = if b > a { (level - a) / (b - a) } else { 1.0 };
    let mix = |i: usize| round_to(ca[i] + (cb[i] - ca[i]) * s, 1e-4);
    Color { r: mix(0), g: mix(1), b: mix(2), a: 1.0 }
}

/// The rotation taking +x (a Foxglove arrow's direction) onto `v`; identity for a zero `v`.
pub fn x_axis_to(v: [f64; 3]) -> Quaternion {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-12 {
        return IDENTITY;
    }
    let (x, y, z) = (v[0] / n, v[1] / n, v[2] / n);
    if x < -1.0 + 1e-9 {
        // opposite to +x: half a turn about z (any axis perpendicular to x would do)
        return Quaternion { x: 0.0, y: 0.0, z: 1.0, w: 0.0 };
    }
    // half-way quaternion: w = 1 + x.v, axis = x cross v = (0, -z, y), then normalise
    let (w, qy, qz) = (1.0 + x, -z, y);
    let m = (w * w + qy * qy + qz * qz).sqrt();
    Quaternion { x: 0.0, y: qy / m, z: qz / m, w: w / m }
}

/// The unit quaternion of a rotation matrix (w >= 0), by the largest of the four
/// diagonal combinations so that no division is by a small number.
pub fn quaternion_of(r: &LinkPose) -> Quaternion {
    let m = |i: usize, j: usize| r.rot[(i, j)];
    let trace = m(0, 0) + m(1, 1) + m(2, 2);
    let (x, y, z, w) = if trace > 0.0 {
        let s = 2.0 * (1.0 + trace).sqrt();
        ((m(2, 1) - m(1, 2)) / s, (m(0, 2) - m(2, 0)) / s, (m(1, 0) - m(0, 1)) / s, 0.25 * s)
    } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
        let s = 2.0 * (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt();
        (0.25 * s, (m(0, 1) + m(1, 0)) / s, (m(0, 2) + m(2, 0)) / s, (m(2, 1) - m(1, 2)) / s)
    } else if m(1, 1) > m(2, 2) {
        let s = 2.0 * (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt();
        ((m(0, 1) + m(1, 0)) / s, 0.25 * s, (m(1, 2) + m(2, 1)) / s, (m(0, 2) - m(2, 0)) / s)
    } else {
        let s = 2.0 * (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt();
        ((m(0, 2) + m(2, 0)) / s, (m(1, 2) + m(2, 1)) / s, 0.25 * s, (m(1, 0) - m(0, 1)) / s)
    };
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    let n = sign * (x * x + y * y + z * z + w * w).sqrt();
    Quaternion { x: x / n, y: y / n, z: z / n, w: w / n }
}

/// The hand's frame tree: every URDF link's pose by FK from the root at the scene's joints,
/// then each joint's parent-to-child transform from those poses. The tree is the URDF's
/// own (root: the URDF root, which the base link is or descends from), so the scene's
/// `frame_id` (the base link) is one of its frames and every link is placed against it.
struct LinkTree {
    program: FkProgram,
    /// Robot actuated-joint index of each driver-order joint.
    dof_of_joint: Vec<usize>,
    num_dof: usize,
    /// (parent slot, child slot, parent name, child name) per URDF joint, in link order.
    edges: Vec<(usize, usize, String, String)>,
}

impl LinkTree {
    fn new(hand: &Hand) -> Result<Self> {
        let robot = hand.robot();
        let root = robot.link_id(robot.root_link()).map_err(core_error)?;
        let program = robot.program(root, None);
        let context = format!("the joint_order of hand '{}'", hand.name);
        let dof_of_joint =
            hand.joint_names().iter().map(|n| robot.dof_index(n, &context)).collect::<tactile_core::Result<Vec<_>>>().map_err(core_error)?;
        let names = robot.link_names();
        let slot = |link: usize| program.slot(link).expect("an FK program of every link reaches every link");
        let edges = robot
            .link_parents()
            .into_iter()
            .enumerate()
            .filter_map(|(child, parent)| parent.map(|p| (slot(p), slot(child), names[p].clone(), names[child].clone())))
            .collect();
        Ok(LinkTree { num_dof: robot.num_dof(), program, dof_of_joint, edges })
    }

    /// The transforms at driver-order `joints` (joints the driver does not send stay 0,
    /// as in `Hand::featurize`).
    fn transforms(&self, joints: &[f64], stamp: Time) -> FrameTransforms {
        let mut q = vec![0.0; self.num_dof];
        for (&dof, &value) in self.dof_of_joint.iter().zip(joints) {
            q[dof] = value;
        }
        let mut poses = vec![LinkPose::IDENTITY; self.program.num_slots()];
        self.program.run(&q, &mut poses);
        let transforms = self
            .edges
            .iter()
            .map(|(parent, child, parent_name, child_name)| {
                let local = poses[*parent].inverse().compose(&poses[*child]);
                let t = local.trans;
                FrameTransform {
                    timestamp: stamp,
                    parent_frame_id: parent_name.clone(),
                    child_frame_id: child_name.clone(),
                    // 1 nm: the poses are composed back from the root, and their last digits
                    // are round-off that would only lengthen every message
                    translation: Vector3 { x: round_to(t.x, 1e-9), y: round_to(t.y, 1e-9), z: round_to(t.z, 1e-9) },
                    rotation: quaternion_of(&local),
                }
            })
            .collect();
        FrameTransforms { transforms }
    }
}

/// Latest state of the hand, drawn at most `rate_hz` times per second of log time.
///
/// A scene at time t is drawn once a message stamped later than t arrives (or the log
/// ends): blocks of one instant come one sensor at a time, and a scene drawn at the first
/// would show the others' previous blocks.
pub struct TaxelScene {
    options: SceneOptions,
    /// Whole-hand raw counts, taxel-major x, y, z, in description order.
    counts: Vec<i16>,
    /// Driver-order joints; 0 until a joint message names them.
    joints: Vec<f64>,
    joint_of_name: HashMap<String, usize>,
    sensor_of_name: HashMap<String, usize>,
    /// Per sensor: force unit per raw count.
    scale: Vec<f64>,
    units: &'static str,
    full_scale: f64,
    period_ns: u64,
    /// Time of the last scene drawn.
    last_ns: Option<u64>,
    /// Latest stamp of the state taken.
    latest_ns: Option<u64>,
    links: LinkTree,
}

impl TaxelScene {
    pub fn new(options: SceneOptions) -> Result<Self> {
        if !(options.rate_hz > 0.0 && options.rate_hz.is_finite()) {
            return Err(LogError::Config(format!("scene rate must be > 0 Hz, got {}", options.rate_hz)));
        }
        if options.full_scale.is_some_and(|f| !(f > 0.0 && f.is_finite())) {
            return Err(LogError::Config(format!("scene full scale must be > 0, got {:?}", options.full_scale)));
        }
        let hand = &options.hand;
        let layouts: Vec<_> = hand.sensors().iter().map(|s| hand.sensor_layout(s)).collect();
        let in_newtons = layouts.iter().all(|l| l.newtons_per_count.is_some());
        let scale: Vec<f64> = layouts
            .iter()
            .map(|l| if in_newtons { l.newtons_per_count.unwrap_or(1.0) } else { 1.0 / l.force_divisor })
            .collect();
        let mean_scale = scale.iter().sum::<f64>() / scale.len().max(1) as f64;
        let full_scale = options.full_scale.unwrap_or(100.0 * mean_scale);
        let links = LinkTree::new(hand)?;
        Ok(TaxelScene {
            links,
            counts: vec![0; hand.num_taxels() * 3],
            joints: vec![0.0; hand.num_joints()],
            joint_of_name: hand.joint_names().iter().enumerate().map(|(i, n)| (n.clone(), i)).collect(),
            sensor_of_name: hand.sensors().iter().enumerate().map(|(i, s)| (s.name.clone(), i)).collect(),
            scale,
            units: if in_newtons { "N" } else { "raw/divisor" },
            full_scale,
            period_ns: (1e9 / options.rate_hz).round() as u64,
            last_ns: None,
            latest_ns: None,
            options,
        })
    }

    /// Take a sensor's block. A sensor the hand does not have, or a block of another size,
    /// is left out of the scene (its tactile channel still has it): false.
    pub fn update_tactile(&mut self, t_ns: u64, sensor: &str, counts: &[i16]) -> bool {
        let Some(&s) = self.sensor_of_name.get(sensor) else { return false };
        let spec = &self.options.hand.sensors()[s];
        if counts.len() != spec.num_taxels * 3 {
            return false;
        }
        self.counts[spec.first_taxel * 3..(spec.first_taxel + spec.num_taxels) * 3].copy_from_slice(counts);
        self.stamp(t_ns);
        true
    }

    /// Take joint positions by name; joints the hand does not drive, and non-finite values,
    /// are ignored.
    pub fn update_joints(&mut self, t_ns: u64, names: &[String], positions: &[f64]) {
        let mut taken = false;
        for (name, &q) in names.iter().zip(positions) {
            if let (Some(&j), true) = (self.joint_of_name.get(name), q.is_finite()) {
                self.joints[j] = q;
                taken = true;
            }
        }
        if taken {
            self.stamp(t_ns);
        }
    }

    fn stamp(&mut self, t_ns: u64) {
        self.latest_ns = Some(self.latest_ns.map_or(t_ns, |l| l.max(t_ns)));
    }

    /// Whether a scene at `t_ns` would be the first or at least one period after the last.
    pub fn due(&self, t_ns: u64) -> bool {
        self.last_ns.is_none_or(|last| t_ns >= last.saturating_add(self.period_ns))
    }

    /// Before taking a message stamped `t_ns`: the time of a scene to draw now, when that
    /// message is the first past a due instant (whose state is then complete).
    pub fn due_before(&self, t_ns: u64) -> Option<u64> {
        self.latest_ns.filter(|&latest| t_ns > latest && self.due(latest))
    }

    /// At the end of the log: the time of a scene still owed for the last state.
    pub fn due_at_end(&self) -> Option<u64> {
        self.latest_ns.filter(|&latest| self.due(latest) && self.last_ns != Some(latest))
    }

    /// Draw the current state at `t_ns`. featurize fails only on what the scene never
    /// holds (non-finite joints, counts of the wrong size), so an error here is a bug.
    pub fn frame(&mut self, t_ns: u64) -> Result<SceneFrame> {
        let hand = self.options.hand.clone();
        let keys = FeatureSet::from_keys(["sensor_pose", "taxel_xyz", "sensor_net_force"]).map_err(core_error)?;
        let f = hand.featurize(FrameBatch::new(&self.joints, &self.counts, 1), &FeatureOptions::default(), keys).map_err(core_error)?;
        self.last_ns = Some(t_ns);
        let stamp = Time::from_ns(t_ns);
        let frame_id = hand.base_link.clone();
        let opts = &self.options;
        let mut entities = Vec::with_capacity(hand.sensors().len());
        let mut sensors = Vec::with_capacity(hand.sensors().len());
        let mut net = [0.0f64; 3];
        for (s, sensor) in hand.sensors().iter().enumerate() {
            let scale = self.scale[s];
            let mut spheres = Vec::with_capacity(sensor.num_taxels);
            let mut normal_sum = 0.0;
            for k in sensor.first_taxel..sensor.first_taxel + sensor.num_taxels {
                let normal = f64::from(self.counts[k * 3 + 2]) * scale;
                normal_sum += normal;
                let level = (normal.max(0.0) / self.full_scale).min(1.0);
                let d = opts.taxel_diameter_m * (1.0 + level);
                let p = &f.taxel_xyz[k * 3..k * 3 + 3];
                spheres.push(SpherePrimitive {
                    pose: Pose { position: Vector3 { x: metres(p[0]), y: metres(p[1]), z: metres(p[2]) }, orientation: IDENTITY },
                    size: Vector3 { x: d, y: d, z: d },
                    color: load_color(level),
                });
            }
            // featurize's sensor force is raw / divisor: back to counts, then to the unit shown
            let to_unit = hand.sensor_layout(sensor).force_divisor * scale;
            let force: [f64; 3] = std::array::from_fn(|i| f64::from(f.sensor_net_force[s * 3 + i]) * to_unit);
            for i in 0..3 {
                net[i] += force[i];
            }
            // capped: a hard press would otherwise draw an arrow longer than the hand (the
            // magnitude is in /foxglove/net_force)
            let length = (norm(force) * opts.arrow_m_per_unit).min(MAX_ARROW_M);
            let mut arrows = Vec::new();
            if length > 1e-6 {
                // sensor_pose is a row-major 4x4: its origin is the last column
                let pose = &f.sensor_pose[s * 16..s * 16 + 16];
                let head = (0.3 * length).min(0.004);
                arrows.push(ArrowPrimitive {
                    pose: Pose {
                        position: Vector3 { x: metres(pose[3]), y: metres(pose[7]), z: metres(pose[11]) },
                        orientation: x_axis_to(force),
                    },
                    shaft_length: length - head,
                    shaft_diameter: 0.0008,
                    head_length: head,
                    head_diameter: 0.0016,
                    color: ARROW_COLOR,
                });
            }
            let header = EntityHeader {
                timestamp: stamp,
                frame_id: frame_id.clone(),
                id: sensor.name.clone(),
                metadata: vec![
                    KeyValuePair { key: "units".into(), value: self.units.into() },
                    KeyValuePair { key: "full_scale".into(), value: format!("{}", self.full_scale) },
                ],
            };
            entities.push(SceneEntity::new(header, arrows, spheres));
            sensors.push(SensorForce {
                name: sensor.name.clone(),
                force: Vector3 { x: force[0], y: force[1], z: force[2] },
                normal: normal_sum,
            });
        }
        Ok(SceneFrame {
            t_ns,
            scene: SceneUpdate { deletions: Vec::new(), entities },
            transforms: self.links.transforms(&self.joints, stamp),
            net_force: NetForce {
                timestamp: stamp,
                frame_id,
                units: self.units,
                net: Vector3 { x: net[0], y: net[1], z: net[2] },
                net_norm: norm(net),
                sensors,
            },
        })
    }
}

/// `x` to a multiple of `step`: taxel positions come from f32 features, and their f64
/// digits past 0.1 um would only lengthen every scene's JSON.
fn round_to(x: f64, step: f64) -> f64 {
    (x / step).round() * step
}

/// An f32 feature coordinate (m) as written.
fn metres(x: f32) -> f64 {
    round_to(f64::from(x), 1e-7)
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn core_error(e: tactile_core::TactileError) -> LogError {
    LogError::Input(format!("taxel scene: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;
    use tactile_core::{HandDescription, Robot};

    const URDF: &str = r#"<robot name="tiny"><link name="palm"/><link name="finger"/>
        <joint name="j" type="revolute"><parent link="palm"/><child link="finger"/>
        <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint></robot>"#;

    fn tiny_hand(newtons_per_count: &str) -> Arc<Hand> {
        let text = format!(
            "name = \"tiny\"\nurdf = \"tiny.urdf\"\nbase_link = \"palm\"\njoint_order = [\"j\"]\n\
             [sensor_types.pad]\ntaxels = [[10, 0, 0], [0, 10, 0]]\n\
             force_axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\ngrid = [[0, 0], [0, 1]]\nforce_divisor = 50.0\n{newtons_per_count}\n\
             [[sensors]]\nname = \"tip\"\ntype = \"pad\"\nlink = \"finger\"\norigin = [0, 0, 0.02]\n"
        );
        let description = HandDescription::from_toml(&text, "tiny").unwrap();
        Arc::new(Hand::new(&description, Robot::from_urdf_str(URDF).unwrap()).unwrap())
    }

    fn scene() -> TaxelScene {
        TaxelScene::new(SceneOptions::new(tiny_hand("newtons_per_count = 0.1"))).unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    #[test]
    fn taxels_sit_where_the_hands_fk_puts_them() {
        let mut s = scene();
        let f = s.frame(0).unwrap();
        let p = f.scene.entities[0].spheres[0].pose.position;
        assert!(close(p.x, 0.01) && close(p.y, 0.0) && close(p.z, 0.12), "{p:?}");
        // a quarter turn of the joint about z carries the taxel from +x to +y
        s.update_joints(0, &["j".into(), "not_a_joint".into()], &[std::f64::consts::FRAC_PI_2, 1.0]);
        let p = s.frame(1).unwrap().scene.entities[0].spheres[0].pose.position;
        assert!(close(p.x, 0.0) && close(p.y, 0.01) && close(p.z, 0.12), "{p:?}");
        assert_eq!(f.scene.entities[0].frame_id, "palm");
        assert_eq!(f.scene.entities[0].id, "tip");
    }

    #[test]
    fn normal_force_sets_colour_size_and_net_force() {
        let mut s = scene();
        assert!(s.update_tactile(0, "tip", &[0, 0, 100, 0, 0, 0]));
        let f = s.frame(0).unwrap();
        let [loaded, free] = [&f.scene.entities[0].spheres[0], &f.scene.entities[0].spheres[1]];
        // 100 counts x 0.1 N = 10 N, the default full scale: the top colour at twice the size
        assert_eq!(loaded.color, load_color(1.0));
        assert!((loaded.color.r - 140.0 / 255.0).abs() < 1e-4 && close(loaded.color.g, 0.0));
        assert!(close(loaded.size.x, 0.004) && close(free.size.x, 0.002));
        assert_eq!(free.color, load_color(0.0));
        assert!(close(f.net_force.net.z, 10.0) && close(f.net_force.net_norm, 10.0), "{:?}", f.net_force);
        assert_eq!(f.net_force.units, "N");
        assert!(close(f.net_force.sensors[0].normal, 10.0));
        let arrow = &f.scene.entities[0].arrows[0];
        assert!(close(arrow.shaft_length + arrow.head_length, 10.0 * 0.004));
        assert!(close(arrow.pose.position.z, 0.12));
        // a hard press: the arrow stops at MAX_ARROW_M, the message keeps the magnitude
        s.update_tactile(1, "tip", &[0, 0, 1000, 0, 0, 1000]);
        let f = s.frame(1).unwrap();
        let arrow = &f.scene.entities[0].arrows[0];
        assert!(close(arrow.shaft_length + arrow.head_length, MAX_ARROW_M));
        assert!(close(f.net_force.net_norm, 200.0));
        // without newtons_per_count the unit is raw / divisor
        let mut raw = TaxelScene::new(SceneOptions::new(tiny_hand(""))).unwrap();
        raw.update_tactile(0, "tip", &[0, 0, 100, 0, 0, 0]);
        let f = raw.frame(0).unwrap();
        assert_eq!(f.net_force.units, "raw/divisor");
        assert!(close(f.net_force.net.z, 2.0));
    }

    #[test]
    fn blocks_the_hand_does_not_have_are_left_out() {
        let mut s = scene();
        assert!(!s.update_tactile(0, "pinky", &[0, 0, 100, 0, 0, 0]));
        assert!(!s.update_tactile(0, "tip", &[0, 0, 100]));
        assert!(close(s.frame(0).unwrap().net_force.net_norm, 0.0));
    }

    #[test]
    fn scenes_are_spaced_by_the_rate() {
        let mut s = scene();
        assert!(s.due(5));
        s.frame(5).unwrap();
        let period = (1e9_f64 / 30.0).round() as u64;
        assert!(!s.due(5 + period - 1));
        assert!(s.due(5 + period));
        let bad = SceneOptions { rate_hz: 0.0, ..SceneOptions::new(tiny_hand("")) };
        assert!(matches!(TaxelScene::new(bad), Err(LogError::Config(_))));
        let bad = SceneOptions { full_scale: Some(-1.0), ..SceneOptions::new(tiny_hand("")) };
        assert!(matches!(TaxelScene::new(bad), Err(LogError::Config(_))));
    }

    #[test]
    fn a_scene_waits_for_every_block_of_its_instant() {
        let mut s = scene();
        assert_eq!(s.due_before(10), None); // nothing taken yet
        s.update_tactile(10, "tip", &[0, 0, 1, 0, 0, 0]);
        assert_eq!(s.due_before(10), None); // another block of the same instant may follow
        assert_eq!(s.due_before(11), Some(10));
        s.frame(10).unwrap();
        s.update_joints(11, &["j".into()], &[0.5]);
        assert_eq!(s.due_before(12), None, "within the period of the last scene");
        assert_eq!(s.due_at_end(), None);
        let later = 10 + (1e9_f64 / 30.0).round() as u64;
        s.update_tactile(later, "tip", &[0, 0, 2, 0, 0, 0]);
        assert_eq!(s.due_at_end(), Some(later));
        s.update_joints(later + 1, &["unknown".into()], &[0.5]);
        assert_eq!(s.due_at_end(), Some(later), "a message the scene does not use stamps nothing");
    }

    fn rotate(q: Quaternion, v: [f64; 3]) -> [f64; 3] {
        // v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
        let u = [q.x, q.y, q.z];
        let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
        let t = cross(u, v);
        let t2 = cross(u, t);
        std::array::from_fn(|i| v[i] + 2.0 * q.w * t[i] + 2.0 * t2[i])
    }

    #[test]
    fn arrows_point_along_the_force() {
        for v in [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.3, -2.0, 0.5], [-1.0, 1e-12, 0.0]] {
            let r = rotate(x_axis_to(v), [1.0, 0.0, 0.0]);
            let n = norm(v);
            assert!((0..3).all(|i| close(r[i], v[i] / n)), "{v:?} -> {r:?}");
        }
        assert_eq!(x_axis_to([0.0; 3]), IDENTITY);
    }

    #[test]
    fn transforms_are_the_urdf_joints_at_the_latest_joints() {
        let mut s = scene();
        let f = s.frame(0).unwrap();
        assert_eq!(f.transforms.transforms.len(), 1, "one per URDF joint");
        let t = &f.transforms.transforms[0];
        assert_eq!((t.parent_frame_id.as_str(), t.child_frame_id.as_str()), ("palm", "finger"));
        assert_eq!(t.timestamp, Time { sec: 0, nsec: 0 });
        assert!(close(t.translation.z, 0.1) && close(t.translation.x, 0.0), "{t:?}");
        assert_eq!(t.rotation, IDENTITY);
        // a quarter turn about z: the finger's frame turned, its origin where it was
        s.update_joints(5, &["j".into()], &[std::f64::consts::FRAC_PI_2]);
        let t = s.frame(5).unwrap().transforms.transforms.remove(0);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(t.rotation.z, h) && close(t.rotation.w, h) && close(t.rotation.x, 0.0), "{t:?}");
        assert!(close(t.translation.z, 0.1));
        assert_eq!(t.timestamp, Time { sec: 0, nsec: 5 });
    }

    #[test]
    fn quaternions_rotate_as_their_matrices() {
        let cases = [[0.0, 0.0, 0.0], [0.3, -1.2, 2.5], [3.1, 0.2, -0.4], [0.0, 3.14159, 0.0], [-3.0, 1.5, 3.0], [1.5707963, 0.0, 3.1415926]];
        for rpy in cases {
            let pose = LinkPose::from_xyz_rpy([0.0; 3], rpy);
            let q = quaternion_of(&pose);
            assert!(close(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w, 1.0) && q.w >= 0.0, "{rpy:?}: {q:?}");
            for v in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] {
                let r = rotate(q, v);
                let m = pose.rot * tactile_core::pose::Pose::translation(v.into()).trans;
                assert!((0..3).all(|i| close(r[i], m[i])), "{rpy:?} {v:?}: {r:?} vs {m:?}");
            }
        }
    }

    /// The message against its schema: every required field there, every field declared
    /// (the schema describes all that is written), the JSON types as declared.
    fn conforms(value: &Value, schema: &Value, path: &str) {
        if let Some(options) = schema["oneOf"].as_array() {
            assert!(options.iter().any(|o| o["const"] == *value), "{path}: {value} is none of {options:?}");
            return;
        }
        match schema["type"].as_str().unwrap() {
            "object" => {
                let fields = value.as_object().unwrap_or_else(|| panic!("{path}: not an object"));
                let props = schema["properties"].as_object().unwrap();
                for r in schema["required"].as_array().into_iter().flatten() {
                    assert!(fields.contains_key(r.as_str().unwrap()), "{path}: {r} missing");
                }
                for (k, v) in fields {
                    conforms(v, props.get(k).unwrap_or_else(|| panic!("{path}.{k} is not in the schema")), &format!("{path}.{k}"));
                }
            }
            "array" => value.as_array().unwrap().iter().for_each(|v| conforms(v, &schema["items"], path)),
            "number" => assert!(value.is_number(), "{path}"),
            "integer" => assert!(value.is_u64() || value.is_i64(), "{path}"),
            "string" => assert!(value.is_string(), "{path}"),
            "boolean" => assert!(value.is_boolean(), "{path}"),
            other => panic!("{path}: {other}"),
        }
    }

    #[test]
    fn messages_conform_to_their_schemas() {
        let mut s = scene();
        s.update_tactile(0, "tip", &[3, -4, 60, 0, 0, 0]);
        let f = s.frame(1_700_000_000_123_456_789).unwrap();
        assert_eq!(f.scene.entities[0].timestamp, Time { sec: 1_700_000_000, nsec: 123_456_789 });
        let pairs = [
            (serde_json::to_value(&f.scene).unwrap(), super::super::schema::scene_update()),
            (serde_json::to_value(&f.transforms).unwrap(), super::super::schema::frame_transforms()),
            (serde_json::to_value(&f.net_force).unwrap(), super::super::schema::net_force()),
        ];
        for (value, schema) in pairs {
            let schema: Value = serde_json::from_str(schema).unwrap();
            conforms(&value, &schema, schema["title"].as_str().unwrap());
        }
    }
}
