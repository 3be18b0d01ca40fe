"""Rotations, in one place: unit quaternions, rotation matrices, rotation vectors and
roll/pitch/yaw. numpy only, imported by every layer (the simulator's tasks and scripted
play, the policy's net-force input, the rig's arm adapters, safety layer and teleop).

Conventions, everywhere in tacdex: a quaternion is **wxyz** (scalar first), as MuJoCo,
the logs (`arm_pose`, /action) and the policy's observations and actions have it; a
rotation matrix R maps a vector of the rotated frame to the reference frame (v_ref = R v);
roll/pitch/yaw are fixed axes X, Y, Z, i.e. R = Rz(yaw) Ry(pitch) Rx(roll) (xArm's).

`quat_mul` and `quat_rotate` compute exactly what MuJoCo's `mju_mulQuat` and
`mju_rotVecQuat` compute (the same operations in the same order: the same bits), so the
simulator's tasks need not call MuJoCo for them.
"""
from __future__ import annotations

import numpy as np


def unit_quaternion(q, what: str = "quaternion") -> np.ndarray:
    """q (4,) as a unit wxyz quaternion with w >= 0 (one sign for each rotation, so that equal
    poses compare equal); a ValueError naming `what` for a wrong shape, a non-finite value or
    zero length."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{what} must be 4 finite numbers (w, x, y, z), got {q.shape if q.ndim else q}")
    n = np.linalg.norm(q)
    if n < 1e-9:
        raise ValueError(f"{what} {q.tolist()} has zero length")
    q = q / n
    return q if q[0] >= 0 else -q


def rotation_matrix(q) -> np.ndarray:
    """(..., 4) wxyz quaternions, taken as unit (not normalised here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def quat_to_matrix(q) -> np.ndarray:
    """One quaternion (4,) (normalised and checked by `unit_quaternion`) -> (3, 3)."""
    return rotation_matrix(unit_quaternion(q))


def quat_matrices(q) -> np.ndarray:
    """(N, 4) wxyz quaternions (each normalised here) -> (N, 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    return rotation_matrix(q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12))


def matrix_to_quaternion(r) -> np.ndarray:
    """A rotation matrix as a unit wxyz quaternion (Shepperd's method: the largest of the
    four squared components first, so no branch divides by a small number)."""
    r = np.asarray(r, dtype=np.float64)
    t = np.trace(r)
    k = int(np.argmax([t, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    return unit_quaternion(q)


def quat_mul(a, b) -> np.ndarray:
    """The Hamilton product a * b of two wxyz quaternions (4,) (the rotation b, then a)."""
    w1, x1, y1, z1 = np.asarray(a, dtype=np.float64)
    w2, x2, y2, z2 = np.asarray(b, dtype=np.float64)
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_rotate(q, v) -> np.ndarray:
    """The vector v (3,) rotated by the unit quaternion q (4,): v + 2 q_xyz x (w v + q_xyz x v)."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if w == 1 and x == 0 and y == 0 and z == 0:
        return v.copy()
    t = [w * v[0] + y * v[2] - z * v[1], w * v[1] + z * v[0] - x * v[2], w * v[2] + x * v[1] - y * v[0]]
    return np.array([v[0] + 2 * (y * t[2] - z * t[1]), v[1] + 2 * (z * t[0] - x * t[2]), v[2] + 2 * (x * t[1] - y * t[0])])


def quat_yaw(yaw) -> np.ndarray:
    """The turn by `yaw` rad about +z: (4,) for a number, (N, 4) for N angles."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), zero, zero, np.sin(yaw / 2)], axis=-1)


def quat_axis_angle(axis, angle: float) -> np.ndarray:
    """The turn by `angle` rad about `axis` (3,) (normalised here)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def quat_to_rotvec(q) -> np.ndarray:
    """The rotation vector (axis times angle, rad) of q (UR's and JAKA's pose convention)."""
    w, x, y, z = unit_quaternion(q)
    s = np.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, w)
    return np.array([x, y, z]) / s * angle


def rotvec_to_quat(r) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    angle = np.linalg.norm(r)
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = r / angle
    return unit_quaternion(np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))


def quat_to_rpy(q) -> np.ndarray:
    """Roll, pitch, yaw (fixed X, Y, Z). Through the rotation matrix, so that at pitch = +-90
    deg (where roll and yaw turn about one axis) the split is still a valid one: roll 0, the
    whole turn in yaw."""
    r = quat_to_matrix(q)
    pitch = np.arcsin(np.clip(-r[2, 0], -1.0, 1.0))
    if np.hypot(r[2, 1], r[2, 2]) > 1e-9:
        return np.array([np.arctan2(r[2, 1], r[2, 2]), pitch, np.arctan2(r[1, 0], r[0, 0])])
    return np.array([0.0, pitch, np.arctan2(-r[0, 1], r[1, 1])])


def rpy_to_quat(rpy) -> np.ndarray:
    roll, pitch, yaw = np.asarray(rpy, dtype=np.float64) / 2
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return unit_quaternion([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def quat_angle(a, b) -> float:
    """The angle (rad, 0..pi) of the rotation that takes orientation a to orientation b."""
    d = abs(float(np.dot(unit_quaternion(a), unit_quaternion(b))))
    return 2.0 * float(np.arccos(min(1.0, d)))


def quat_toward(a, b, max_angle: float) -> np.ndarray:
    """Orientation b, or the one `max_angle` rad from a on the shortest way to b when b is
    farther (spherical interpolation)."""
    a, b = unit_quaternion(a), unit_quaternion(b)
    if np.dot(a, b) < 0:
        b = -b
    angle = quat_angle(a, b)
    if angle <= max_angle:
        return unit_quaternion(b)
    t, half = max_angle / angle, angle / 2
    return unit_quaternion((np.sin((1 - t) * half) * a + np.sin(t * half) * b) / np.sin(half))
