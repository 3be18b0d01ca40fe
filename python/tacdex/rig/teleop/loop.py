"""The teleoperation loop: keypoints in, retargeted joint targets and a wrist target out,
sent to a `Rig` (SimRig or the robot) at a fixed rate on the rig's clock.

`TeleopCommands` is the command source on its own: call it (or iterate it) for the next
`TeleopAction`, which is what `tacdex collect` records as the commanded action and sends.
`run_teleop` is the loop that sends each action and keeps the rate."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ..clock import Pacer
from ..rig import Rig
from ..safety import ClampCounts, GuardedMotion, SafetyConfig, read_motion
from .errors import KeypointsEnded
from .retarget import LeapRetargeter
from .sources import KeypointSource
from .wrist import HoldWrist, WristSource


@dataclass(frozen=True)
class TeleopAction:
    """A commanded action. Its fields and `vector()` are those of the capture loop's action
    (`tacdex.rig.commands.RigAction`), so `tacdex collect` can send and log it as one."""

    wrist_position: np.ndarray  # (3,) m, arm base frame
    wrist_quaternion: np.ndarray  # (4,) wxyz
    hand: np.ndarray  # (J,) joint targets, rad, driver order
    t_ns: int = 0  # when it was computed, rig clock
    keypoints_t_ns: int = 0  # when the keypoints it follows were captured (its age is t_ns minus this)

    @property
    def wrist_pose(self) -> np.ndarray:
        """(7,) xyz + wxyz, the layout of the /wrist_pose topic."""
        return np.concatenate([self.wrist_position, self.wrist_quaternion])

    def vector(self) -> np.ndarray:
        """(7 + J,) wrist pose then joint targets: the policy's action layout."""
        return np.concatenate([self.wrist_pose, self.hand])


class TeleopCommands:
    """The next commanded action from the operator's hand.

    - `commands()`: the next `TeleopAction` (raises `KeypointsEnded` at the end);
    - `for action in commands`: the same, stopping at the end;
    - `commands.begin(rig, seed)` / `commands.next(obs)`: the capture loop's command-source
      calls (`next` returns None at the end; `obs` is not needed: the operator closes the loop).

    `begin()` (made by the first action if not called) anchors the wrist at the arm's pose
    and starts the retargeter from the hand's measured pose, so nothing jumps at the start."""

    def __init__(self, rig: Rig, keypoints: KeypointSource, retargeter: LeapRetargeter,
                 wrist: Optional[WristSource] = None):
        self.keypoints = keypoints
        self.retargeter = retargeter
        self.wrist = wrist or HoldWrist()
        self.retarget_s = 0.0  # total time in the optimiser, for the loop's report
        self._use(rig)
        self._begun = False

    def _use(self, rig: Rig) -> None:
        if list(self.retargeter.hand.joint_names) != list(rig.hand_model.joint_names):
            raise ValueError(f"the retargeter's joints {self.retargeter.hand.joint_names} are not the rig's "
                             f"{rig.hand_model.joint_names}")
        self.rig = rig

    def begin(self, rig: Optional[Rig] = None, seed: Optional[int] = None) -> None:
        """Anchor on the rig as it is now (`seed` is the episode's; the operator needs none)."""
        if rig is not None:
            self._use(rig)
        self.keypoints.wait_ready()  # a live tracker: up and seeing a hand (then anchor, on the rig as it is)
        if self.rig.arm is not None:
            arm = self.rig.arm.read()
            self.wrist.begin(arm.position, arm.quaternion)
        else:
            self.wrist.begin(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        self.retargeter.reset(self.rig.hand.read().position)
        self._begun = True

    @property
    def begun(self) -> bool:
        return self._begun

    def __call__(self) -> TeleopAction:
        if not self._begun:
            self.begin()
        kp = self.keypoints.read()
        t0 = time.perf_counter()
        q = self.retargeter.retarget(kp)
        self.retarget_s += time.perf_counter() - t0
        position, quaternion = self.wrist.target(kp)
        return TeleopAction(position, quaternion, q, self.rig.clock.now_ns(), kp.t_ns)

    def next(self, obs=None) -> Optional[TeleopAction]:
        try:
            return self()
        except KeypointsEnded:
            return None

    def __iter__(self):
        return self

    def __next__(self) -> TeleopAction:
        action = self.next()
        if action is None:
            raise StopIteration
        return action

    def close(self) -> None:
        """Close the keypoint source, the wrist's input device and the retargeter."""
        try:
            self.keypoints.close()
            self.wrist.close()
        finally:
            self.retargeter.close()


@dataclass(frozen=True)
class TeleopRun:
    steps: int
    seconds: float  # rig-clock time from the first step to the last deadline
    overruns: int  # steps that finished after their deadline (the next one then skips the missed tick)
    retarget_ms: float  # mean optimiser time per step
    ended: str  # why it stopped: "steps", "keypoints ended"
    clamps: ClampCounts = field(default_factory=ClampCounts)  # what the safety layer changed
    approach_steps: int = 0  # ticks of the slow move to the first target


def run_teleop(rig: Rig, commands: TeleopCommands, rate_hz: float = 30.0, max_steps: Optional[int] = None,
               on_step: Optional[Callable[[TeleopAction], None]] = None,
               safety: Optional[SafetyConfig] = None) -> TeleopRun:
    """Send `commands` to `rig` every 1/rate_hz s until the keypoints end or `max_steps`,
    each through the safety layer (`tacdex.rig.safety.MotionGuard`: the approach to the
    first target, joint and wrist speed, the wrist's turn, the workspace box, by default
    0.2 m around where the wrist starts). A step that overruns its period is followed by
    one a full period later, never by a burst to catch up."""
    if rate_hz <= 0:
        raise ValueError(f"teleop rate must be positive, got {rate_hz} Hz")
    # before the clock starts: a live tracker may take seconds to see the hand (a command
    # source without begin(), as a scripted stand-in, needs no start)
    if not getattr(commands, "begun", True):
        commands.begin()
    pacer = Pacer(rig.clock, rate_hz)
    motion = GuardedMotion(rig, safety or SafetyConfig(), 1.0 / rate_hz)
    start = rig.clock.now_ns()
    steps = overruns = 0
    ended = "steps"
    while max_steps is None or steps < max_steps:
        try:
            action = commands()
        except KeypointsEnded:
            ended = "keypoints ended"
            break
        obs = read_motion(rig)
        if motion.prepare(action, obs, pacer.wait):
            obs = read_motion(rig)
        motion.send(action, obs)
        if on_step is not None:
            on_step(action)
        steps += 1
        overruns += pacer.wait() > 0
    return TeleopRun(steps, (rig.clock.now_ns() - start) / 1e9, overruns,
                     1e3 * commands.retarget_s / max(steps, 1), ended, motion.counts, motion.approach_steps)


class KeypointFileTeleop:
    """`tacdex collect --source teleop:KEYPOINTS`: a keypoint file retargeted onto the rig,
    played from its start in every episode (a recorded operator, or a synthetic one), with
    the wrist held. The retargeter is built once, on the first episode's rig."""

    def __init__(self, keypoints_path: str, config=None):
        self.path = keypoints_path
        self.config = config
        self.commands: Optional[TeleopCommands] = None

    def stream(self, rig: Rig) -> KeypointSource:
        """An episode's keypoints: a fresh pass over the file."""
        from .sources import KeypointFileSource

        return KeypointFileSource(self.path, rig.clock)

    def begin(self, rig: Rig, seed: int) -> None:
        from .retarget import LeapRetargeter, RetargetConfig

        stream = self.stream(rig)
        if self.commands is None:
            self.commands = TeleopCommands(rig, stream, LeapRetargeter(rig.hand_model, self.config or RetargetConfig()))
        else:
            self.commands.keypoints = stream
        self.commands.begin(rig, seed)

    def next(self, obs=None) -> Optional[TeleopAction]:
        return self.commands.next(obs)

    def close(self) -> None:
        if self.commands is not None:
            self.commands.close()


class LiveTeleop(KeypointFileTeleop):
    """`tacdex collect --source teleop:mediapipe:CAMERA`: a live tracker's keypoints
    retargeted onto the rig, the wrist held. `open_source(clock)` starts the tracker on the
    first episode; it runs on across episodes, each of which begins once it sees a hand."""

    def __init__(self, open_source: Callable[..., KeypointSource], config=None):
        super().__init__("", config)
        self.open_source = open_source
        self.source: Optional[KeypointSource] = None

    def stream(self, rig: Rig) -> KeypointSource:
        if self.source is None:
            self.source = self.open_source(rig.clock)
        return self.source

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self.source is not None:
                self.source.close()
