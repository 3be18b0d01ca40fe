"""`SimRig`: the rig interface on the MuJoCo hand (`tacdex.sim.env.HandSim`), optionally in a
task's scene (`tacdex.sim.tasks`). The arm is the simulator's wrist target (the palm_lower
frame in the world), the camera its renderer, the tactile sensors its taxel model; all
report in the real adapters' units and orders.

Time is the simulator's: `SimClock.sleep_until(t)` steps physics up to `t`, so a loop that
paces itself with `rig.clock` runs as fast as the machine allows and gives the same result
every time (or, with `realtime=True`, also waits for the wall clock, for a person in the
loop). Stamps are offset to start at the host's monotonic time, like a real rig's."""
from __future__ import annotations

import math
import time

import numpy as np

import tacdex

from .clock import Clock
from .configs import DynamixelHandConfig, SimCameraConfig, SimRigConfig, SimTactileConfig
from .devices import ArmDevice, CameraDevice, HandDevice, TactileDevice
from .rig import Rig
from .states import ArmState, CameraFrame, HandState, TactileFrame


class SimClock:
    """Simulated time in ns; never decreases, across resets of the simulation too. With
    `charge_compute`, the host's time since the last wait is added (the loop's computing
    takes time on the rig's clock, as on the robot), and the next wait simulates it."""

    def __init__(self, sim, realtime: bool = False, charge_compute: bool = False):
        self.sim = sim
        self.realtime = realtime
        self.charge_compute = charge_compute
        self._base_ns = time.monotonic_ns()
        self._wall_at_base = self._base_ns
        self._wall_mark = self._base_ns  # host time when the last wait ended

    def _simulated_ns(self) -> int:
        return self._base_ns + int(round(self.sim.data.time * 1e9))

    def now_ns(self) -> int:
        if self.charge_compute:
            return self._simulated_ns() + time.monotonic_ns() - self._wall_mark
        return self._simulated_ns()

    def sleep_until(self, t_ns: int) -> None:
        dt_ns = self.sim.control_dt * 1e9
        target = max(t_ns, self.now_ns())  # the computing since the last wait is simulated too
        steps = math.ceil((target - self._simulated_ns()) / dt_ns - 1e-9)
        if steps > 0:
            self.sim.step(steps)
        if self.realtime:
            wait = self._wall_at_base + (self._simulated_ns() - self._base_ns) - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)
        self._wall_mark = time.monotonic_ns()

    def before_reset(self) -> None:
        """Called before the simulation's time goes back to 0: keep the clock where it is."""
        self._base_ns = self.now_ns()
        self._wall_at_base = self._wall_mark = time.monotonic_ns()

    def __repr__(self) -> str:
        return f"SimClock(realtime={self.realtime}, charge_compute={self.charge_compute})"


class SimHand(HandDevice):
    def __init__(self, sim, hand, clock: Clock):
        super().__init__(hand, clock)
        if list(sim.joint_names) != self.joint_names:
            raise ValueError(f"the simulator's joints {sim.joint_names} are not the description's {self.joint_names}")
        self.sim = sim
        # The real servos' current saturates at the current limit; the simulated servo's torque
        # saturates at its force range. Scale one onto the other so both read in mA.
        self._ma_per_nm = DynamixelHandConfig(port="").current_limit_ma / sim.model.actuator_forcerange[sim.actuators, 1]

    def read(self) -> HandState:
        torque = self.sim.data.actuator_force[self.sim.actuators]
        return HandState(self.clock.now_ns(), self.sim.joints(), self.sim.joint_velocities(), torque * self._ma_per_nm)

    def _send(self, position: np.ndarray) -> None:
        self.sim.set_joint_targets(position)


class SimArm(ArmDevice):
    def __init__(self, sim, clock: Clock):
        super().__init__(clock)
        self.sim = sim

    def read(self) -> ArmState:
        pos, quat = self.sim.wrist_pose()
        return ArmState(self.clock.now_ns(), pos, quat if quat[0] >= 0 else -quat)

    def _send(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        self.sim.set_wrist(position, quaternion)

    def stop(self) -> None:
        pos, quat = self.sim.wrist_pose()
        self.sim.set_wrist(pos, quat)  # hold where it is


class SimCamera(CameraDevice):
    def __init__(self, sim, clock: Clock, config: SimCameraConfig = SimCameraConfig()):
        super().__init__(clock)
        self.sim = sim
        self.config = config

    def read(self) -> CameraFrame:
        from tacdex.sim.model import DEFAULT_CAMERA

        image = self.sim.render(self.config.camera or DEFAULT_CAMERA, self.config.width or None, self.config.height or None)
        return CameraFrame(self.clock.now_ns(), image)


class SimTactile(TactileDevice):
    def __init__(self, sim, hand, clock: Clock, config: SimTactileConfig = SimTactileConfig()):
        super().__init__(hand, clock)
        self.sim = sim
        self.config = config

    def _read(self) -> TactileFrame:
        t_ns = self.clock.now_ns()
        counts = self.sim.tactile(noise=self.config.noise)
        return TactileFrame(t_ns, counts, np.full(len(self.sensor_names), t_ns, dtype=np.int64))


class SimRig(Rig):
    """All four components on one simulated hand. `task` (a name or a `Task`) sets the scene;
    `begin_episode(seed)` resets it. `arm`/`camera`/`tactile`=False leave a component out."""

    components_share_state = True  # one MjData behind all four

    def __init__(self, config: SimRigConfig = SimRigConfig(), *, arm: bool = True, camera: bool | SimCameraConfig = True,
                 tactile: bool | SimTactileConfig = True, description=None):
        from tacdex.sim.env import HandSim
        from tacdex.sim.tasks import TaskEnv, make_task

        self.config = config
        self.env = None
        if config.task:
            self.env = TaskEnv(make_task(config.task), image=False, taxels=bool(tactile))
            self.sim = self.env.sim
        else:
            self.sim = HandSim(taxels=bool(tactile), seed=config.seed)
        hand_model = tacdex.load_hand(self.sim.config.hand)
        clock = SimClock(self.sim, realtime=config.realtime, charge_compute=config.charge_compute)
        camera_config = camera if isinstance(camera, SimCameraConfig) else SimCameraConfig()
        tactile_config = tactile if isinstance(tactile, SimTactileConfig) else SimTactileConfig()
        super().__init__(
            SimHand(self.sim, hand_model, clock), clock,
            arm=SimArm(self.sim, clock) if arm else None,
            camera=SimCamera(self.sim, clock, camera_config) if camera and config.image else None,
            tactile=SimTactile(self.sim, hand_model, clock, tactile_config) if tactile else None,
            description=description)
        self.begin_episode(config.seed)

    def begin_episode(self, seed: int | None = None) -> None:
        seed = self.config.seed if seed is None else seed
        self.clock.before_reset()
        if self.env is not None:
            self.env.reset(seed)
        else:
            self.sim.reset(seed=seed)

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.sim.close()
