//! tactile_core: kinematics and tactile features for sensorised hands.
//!
//! A [`Robot`] is a URDF as a kinematic tree with forward kinematics from any base
//! link. A [`Hand`] adds a base link, the driver's joint order and the tactile sensors
//! of a [`HandDescription`]; it computes the 3DTacDex canonical representation, the raw
//! representation, taxel graphs and net forces for batches of frames.
pub mod alloc;
pub mod description;
pub mod error;
pub mod features;
pub mod graph;
pub mod hand;
pub mod pose;
pub mod robot;

pub use description::HandDescription;
pub use error::{Result, TactileError};
pub use features::{FeatureOptions, FeatureSet, Features, ForceSample, FrameBatch, PoseSource, RotationRepr, FEATURE_KEYS};
pub use graph::{GraphOptions, Neighbourhood};
pub use hand::{canonical_coordinates, Hand, Sensor, TaxelLayout};
pub use pose::Pose;
pub use robot::{FkProgram, Robot, Shape, Visual};
