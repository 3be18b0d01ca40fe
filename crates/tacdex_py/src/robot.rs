//! `tacdex_core.Robot`: a URDF's kinematic tree and batched forward kinematics.
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use tactile_core::{Pose, Robot, Shape};

use crate::arrays::{array_layout, f64_input, to_numpy};
use crate::errors::{ensure_memory, to_py, value_error};

#[pyclass(name = "Robot", module = "tacdex_core", frozen)]
pub struct PyRobot {
    inner: Arc<Robot>,
}

impl PyRobot {
    pub(crate) fn new(robot: Robot) -> Self {
        PyRobot { inner: Arc::new(robot) }
    }
}

#[pymethods]
impl PyRobot {
    /// Load a URDF file. Meshes are never opened, so missing meshes and `package://`
    /// paths are fine.
    #[staticmethod]
    fn from_urdf(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let robot = py.allow_threads(|| Robot::from_urdf_path(&path)).map_err(to_py)?;
        Ok(PyRobot { inner: Arc::new(robot) })
    }

    /// Parse URDF text.
    #[staticmethod]
    fn from_urdf_string(text: &str) -> PyResult<Self> {
        Ok(PyRobot { inner: Arc::new(Robot::from_urdf_str(text).map_err(to_py)?) })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }

    /// Actuated joints in URDF order (mimic joints follow their leader and are not listed).
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.inner.joint_names().into_iter().map(String::from).collect()
    }

    #[getter]
    fn link_names(&self) -> Vec<String> {
        self.inner.link_names().to_vec()
    }

    /// The parent link of each link (`link_names` order), None for the root.
    #[getter]
    fn link_parents(&self) -> Vec<Option<String>> {
        let names = self.inner.link_names();
        self.inner.link_parents().into_iter().map(|p| p.map(|i| names[i].clone())).collect()
    }

    /// Every link's URDF `<visual>` elements as dicts {link, shape ("box", "cylinder",
    /// "capsule", "sphere", "mesh"), size, origin (4, 4) float64 in the link frame,
    /// filename (meshes only)}. size: box [x, y, z]; cylinder and capsule [radius, length]
    /// along local z; sphere [radius]; mesh its scale [x, y, z]. Values as the file gives
    /// them (not checked: they play no part in FK).
    #[getter]
    fn link_visuals<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let names = self.inner.link_names();
        self.inner
            .visuals()
            .iter()
            .map(|v| {
                let d = PyDict::new(py);
                d.set_item("link", &names[v.link])?;
                let (shape, size): (&str, Vec<f64>) = match &v.shape {
                    Shape::Box { size } => ("box", size.to_vec()),
                    Shape::Cylinder { radius, length } => ("cylinder", vec![*radius, *length]),
                    Shape::Capsule { radius, length } => ("capsule", vec![*radius, *length]),
                    Shape::Sphere { radius } => ("sphere", vec![*radius]),
                    Shape::Mesh { filename, scale } => {
                        d.set_item("filename", filename)?;
                        ("mesh", scale.to_vec())
                    }
                };
                d.set_item("shape", shape)?;
                d.set_item("size", size)?;
                let m = v.origin.to_matrix();
                let data: Vec<f64> = (0..16).map(|i| m[(i / 4, i % 4)]).collect();
                d.set_item("origin", to_numpy(py, data, &[4, 4])?)?;
                Ok(d)
            })
            .collect()
    }

    #[getter]
    fn root_link(&self) -> String {
        self.inner.root_link().to_string()
    }

    #[getter]
    fn num_dof(&self) -> usize {
        self.inner.num_dof()
    }

    /// (lower, upper) per actuated joint; continuous joints are unbounded.
    #[getter]
    fn joint_limits(&self) -> Vec<(f64, f64)> {
        self.inner.joint_limits()
    }

    /// Poses of every link (in `link_names` order) relative to `base` (the root link by
    /// default): q (N, ndof) -> (N, L, 4, 4) float64, or (ndof,) -> (L, 4, 4).
    #[pyo3(signature = (q, base=None))]
    fn link_poses<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        base: Option<&str>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let dof = self.inner.num_dof();
        let links = self.inner.link_names().len();
        // Before q is copied: a huge batch is a MemoryError, not an abort.
        if let Some((shape, _)) = array_layout(q) {
            let frames = if shape.len() == 2 { shape[0] } else { 1 };
            let bytes = tactile_core::alloc::bytes_of(&[frames, dof.max(1), 8], 1)
                .zip(tactile_core::alloc::bytes_of(&[frames, links, 16], 8))
                .and_then(|(a, b)| a.checked_add(b));
            ensure_memory(&format!("link_poses of {frames} frames x {links} links"), bytes)?;
        }
        let input = f64_input(q, "q")?;
        let (frames, single) = match input.shape.as_slice() {
            [d] if *d == dof => (1, true),
            [n, d] if *d == dof => (*n, false),
            other => {
                return Err(value_error(format!("q must have shape (N, {dof}) or ({dof},), got {other:?}")))
            }
        };
        if let Some(i) = input.data.iter().position(|v| !v.is_finite()) {
            return Err(value_error(format!("q contains a non-finite value (NaN or inf) at index {i}")));
        }
        let base = match base {
            Some(name) => self.inner.link_id(name).map_err(to_py)?,
            None => self.inner.link_id(self.inner.root_link()).map_err(to_py)?,
        };
        let robot = self.inner.clone();
        let data = py.allow_threads(move || {
            let program = robot.program(base, None);
            let slots: Vec<usize> = (0..links).map(|l| program.slot(l).expect("all links reached")).collect();
            let mut out = tactile_core::alloc::zeroed::<f64>(&format!("link_poses of {frames} frames"), frames * links * 16)?;
            // Blocks of frames over the thread pool, one pose scratch per worker.
            const BLOCK: usize = 64;
            out.par_chunks_mut(BLOCK * links * 16).enumerate().for_each_init(
                || vec![Pose::IDENTITY; program.num_slots()],
                |poses, (b, block)| {
                    for (i, frame) in block.chunks_mut(links * 16).enumerate() {
                        let f = b * BLOCK + i;
                        program.run(&input.data[f * dof..(f + 1) * dof], poses);
                        for (l, &slot) in slots.iter().enumerate() {
                            let m = poses[slot].to_matrix();
                            for r in 0..4 {
                                for c in 0..4 {
                                    frame[l * 16 + r * 4 + c] = m[(r, c)];
                                }
                            }
                        }
                    }
                },
            );
            Ok::<_, tactile_core::TactileError>(out)
        }).map_err(to_py)?;
        let shape: Vec<usize> = if single { vec![links, 4, 4] } else { vec![frames, links, 4, 4] };
        to_numpy(py, data, &shape)
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot(name={:?}, links={}, dof={}, root={:?})",
            self.inner.name,
            self.inner.link_names().len(),
            self.inner.num_dof(),
            self.inner.root_link()
        )
    }
}
