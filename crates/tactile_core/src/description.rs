//! The hand description file (TOML): which URDF, which base link, the driver's joint
//! order, and where each tactile sensor sits and what its taxels look like.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{Result, TactileError};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandDescription {
    pub name: String,
    /// Path of the URDF, relative to the description file.
    pub urdf: PathBuf,
    /// Link whose frame every feature is expressed in.
    pub base_link: String,
    /// URDF joint names in the order the driver reports joint positions.
    pub joint_order: Vec<String>,
    pub sensors: Vec<SensorSpec>,
    pub sensor_types: BTreeMap<String, SensorType>,
    /// Driver-specific settings (ports, wire tags); read by the driver, ignored here.
    #[serde(default)]
    pub driver: Option<toml::Value>,
    /// Simulator-specific settings; read by the simulator, ignored here.
    #[serde(default)]
    pub sim: Option<toml::Value>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    pub name: String,
    #[serde(rename = "type")]
    pub sensor_type: String,
    pub link: String,
    /// Sensor origin in the link frame (m).
    pub origin: [f64; 3],
    /// Sensor orientation relative to the link (URDF rpy, rad); published layouts use 0.
    #[serde(default)]
    pub rpy: [f64; 3],
    /// Finger this sensor belongs to, for inter-sensor graph edges.
    #[serde(default)]
    pub finger: Option<String>,
    /// "tip" or "pulp", for inter-sensor graph edges.
    #[serde(default)]
    pub part: Option<String>,
    /// (row, column) of this sensor's block in the whole-hand tactile image.
    #[serde(default)]
    pub image_block: Option<[usize; 2]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LengthUnit {
    M,
    Mm,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorType {
    /// Taxel positions in the sensor frame, in `taxel_unit`, in layout order.
    pub taxels: Vec<[f64; 3]>,
    #[serde(default = "default_unit")]
    pub taxel_unit: LengthUnit,
    /// Row-major 3x3 map from sensor force axes to link axes: f_link = M f_sensor.
    pub force_axes: [[f64; 3]; 3],
    /// Features use raw counts / force_divisor (the published value is 50).
    pub force_divisor: f64,
    /// Physical size of one count (N); used by the simulator and for display.
    #[serde(default)]
    pub newtons_per_count: Option<f64>,
    /// (row, column) cell of each taxel: neighbours are cells one step apart.
    #[serde(default)]
    pub grid: Option<Vec<[usize; 2]>>,
    /// Explicit undirected neighbour pairs, when the taxels form no grid.
    #[serde(default)]
    pub edges: Option<Vec<[usize; 2]>>,
}

fn default_unit() -> LengthUnit {
    LengthUnit::Mm
}

impl HandDescription {
    pub fn from_path(path: impl AsRef<Path>) -> Result<(HandDescription, PathBuf)> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| TactileError::Io { path: path.to_path_buf(), source })?;
        let description = HandDescription::from_toml(&text, &path.display().to_string())?;
        let dir = path.parent().unwrap_or_else(|| Path::new("."));
        let urdf = dir.join(&description.urdf);
        Ok((description, urdf))
    }

    /// `origin` names the source in error messages.
    pub fn from_toml(text: &str, origin: &str) -> Result<HandDescription> {
        let description: HandDescription = toml::from_str(text)
            .map_err(|e| TactileError::Description { path: origin.to_string(), message: e.to_string() })?;
        description.validate(origin)?;
        Ok(description)
    }

    fn validate(&self, origin: &str) -> Result<()> {
        let fail = |message: String| Err(TactileError::Description { path: origin.to_string(), message });
        if self.sensors.is_empty() {
            return fail("no [[sensors]]".into());
        }
        let mut names = std::collections::HashSet::new();
        for s in &self.sensors {
            if !names.insert(&s.name) {
                return fail(format!("sensor '{}' is listed twice", s.name));
            }
            if !self.sensor_types.contains_key(&s.sensor_type) {
                let known: Vec<&str> = self.sensor_types.keys().map(String::as_str).collect();
                return fail(format!(
                    "sensor '{}' has type '{}', which is not among [sensor_types] ({})",
                    s.name,
                    s.sensor_type,
                    known.join(", ")
                ));
            }
            if s.origin.iter().chain(&s.rpy).any(|v| !v.is_finite()) {
                return fail(format!("sensor '{}' has a non-finite origin or rpy", s.name));
            }
            if let Some(part) = &s.part {
                if part != "tip" && part != "pulp" {
                    return fail(format!("sensor '{}' has part '{part}'; expected \"tip\" or \"pulp\"", s.name));
                }
            }
        }
        let mut joints = std::collections::HashSet::new();
        for j in &self.joint_order {
            if !joints.insert(j) {
                return fail(format!("joint '{j}' appears twice in joint_order"));
            }
        }
        for (name, t) in &self.sensor_types {
            let k = t.taxels.len();
            if k == 0 {
                return fail(format!("sensor type '{name}' has no taxels"));
            }
            if t.taxels.iter().flatten().any(|v| !v.is_finite()) {
                return fail(format!("sensor type '{name}' has a non-finite taxel coordinate"));
            }
            if !(t.force_divisor.is_finite() && t.force_divisor > 0.0) {
                return fail(format!("sensor type '{name}': force_divisor must be a positive number"));
            }
            if t.force_axes.iter().flatten().any(|v| !v.is_finite()) {
                return fail(format!("sensor type '{name}': force_axes has a non-finite entry"));
            }
            if let Some(grid) = &t.grid {
                if grid.len() != k {
                    return fail(format!("sensor type '{name}': grid has {} cells for {k} taxels", grid.len()));
                }
                let mut cells = std::collections::HashSet::new();
                if let Some(c) = grid.iter().find(|c| !cells.insert(**c)) {
                    return fail(format!("sensor type '{name}': grid cell {c:?} is used twice"));
                }
            }
            if let Some(edges) = &t.edges {
                if let Some(e) = edges.iter().find(|e| e[0] >= k || e[1] >= k || e[0] == e[1]) {
                    return fail(format!("sensor type '{name}': edge {e:?} is not a pair of distinct taxels below {k}"));
                }
            }
            if t.grid.is_none() && t.edges.is_none() {
                return fail(format!("sensor type '{name}' needs `grid` or `edges` for its neighbour graph"));
            }
        }
        Ok(())
    }
}
