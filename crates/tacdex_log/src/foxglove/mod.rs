//! Foxglove views of a recording: a `foxglove.SceneUpdate` of the taxels in the hand's
//! base frame (`/foxglove/taxels`), the hand's link frames as `foxglove.FrameTransforms`
//! (`/foxglove/transforms`) and a plottable net force (`/foxglove/net_force`), written by
//! the recorder beside the raw channels when asked (`--foxglove-scene`,
//! `Recorder(..., foxglove_scene=hand)`). See docs/foxglove.md.
pub mod scene;
pub mod schema;

pub use scene::{SceneFrame, SceneOptions, TaxelScene};

/// Topic of the taxel scene (schema `foxglove.SceneUpdate`).
pub const SCENE_TOPIC: &str = "/foxglove/taxels";
/// Topic of the hand's frame tree, one transform per URDF joint (schema
/// `foxglove.FrameTransforms`): Foxglove's 3D panel places each link's frame by it.
pub const TRANSFORMS_TOPIC: &str = "/foxglove/transforms";
/// Topic of the hand's and each sensor's net force (schema `tacdex.NetForce`).
pub const NET_FORCE_TOPIC: &str = "/foxglove/net_force";
