//! The driver's view of a hand description: sensor names in description order and the
//! `[driver]` table mapping ports and wire tags to sensors. The description is parsed by
//! tactile_core (the one parser of the format, which validates all of it); only the
//! `[driver]` table, which tactile_core leaves to its reader, is read here. See
//! docs/log_format.md.
use std::path::Path;

use serde::Deserialize;
use tactile_core::HandDescription;

use crate::error::{PaxiniError, Result};
use crate::gen2::Part;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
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
#[serde(deny_unknown_fields)]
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
            _ => Err(PaxiniError::Config(format!("unknown profile '{s}'; expected \"gen2\" or \"gen3\""))),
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
        let (description, _urdf) = HandDescription::from_path(path).map_err(|e| PaxiniError::Config(e.to_string()))?;
        Self::from_description(&description).map_err(|e| PaxiniError::Config(format!("{}: {e}", path.display())))
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        let description =
            HandDescription::from_toml(text, "hand description").map_err(|e| PaxiniError::Config(e.to_string()))?;
        Self::from_description(&description)
    }

    /// The wiring of a parsed description (tactile_core's), from its `[driver]` table.
    pub fn from_description(description: &HandDescription) -> Result<Self> {
        let sensors: Vec<String> = description.sensors.iter().map(|s| s.name.clone()).collect();
        let drv: Option<RawDriver> = description
            .driver
            .clone()
            .map(|table| table.try_into())
            .transpose()
            .map_err(|e| PaxiniError::Config(format!("invalid [driver] table: {e}")))?;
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
            let by_keys = description
                .sensors
                .iter()
                .position(|s| s.finger.as_deref() == Some(finger) && s.part.as_deref() == Some(part.as_str()));
            let by_name = || sensors.iter().position(|n| *n == format!("{finger}_{}", part.as_str()));
            by_keys.or_else(by_name).ok_or_else(|| {
                PaxiniError::Config(format!(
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
        Ok(HandWiring { name: description.name.clone(), sensors, profile, baud, ports, gen3 })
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

    /// A complete description (tactile_core validates all of it) whose sensors are the
    /// LEAP hand's, in its order; only the first names its finger and part.
    fn leap() -> String {
        let mut text = String::from(
            "name = \"leap\"\nurdf = \"x.urdf\"\nbase_link = \"palm\"\njoint_order = []\n\
             [sensor_types.pad]\ntaxels = [[0, 0, 0]]\nforce_axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n\
             force_divisor = 50.0\ngrid = [[0, 0]]\n",
        );
        for (i, finger) in ["thumb", "index", "middle", "ring"].iter().enumerate() {
            for part in ["tip", "pulp"] {
                let keys = if i == 0 && part == "tip" { "finger = \"thumb\"\npart = \"tip\"\n" } else { "" };
                text += &format!("[[sensors]]\nname = \"{finger}_{part}\"\ntype = \"pad\"\nlink = \"palm\"\norigin = [0, 0, 0]\n{keys}");
            }
        }
        text
    }

    #[test]
    fn default_wiring() {
        let h = HandWiring::from_toml(&leap()).unwrap();
        assert_eq!(h.sensors.len(), 8);
        assert_eq!(h.profile, Profile::Gen2);
        assert_eq!(h.baud, 460_800);
        assert_eq!(h.ports, vec![[1, 0, 3, 2], [5, 4, 7, 6]]);
        assert_eq!(h.sensor_for(1, Part::Tip, 1), Some(6));
    }

    #[test]
    fn explicit_driver_table_and_errors() {
        let t = format!("{}\n[driver]\nprofile = \"gen2\"\nbaud = 115200\nports = [{{ first = \"ring\", second = \"thumb\" }}]\n", leap());
        let h = HandWiring::from_toml(&t).unwrap();
        assert_eq!(h.ports, vec![[7, 6, 1, 0]]);
        assert_eq!(h.baud, 115200);
        let bad = format!("{}\n[driver]\nports = [{{ first = \"pinky\", second = \"thumb\" }}]\n", leap());
        let e = HandWiring::from_toml(&bad).unwrap_err().to_string();
        assert!(e.contains("pinky"), "{e}");
        assert!(HandWiring::from_toml("name = 3").is_err());
        // The [driver] table is checked as strictly as the rest of the description.
        let typo = format!("{}\n[driver]\nport = []\n", leap());
        let e = HandWiring::from_toml(&typo).unwrap_err().to_string();
        assert!(e.contains("unknown field `port`"), "{e}");
        // So is the rest: a sensor of an undeclared type fails in tactile_core's parser.
        let e = HandWiring::from_toml(&leap().replace("type = \"pad\"\nlink", "type = \"gen9\"\nlink")).unwrap_err().to_string();
        assert!(e.contains("gen9"), "{e}");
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
