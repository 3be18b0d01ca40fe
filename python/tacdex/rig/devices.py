"""The four component interfaces of a rig. Each real adapter and each simulated component
implements one of them; code written against them cannot tell which it has.

The checks every implementation must share (shapes, NaN, joint-limit clipping, quaternion
normalisation) live here, in the public `command()`, which then calls the adapter's
`_send()`: so the simulator and the robot clip a target the same way and report the same
`HandCommand`."""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import replace
from typing import Optional

import numpy as np
import tacdex_core

from .clock import Clock
from .errors import DeviceUnavailable, TareRefused
from ..geometry import unit_quaternion
from .states import (ArmCommand, ArmState, CameraFrame, CameraIntrinsics, HandCommand, HandState, TactileFrame,
                     TactileTare)

#: a tare reading above this on any taxel (N, the description's scale) is someone touching the pad
TARE_MAX_FORCE_N = 2.0
TARE_TIMEOUT_S = 2.0  # beyond the frames' own time (10 Hz at the slowest): a pad that stopped sending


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
    """Tactile sensors of the hand, in the description's sensor order. After `tare(frames)`
    every reading is the raw counts less each taxel's resting offset."""

    component = "tactile"

    def __init__(self, hand: tacdex_core.Hand, clock: Clock):
        super().__init__(clock)
        self.hand = hand
        self.sensor_names: list[str] = list(hand.sensor_names)
        self.wired: list[int] = list(range(len(self.sensor_names)))  # sensors that send readings
        self.taxel_slices = [slice(a, a + n) for a, n in hand.sensor_taxels]
        self.tared: Optional[TactileTare] = None

    def read(self) -> TactileFrame:
        """The newest counts of every sensor (less the tare's offset, after a tare), with the
        read's time (`TactileFrame.read_ns`)."""
        began_ns = self.clock.now_ns()
        frame = self._read()
        if not frame.read_ns:
            frame = replace(frame, read_ns=max(int(began_ns), int(frame.sensor_t_ns.max(initial=0))))
        return frame if self.tared is None else self._subtract(frame, self.tared)

    @abstractmethod
    def _read(self) -> TactileFrame:
        """The newest raw counts of every sensor, as the sensors sent them."""

    def tare(self, frames: int, max_force_n: float = TARE_MAX_FORCE_N) -> TactileTare:
        """Average `frames` readings of every wired pad with nothing touching and subtract that
        from every later reading. A reading with a taxel above `max_force_n` is refused
        (`TareRefused`, naming the pads): someone is touching it, and its press would be
        subtracted from every touch to come."""
        if frames < 1 or not max_force_n > 0:
            raise ValueError(f"tare: frames must be 1 or more and the force limit above 0 N, got {frames} frames, "
                             f"{max_force_n} N")
        total, seen = self._sum_resting_readings(frames, max_force_n)
        per_taxel = np.concatenate([np.full(s.stop - s.start, max(int(n), 1)) for s, n in zip(self.taxel_slices, seen)])
        offset = np.rint(total / per_taxel[:, None]).astype(np.int16)
        self.tared = TactileTare(frames, offset, float(max_force_n))
        return self.tared

    def _sum_resting_readings(self, frames: int, max_force_n: float) -> tuple[np.ndarray, np.ndarray]:
        """The sum of each taxel's raw readings, and how many readings each sensor gave, until
        every wired pad gave `frames`; a pad that stops sending is named, not waited for."""
        total = np.zeros((self.hand.num_taxels, 3), dtype=np.float64)
        seen = np.zeros(len(self.sensor_names), dtype=np.int64)
        limit_s = TARE_TIMEOUT_S + frames * 0.1
        deadline = time.monotonic() + limit_s
        while (seen[self.wired] < frames).any():
            readings = self._sensor_readings(self._read())
            self._refuse_touched(readings, max_force_n)
            for sensor, counts in readings:
                total[self.taxel_slices[sensor]] += counts
                seen[sensor] += 1
            if time.monotonic() > deadline:
                short = [self.sensor_names[i] for i in self.wired if seen[i] < frames]
                raise DeviceUnavailable(self.component, f"tare: pads {short} sent fewer than {frames} readings "
                                                        f"in {limit_s:g} s")
            if not readings:
                time.sleep(0.002)  # nothing new yet: the pads send about 30 readings a second
        return total, seen

    def _sensor_readings(self, frame: TactileFrame) -> list[tuple[int, np.ndarray]]:
        """(sensor, counts) of each reading in a frame: every block, where the adapter keeps
        them (a pad's successive readings, not one repeated), else each wired sensor's newest."""
        if frame.blocks:
            return [(b.sensor, b.counts) for b in frame.blocks if b.sensor in self.wired]
        return [(i, frame.counts[self.taxel_slices[i]]) for i in self.wired]

    def _refuse_touched(self, readings: list[tuple[int, np.ndarray]], max_force_n: float) -> None:
        touched = {}
        for sensor, counts in readings:
            force = float(np.linalg.norm(counts.astype(np.float64), axis=1).max()) * self._newtons_per_count(sensor)
            if force > max_force_n:
                touched[self.sensor_names[sensor]] = max(force, touched.get(self.sensor_names[sensor], 0.0))
        if touched:
            pads = ", ".join(f"{name!r} reads {force:.1f} N" for name, force in touched.items())
            raise TareRefused(f"tactile: tare refused: pad {pads} (above {max_force_n:g} N): is something touching "
                              "it? Take it off and tare again")

    def _newtons_per_count(self, sensor: int) -> float:
        """The description's scale, else its force divisor (1 / counts per newton)."""
        scale = float(self.hand.newtons_per_count[sensor] or 0.0)
        return scale if scale > 0 else 1.0 / float(self.hand.force_divisor[sensor])

    def _subtract(self, frame: TactileFrame, tare: TactileTare) -> TactileFrame:
        blocks = tuple(replace(b, counts=tare.subtract(b.counts, self.taxel_slices[b.sensor])) for b in frame.blocks)
        return replace(frame, counts=tare.subtract(frame.counts), blocks=blocks)
