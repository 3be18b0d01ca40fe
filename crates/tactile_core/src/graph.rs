//! Taxel graphs. Edges are listed node by node in ascending order, each node's self-loop
//! first and then its neighbours ascending: the order of the published edge index.
use std::collections::BTreeSet;

use crate::error::{Result, TactileError};
use crate::hand::Hand;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Neighbourhood {
    /// Grid cells one step apart along a row or a column (published).
    Four,
    /// Grid cells one step apart, diagonals included.
    Eight,
}

impl Neighbourhood {
    pub fn parse(name: &str) -> Result<Neighbourhood> {
        match name {
            "four" | "4" => Ok(Neighbourhood::Four),
            "eight" | "8" => Ok(Neighbourhood::Eight),
            _ => Err(TactileError::InvalidArgument(format!("unknown graph kind '{name}' (use 'four' or 'eight')"))),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GraphOptions {
    pub kind: Neighbourhood,
    pub self_loops: bool,
    /// Join each finger's tip and pulp along their closest taxels.
    pub tip_pulp: bool,
    /// Join the thumb tip to every other fingertip (hand-level contact relations).
    pub thumb_fingers: bool,
}

impl Default for GraphOptions {
    fn default() -> Self {
        GraphOptions { kind: Neighbourhood::Four, self_loops: true, tip_pulp: false, thumb_fingers: false }
    }
}

impl Hand {
    /// Directed edges (source, target) of one hand graph.
    pub fn edges(&self, options: &GraphOptions) -> Result<Vec<(usize, usize)>> {
        let n = self.num_taxels();
        let mut neighbours: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); n];
        let mut join = |a: usize, b: usize| {
            neighbours[a].insert(b);
            neighbours[b].insert(a);
        };
        for sensor in &self.sensors {
            let layout = &self.layouts[sensor.layout];
            let base = sensor.first_taxel;
            match (&layout.grid, &layout.edges, options.kind) {
                (Some(grid), _, kind) => {
                    for a in 0..grid.len() {
                        for b in a + 1..grid.len() {
                            let dr = grid[a][0].abs_diff(grid[b][0]);
                            let dc = grid[a][1].abs_diff(grid[b][1]);
                            let adjacent = match kind {
                                Neighbourhood::Four => dr + dc == 1,
                                Neighbourhood::Eight => dr.max(dc) == 1,
                            };
                            if adjacent {
                                join(base + a, base + b);
                            }
                        }
                    }
                }
                (None, Some(edges), Neighbourhood::Four) => {
                    for e in edges {
                        join(base + e[0], base + e[1]);
                    }
                }
                (None, _, _) => {
                    return Err(TactileError::InvalidArgument(format!(
                        "sensor type '{}' lists explicit edges but no grid cells, so it has no {:?}-neighbourhood",
                        layout.name, options.kind
                    )))
                }
            }
        }
        if options.tip_pulp || options.thumb_fingers {
            for (a, b) in self.inter_sensor_pairs(options)? {
                join(a, b);
            }
        }
        let mut edges = Vec::new();
        for (node, set) in neighbours.iter().enumerate() {
            if options.self_loops {
                edges.push((node, node));
            }
            edges.extend(set.iter().map(|&m| (node, m)));
        }
        Ok(edges)
    }

    /// PyG-style `edge_index` (2, E * batch) as row-major i64: sources then targets,
    /// graph g's node ids offset by g * num_taxels.
    pub fn edge_index(&self, options: &GraphOptions, batch: usize) -> Result<Vec<i64>> {
        if batch == 0 {
            return Err(TactileError::InvalidArgument("batch must be at least 1".into()));
        }
        let edges = self.edges(options)?;
        let e = edges.len();
        let n = self.num_taxels() as i64;
        let what = format!("edge_index(batch={batch}) ({e} edges a graph)");
        let len = crate::alloc::bytes_of(&[2, e, batch], 1).and_then(|n| usize::try_from(n).ok());
        let len = len.ok_or_else(|| TactileError::OutOfMemory { what: what.clone(), bytes: None, available: None })?;
        let mut out = crate::alloc::zeroed::<i64>(&what, len)?;
        let (sources, targets) = out.split_at_mut(e * batch);
        for g in 0..batch {
            let offset = g as i64 * n;
            for (k, &(s, t)) in edges.iter().enumerate() {
                sources[g * e + k] = s as i64 + offset;
                targets[g * e + k] = t as i64 + offset;
            }
        }
        Ok(out)
    }

    /// Inter-sensor pairs chosen geometrically at the zero joint configuration.
    fn inter_sensor_pairs(&self, options: &GraphOptions) -> Result<Vec<(usize, usize)>> {
        let links = self.sensor_link_poses(&vec![0.0; self.num_joints()]);
        let positions: Vec<Vec<nalgebra::Vector3<f64>>> = self
            .sensors
            .iter()
            .zip(&links)
            .map(|(s, link)| {
                let pose = link.compose(&s.offset);
                self.layouts[s.layout].taxels.iter().map(|p| pose.apply(p)).collect()
            })
            .collect();
        let find = |finger: &str, part: &str| {
            self.sensors
                .iter()
                .position(|s| s.finger.as_deref() == Some(finger) && s.part.as_deref() == Some(part))
        };
        let mut fingers: Vec<&str> = self.sensors.iter().filter_map(|s| s.finger.as_deref()).collect();
        fingers.dedup();
        if fingers.is_empty() {
            return Err(TactileError::InvalidArgument(
                "inter-sensor edges need `finger` and `part` on the sensors of the hand description".into(),
            ));
        }
        let mut pairs = Vec::new();
        if options.tip_pulp {
            for finger in &fingers {
                if let (Some(tip), Some(pulp)) = (find(finger, "tip"), find(finger, "pulp")) {
                    // As many pairs as the grid is wide, closest first, each taxel once.
                    let width = self.block_shape[1].max(1);
                    pairs.extend(closest_pairs(&positions, tip, pulp, width).into_iter().map(|(a, b)| {
                        (self.sensors[tip].first_taxel + a, self.sensors[pulp].first_taxel + b)
                    }));
                }
            }
        }
        if options.thumb_fingers {
            if let Some(thumb) = find("thumb", "tip") {
                for finger in fingers.iter().filter(|f| **f != "thumb") {
                    if let Some(tip) = find(finger, "tip") {
                        let (a, b) = closest_pairs(&positions, thumb, tip, 1)[0];
                        pairs.push((self.sensors[thumb].first_taxel + a, self.sensors[tip].first_taxel + b));
                    }
                }
            }
        }
        Ok(pairs)
    }
}

fn closest_pairs(positions: &[Vec<nalgebra::Vector3<f64>>], a: usize, b: usize, count: usize) -> Vec<(usize, usize)> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, p) in positions[a].iter().enumerate() {
        for (j, q) in positions[b].iter().enumerate() {
            candidates.push(((p - q).norm(), i, j));
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (mut used_a, mut used_b) = (BTreeSet::new(), BTreeSet::new());
    let mut pairs = Vec::new();
    for (_, i, j) in candidates {
        if pairs.len() == count {
            break;
        }
        if !used_a.contains(&i) && !used_b.contains(&j) {
            used_a.insert(i);
            used_b.insert(j);
            pairs.push((i, j));
        }
    }
    pairs
}
