"""Typed settings of each adapter: what a rig description's component table parses into
(`tacdex.rig.description`). Pure dataclasses, so reading a description needs no vendor SDK.

Every field is a key of the component's TOML table; `adapter` picks the class and `port`
says where the component is (a serial path, a host, a camera serial, a log file)."""
from __future__ import annotations

import math
from dataclasses import dataclass

#: Goal Current (address 102) is a signed 2-byte register
GOAL_CURRENT_MAX = 32767


@dataclass(frozen=True)
class DynamixelHandConfig:
    """The LEAP hand on a U2D2 (dynamixel-sdk, Protocol 2.0). The defaults are LEAP_Hand_API's:
    4 Mbaud, current-based position mode, P 600 / I 0 / D 200 with the three side-to-side
    (MCP abduction) joints at 0.75 of that, and a current limit of 350 (the LEAP hand lite's;
    550 for the full hand's motors)."""

    port: str
    baud: int = 4_000_000
    ids: tuple[int, ...] = ()  # servo id of each driver joint; empty: 0..J-1 (LEAP: id = driver index)
    kp: int = 600
    ki: int = 0
    kd: int = 200
    side_joint_ids: tuple[int, ...] = (0, 4, 8)
    side_gain_scale: float = 0.75
    current_limit: int = 350  # Goal Current register units
    current_ma_per_unit: float = 0.0  # 0: the servos' own control table's unit (X330: 1.0 mA, e-Manual)
    zero_offset_rad: float = math.pi  # LEAP: 3.14 rad is the flat hand, the URDF's zero
    retries: int = 1  # extra tries of a damaged read before it is an error
    timeout_ms: float = 0.0  # wait for an answer this long; 0: dynamixel-sdk's estimate (about 34 ms + transfer)
    # False: closing leaves the torque on, each servo holding its last goal (the safe stop's
    # measured position), so a grasped object is not dropped; release with `tacdex release-hand`.
    # True: the hand goes limp at close, as LEAP_Hand_API's exit handler does
    torque_off_on_close: bool = False

    def __post_init__(self):
        # TOML reads nan and inf as numbers: a NaN unit would report every current as NaN
        if not (math.isfinite(self.current_ma_per_unit) and self.current_ma_per_unit >= 0):
            raise ValueError("current_ma_per_unit must be finite and 0 or more (0: the servos' own unit), "
                             f"got {self.current_ma_per_unit}")
        if not 1 <= self.current_limit <= GOAL_CURRENT_MAX:
            raise ValueError(f"current_limit must be a Goal Current from 1 to {GOAL_CURRENT_MAX} (register units; "
                             f"the servo's own Current Limit caps it), got {self.current_limit}")

    @property
    def current_limit_ma(self) -> float:
        """The current limit in mA, for the LEAP hand's XC330 servos unless a unit is set."""
        return self.current_limit * (self.current_ma_per_unit or 1.0)


@dataclass(frozen=True)
class UrRtdeArmConfig:
    """A Universal Robots arm through ur-rtde's servoL (port = the robot's IP)."""

    port: str
    control_hz: float = 10.0  # the rate command() is called at: servoL's blocking time
    speed: float = 0.25  # m/s (servoL ignores it today; kept for the API)
    acceleration: float = 0.5  # m/s^2
    lookahead_time: float = 0.1  # s, 0.03..0.2: smooths the trajectory
    gain: float = 300.0  # 100..2000: proportional gain of the servo


@dataclass(frozen=True)
class XArmConfig:
    """A UFactory xArm / Lite 6 through xarm-python-sdk's servo mode (port = the robot's IP)."""

    port: str
    speed: float = 100.0  # mm/s (set_servo_cartesian)
    acceleration: float = 2000.0  # mm/s^2


@dataclass(frozen=True)
class JakaArmConfig:
    """The paper's JAKA arm (port = the controller's IP): recognised, not yet implemented (docs/rig.md)."""

    port: str


@dataclass(frozen=True)
class RealSenseCameraConfig:
    """An Intel RealSense (pyrealsense2). port = the camera's serial number; "" = the only one."""

    port: str = ""
    width: int = 640
    height: int = 480
    fps: int = 30
    depth: bool = False  # also stream depth, aligned to colour
    timeout_ms: int = 1000  # a frame later than this is an error (unplugged camera)


@dataclass(frozen=True)
class OpenCVCameraConfig:
    """A webcam through OpenCV (cv2.VideoCapture). port = a device index ("0") or a path/URL."""

    port: str = "0"
    width: int = 640
    height: int = 480
    failures: int = 3  # consecutive failed grabs before the camera is reported gone


@dataclass(frozen=True)
class ReplayCameraConfig:
    """Images of a tacdex log (port = the .mcap file), played on the rig's clock."""

    port: str
    camera: str = ""  # the log's camera name; "" = its only camera
    loop: bool = False  # start over at the end instead of reporting the camera gone


@dataclass(frozen=True)
class PaxiniTactileConfig:
    """PaXini sensors through the tacdex driver (tacdex_core.PortReader). ports in the
    order of the hand description's [driver] ports; profile and baud come from there too."""

    ports: tuple[str, ...]
    wait_s: float = 0.0  # read(): wait this long for a block from each port (0: newest so far)
    stale_s: float = 0.5  # a pad (or port) silent this long makes read() an error naming it; 0: never
    start_timeout_s: float = 2.0  # at open, every wired pad must send a block within this; 0: no check


@dataclass(frozen=True)
class SimHandConfig:
    pass


@dataclass(frozen=True)
class SimArmConfig:
    pass


@dataclass(frozen=True)
class SimCameraConfig:
    camera: str = ""  # a camera of the simulated scene; "" = the paper's diagonal view
    width: int = 0  # 0: the simulator's configured size
    height: int = 0


@dataclass(frozen=True)
class SimTactileConfig:
    noise: bool = True  # the taxel model's sensor noise


@dataclass(frozen=True)
class SimRigConfig:
    """[sim]: the simulated scene, used when the components' adapters are "sim"."""

    task: str = ""  # a tacdex.sim.tasks name for its scene; "" = the hand alone
    seed: int = 0
    realtime: bool = False  # sleep_until also waits for wall time (a person in the loop)
    # the host's time between the loop's waits (reading, the policy, retargeting) passes on the
    # simulated clock too, as it does on the robot: observation age and overruns show
    charge_compute: bool = False
    image: bool = True  # render the camera (turn off for blind loops)
