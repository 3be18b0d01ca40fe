//! Rigid transforms as an explicit rotation matrix and translation: the FK hot path
//! composes a few dozen of these per frame, and the features need R directly.
use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rot: Matrix3<f64>,
    pub trans: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        trans: Vector3::new(0.0, 0.0, 0.0),
    };

    /// URDF convention: `rpy` are fixed-axis roll (x), pitch (y), yaw (z): R = Rz Ry Rx.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
        let rot = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).into_inner();
        Pose { rot, trans: Vector3::from(xyz) }
    }

    pub fn translation(t: Vector3<f64>) -> Pose {
        Pose { rot: Matrix3::identity(), trans: t }
    }

    /// Rotation by `angle` about a unit `axis` through the origin.
    pub fn rotation(axis: &Unit<Vector3<f64>>, angle: f64) -> Pose {
        let rot = Rotation3::from_axis_angle(axis, angle).into_inner();
        Pose { rot, trans: Vector3::zeros() }
    }

    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose { rot: self.rot * other.rot, trans: self.rot * other.trans + self.trans }
    }

    #[inline]
    pub fn inverse(&self) -> Pose {
        let rt = self.rot.transpose();
        Pose { rot: rt, trans: -(rt * self.trans) }
    }

    #[inline]
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p + self.trans
    }

    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.trans);
        m
    }

    /// Row-major 4x4, the layout numpy expects.
    #[inline]
    pub fn write_row_major(&self, out: &mut [f32]) {
        for i in 0..3 {
            for j in 0..3 {
                out[i * 4 + j] = self.rot[(i, j)] as f32;
            }
            out[i * 4 + 3] = self.trans[i] as f32;
        }
        out[12..16].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    }
}
