//! Batched tactile features: sensor poses, taxel positions, the canonical 12-D and raw 9-D
//! representations, flat forces, net force and torque.
use std::ops::Range;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::error::{Result, TactileError};
use crate::hand::Hand;
use crate::pose::Pose;

/// How a sensor's orientation enters the features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RotationRepr {
    /// Extrinsic x-y-z Euler angles divided by pi (published).
    #[default]
    Euler,
    /// Unit quaternion (w, x, y, z) with w >= 0: no wrap-around jump.
    Quaternion,
    /// The first two columns of R (continuous, Zhou et al. 2019).
    Rot6d,
}

impl RotationRepr {
    pub fn dim(self) -> usize {
        match self {
            RotationRepr::Euler => 3,
            RotationRepr::Quaternion => 4,
            RotationRepr::Rot6d => 6,
        }
    }

    pub fn parse(name: &str) -> Result<RotationRepr> {
        match name {
            "euler" => Ok(RotationRepr::Euler),
            "quat" | "quaternion" => Ok(RotationRepr::Quaternion),
            "rot6d" | "6d" => Ok(RotationRepr::Rot6d),
            _ => Err(TactileError::InvalidArgument(format!(
                "unknown rotation representation '{name}' (use 'euler', 'quat' or 'rot6d')"
            ))),
        }
    }
}

/// Which position the pose part of the canonical features carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseSource {
    /// The sensor origin, shared by its taxels (published).
    #[default]
    Sensor,
    /// Each taxel's own position.
    Taxel,
}

impl PoseSource {
    pub fn parse(name: &str) -> Result<PoseSource> {
        match name {
            "sensor" => Ok(PoseSource::Sensor),
            "taxel" => Ok(PoseSource::Taxel),
            _ => Err(TactileError::InvalidArgument(format!("unknown pose source '{name}' (use 'sensor' or 'taxel')"))),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FeatureOptions {
    pub rotation: RotationRepr,
    pub pose: PoseSource,
}

impl FeatureOptions {
    pub fn canonical_dim(&self) -> usize {
        3 + self.rotation.dim() + 3 + 3
    }

    pub fn raw_dim(&self) -> usize {
        3 + self.rotation.dim() + 3
    }

    /// Named column ranges of the last axis of `canonical`, in column order:
    /// position | rotation | taxel (canonical coordinates) | force.
    pub fn canonical_columns(&self) -> [(&'static str, Range<usize>); 4] {
        let r = self.rotation.dim();
        [("position", 0..3), ("rotation", 3..3 + r), ("taxel", 3 + r..6 + r), ("force", 6 + r..9 + r)]
    }

    /// Named column ranges of the last axis of `raw9`, in column order:
    /// position (the taxel's, base frame) | rotation | force.
    pub fn raw_columns(&self) -> [(&'static str, Range<usize>); 3] {
        let r = self.rotation.dim();
        [("position", 0..3), ("rotation", 3..3 + r), ("force", 3 + r..6 + r)]
    }
}

/// Output keys, in the order `Features` lists them.
pub const FEATURE_KEYS: [&str; 8] =
    ["sensor_pose", "taxel_xyz", "canonical", "raw9", "flat_force", "net_force", "sensor_net_force", "net_torque"];

/// Which outputs to compute (all by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeatureSet(pub [bool; 8]);

impl Default for FeatureSet {
    fn default() -> Self {
        FeatureSet([true; 8])
    }
}

impl FeatureSet {
    pub fn from_keys<'a>(keys: impl IntoIterator<Item = &'a str>) -> Result<FeatureSet> {
        let mut set = [false; 8];
        for key in keys {
            let i = FEATURE_KEYS.iter().position(|k| *k == key).ok_or_else(|| {
                TactileError::InvalidArgument(format!("unknown feature key '{key}' (known: {})", FEATURE_KEYS.join(", ")))
            })?;
            set[i] = true;
        }
        Ok(FeatureSet(set))
    }
}

/// Feature arrays for N frames, row-major, f32. Keys not requested are empty.
#[derive(Debug, Clone, Default)]
pub struct Features {
    pub frames: usize,
    pub sensor_pose: Vec<f32>,
    pub taxel_xyz: Vec<f32>,
    pub canonical: Vec<f32>,
    pub raw9: Vec<f32>,
    pub flat_force: Vec<f32>,
    pub net_force: Vec<f32>,
    pub sensor_net_force: Vec<f32>,
    pub net_torque: Vec<f32>,
}

impl Features {
    /// The arrays in `FEATURE_KEYS` order, moved out.
    pub fn into_arrays(self) -> [Vec<f32>; 8] {
        [
            self.sensor_pose,
            self.taxel_xyz,
            self.canonical,
            self.raw9,
            self.flat_force,
            self.net_force,
            self.sensor_net_force,
            self.net_torque,
        ]
    }
}

/// One batch of featurize input: `frames` frames of joints (frames, J) in driver order,
/// raw force counts (frames, T, 3), and optionally a (frames, 3, 3) rotation applied to
/// the base frame (features are then expressed in the rotated frame).
#[derive(Debug, Clone, Copy)]
pub struct FrameBatch<'a, F> {
    pub joints: &'a [f64],
    pub forces: &'a [F],
    pub base_rotation: Option<&'a [f64]>,
    pub frames: usize,
}

impl<'a, F> FrameBatch<'a, F> {
    /// `frames` frames in the base frame itself.
    pub fn new(joints: &'a [f64], forces: &'a [F], frames: usize) -> Self {
        FrameBatch { joints, forces, base_rotation: None, frames }
    }

    /// The same frames, expressed in a rotated base frame ((frames, 3, 3) row-major).
    pub fn with_base_rotation(self, base_rotation: Option<&'a [f64]>) -> Self {
        FrameBatch { base_rotation, ..self }
    }
}

/// Raw force counts arrive as whatever integer or float type the caller holds;
/// reading them in place avoids a conversion pass over the largest input.
pub trait ForceSample: Copy + Send + Sync {
    fn to_f64(self) -> f64;
}

macro_rules! force_sample {
    ($($t:ty),*) => { $(impl ForceSample for $t { #[inline] fn to_f64(self) -> f64 { self as f64 } })* };
}
force_sample!(f64, f32, i8, i16, i32, i64, u8, u16, u32);

/// Frames per parallel work item: big enough to amortise scheduling, small enough to
/// balance two cores on modest batches.
const BLOCK: usize = 64;

struct BlockOut<'a> {
    start: usize,
    len: usize,
    outs: [&'a mut [f32]; 8],
}

struct Scratch {
    q: Vec<f64>,
    poses: Vec<Pose>,
    /// Per-sensor staging: scaled forces and base-frame positions of its taxels.
    force: Vec<[f32; 3]>,
    position: Vec<[f32; 3]>,
}

/// `Hand::frame` at one rotation width.
type FrameFn<F> =
    fn(&Hand, &[f64], &[F], Option<&Matrix3<f64>>, &FeatureOptions, &mut Scratch, [&mut [f32]; 8]);

impl Hand {
    /// Per-frame widths of each output (in `FEATURE_KEYS` order).
    pub fn feature_widths(&self, options: &FeatureOptions) -> [usize; 8] {
        let s = self.sensors.len();
        let t = self.num_taxels();
        [s * 16, t * 3, t * options.canonical_dim(), t * options.raw_dim(), t * 3, 3, s * 3, 3]
    }

    /// Bytes of the `keys` outputs of `frames` frames (`None`: more than 64 bits count).
    pub fn output_bytes(&self, frames: usize, options: &FeatureOptions, keys: FeatureSet) -> Option<u64> {
        let widths = self.feature_widths(options);
        (0..8)
            .filter(|&k| keys.0[k])
            .try_fold(0u64, |acc, k| acc.checked_add(crate::alloc::bytes_of(&[frames, widths[k]], 4)?))
    }

    /// Features of a batch, in newly allocated arrays (only the `keys` wanted).
    pub fn featurize(&self, batch: FrameBatch<'_, impl ForceSample>, options: &FeatureOptions, keys: FeatureSet) -> Result<Features> {
        self.ensure_outputs(batch.frames, options, keys)?;
        self.featurize_prechecked(batch, options, keys)
    }

    /// Refuses `keys` outputs of `frames` frames that memory cannot hold, all outputs together
    /// (the first one alone may fit when all do not).
    fn ensure_outputs(&self, frames: usize, options: &FeatureOptions, keys: FeatureSet) -> Result<()> {
        crate::alloc::ensure(&format!("featurize of {frames} frames (outputs)"), self.output_bytes(frames, options, keys))
    }

    /// `featurize` for a caller that has already passed at least
    /// [`output_bytes`](Self::output_bytes) to [`crate::alloc::ensure`] (the Python
    /// bindings check the outputs together with their input copies): the memory is not
    /// checked again, so a call asks the kernel at most once. A failed allocation is still
    /// an error, and a size that overflows is refused.
    pub fn featurize_prechecked<F: ForceSample>(
        &self,
        batch: FrameBatch<'_, F>,
        options: &FeatureOptions,
        keys: FeatureSet,
    ) -> Result<Features> {
        let frames = batch.frames;
        let widths = self.feature_widths(options);
        let mut buffers: [Vec<f32>; 8] = Default::default();
        for k in (0..8).filter(|&k| keys.0[k]) {
            let len = frames.checked_mul(widths[k]).ok_or_else(|| TactileError::OutOfMemory {
                what: format!("featurize output '{}' of {frames} frames", FEATURE_KEYS[k]),
                bytes: None,
                available: None,
            })?;
            buffers[k] = output_buffer(FEATURE_KEYS[k], len)?;
        }
        self.featurize_into(batch, options, buffers.each_mut().map(|b| b.as_mut_slice()))?;
        let [sensor_pose, taxel_xyz, canonical, raw9, flat_force, net_force, sensor_net_force, net_torque] = buffers;
        Ok(Features {
            frames,
            sensor_pose,
            taxel_xyz,
            canonical,
            raw9,
            flat_force,
            net_force,
            sensor_net_force,
            net_torque,
        })
    }

    /// `featurize` into caller-owned buffers (e.g. reused arrays or a memory-mapped
    /// cache), in `FEATURE_KEYS` order; an empty buffer means "not wanted", any other
    /// must hold exactly `frames` rows of `feature_widths`.
    pub fn featurize_into<F: ForceSample>(
        &self,
        batch: FrameBatch<'_, F>,
        options: &FeatureOptions,
        mut buffers: [&mut [f32]; 8],
    ) -> Result<()> {
        let FrameBatch { joints, forces, base_rotation, frames } = batch;
        let j = self.num_joints();
        let t = self.num_taxels();
        expect_len("joints", joints.len(), frames * j, &format!("({frames}, {j})"))?;
        expect_len("raw_force", forces.len(), frames * t * 3, &format!("({frames}, {t}, 3)"))?;
        if let Some(index) = joints.iter().position(|v| !v.is_finite()) {
            return Err(TactileError::NonFiniteInput { what: "joints".into(), index });
        }
        if let Some(index) = forces.iter().position(|v| !v.to_f64().is_finite()) {
            return Err(TactileError::NonFiniteInput { what: "raw_force".into(), index });
        }
        if let Some(rot) = base_rotation {
            expect_len("base_rotation", rot.len(), frames * 9, &format!("({frames}, 3, 3)"))?;
            check_rotations(rot)?;
        }

        let widths = self.feature_widths(options);
        for (k, buffer) in buffers.iter().enumerate() {
            if !buffer.is_empty() {
                expect_len(FEATURE_KEYS[k], buffer.len(), frames * widths[k], &format!("({frames}, ...)"))?;
            }
        }
        let keys = FeatureSet(std::array::from_fn(|k| !buffers[k].is_empty()));
        {
            let nblocks = frames.div_ceil(BLOCK);
            let mut blocks: Vec<BlockOut> = (0..nblocks)
                .map(|b| BlockOut {
                    start: b * BLOCK,
                    len: BLOCK.min(frames - b * BLOCK),
                    outs: Default::default(),
                })
                .collect();
            for (k, buffer) in buffers.iter_mut().enumerate() {
                if keys.0[k] {
                    for (block, chunk) in blocks.iter_mut().zip(buffer.chunks_mut(BLOCK * widths[k])) {
                        block.outs[k] = chunk;
                    }
                }
            }
            let widest = self.sensors.iter().map(|s| s.num_taxels).max().unwrap_or(0);
            let init = || Scratch {
                q: vec![0.0; self.robot.num_dof()],
                poses: vec![Pose::IDENTITY; self.program.num_slots()],
                force: vec![[0.0; 3]; widest],
                position: vec![[0.0; 3]; widest],
            };
            // The rotation width is chosen once per call, not per frame.
            let frame: FrameFn<F> = match options.rotation.dim() {
                3 => Self::frame::<3, F>,
                4 => Self::frame::<4, F>,
                _ => Self::frame::<6, F>,
            };
            let run = |scratch: &mut Scratch, mut block: BlockOut| {
                for i in 0..block.len {
                    let f = block.start + i;
                    let rot = base_rotation.map(|r| Matrix3::from_row_slice(&r[f * 9..f * 9 + 9]));
                    let mut outs: [&mut [f32]; 8] = Default::default();
                    for (k, out) in block.outs.iter_mut().enumerate() {
                        if keys.0[k] {
                            outs[k] = &mut out[i * widths[k]..(i + 1) * widths[k]];
                        }
                    }
                    frame(
                        self,
                        &joints[f * j..(f + 1) * j],
                        &forces[f * t * 3..(f + 1) * t * 3],
                        rot.as_ref(),
                        options,
                        scratch,
                        outs,
                    );
                }
            };
            if frames >= 2 * BLOCK {
                blocks.into_par_iter().for_each_init(init, run);
            } else {
                let mut scratch = init();
                blocks.into_iter().for_each(|b| run(&mut scratch, b));
            }
        }
        Ok(())
    }

    /// One frame, monomorphised over the rotation width `R` so that every row write has
    /// a length known at compile time.
    fn frame<const R: usize, F: ForceSample>(
        &self,
        joints: &[f64],
        forces: &[F],
        base_rotation: Option<&Matrix3<f64>>,
        options: &FeatureOptions,
        scratch: &mut Scratch,
        outs: [&mut [f32]; 8],
    ) {
        let [sensor_pose, taxel_xyz, canonical, raw9, flat_force, net_force, sensor_net_force, net_torque] = outs;
        self.expand_joints(joints, &mut scratch.q);
        self.program.run(&scratch.q, &mut scratch.poses);
        let cdim = 9 + R;
        let rdim = 6 + R;
        let per_taxel_pose = options.pose == PoseSource::Taxel;
        let need_xyz = !taxel_xyz.is_empty() || !raw9.is_empty() || (per_taxel_pose && !canonical.is_empty());
        let mut total_force = Vector3::zeros();
        let mut total_torque = Vector3::zeros();
        for (s, sensor) in self.sensors.iter().enumerate() {
            let layout = &self.layouts[sensor.layout];
            let mut link = scratch.poses[sensor.slot];
            if let Some(r) = base_rotation {
                link = Pose { rot: r * link.rot, trans: r * link.trans };
            }
            let pose = link.compose(&sensor.offset);
            if !sensor_pose.is_empty() {
                pose.write_row_major(&mut sensor_pose[s * 16..s * 16 + 16]);
            }
            // The pose part of a row is shared by all taxels of the sensor.
            let mut head = [0.0f32; 9];
            write3(&mut head, &pose.trans);
            let mut rot_features = [0.0f32; 6];
            write_rotation(&pose.rot, options.rotation, &mut rot_features);
            head[3..3 + R].copy_from_slice(&rot_features[..R]);

            let (first, count) = (sensor.first_taxel, sensor.num_taxels);
            let raw = &forces[first * 3..(first + count) * 3];
            let inv_divisor = 1.0 / layout.force_divisor;
            let scaled = &mut scratch.force[..count];
            for (f, r) in scaled.iter_mut().zip(raw.chunks_exact(3)) {
                *f = [
                    (r[0].to_f64() * inv_divisor) as f32,
                    (r[1].to_f64() * inv_divisor) as f32,
                    (r[2].to_f64() * inv_divisor) as f32,
                ];
            }
            // Sums in the link's axes, rotated to the base once per sensor:
            // sum p x f = R_l sum(u x g) + T_s x R_l sum g, with u = R_off t and g = A f.
            let mut sum_f = Vector3::zeros();
            let mut sum_uf = Vector3::zeros();
            for (k, r) in raw.chunks_exact(3).enumerate() {
                let f = Vector3::new(r[0].to_f64(), r[1].to_f64(), r[2].to_f64());
                sum_f += f;
                sum_uf += sensor.taxels_a[k].cross(&f);
            }
            let sum_g = layout.force_axes * sum_f * inv_divisor;
            let sum_ug = sensor.cross_map * sum_uf * inv_divisor;
            let positions = &mut scratch.position[..count];
            if need_xyz {
                for (p, u) in positions.iter_mut().zip(&sensor.taxels_in_link) {
                    let v = link.rot * u + pose.trans;
                    *p = [v.x as f32, v.y as f32, v.z as f32];
                }
            }
            if !taxel_xyz.is_empty() {
                for (row, p) in taxel_xyz[first * 3..(first + count) * 3].chunks_exact_mut(3).zip(positions.iter()) {
                    row.copy_from_slice(p);
                }
            }
            if !flat_force.is_empty() {
                for (row, f) in flat_force[first * 3..(first + count) * 3].chunks_exact_mut(3).zip(scaled.iter()) {
                    row.copy_from_slice(f);
                }
            }
            if !canonical.is_empty() {
                let rows = canonical[first * cdim..(first + count) * cdim].chunks_exact_mut(cdim);
                for (k, (row, f)) in rows.zip(scaled.iter()).enumerate() {
                    if per_taxel_pose {
                        row[0..3].copy_from_slice(&positions[k]);
                        row[3..3 + R].copy_from_slice(&head[3..3 + R]);
                    } else {
                        row[..3 + R].copy_from_slice(&head[..3 + R]);
                    }
                    row[3 + R..6 + R].copy_from_slice(&layout.canonical_f32[k]);
                    row[6 + R..9 + R].copy_from_slice(f);
                }
            }
            if !raw9.is_empty() {
                let rows = raw9[first * rdim..(first + count) * rdim].chunks_exact_mut(rdim);
                for ((row, f), p) in rows.zip(scaled.iter()).zip(positions.iter()) {
                    row[0..3].copy_from_slice(p);
                    row[3..3 + R].copy_from_slice(&head[3..3 + R]);
                    row[3 + R..6 + R].copy_from_slice(f);
                }
            }
            let sensor_force = link.rot * sum_g;
            total_force += sensor_force;
            total_torque += link.rot * sum_ug + pose.trans.cross(&sensor_force);
            if !sensor_net_force.is_empty() {
                write3(&mut sensor_net_force[s * 3..s * 3 + 3], &sensor_force);
            }
        }
        if !net_force.is_empty() {
            write3(net_force, &total_force);
        }
        if !net_torque.is_empty() {
            write3(net_torque, &total_torque);
        }
    }

    /// Whole-hand tactile image (frames, 3, H, W): each sensor's grid is a block of
    /// pixels, channels are the force axes (raw / divisor), pixels without a taxel are 0.
    pub fn tactile_image<F: ForceSample>(&self, forces: &[F], frames: usize) -> Result<Vec<f32>> {
        let t = self.num_taxels();
        expect_len("raw_force", forces.len(), frames * t * 3, &format!("({frames}, {t}, 3)"))?;
        if let Some(index) = forces.iter().position(|v| !v.to_f64().is_finite()) {
            return Err(TactileError::NonFiniteInput { what: "raw_force".into(), index });
        }
        let mut pixel_of = Vec::with_capacity(t);
        for sensor in &self.sensors {
            let layout = &self.layouts[sensor.layout];
            let grid = layout.grid.as_ref().ok_or_else(|| {
                TactileError::InvalidArgument(format!(
                    "sensor type '{}' has no grid cells, so it has no place in the tactile image",
                    layout.name
                ))
            })?;
            for (k, cell) in grid.iter().enumerate().take(sensor.num_taxels) {
                let row = sensor.image_block[0] * self.block_shape[0] + cell[0];
                let col = sensor.image_block[1] * self.block_shape[1] + cell[1];
                pixel_of.push((row * self.image_shape[1] + col, 1.0 / layout.force_divisor, k));
            }
        }
        let plane = self.image_shape[0] * self.image_shape[1];
        let len = crate::alloc::bytes_of(&[frames, 3, plane], 1).and_then(|n| usize::try_from(n).ok());
        let len = len.ok_or_else(|| TactileError::OutOfMemory { what: format!("tactile_image of {frames} frames"), bytes: None, available: None })?;
        let mut image = crate::alloc::zeroed::<f32>(&format!("tactile_image of {frames} frames"), len)?;
        image.par_chunks_mut(3 * plane).enumerate().for_each(|(f, out)| {
            for (taxel, &(pixel, inv_divisor, _)) in pixel_of.iter().enumerate() {
                for axis in 0..3 {
                    out[axis * plane + pixel] = (forces[(f * t + taxel) * 3 + axis].to_f64() * inv_divisor) as f32;
                }
            }
        });
        Ok(image)
    }
}

/// A zeroed output buffer. Large ones are fresh mmap'd zero pages; asking for huge pages
/// before the first touch turns thousands of page faults (each also zeroing 4 KiB, and
/// serialising the worker threads on the page-table lock) into a few.
/// The caller has checked the memory for all outputs together (`alloc::ensure`).
fn output_buffer(key: &str, len: usize) -> Result<Vec<f32>> {
    let buffer = crate::alloc::zeroed_prechecked::<f32>(&format!("featurize output '{key}'"), len)?;
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = buffer.as_ptr() as usize;
        let end = start + len * std::mem::size_of::<f32>();
        let aligned = start.next_multiple_of(HUGE);
        if end > aligned + HUGE {
            let span = (end - aligned) / HUGE * HUGE;
            // SAFETY: advisory only, on whole pages inside this live allocation.
            unsafe { libc::madvise(aligned as *mut libc::c_void, span, libc::MADV_HUGEPAGE) };
        }
    }
    Ok(buffer)
}

#[inline(always)]
fn write3(out: &mut [f32], v: &Vector3<f64>) {
    let out: &mut [f32; 3] = (&mut out[..3]).try_into().expect("three slots");
    *out = [v.x as f32, v.y as f32, v.z as f32];
}

/// Extrinsic x-y-z Euler angles (R = Rz(c) Ry(b) Rx(a)), as scipy's `as_euler('xyz')`.
pub fn euler_xyz(r: &Matrix3<f64>) -> [f64; 3] {
    let b = (-r[(2, 0)]).atan2((r[(0, 0)] * r[(0, 0)] + r[(1, 0)] * r[(1, 0)]).sqrt());
    if (r[(2, 0)].abs() - 1.0).abs() < 1e-12 {
        // Gimbal lock: only a + c (or a - c) is defined; put it all in a, as scipy does with c = 0.
        let a = (-r[(1, 2)]).atan2(r[(1, 1)]);
        return [a, b, 0.0];
    }
    [r[(2, 1)].atan2(r[(2, 2)]), b, r[(1, 0)].atan2(r[(0, 0)])]
}

fn write_rotation(r: &Matrix3<f64>, repr: RotationRepr, out: &mut [f32; 6]) {
    match repr {
        RotationRepr::Euler => {
            let e = euler_xyz(r);
            for i in 0..3 {
                out[i] = (e[i] / std::f64::consts::PI) as f32;
            }
        }
        RotationRepr::Quaternion => {
            let q = UnitQuaternion::from_matrix(r);
            let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
            for (o, v) in out.iter_mut().zip([q.w, q.i, q.j, q.k]) {
                *o = (sign * v) as f32;
            }
        }
        RotationRepr::Rot6d => {
            for (i, o) in out.iter_mut().enumerate() {
                *o = r[(i % 3, i / 3)] as f32;
            }
        }
    }
}

fn expect_len(what: &str, got: usize, expected: usize, shape: &str) -> Result<()> {
    if got != expected {
        return Err(TactileError::Shape {
            what: what.to_string(),
            expected: format!("{expected} values {shape}"),
            got: got.to_string(),
        });
    }
    Ok(())
}

fn check_rotations(rot: &[f64]) -> Result<()> {
    for (f, chunk) in rot.chunks_exact(9).enumerate() {
        let m = Matrix3::from_row_slice(chunk);
        let err = (m.transpose() * m - Matrix3::identity()).abs().max();
        if !err.is_finite() || err > 1e-6 || m.determinant() < 0.0 {
            return Err(TactileError::InvalidArgument(format!(
                "base_rotation[{f}] is not a rotation matrix (|R^T R - I| = {err:.3e}, det = {:.3})",
                m.determinant()
            )));
        }
    }
    Ok(())
}
