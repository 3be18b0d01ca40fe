"""What components report and what they were told, each stamped on the rig's clock
(`t_ns`, integer ns). Arrays are in the real system's units and orders: joints in the
driver's order (the hand description's `joint_order`), radians; poses as position (m) and
a unit wxyz quaternion; tactile counts raw, in the description's sensor order."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class HandState:
    t_ns: int
    position: np.ndarray  # (J,) rad, driver order
    velocity: np.ndarray  # (J,) rad/s
    current_ma: np.ndarray  # (J,) motor current, mA (sim: actuator torque scaled so the limit maps to the current limit)


@dataclass(frozen=True)
class HandCommand:
    """A hand command as it was sent: targets after clipping to the joint limits."""

    t_ns: int
    position: np.ndarray  # (J,) rad, driver order


@dataclass(frozen=True)
class ArmState:
    t_ns: int
    position: np.ndarray  # (3,) m, end effector in the arm's base frame
    quaternion: np.ndarray  # (4,) wxyz, unit

    @property
    def pose7(self) -> np.ndarray:
        """(7,) xyz + wxyz: the layout of the policy's `arm_pose` and the /wrist_pose topic."""
        return np.concatenate([self.position, self.quaternion])


@dataclass(frozen=True)
class ArmCommand:
    """An end-effector target as it was sent (quaternion normalised)."""

    t_ns: int
    position: np.ndarray
    quaternion: np.ndarray


@dataclass(frozen=True)
class CameraIntrinsics:
    """A camera's pinhole model for its colour frames, as its SDK reports it (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"  # the SDK's distortion model name
    coeffs: tuple[float, ...] = ()


@dataclass(frozen=True)
class CameraFrame:
    t_ns: int  # when the frame reached the host (the rig's clock)
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: Optional[np.ndarray] = None  # (H, W) float32 metres, aligned to color, when asked for
    device_t_ns: Optional[int] = None  # the camera's own stamp (its clock, not the rig's), if it has one


@dataclass(frozen=True)
class TactileBlock:
    """One sensor's reading as its driver received it."""

    sensor: int  # index in the description's sensor order
    t_ns: int  # the driver's stamp (the rig's clock)
    counts: np.ndarray  # (taxels of the sensor, 3) int16 raw


@dataclass(frozen=True)
class TactileFrame:
    """The newest counts of every sensor. `t_ns` is the oldest wired sensor's newest block
    (the frame is as fresh as its stalest pad); a sensor that has sent nothing yet has zero
    counts and `sensor_t_ns` 0."""

    t_ns: int
    counts: np.ndarray  # (T, 3) int16 raw counts, sensors' taxels in description order
    sensor_t_ns: np.ndarray  # (S,) int64 stamp of each sensor's newest block
    # every block received since the previous read, in arrival order (the PaXini pads send
    # about 30 a second, a 10 Hz loop reads a third of them: the log keeps them all); () where
    # the adapter has only the newest (the simulator)
    blocks: tuple[TactileBlock, ...] = ()
    # when the read took its blocks (the rig's clock as it began, or the newest block's stamp
    # where later; `TactileDevice.read` sets it): the frame holds each sensor's newest block
    # stamped at or before it, which is how the episode log's reader finds what the policy
    # had (/tactile_read); 0 where unknown
    read_ns: int = 0


@dataclass(frozen=True)
class TactileTare:
    """A tare: each taxel's resting reading with nothing touching, the mean of `frames`
    readings per pad, subtracted from every later reading (`TactileDevice.read`)."""

    frames: int  # readings averaged per pad
    offset: np.ndarray  # (T, 3) int16 raw counts, description order (0 where a pad is not wired)
    max_force_n: float  # a tare reading above this, on any taxel, was refused as a touch

    def subtract(self, counts: np.ndarray, taxels: slice = slice(None)) -> np.ndarray:
        """Raw counts less the offset of `taxels`, saturated to int16 as the sensor's own range."""
        shifted = counts.astype(np.int32) - self.offset[taxels].astype(np.int32)
        return np.clip(shifted, -32768, 32767).astype(np.int16)

    def as_json(self, sensor_names: list[str], sensor_taxels: list[tuple[int, int]]) -> str:
        """The episode log's record of what was subtracted: counts per pad, per taxel, per axis."""
        import json

        offsets = {name: self.offset[a:a + n].tolist() for name, (a, n) in zip(sensor_names, sensor_taxels)}
        return json.dumps({"frames": self.frames, "max_force_n": self.max_force_n, "unit": "raw counts",
                           "offset": offsets})


@dataclass(frozen=True)
class RigObservation:
    """One reading of every component a rig has (None where it has none)."""

    hand: HandState
    arm: Optional[ArmState] = None
    camera: Optional[CameraFrame] = None
    tactile: Optional[TactileFrame] = None
    t_ns: int = field(default=0)  # when the reading began
