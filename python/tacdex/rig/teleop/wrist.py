"""Where the wrist (the arm's end effector) goes during teleoperation. A `WristSource` is
anchored at the arm's pose when teleoperation begins, then gives a target per step, in
the arm's base frame (position m, wxyz quaternion), like `ArmDevice.command` takes:

- `HoldWrist`: stays at the anchor (hand-only teleoperation, or no arm);
- `TrackedWrist`: the tracked hand's wrist motion since the start, applied to the arm's
  start pose: translation scaled by `translation_scale`, both turned into the arm's base
  frame by `base_from_tracker` (the tracker's axes in the arm base frame);
- `SpaceMouseWrist`: a 3Dconnexion SpaceMouse as a velocity input, through pyspacemouse
  (imported only when opened; `sdk=` takes a stand-in such as `teleop.fakes.FakePySpaceMouse`)."""
from __future__ import annotations

from abc import ABC, abstractmethod
from types import ModuleType
from typing import Optional

import numpy as np

from ..clock import Clock
from ..errors import DeviceUnavailable
from ...geometry import matrix_to_quaternion, quat_to_matrix, rotvec_to_quat, unit_quaternion
from ..sdk import import_sdk
from .keypoints import HandKeypoints


class WristSource(ABC):
    def begin(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Anchor at the arm's present pose."""
        self.position = np.asarray(position, dtype=np.float64).copy()
        self.quaternion = unit_quaternion(quaternion, "wrist quaternion")

    @abstractmethod
    def target(self, keypoints: HandKeypoints) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quaternion (4,)) for this step."""

    def close(self) -> None:
        """Release the input device (override)."""


class HoldWrist(WristSource):
    def target(self, keypoints: HandKeypoints) -> tuple[np.ndarray, np.ndarray]:
        return self.position.copy(), self.quaternion.copy()


class TrackedWrist(WristSource):
    def __init__(self, base_from_tracker: Optional[np.ndarray] = None, translation_scale: float = 1.0):
        self.base_from_tracker = np.eye(3) if base_from_tracker is None else np.asarray(base_from_tracker, np.float64)
        if self.base_from_tracker.shape != (3, 3) or not np.allclose(self.base_from_tracker @ self.base_from_tracker.T,
                                                                     np.eye(3), atol=1e-6):
            raise ValueError("base_from_tracker must be a 3x3 rotation matrix")
        self.translation_scale = float(translation_scale)
        self._tracker_start: Optional[tuple[np.ndarray, np.ndarray]] = None

    def begin(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        super().begin(position, quaternion)
        self._tracker_start = None  # the first keypoints after begin() are the hand's start

    def target(self, keypoints: HandKeypoints) -> tuple[np.ndarray, np.ndarray]:
        if keypoints.wrist_position is None:
            raise DeviceUnavailable("keypoints", "tracked-wrist teleoperation needs keypoints with the wrist's pose "
                                                 "(a tracker's frame); this source gives wrist-frame points only")
        r_now = quat_to_matrix(keypoints.wrist_quaternion)
        if self._tracker_start is None:
            self._tracker_start = (keypoints.wrist_position.copy(), r_now)
        p0, r0 = self._tracker_start
        b = self.base_from_tracker
        position = self.position + self.translation_scale * b @ (keypoints.wrist_position - p0)
        turn = b @ (r_now @ r0.T) @ b.T  # the hand's turn since the start, in the arm base frame
        return position, matrix_to_quaternion(turn @ quat_to_matrix(self.quaternion))


class SpaceMouseWrist(WristSource):
    """Push to move, twist to turn: each axis (pyspacemouse reports -1..1) times the speed,
    integrated over the time since the last step. Readings within `deadband` of rest are
    0, so a SpaceMouse left alone does not drift. Axes are pyspacemouse's right-handed
    Z-up convention, taken as the arm base frame's axes."""

    def __init__(self, clock: Clock, linear_speed_m_s: float = 0.10, angular_speed_rad_s: float = 0.8,
                 deadband: float = 0.05, sdk: Optional[ModuleType] = None):
        mouse = sdk or import_sdk("spacemouse", "pyspacemouse", "pip install pyspacemouse (and the hidapi library)")
        try:
            self.device = mouse.open(axis_convention=mouse.AxisConvention.HID_Z_UP)
        except (RuntimeError, OSError) as e:  # pyspacemouse raises RuntimeError when none is plugged in
            raise DeviceUnavailable("spacemouse", f"cannot open a SpaceMouse: {e}") from e
        self.clock = clock
        self.linear_speed = linear_speed_m_s
        self.angular_speed = angular_speed_rad_s
        self.deadband = deadband
        self._last_ns: Optional[int] = None

    def begin(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        super().begin(position, quaternion)
        self._last_ns = None

    def _axes(self, values) -> np.ndarray:
        v = np.clip(np.asarray(values, dtype=np.float64), -1.0, 1.0)
        return np.where(np.abs(v) < self.deadband, 0.0, v)

    def target(self, keypoints: HandKeypoints) -> tuple[np.ndarray, np.ndarray]:
        state = self.device.read()
        now = self.clock.now_ns()
        dt = 0.0 if self._last_ns is None else (now - self._last_ns) / 1e9
        self._last_ns = now
        self.position = self.position + self.linear_speed * dt * self._axes([state.x, state.y, state.z])
        turn = rotvec_to_quat(self.angular_speed * dt * self._axes([state.roll, state.pitch, state.yaw]))
        self.quaternion = matrix_to_quaternion(quat_to_matrix(turn) @ quat_to_matrix(self.quaternion))
        return self.position.copy(), self.quaternion.copy()

    def close(self) -> None:
        self.device.close()
