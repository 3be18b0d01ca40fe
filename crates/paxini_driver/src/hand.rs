//! The part of a hand description (TOML) the driver needs: sensor names and the optional
//! `[driver]` table mapping ports and wire tags to sensors. Unknown keys are ignored; the
//! full schema belongs to tactile_core. See docs/log_format.md.
use std::path::Path;

use serde::Deserialize;

use crate::error::{DriverError, Result};
use crate::gen2::Part;

#[derive(Debug, Clone, Deserialize)]
struct RawHand {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    sensors: Vec<RawSensor>,
    #[serde(default)]
    driver: Option<RawDriver>,
}

#[derive(Debug, Clone, Deserialize)]
struct RawSensor {
    name: String,
    #[serde(default)]
    finger: Option<String>,
    #[serde(default)]
    part: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
struct RawDriver {
    #[serde(default)]
    profile: Option<String>,
    #[serde(default)]
    baud: Option<u32>,
    #[serde(default)]
    ports: Option<Vec<RawPort>>,
    #[serde(default)]
    gen3: Option<Vec<Gen3Module>>,
}

#[derive(Debug, Clone, Deserialize)]
struct RawPort {
    first: String,
    second: String,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
pub struct Gen3Module {
    pub address: u8,
    pub taxels: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    Gen2,
    Gen3,
}

impl Profile {
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "gen2" => Ok(Profile::Gen2),
            "gen3" => Ok(Profile::Gen3),
            _ => Err(DriverError::Config(format!("unknown profile '{s}'; expected \"gen2\" or \"gen3\""))),
        }
    }
    pub fn default_baud(self) -> u32 {
        match self {
            Profile::Gen2 => 460_800,
            Profile::Gen3 => 921_600,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Profile::Gen2 => "gen2",
            Profile::Gen3 => "gen3",
        }
    }
}

/// Driver view of a hand: sensor names in description order and the wire mapping.
#[derive(Debug, Clone)]
pub struct HandWiring {
    pub name: String,
    pub sensors: Vec<String>,
    pub profile: Profile,
    pub baud: u32,
    /// Per port: `[first pulp, first tip, second pulp, second tip]` as indices into `sensors`.
    pub ports: Vec<[usize; 4]>,
    /// GEN3: one module per port; port i's responses go to `sensors[i]`.
    pub gen3: Vec<Gen3Module>,
}

impl HandWiring {
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| DriverError::Config(format!("cannot read hand description {}: {e}", path.display())))?;
        Self::from_toml(&text).map_err(|e| DriverError::Config(format!("{}: {e}", path.display())))
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        let raw: RawHand = toml::from_str(text).map_err(|e| DriverError::Config(format!("invalid hand description: {e}")))?;
        if raw.sensors.is_empty() {
            return Err(DriverError::Config("hand description has no [[sensors]]".into()));
        }
        let sensors: Vec<String> = raw.sensors.iter().map(|s| s.name.clone()).collect();
        let drv = raw.driver.clone();
        let profile = match drv.as_ref().and_then(|d| d.profile.as_deref()) {
            Some(p) => Profile::parse(p)?,
            None => Profile::Gen2,
        };
        let baud = drv.as_ref().and_then(|d| d.baud).unwrap_or(profile.default_baud());
        let port_fingers: Vec<(String, String)> = match drv.as_ref().and_then(|d| d.ports.clone()) {
            Some(p) => p.into_iter().map(|p| (p.first, p.second)).collect(),
            None => vec![("thumb".into(), "index".into()), ("middle".into(), "ring".into())],
        };
        let find = |finger: &str, part: Part| -> Result<usize> {
            let by_keys = raw
                .sensors
                .iter()
                .position(|s| s.finger.as_deref() == Some(finger) && s.part.as_deref() == Some(part.as_str()));
            let by_name = || sensors.iter().position(|n| *n == format!("{finger}_{}", part.as_str()));
            by_keys.or_else(by_name).ok_or_else(|| {
                DriverError::Config(format!(
                    "no sensor for finger '{finger}' part '{}' (need a [[sensors]] entry with finger = \"{finger}\", part = \"{}\", or named \"{finger}_{}\")",
                    part.as_str(),
                    part.as_str(),
                    part.as_str()
                ))
            })
        };
        let mut ports = Vec::new();
        // GEN3 modules map port i to sensor i; only GEN2 streams need the finger wiring.
        let port_fingers = if profile == Profile::Gen2 { port_fingers } else { Vec::new() };
        for (a, b) in &port_fingers {
            ports.push([find(a, Part::Pulp)?, find(a, Part::Tip)?, find(b, Part::Pulp)?, find(b, Part::Tip)?]);
        }
        let gen3 = drv.and_then(|d| d.gen3).unwrap_or_default();
        Ok(HandWiring { name: raw.name.unwrap_or_else(|| "unnamed".into()), sensors, profile, baud, ports, gen3 })
    }

    /// Sensor index for a GEN2 block of `part`/`group` on port `port`.
    pub fn sensor_for(&self, port: usize, part: Part, group: u8) -> Option<usize> {
        let p = self.ports.get(port)?;
        Some(p[(group as usize) * 2 + if part == Part::Tip { 1 } else { 0 }])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LEAP: &str = r#"
name = "leap"
urdf = "x.urdf"
[[sensors]]
name = "thumb_tip"
finger = "thumb"
part = "tip"
[[sensors]]
name = "thumb_pulp"
[[sensors]]
name = "index_tip"
[[sensors]]
name = "index_pulp"
[[sensors]]
name = "middle_tip"
[[sensors]]
name = "middle_pulp"
[[sensors]]
name = "ring_tip"
[[sensors]]
name = "ring_pulp"
"#;

    #[test]
    fn default_wiring() {
        let h = HandWiring::from_toml(LEAP).unwrap();
        assert_eq!(h.sensors.len(), 8);
        assert_eq!(h.profile, Profile::Gen2);
        assert_eq!(h.baud, 460_800);
        assert_eq!(h.ports, vec![[1, 0, 3, 2], [5, 4, 7, 6]]);
        assert_eq!(h.sensor_for(1, Part::Tip, 1), Some(6));
    }

    #[test]
    fn explicit_driver_table_and_errors() {
        let t = format!("{LEAP}\n[driver]\nprofile = \"gen2\"\nbaud = 115200\nports = [{{ first = \"ring\", second = \"thumb\" }}]\n");
        let h = HandWiring::from_toml(&t).unwrap();
        assert_eq!(h.ports, vec![[7, 6, 1, 0]]);
        assert_eq!(h.baud, 115200);
        let bad = format!("{LEAP}\n[driver]\nports = [{{ first = \"pinky\", second = \"thumb\" }}]\n");
        let e = HandWiring::from_toml(&bad).unwrap_err().to_string();
        assert!(e.contains("pinky"), "{e}");
        assert!(HandWiring::from_toml("name = 3").is_err());
    }
}

#[cfg(test)]
mod shipped {
    #[test]
    fn shipped_leap_description_maps_all_sensors() {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/tacdex/assets/hands/leap_paxini.toml");
        if !p.exists() {
            return; // the description is owned elsewhere; nothing to check without it
        }
        let h = super::HandWiring::from_path(&p).unwrap();
        assert_eq!(h.sensors.len(), 8);
        let mut all: Vec<usize> = h.ports.iter().flatten().copied().collect();
        all.sort();
        assert_eq!(all, (0..8).collect::<Vec<_>>());
        assert_eq!(h.sensors[h.sensor_for(0, crate::gen2::Part::Pulp, 0).unwrap()], "thumb_pulp");
        assert_eq!(h.sensors[h.sensor_for(1, crate::gen2::Part::Tip, 1).unwrap()], "ring_tip");
    }
}
