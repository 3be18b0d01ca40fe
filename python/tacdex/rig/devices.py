"""The four component interfaces of a rig. Each real adapter and each simulated component
implements one of them; code written against them cannot tell which it has.

The checks every implementation must share (shapes, NaN, joint-limit clipping, quaternion
normalisation) live here, in the public `command()`, which then calls the adapter's
`_send()`: so the simulator and the robot clip a target the same way and report the same
`HandCommand`."""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Optional

import numpy as np
import tacdex_core

from .clock import Clock
from .poses import unit_quaternion
from .states import ArmCommand, ArmState, CameraFrame, CameraIntrinsics, HandCommand, HandState, TactileFrame


class Device(ABC):
    """A component with a clock; closing twice is harmless."""

    component = "device"

    def __init__(self, clock: Clock):
        self.clock = clock
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def _close(self) -> None:
        """Release the hardware (override)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class HandDevice(Device):
    """Joint-position servos of a hand, in the driver's joint order of `hand`."""

    component = "hand"

    def __init__(self, hand: tacdex_core.Hand, clock: Clock):
        super().__init__(clock)
        self.hand = hand
        self.joint_names: list[str] = list(hand.joint_names)
        limits = np.asarray(hand.joint_limits, dtype=np.float64)
        self.lower, self.upper = limits[:, 0], limits[:, 1]

    @abstractmethod
    def read(self) -> HandState:
        """Measured positions, velocities and currents."""

    def command(self, position: Sequence[float] | np.ndarray) -> HandCommand:
        """Send joint targets (J,) rad, driver order; targets past a joint limit are clipped to it."""
        q = np.asarray(position, dtype=np.float64)
        if q.shape != (len(self.joint_names),):
            raise ValueError(f"hand command must be ({len(self.joint_names)},) joint targets in driver order "
                             f"{self.joint_names}, got shape {q.shape}")
        bad = ~np.isfinite(q)
        if bad.any():
            raise ValueError(f"hand command has non-finite targets for joints {[self.joint_names[i] for i in np.flatnonzero(bad)]}")
        q = np.clip(q, self.lower, self.upper)
        t_ns = self.clock.now_ns()
        self._send(q)
        return HandCommand(t_ns, q)

    @abstractmethod
    def _send(self, position: np.ndarray) -> None:
        """Write checked, clipped targets to the servos."""


class ArmDevice(Device):
    """An arm servoing its end-effector pose (position m + wxyz quaternion, arm base frame)."""

    component = "arm"

    @abstractmethod
    def read(self) -> ArmState:
        """Measured end-effector pose."""

    def command(self, position: Sequence[float] | np.ndarray, quaternion: Sequence[float] | np.ndarray) -> ArmCommand:
        """Servo towards a pose; call at the control rate (each call is one servo step)."""
        p = np.asarray(position, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"arm command position must be 3 finite numbers (m), got {p.tolist() if p.size < 8 else p.shape}")
        q = unit_quaternion(quaternion, "arm command quaternion")
        t_ns = self.clock.now_ns()
        self._send(p, q)
        return ArmCommand(t_ns, p, q)

    @abstractmethod
    def _send(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Send one servo step to a checked pose."""

    def stop(self) -> None:
        """Stop moving (decelerate and hold); the default is to stop sending."""


class CameraDevice(Device):
    component = "camera"
    #: the colour stream's pinhole model where the SDK reports one (recorded in the logs)
    intrinsics: Optional[CameraIntrinsics] = None

    @abstractmethod
    def read(self) -> CameraFrame:
        """The newest frame (waits for the next one where the SDK does)."""


class TactileDevice(Device):
    """Tactile sensors of the hand, in the description's sensor order."""

    component = "tactile"

    def __init__(self, hand: tacdex_core.Hand, clock: Clock):
        super().__init__(clock)
        self.hand = hand
        self.sensor_names: list[str] = list(hand.sensor_names)

    @abstractmethod
    def read(self) -> TactileFrame:
        """The newest counts of every sensor."""
