"""Safety of a deployed policy on a rig: clamps on what it may command, a watchdog on the
loop's deadlines, the safe stop, and stopping on a signal.

- `MotionGuard`: the one layer every command that moves the robot passes (deploy, teleop,
  collect): a bad action refused before anything is sent; joint targets inside the limits,
  moving at most `max_joint_speed` from the last target and leading the measured joints by
  at most one tick of it; the wrist inside a `WorkspaceBox`, moving at most
  `max_wrist_speed` and turning at most `max_wrist_turn_speed`; `approach` to a first
  target at the approach speeds.
- `DeadlineWatchdog`: the loop arms it for each phase (read, policy, command) with the
  phase's deadline; a thread trips it the moment a phase overruns, even when the phase
  never returns (a hung servo bus, a stuck inference), and calls the safe stop from there.
- `SafeStop`: hold the hand at its last measured position and stop the arm, each under
  its component's lock (`DeviceLocks`), so the watchdog never talks to a bus the loop is in
  the middle of using; a component still busy after `timeout_s` is reported, not forced
  (the servos keep their last goal).
- `StopSignals`: SIGINT and SIGTERM end the loop at its next step instead of killing it
  mid-command, so the safe stop runs and the log is finished."""
from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .commands import RigAction, send_action
from ..geometry import quat_angle, quat_toward, unit_quaternion
from .rig import Rig
from .states import RigObservation


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box for the wrist position, m, in the arm's base frame."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError(f"a workspace box needs 3 finite lower and 3 finite upper bounds, got {self.lo}, {self.hi}")
        if (lo >= hi).any():
            raise ValueError(f"workspace box lower bounds {self.lo} must be below its upper bounds {self.hi}")
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))

    @classmethod
    def parse(cls, text: str) -> "WorkspaceBox":
        """"x0,y0,z0,x1,y1,z1" (m), the CLI's form."""
        try:
            v = [float(s) for s in text.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            raise ValueError(f"--workspace must be six numbers x0,y0,z0,x1,y1,z1 (m), got {text!r}")
        return cls(tuple(v[:3]), tuple(v[3:]))

    def clip(self, p: np.ndarray) -> np.ndarray:
        return np.clip(p, self.lo, self.hi)

    def contains(self, p: np.ndarray, tolerance: float = 0.0) -> bool:
        return bool(np.all(p >= np.asarray(self.lo) - tolerance) and np.all(p <= np.asarray(self.hi) + tolerance))


@dataclass(frozen=True)
class SafetyConfig:
    max_joint_speed: float = 4.0  # rad/s between consecutive joint targets (the LEAP servos do ~5)
    max_joint_lead: float = 0.0  # rad a joint target may lead the measured joint; 0: one tick at max_joint_speed
    max_wrist_speed: float = 0.25  # m/s between consecutive wrist targets
    max_wrist_turn_speed: float = 1.0  # rad/s: the angle of the rotation between consecutive wrist targets
    workspace: Optional[WorkspaceBox] = None  # None: the policy's training range of wrist targets + margin
    workspace_margin: float = 0.03  # m around the training range; also how far the measured wrist may stray
    approach: bool = True  # move to the first target at the approach speeds before the first step
    approach_joint_speed: float = 1.0  # rad/s
    approach_wrist_speed: float = 0.05  # m/s
    approach_turn_speed: float = 0.25  # rad/s
    read_deadline_s: Optional[float] = None  # reading every component; None: one control period
    policy_deadline_s: Optional[float] = None  # one act() call (a sampling one included); None: one period
    command_deadline_s: Optional[float] = None  # sending the hand's and the arm's targets; None: half a period
    max_observation_age_s: Optional[float] = None  # the oldest component's reading, when read; None: one period
    stop_timeout_s: float = 0.5  # the safe stop waits this long for a busy component

    def __post_init__(self):
        speeds = {k: getattr(self, k) for k in ("max_joint_speed", "max_wrist_speed", "max_wrist_turn_speed",
                                                 "approach_joint_speed", "approach_wrist_speed", "approach_turn_speed")}
        bad = [f"{k} = {v}" for k, v in speeds.items() if not (np.isfinite(v) and v > 0)]
        if bad or not (np.isfinite(self.max_joint_lead) and self.max_joint_lead >= 0):
            raise ValueError(f"safety limits must be finite and positive: {', '.join(bad) or f'max_joint_lead = {self.max_joint_lead}'}")

    def deadlines(self, period_s: float) -> dict[str, float]:
        return {"read": self.read_deadline_s or period_s, "policy": self.policy_deadline_s or period_s,
                "command": self.command_deadline_s or period_s / 2}

    def max_age_s(self, period_s: float) -> float:
        return self.max_observation_age_s or period_s


@dataclass
class ClampCounts:
    """Steps on which each clamp changed the commanded action."""

    joint_limit: int = 0
    joint_speed: int = 0
    joint_lead: int = 0  # a target held to within max_joint_lead of the measured joint
    wrist_speed: int = 0
    wrist_turn: int = 0
    workspace: int = 0


class MotionGuard:
    """The one safety layer between a command (a policy's, a teleoperator's, a replayed
    log's) and the robot. `check` refuses a bad action (`UnsafeAction`: shape, NaN, inf)
    before anything is sent; `apply` limits what may be sent, against the last target and
    the measured pose: each joint target moves at most `max_joint_speed` a tick from the
    last target, leads the *measured* joint by at most `max_joint_lead` (a blocked finger's
    target waits for the finger instead of running away and jumping when it comes free) and
    stays inside the joint limits; the wrist target moves at most `max_wrist_speed` and
    turns at most `max_wrist_turn_speed` a tick and stays inside the workspace box.
    `approach_path` is the slow move from where the robot is to a first target. Clamping
    (not refusing) keeps the robot moving the way it is asked, only slower or shorter;
    every clamp is counted."""

    def __init__(self, rig: Rig, box: WorkspaceBox, period_s: float, config: SafetyConfig):
        self.joint_names = list(rig.hand.joint_names)
        self.lower, self.upper = np.asarray(rig.hand.lower, float), np.asarray(rig.hand.upper, float)
        self.has_arm = rig.arm is not None
        self.box = box
        self.period_s = period_s
        self.config = config
        self.max_joint_step = config.max_joint_speed * period_s
        self.max_lead = config.max_joint_lead or self.max_joint_step
        self.max_wrist_step = config.max_wrist_speed * period_s
        self.max_turn_step = config.max_wrist_turn_speed * period_s
        self.counts = ClampCounts()
        self.last: Optional[RigAction] = None

    def check(self, action) -> RigAction:
        return RigAction.checked(action, self.joint_names)

    def start(self, obs: RigObservation) -> None:
        """The first target may move this far from where the robot is."""
        self.last = RigAction(*self._measured(obs))

    def _measured(self, obs: RigObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if obs.arm is None:
            return np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.asarray(obs.hand.position, float).copy()
        return (np.asarray(obs.arm.position, float).copy(), unit_quaternion(obs.arm.quaternion),
                np.asarray(obs.hand.position, float).copy())

    def apply(self, action, obs: RigObservation) -> RigAction:
        """`action` checked, then limited; `obs` is this step's measurement."""
        a = self.check(action)
        if self.last is None:
            self.start(obs)
        q = self._count("joint_speed", self.last.hand + np.clip(a.hand - self.last.hand, -self.max_joint_step,
                                                                 self.max_joint_step), a.hand)
        measured = np.asarray(obs.hand.position, float)
        q = self._count("joint_lead", np.clip(q, measured - self.max_lead, measured + self.max_lead), q)
        q = self._count("joint_limit", np.clip(q, self.lower, self.upper), q)
        p, r = a.wrist_position, unit_quaternion(a.wrist_quaternion)
        if self.has_arm:
            d = p - self.last.wrist_position
            n = float(np.linalg.norm(d))
            if n > self.max_wrist_step:
                p = self._count("wrist_speed", self.last.wrist_position + d * (self.max_wrist_step / n), p)
            p = self._count("workspace", self.box.clip(p), p)
            r = self._count("wrist_turn", quat_toward(self.last.wrist_quaternion, r, self.max_turn_step), r)
        self.last = RigAction(p.copy(), r.copy(), q.copy())
        return self.last

    def _count(self, clamp: str, limited: np.ndarray, asked: np.ndarray) -> np.ndarray:
        if not np.allclose(limited, asked, rtol=0, atol=1e-12):
            setattr(self.counts, clamp, getattr(self.counts, clamp) + 1)
        return limited

    def approach_path(self, target, obs: RigObservation) -> list[RigAction]:
        """Targets, one a tick, from the measured pose towards `target` (checked, inside the
        joint limits and the box) at the approach speeds, up to one tick from it (the first
        step then sends the target); [] when it is that close already."""
        a = self.check(target)
        p0, r0, q0 = self._measured(obs)
        q1 = np.clip(a.hand, self.lower, self.upper)
        p1 = self.box.clip(a.wrist_position) if self.has_arm else p0
        r1 = unit_quaternion(a.wrist_quaternion) if self.has_arm else r0
        c = self.config
        angle = quat_angle(r0, r1)
        seconds = max(float(np.abs(q1 - q0).max()) / c.approach_joint_speed,
                      float(np.linalg.norm(p1 - p0)) / c.approach_wrist_speed, angle / c.approach_turn_speed)
        n = int(np.ceil(seconds / self.period_s - 1e-9))
        path = []
        for i in range(1, n):  # the last tick's target is the first step's own action
            t = i / n
            path.append(RigAction(p0 + (p1 - p0) * t, quat_toward(r0, r1, angle * t), q0 + (q1 - q0) * t))
        return path


def read_motion(rig: Rig) -> RigObservation:
    """The hand and the arm only: what the guard needs in a loop that reads nothing else."""
    return RigObservation(hand=rig.hand.read(), arm=rig.arm.read() if rig.arm is not None else None,
                          t_ns=rig.clock.now_ns())


class GuardedMotion:
    """The guard in teleop's and collect's loops (deploy adds its watchdog and locks): the
    first action is approached, each one limited against this step's measurement, then sent."""

    def __init__(self, rig: Rig, config: SafetyConfig, period_s: float, box: Optional[WorkspaceBox] = None):
        self.rig, self.config, self.period_s, self.box = rig, config, period_s, box
        self.guard: Optional[MotionGuard] = None
        self.approach_steps = 0

    @property
    def counts(self) -> ClampCounts:
        return self.guard.counts if self.guard is not None else ClampCounts()

    def prepare(self, action, obs: RigObservation, wait: Callable[[], object]) -> bool:
        """Before an episode's first action: make the guard (the box: the config's, the
        one given, or 0.2 m around the measured wrist) and approach `action` slowly (`wait`
        paces the ticks). Returns whether the robot moved (the caller then reads it again);
        a later call does nothing."""
        if self.guard is not None:
            return False
        box = self.config.workspace or self.box or workspace_around(
            obs.arm.position if obs.arm is not None else np.zeros(3), TELEOP_BOX_HALF_M)
        self.guard = MotionGuard(self.rig, box, self.period_s, self.config)
        self.guard.start(obs)
        if self.config.approach:
            self.approach_steps = approach(self.guard, action, obs, lambda: read_motion(self.rig),
                                           lambda a: send_action(self.rig, a), wait)
        return self.approach_steps > 0

    def send(self, action, obs: RigObservation):
        """`action` checked, limited against `obs` (this step's measurement), sent; returns
        (the guarded RigAction, the SentAction)."""
        safe = self.guard.apply(action, obs)
        return safe, send_action(self.rig, safe)


def approach(guard: MotionGuard, target, obs: RigObservation, read: Callable[[], RigObservation],
             send: Callable[[RigAction], object], wait: Callable[[], object]) -> int:
    """Move the robot from where `obs` measured it to `target` along the guard's approach
    path, one tick at a time (`read` the robot, `send` the guarded target, `wait` for the
    next tick); returns the number of ticks. The guard's limits apply on every tick."""
    path = guard.approach_path(target, obs)
    guard.start(obs)
    for step in path:
        send(guard.apply(step, read()))
        wait()
    return len(path)


#: teleop's wrist box when none is given: this far (m) each way from where the wrist starts
TELEOP_BOX_HALF_M = 0.2


def workspace_around(position, half: float) -> WorkspaceBox:
    p = np.asarray(position, float)
    return WorkspaceBox(tuple(p - half), tuple(p + half))


def workspace_of_targets(positions, margin: float) -> WorkspaceBox:
    """The box of wrist target positions (N, 3), grown by `margin` (m)."""
    p = np.asarray(positions, float).reshape(-1, 3)
    return WorkspaceBox(tuple(p.min(axis=0) - margin), tuple(p.max(axis=0) + margin))


def workspace_from_policy(policy, margin: float) -> Optional[WorkspaceBox]:
    """The box of wrist targets the policy was trained on (its action normaliser's range of
    the first three dims), grown by `margin`; None for a policy without one."""
    try:
        import torch

        norm = policy.model.normalizer
        dim = int(policy.cfg.action_dim)
        with torch.inference_mode():
            lo = norm.unnormalize("action", -torch.ones(dim)).numpy()[:3]
            hi = norm.unnormalize("action", torch.ones(dim)).numpy()[:3]
    except (AttributeError, KeyError, ImportError):
        return None
    return workspace_of_targets(np.stack([lo, hi]), margin)


@dataclass
class DeviceLocks:
    """One lock per component: the loop holds a component's while it talks to it, the
    watchdog's safe stop takes it before it does. Re-entrant, so that a rig whose components
    share one state (`Rig.components_share_state`: the simulator) can use one lock for all."""

    hand: threading.RLock = field(default_factory=threading.RLock)
    arm: threading.RLock = field(default_factory=threading.RLock)
    camera: threading.RLock = field(default_factory=threading.RLock)
    tactile: threading.RLock = field(default_factory=threading.RLock)
    clock: threading.RLock = field(default_factory=threading.RLock)  # the wait: the simulator steps physics in it

    @classmethod
    def for_rig(cls, rig: Rig) -> "DeviceLocks":
        if rig.components_share_state:
            one = threading.RLock()
            return cls(one, one, one, one, one)
        return cls()


class SafeStop:
    """Hold the hand where it was last measured and stop the arm. Safe to call from any
    thread and more than once; each call's notes say what could not be done."""

    def __init__(self, rig: Rig, locks: DeviceLocks, timeout_s: float):
        self.rig = rig
        self.locks = locks
        self.timeout_s = timeout_s
        self.hold_position: Optional[np.ndarray] = None  # the loop keeps this at the last measured position
        self.notes: list[str] = []
        self.calls = 0

    def __call__(self, reason: str = "") -> list[str]:
        notes = []
        self.calls += 1
        if self.rig.arm is not None:
            notes += self._with(self.locks.arm, "arm", self.rig.arm.stop)
        if self.hold_position is not None:
            q = self.hold_position
            notes += self._with(self.locks.hand, "hand", lambda: self.rig.hand.command(q))
        self.notes += [n for n in notes if n not in self.notes]
        return notes

    def _with(self, lock, component: str, action: Callable[[], object]) -> list[str]:
        if not lock.acquire(timeout=self.timeout_s):
            return [f"{component} busy for {self.timeout_s:g} s (hung): not commanded; it keeps its last target"]
        try:
            action()
        except Exception as e:  # a broken component must not stop the other's safe stop
            return [f"{component} safe stop failed: {type(e).__name__}: {e}"]
        finally:
            lock.release()
        return []


class DeadlineWatchdog:
    """Trips when an armed phase runs past its deadline (wall time: what the robot
    experiences), from its own thread, and calls `on_trip(message)` once."""

    def __init__(self, on_trip: Callable[[str], object], poll_s: float = 0.002):
        self.on_trip = on_trip
        self.poll_s = poll_s
        self.tripped: Optional[str] = None
        self._lock = threading.Lock()
        self._phase: Optional[tuple[str, float, int]] = None  # name, deadline s, start ns
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="tacdex-deploy-watchdog", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def arm(self, phase: str, deadline_s: float) -> None:
        with self._lock:
            self._phase = (phase, float(deadline_s), time.perf_counter_ns())

    def disarm(self) -> int:
        """End the armed phase; returns its duration (ns). A phase that overran trips the
        watchdog here if its thread has not yet (a starved thread must not hide a miss)."""
        now = time.perf_counter_ns()
        with self._lock:
            phase, self._phase = self._phase, None
        if phase is None:
            return 0
        name, deadline, start = phase
        elapsed = now - start
        if elapsed > deadline * 1e9:
            self._trip(f"{name} took {elapsed / 1e6:.0f} ms, past its {deadline * 1e3:.0f} ms deadline")
        return elapsed

    def _watch(self) -> None:
        while not self._stop.wait(self.poll_s):
            with self._lock:
                phase = self._phase
            if phase is not None and self.tripped is None:
                name, deadline, start = phase
                if time.perf_counter_ns() - start > deadline * 1e9:
                    self._trip(f"{name} missed its {deadline * 1e3:.0f} ms deadline (still running)")

    def _trip(self, message: str) -> None:
        with self._lock:
            if self.tripped is not None:
                return
            self.tripped = message
        self.on_trip(message)


class StopSignals:
    """SIGINT/SIGTERM set `received` (the signal's name) instead of raising, while inside
    the block, so the loop stops at its next step; a second signal raises KeyboardInterrupt
    (a loop stuck in a hung component can still be ended; the safe stop has run from the
    watchdog). The previous handlers come back after. Outside the main thread (where Python
    cannot install handlers) it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.received: Optional[str] = None
        self._saved: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._saved[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt(f"a second signal ({signal.Signals(signum).name}) while stopping")
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)
        self._saved.clear()
