//! `tacdex_core.Hand`: a sensorised hand and its batched tactile features.
use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::types::{PyDict, PySlice};
use tactile_core::{
    FeatureOptions, FeatureSet, FrameBatch, GraphOptions, Hand, Neighbourhood, PoseSource, RotationRepr, FEATURE_KEYS,
};

use crate::arrays::{array_layout, f64_input, to_numpy, Forces};
use crate::errors::{ensure_memory, to_py, value_error};
use crate::with_forces;

/// `featurize` outputs up to this size are numpy's own arrays, written in place; larger ones
/// are Rust buffers (huge pages, page faults spread over the worker threads) handed over.
const NUMPY_OUTPUT_BYTES: u64 = 256 << 10;

#[pyclass(name = "Hand", module = "tacdex_core", frozen)]
pub struct PyHand {
    inner: Arc<Hand>,
}

/// Bytes of (count, element size) parts together; None past a 64-bit size.
fn total_bytes(parts: &[(usize, u64)]) -> Option<u64> {
    parts.iter().try_fold(0u64, |acc, &(n, size)| acc.checked_add((n as u64).checked_mul(size)?))
}

/// Frames in a call and whether the caller passed a single frame (no batch axis).
struct Batch {
    frames: usize,
    single: bool,
}

impl PyHand {
    /// The hand itself, shared (e.g. with the recorder's taxel scene).
    pub(crate) fn shared(&self) -> Arc<Hand> {
        self.inner.clone()
    }

    fn force_batch(&self, shape: &[usize]) -> PyResult<Batch> {
        let t = self.inner.num_taxels();
        match shape {
            [a, 3] if *a == t => Ok(Batch { frames: 1, single: true }),
            [n, a, 3] if *a == t => Ok(Batch { frames: *n, single: false }),
            other => Err(value_error(format!("raw_force must have shape (N, {t}, 3) or ({t}, 3), got {other:?}"))),
        }
    }

    /// MemoryError, before any input is copied, when the copies and outputs of a
    /// `featurize` call cannot fit (shapes are checked properly later). Returns whether
    /// it checked (raw_force a numpy array), so that the outputs need no second check.
    fn check_featurize_memory(
        &self,
        joints: &Bound<'_, PyAny>,
        raw_force: &Bound<'_, PyAny>,
        options: &FeatureOptions,
        set: FeatureSet,
        outputs: bool,
    ) -> PyResult<bool> {
        let Some((frames, force_copy)) = self.force_input(raw_force) else { return Ok(false) };
        let hand = &self.inner;
        let per_frame_out: usize = if outputs {
            hand.feature_widths(options).iter().zip(set.0).filter(|(_, on)| *on).map(|(w, _)| w).sum()
        } else {
            0
        };
        // joints are always copied to f64
        let joint_copy = array_layout(joints).map_or(0, |(js, _)| js.iter().product::<usize>());
        let bytes = total_bytes(&[(joint_copy, 8), (force_copy, 8), (frames.saturating_mul(per_frame_out), 4)]);
        ensure_memory(&format!("featurize of {frames} frames"), bytes)?;
        Ok(true)
    }

    /// Frames of a raw_force numpy array and the values `Forces::extract` copies it into (as
    /// f64; only where it is not C-contiguous), from its layout alone, so that a huge input is
    /// checked before it is copied; None where it is not a numpy array.
    fn force_input(&self, raw_force: &Bound<'_, PyAny>) -> Option<(usize, usize)> {
        let (shape, contiguous) = array_layout(raw_force)?;
        let frames = if shape.len() == 3 { shape[0] } else { 1 };
        Some((frames, if contiguous { 0 } else { frames.saturating_mul(self.inner.num_taxels() * 3) }))
    }

    fn shaped(&self, batch: &Batch, per_frame: &[usize]) -> Vec<usize> {
        let mut shape = if batch.single { Vec::new() } else { vec![batch.frames] };
        shape.extend_from_slice(per_frame);
        shape
    }
}

#[pymethods]
impl PyHand {
    /// Load a hand description (TOML); `urdf` replaces the URDF the description names.
    #[staticmethod]
    #[pyo3(signature = (path, urdf=None))]
    fn from_description(py: Python<'_>, path: PathBuf, urdf: Option<PathBuf>) -> PyResult<Self> {
        let hand = py
            .allow_threads(|| Hand::from_description_path(&path, urdf.as_deref()))
            .map_err(to_py)?;
        Ok(PyHand { inner: Arc::new(hand) })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }

    #[getter]
    fn base_link(&self) -> String {
        self.inner.base_link.clone()
    }

    /// URDF joint names in the driver's order: the columns of `joints`.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.inner.joint_names().to_vec()
    }

    /// (lower, upper) of each joint, driver order.
    #[getter]
    fn joint_limits(&self) -> Vec<(f64, f64)> {
        self.inner.joint_limits()
    }

    #[getter]
    fn sensor_names(&self) -> Vec<String> {
        self.inner.sensor_names().into_iter().map(String::from).collect()
    }

    /// Link each sensor is mounted on.
    #[getter]
    fn sensor_links(&self) -> Vec<String> {
        self.inner.sensors().iter().map(|s| s.link.clone()).collect()
    }

    /// Sensor type name of each sensor.
    #[getter]
    fn sensor_types(&self) -> Vec<String> {
        self.inner.sensors().iter().map(|s| self.inner.layouts()[s.layout].name.clone()).collect()
    }

    /// (first taxel, taxel count) of each sensor in the (T, 3) force layout.
    #[getter]
    fn sensor_taxels(&self) -> Vec<(usize, usize)> {
        self.inner.sensors().iter().map(|s| (s.first_taxel, s.num_taxels)).collect()
    }

    /// Sensor origin offsets in their link frames, (S, 4, 4).
    #[getter]
    fn sensor_offsets<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut data = vec![0.0f32; self.inner.sensors().len() * 16];
        for (s, sensor) in self.inner.sensors().iter().enumerate() {
            sensor.offset.write_row_major(&mut data[s * 16..s * 16 + 16]);
        }
        to_numpy(py, data, &[self.inner.sensors().len(), 4, 4])
    }

    /// Taxel count of each sensor, in sensor order: the block sizes of the (T, 3) layout.
    #[getter]
    fn taxels_per_sensor(&self) -> Vec<usize> {
        self.inner.sensors().iter().map(|s| s.num_taxels).collect()
    }

    /// Finger each sensor belongs to (None where the description does not say).
    #[getter]
    fn sensor_fingers(&self) -> Vec<Option<String>> {
        self.inner.sensors().iter().map(|s| s.finger.clone()).collect()
    }

    /// "tip" or "pulp" of each sensor (None where the description does not say).
    #[getter]
    fn sensor_parts(&self) -> Vec<Option<String>> {
        self.inner.sensors().iter().map(|s| s.part.clone()).collect()
    }

    /// Each sensor's force axes, (S, 3, 3) float64: f_link = M f_sensor (raw counts are in
    /// sensor axes; featurize and the simulator map them with this).
    #[getter]
    fn force_axes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let hand = &self.inner;
        let data: Vec<f64> = hand
            .sensors()
            .iter()
            .flat_map(|s| {
                let m = hand.sensor_layout(s).force_axes;
                (0..3).flat_map(move |r| (0..3).map(move |c| m[(r, c)]))
            })
            .collect();
        to_numpy(py, data, &[hand.sensors().len(), 3, 3])
    }

    /// The description file this hand was loaded from.
    #[getter]
    fn description_path(&self) -> Option<PathBuf> {
        self.inner.description_path().map(PathBuf::from)
    }

    /// The URDF file this hand was loaded from.
    #[getter]
    fn urdf_path(&self) -> Option<PathBuf> {
        self.inner.urdf_path().map(PathBuf::from)
    }

    /// The hand's kinematic tree (its URDF as loaded): link poses, parents and visuals.
    /// Its joint vector is in URDF order; map driver-order joints by `joint_names`.
    #[getter]
    fn robot(&self) -> crate::robot::PyRobot {
        crate::robot::PyRobot::new(self.inner.robot().clone())
    }

    /// The driver's wiring from the description's `[driver]` table, as tacdex-log reads
    /// it: a `HandWiring` (profile, baud, ports: per port [first pulp, first tip, second
    /// pulp, second tip] sensor names (GEN2), gen3: [(address, taxels)] (GEN3)).
    #[getter]
    fn wiring(&self) -> PyResult<crate::driver_results::PyHandWiring> {
        let wiring = paxini_protocol::hand::HandWiring::from_description(self.inner.description())
            .map_err(|e| value_error(format!("hand '{}': {e}", self.inner.name)))?;
        Ok((&wiring).into())
    }

    /// Where each quantity sits in the last axis of `canonical` and `raw9` for the given
    /// options: {"canonical": {"position", "rotation", "taxel", "force", "pose"}, "raw9":
    /// {"position", "rotation", "force", "pose"}} as slices; "pose" spans the
    /// pose-dependent columns (position and rotation).
    #[pyo3(signature = (rotation="euler", pose="sensor"))]
    fn feature_layout<'py>(&self, py: Python<'py>, rotation: &str, pose: &str) -> PyResult<Bound<'py, PyDict>> {
        let options = FeatureOptions {
            rotation: RotationRepr::parse(rotation).map_err(to_py)?,
            pose: PoseSource::parse(pose).map_err(to_py)?,
        };
        let out = PyDict::new(py);
        let tables: [(&str, Vec<(&str, std::ops::Range<usize>)>); 2] =
            [("canonical", options.canonical_columns().to_vec()), ("raw9", options.raw_columns().to_vec())];
        for (key, columns) in tables {
            let table = PyDict::new(py);
            for (name, range) in &columns {
                table.set_item(*name, PySlice::new(py, range.start as isize, range.end as isize, 1))?;
            }
            // position and rotation are the first two ranges of both layouts
            table.set_item("pose", PySlice::new(py, 0, columns[1].1.end as isize, 1))?;
            out.set_item(key, table)?;
        }
        Ok(out)
    }

    #[getter]
    fn num_taxels(&self) -> usize {
        self.inner.num_taxels()
    }

    #[getter]
    fn num_sensors(&self) -> usize {
        self.inner.sensors().len()
    }

    #[getter]
    fn num_joints(&self) -> usize {
        self.inner.num_joints()
    }

    /// (H, W) of `tactile_image`.
    #[getter]
    fn image_shape(&self) -> (usize, usize) {
        let [h, w] = self.inner.image_shape();
        (h, w)
    }

    /// Force scale per taxel: features carry raw / divisor.
    #[getter]
    fn force_divisor(&self) -> Vec<f64> {
        self.inner.sensors().iter().map(|s| self.inner.layouts()[s.layout].force_divisor).collect()
    }

    /// Newtons per raw count of each sensor (None where the description does not say).
    #[getter]
    fn newtons_per_count(&self) -> Vec<Option<f64>> {
        self.inner.sensors().iter().map(|s| self.inner.layouts()[s.layout].newtons_per_count).collect()
    }

    /// Taxel positions in their sensor frames (T, 3), metres.
    #[getter]
    fn taxel_offsets<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.per_taxel(py, |layout, k| layout.taxels[k])
    }

    /// Canonical taxel coordinates (T, 3): each sensor centred, diagonal 2.
    #[getter]
    fn canonical_taxels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.per_taxel(py, |layout, k| layout.canonical[k])
    }

    /// Tactile features of a batch. joints (N, J) in driver order, raw_force (N, T, 3)
    /// raw counts of any numeric dtype (single frames: (J,) and (T, 3)). Returns a dict
    /// of float32 arrays: sensor_pose (N,S,4,4), taxel_xyz (N,T,3), canonical (N,T,12),
    /// raw9 (N,T,9), flat_force (N,3T), net_force (N,3), sensor_net_force (N,S,3),
    /// net_torque (N,3). `rotation` ("euler", "quat", "rot6d") and `pose` ("sensor",
    /// "taxel") select options beyond the paper; `base_rotation` (N,3,3) expresses every
    /// output in a rotated base frame; `keys` limits the outputs computed; `out` is a
    /// dict of preallocated C-contiguous float32 arrays (e.g. reused buffers or np.memmap
    /// caches) to write into instead, and is returned.
    #[pyo3(signature = (joints, raw_force, *, rotation="euler", pose="sensor", base_rotation=None, keys=None, out=None))]
    fn featurize<'py>(
        &self,
        py: Python<'py>,
        joints: &Bound<'py, PyAny>,
        raw_force: &Bound<'py, PyAny>,
        rotation: &str,
        pose: &str,
        base_rotation: Option<&Bound<'py, PyAny>>,
        keys: Option<Vec<String>>,
        out: Option<Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let options = FeatureOptions {
            rotation: RotationRepr::parse(rotation).map_err(to_py)?,
            pose: PoseSource::parse(pose).map_err(to_py)?,
        };
        let set = match &keys {
            Some(keys) => FeatureSet::from_keys(keys.iter().map(String::as_str)).map_err(to_py)?,
            None => FeatureSet::default(),
        };
        let checked = self.check_featurize_memory(joints, raw_force, &options, set, out.is_none())?;
        let joints = f64_input(joints, "joints")?;
        let forces = Forces::extract(raw_force)?;
        let batch = self.force_batch(&forces.shape())?;
        let j = self.inner.num_joints();
        let expected_joints: Vec<usize> = if batch.single { vec![j] } else { vec![batch.frames, j] };
        if joints.shape != expected_joints {
            return Err(value_error(format!(
                "joints must have shape {expected_joints:?} to match raw_force {:?}, got {:?}",
                forces.shape(),
                joints.shape
            )));
        }
        let rotation_input = match base_rotation {
            Some(obj) => {
                let r = f64_input(obj, "base_rotation")?;
                let expected: Vec<usize> = if batch.single { vec![3, 3] } else { vec![batch.frames, 3, 3] };
                if r.shape != expected {
                    return Err(value_error(format!("base_rotation must have shape {expected:?}, got {:?}", r.shape)));
                }
                Some(r.data)
            }
            None => None,
        };
        let hand = &self.inner;
        let frames = batch.frames;
        let rotation_ref = rotation_input.as_deref();
        let s = hand.sensors().len();
        let t = hand.num_taxels();
        let shapes: [Vec<usize>; 8] = [
            vec![s, 4, 4],
            vec![t, 3],
            vec![t, options.canonical_dim()],
            vec![t, options.raw_dim()],
            vec![3 * t],
            vec![3],
            vec![s, 3],
            vec![3],
        ];
        if let Some(out) = out {
            if keys.is_some() {
                return Err(value_error("pass either keys or out, not both (out's keys choose the outputs)"));
            }
            let mut targets = Vec::new();
            for (key, value) in out.iter() {
                let key: String = key.extract().map_err(|_| value_error("out keys must be feature names"))?;
                let k = FEATURE_KEYS.iter().position(|n| *n == key).ok_or_else(|| {
                    value_error(format!("unknown feature key '{key}' in out (known: {})", FEATURE_KEYS.join(", ")))
                })?;
                let expected = self.shaped(&batch, &shapes[k]);
                let array = value
                    .downcast::<numpy::PyArrayDyn<f32>>()
                    .map_err(|_| value_error(format!("out['{key}'] must be a float32 numpy array of shape {expected:?}")))?;
                if array.shape() != expected.as_slice() || !array.is_c_contiguous() {
                    return Err(value_error(format!(
                        "out['{key}'] must be C-contiguous with shape {expected:?}, got {:?}",
                        array.shape()
                    )));
                }
                let writable = array
                    .try_readwrite()
                    .map_err(|_| value_error(format!("out['{key}'] is not writeable or is passed twice")))?;
                targets.push((k, writable));
            }
            let mut buffers: [&mut [f32]; 8] = Default::default();
            for (k, writable) in targets.iter_mut() {
                buffers[*k] = writable.as_slice_mut().map_err(|_| value_error("out arrays must be contiguous"))?;
            }
            with_forces!(py, forces, |slice| hand.featurize_into(
                FrameBatch::new(&joints.data, slice, frames).with_base_rotation(rotation_ref),
                &options,
                buffers
            ))
            .map_err(to_py)?;
            return Ok(out);
        }
        // Small outputs (one frame at control rate) go straight into numpy's own arrays: a
        // Rust buffer handed to numpy costs an extra owner object and more per array.
        if hand.output_bytes(frames, &options, set).is_some_and(|b| b <= NUMPY_OUTPUT_BYTES) {
            let mut arrays = Vec::with_capacity(8);
            for k in (0..8).filter(|&k| set.0[k]) {
                let dims = numpy::ndarray::IxDyn(&self.shaped(&batch, &shapes[k]));
                arrays.push((k, numpy::PyArrayDyn::<f32>::zeros(py, dims, false)));
            }
            let mut buffers: [&mut [f32]; 8] = Default::default();
            for (k, array) in &arrays {
                // SAFETY: each array was just made here, C-contiguous, and nothing else
                // holds it (none is returned or stored yet) while the slices are written.
                buffers[*k] = unsafe { array.as_slice_mut() }.map_err(|_| value_error("internal: non-contiguous output"))?;
            }
            with_forces!(py, forces, |slice| hand.featurize_into(
                FrameBatch::new(&joints.data, slice, frames).with_base_rotation(rotation_ref),
                &options,
                buffers
            ))
            .map_err(to_py)?;
            let out = PyDict::new(py);
            for (k, array) in arrays {
                out.set_item(FEATURE_KEYS[k], array)?;
            }
            return Ok(out);
        }
        // Checked already (outputs and input copies together): not asked again, so a call
        // reads the kernel's memory figure at most once, and only for a large one.
        let features = with_forces!(py, forces, |slice| {
            let batch = FrameBatch::new(&joints.data, slice, frames).with_base_rotation(rotation_ref);
            if checked {
                hand.featurize_prechecked(batch, &options, set)
            } else {
                hand.featurize(batch, &options, set)
            }
        })
        .map_err(to_py)?;
        let out = PyDict::new(py);
        for (k, ((key, data), shape)) in FEATURE_KEYS.iter().zip(features.into_arrays()).zip(&shapes).enumerate() {
            if set.0[k] {
                out.set_item(*key, to_numpy(py, data, &self.shaped(&batch, shape))?)?;
            }
        }
        Ok(out)
    }

    /// Whole-hand tactile image for T-DEX: raw_force (N, T, 3) -> (N, 3, H, W) float32,
    /// each sensor's grid a block of pixels, channels = force axes (raw / divisor).
    fn tactile_image<'py>(&self, py: Python<'py>, raw_force: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let hand = &self.inner;
        let [h, w] = hand.image_shape();
        // Before raw_force is copied, as featurize does: a huge batch is a MemoryError that
        // names its size (issue 35: numpy's failed copy came out as "must be a numeric array").
        if let Some((frames, copy)) = self.force_input(raw_force) {
            let bytes = total_bytes(&[(copy, 8), (frames.saturating_mul(3 * h * w), 4)]);
            ensure_memory(&format!("tactile_image of {frames} frames"), bytes)?;
        }
        let forces = Forces::extract(raw_force)?;
        let batch = self.force_batch(&forces.shape())?;
        let frames = batch.frames;
        let image = with_forces!(py, forces, |slice| hand.tactile_image(slice, frames)).map_err(to_py)?;
        to_numpy(py, image, &self.shaped(&batch, &[3, h, w]))
    }

    /// Taxel graph as a PyG edge_index (2, E * batch) int64, graph g's nodes offset by
    /// g * num_taxels. kind "four" (published) or "eight"; `tip_pulp` and
    /// `thumb_fingers` add inter-sensor edges.
    #[pyo3(signature = (kind="four", self_loops=true, batch=1, tip_pulp=false, thumb_fingers=false))]
    fn edge_index<'py>(
        &self,
        py: Python<'py>,
        kind: &str,
        self_loops: bool,
        batch: usize,
        tip_pulp: bool,
        thumb_fingers: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let options = GraphOptions { kind: Neighbourhood::parse(kind).map_err(to_py)?, self_loops, tip_pulp, thumb_fingers };
        let hand = &self.inner;
        let data = py.allow_threads(|| hand.edge_index(&options, batch)).map_err(to_py)?;
        let e = data.len() / 2;
        to_numpy(py, data, &[2, e])
    }

    fn __repr__(&self) -> String {
        format!(
            "Hand(name={:?}, base={:?}, joints={}, sensors={}, taxels={})",
            self.inner.name,
            self.inner.base_link,
            self.inner.num_joints(),
            self.inner.sensors().len(),
            self.inner.num_taxels()
        )
    }
}

impl PyHand {
    fn per_taxel<'py>(
        &self,
        py: Python<'py>,
        value: impl Fn(&tactile_core::TaxelLayout, usize) -> nalgebra::Vector3<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let mut data = Vec::with_capacity(self.inner.num_taxels() * 3);
        for sensor in self.inner.sensors() {
            let layout = &self.inner.layouts()[sensor.layout];
            for k in 0..sensor.num_taxels {
                data.extend(value(layout, k).iter().map(|v| *v as f32));
            }
        }
        to_numpy(py, data, &[self.inner.num_taxels(), 3])
    }
}
