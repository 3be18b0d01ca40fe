"""Conversions between the rig's pose convention (position m + unit wxyz quaternion) and the
ones arm SDKs speak: rotation vectors (UR, JAKA) and roll/pitch/yaw (xArm: fixed axes X, Y,
Z, i.e. R = Rz(yaw) Ry(pitch) Rx(roll)). numpy only, so every adapter and its fake agree."""
from __future__ import annotations

import numpy as np


def unit_quaternion(q, what: str = "quaternion") -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{what} must be 4 finite numbers (w, x, y, z), got {q.shape if q.ndim else q}")
    n = np.linalg.norm(q)
    if n < 1e-9:
        raise ValueError(f"{what} {q.tolist()} has zero length")
    q = q / n
    return q if q[0] >= 0 else -q  # one sign for each rotation, so equal poses compare equal


def quat_to_rotvec(q) -> np.ndarray:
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


def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = unit_quaternion(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_to_rpy(q) -> np.ndarray:
    """Through the rotation matrix, so that at pitch = +-90 deg (where roll and yaw turn about
    one axis) the split is still a valid one: roll 0, the whole turn in yaw."""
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
