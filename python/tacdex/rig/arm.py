"""Arms that servo the end effector, each over the SDK its users already have:

- `UrRtdeArm`: Universal Robots through ur-rtde (`RTDEControlInterface.servoL` with the
  pose as xyz + rotation vector, `RTDEReceiveInterface.getActualTCPPose`);
- `XArm`: UFactory xArm / Lite 6 through xarm-python-sdk (servo mode 1,
  `set_servo_cartesian` in mm + roll/pitch/yaw, `get_position`).

Poses cross this boundary in the rig's convention (m, unit wxyz quaternion, the tool frame
the arm's controller is set up with, in its base frame) and are converted here.

The paper's JAKA arm: its SDK (`jkrc`, from JAKA's site, not PyPI) has the same shape:
`RC(ip)`, `login()`, `enable_robot()`, `servo_move_enable(True)`, `servo_p(pose, move_mode)`
with mm + rotation angles, `get_tcp_position()`. A `JakaArm` goes here as one more
`ArmDevice` (`read()`, `_send()`, `stop()`, `_close()`) with a fake in
`tacdex.rig.fakes`; until it is written, a description that names `adapter = "jaka"`
opens with an error that says so (docs/rig.md)."""
from __future__ import annotations

from types import ModuleType
from typing import Optional

import numpy as np

from .clock import MONOTONIC, Clock
from .configs import UrRtdeArmConfig, XArmConfig
from .devices import ArmDevice
from .errors import CommunicationError, DeviceUnavailable
from ..geometry import quat_to_rotvec, quat_to_rpy, rotvec_to_quat, rpy_to_quat
from .sdk import import_sdk
from .states import ArmState


class UrRtdeArm(ArmDevice):
    def __init__(self, config: UrRtdeArmConfig, clock: Clock = MONOTONIC, *,
                 control_sdk: Optional[ModuleType] = None, receive_sdk: Optional[ModuleType] = None,
                 read_only: bool = False):
        """`read_only` (a dry run): the receive interface alone; the control interface, which
        uploads a control script to the controller, is never made."""
        super().__init__(clock)
        control = None if read_only else control_sdk or import_sdk("arm", "rtde_control", "pip install ur-rtde")
        receive = receive_sdk or import_sdk("arm", "rtde_receive", "pip install ur-rtde")
        self.config = config
        self._control = None
        try:
            self._receive = receive.RTDEReceiveInterface(config.port)
            if control is not None:
                self._control = control.RTDEControlInterface(config.port)
        except RuntimeError as e:  # ur-rtde raises RuntimeError for an unreachable controller
            raise DeviceUnavailable("arm", f"cannot connect to the UR controller at {config.port}: {e} "
                                           "(network, remote control mode, no other RTDE client?)") from e

    def read(self) -> ArmState:
        if not self._receive.isConnected():
            raise DeviceUnavailable("arm", f"UR controller at {self.config.port} disconnected")
        t_ns = self.clock.now_ns()
        pose = np.asarray(self._receive.getActualTCPPose(), dtype=np.float64)
        return ArmState(t_ns, pose[:3], rotvec_to_quat(pose[3:]))

    def _send(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        if self._control is None:
            raise CommunicationError("arm", f"the UR arm at {self.config.port} was opened read-only (a dry run)")
        c = self.config
        pose = [*position.tolist(), *quat_to_rotvec(quaternion).tolist()]
        if not self._control.servoL(pose, c.speed, c.acceleration, 1.0 / c.control_hz, c.lookahead_time, c.gain):
            raise CommunicationError("arm", f"UR controller at {self.config.port} refused servoL (protective stop, "
                                            "emergency stop or the control script stopped)")

    def stop(self) -> None:
        if self._control is not None:
            self._control.servoStop()

    def _close(self) -> None:
        try:
            if self._control is not None:
                try:
                    self._control.servoStop()
                    self._control.stopScript()
                finally:
                    self._control.disconnect()
        finally:
            self._receive.disconnect()


class XArm(ArmDevice):
    SERVO_MODE = 1
    READY_STATE = 0
    STOP_STATE = 4

    def __init__(self, config: XArmConfig, clock: Clock = MONOTONIC, *, sdk: Optional[ModuleType] = None,
                 read_only: bool = False):
        """`read_only` (a dry run): connected and read; no motion enable, servo mode or state change."""
        super().__init__(clock)
        wrapper = sdk or import_sdk("arm", "xarm.wrapper", "pip install xarm-python-sdk")
        self.config = config
        self.read_only = read_only
        self._arm = wrapper.XArmAPI(config.port, is_radian=True)
        if not self._arm.connected:
            raise DeviceUnavailable("arm", f"cannot connect to the xArm at {config.port}")
        if read_only:
            return
        self._arm.clean_error()
        self._arm.motion_enable(enable=True)
        self._check(self._arm.set_mode(self.SERVO_MODE), "set_mode(1) (servo mode)")
        self._check(self._arm.set_state(self.READY_STATE), "set_state(0) (ready)")

    def _check(self, code: int, what: str) -> None:
        if code != 0:
            raise CommunicationError("arm", f"xArm at {self.config.port}: {what} returned code {code} "
                                            f"(error_code {getattr(self._arm, 'error_code', '?')})")

    def read(self) -> ArmState:
        if not self._arm.connected:
            raise DeviceUnavailable("arm", f"xArm at {self.config.port} disconnected")
        t_ns = self.clock.now_ns()
        code, pose = self._arm.get_position(is_radian=True)
        self._check(code, "get_position")
        pose = np.asarray(pose, dtype=np.float64)
        return ArmState(t_ns, pose[:3] / 1000.0, rpy_to_quat(pose[3:6]))

    def _send(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        if self.read_only:
            raise CommunicationError("arm", f"the xArm at {self.config.port} was opened read-only (a dry run)")
        pose = [*(position * 1000.0).tolist(), *quat_to_rpy(quaternion).tolist()]
        self._check(self._arm.set_servo_cartesian(pose, speed=self.config.speed, mvacc=self.config.acceleration,
                                                  is_radian=True), "set_servo_cartesian")

    def stop(self) -> None:
        if not self.read_only:
            self._arm.set_state(self.STOP_STATE)

    def _close(self) -> None:
        try:
            self.stop()
        finally:
            self._arm.disconnect()
