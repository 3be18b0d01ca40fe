"""`deploy`: a trained policy controlling a rig at its control rate, with the rollout
recorded (the demos' log format, `recording.EpisodeLog`) and safety built in
(`tacdex.rig.safety`).

Each step: read every component (each under its lock; the watchdog armed with the read
deadline) -> refuse an observation older than the age limit -> map it to the policy's input
with the simulator rollouts' mapping (`tacdex.sim.tasks.policy_obs`) -> `policy.act`
(armed with the policy deadline) -> clamp (joint limits and speed, wrist speed and
workspace box) -> send (armed) -> record -> wait for the next tick. The loop ends at
`max_steps`, on a SimRig with a task once its success rule has held `success_hold` steps,
on a stop key or SIGINT/SIGTERM, or on a fault: a deadline missed, a stale observation,
the measured wrist out of the workspace, a component's error. Whatever ends it, the hand
is held where it was last measured, the arm is stopped, and the log is finished with
everything up to that point and the cause in its metadata."""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from tacdex.sim.tasks import policy_obs
from tacdex.view.source import ChunkTap

from .clock import Pacer
from .commands import RigAction, SentAction, send_action
from .errors import DeviceError, SafetyFault
from .exits import CannotKeepRate, ExitCode, JointMismatch, RateMismatch, exit_code_of
from .frames import FrameFit, frame_fit_for
from .keys import EpisodeKey, KeySource
from .latency import LatencyBudget
from .recording import EpisodeLog
from .rig import Rig
from .safety import (ClampCounts, DeadlineWatchdog, DeviceLocks, MotionGuard, SafeStop, SafetyConfig, StopSignals,
                     approach, workspace_from_policy)
from .states import RigObservation

POLICY_ACTION_TOPIC = "/policy_action"  # what the policy asked for, before the clamps (/action: what was sent)


class RigMismatch(ValueError):
    """The policy reads a stream the rig does not have."""


@dataclass(frozen=True)
class DeployConfig:
    hz: float = 10.0  # the policy's control rate (its demonstrations'; the sim tasks' CONTROL_HZ)
    max_steps: int = 300
    seed: int = 0  # the episode's scene (SimRig) and the policy's sampling noise
    success_hold: int = 10  # SimRig with a task: stop once its success rule held this many steps; 0: never
    warmup_acts: int = 3  # act() calls on the first reading before the episode (the first inferences are slow)
    # refuse at start (exit 4) when a warmed-up act() (each warm-up call samples a chunk: the
    # slowest kind) takes more than this share of the policy deadline: this machine cannot keep the rate
    rate_margin: float = 0.8
    safety: SafetyConfig = SafetyConfig()
    verbose: bool = True  # the latency budget and the outcome on stderr
    force_hz: bool = False  # step at `hz` even where the policy records another control rate
    rate_tolerance: float = 0.02  # the share `hz` may differ from the policy's rate without force_hz
    # a rig without an arm: the wrist pose (x, y, z m, wxyz) the policy is shown every step
    # (it is never measured); the wrist half of each action is then not sent
    wrist_pose: Optional[tuple[float, ...]] = None

    def __post_init__(self):
        if self.wrist_pose is not None:
            pose = np.asarray(self.wrist_pose, float)
            if pose.shape != (7,) or not np.isfinite(pose).all() or np.linalg.norm(pose[3:]) < 1e-9:
                raise ValueError(f"wrist_pose must be 7 finite numbers x,y,z,qw,qx,qy,qz (m, a wxyz quaternion), "
                                 f"got {self.wrist_pose}")
            object.__setattr__(self, "wrist_pose", tuple(np.concatenate([pose[:3], pose[3:] / np.linalg.norm(pose[3:])])))


@dataclass
class DeployResult:
    log: str
    steps: int
    cause: str  # "step limit", "success", "stop key", "signal SIGINT", or the fault
    safety_stop: bool  # a fault ended it (deadline, stale reading, workspace, component error)
    success: Optional[bool]  # the simulator's success rule; None on the robot
    clamps: ClampCounts = field(default_factory=ClampCounts)
    latency: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)  # what the safe stop could not do
    exit_code: int = 0  # the CLI's exit status for this cause (`tacdex.rig.exits.ExitCode`)
    approach_steps: int = 0  # ticks of the slow move to the first target, before step 0


class _NoSimulator:
    """`policy_obs` asks the environment for the simulator's privileged state, which only
    the privileged baseline reads; a real rig has none."""

    class task:
        @staticmethod
        def privileged(sim, init):
            return np.zeros(0)

    sim = init = None


def policy_reads(policy) -> dict[str, bool]:
    return {"image": bool(getattr(policy, "use_image", False)),
            "force": getattr(policy, "featurizer", None) is not None or getattr(policy, "net_force", None) is not None,
            # the wrist pose is part of the proprioception (a stand-in policy without a config: assume it reads it)
            "wrist": bool(getattr(getattr(policy, "cfg", None), "use_proprio", True))}


def check_rig_for(rig: Rig, policy, wrist_pose=None) -> None:
    """RigMismatch naming what the policy reads and the rig lacks. A rig without an arm
    serves a policy that reads the wrist pose only with a fixed `wrist_pose` to show it."""
    reads = policy_reads(policy)
    missing = [c for c, needed in (("camera", reads["image"]), ("tactile", reads["force"]))
               if needed and getattr(rig, c) is None]
    if missing:
        raise RigMismatch(f"the policy reads the {', '.join(missing)} but the rig has none "
                          "(add the component to the rig description)")
    if rig.arm is None and reads["wrist"] and wrist_pose is None:
        raise RigMismatch("the rig has no arm and the policy reads the wrist pose: give the fixed pose it should "
                          "see (--wrist-pose x,y,z,qw,qx,qy,qz; DeployConfig.wrist_pose), or add the arm")


def check_joint_order(policy, rig: Rig) -> None:
    """JointMismatch (one line, the first joint that differs) when the rig's hand does not
    drive, position by position, the joints of the hand the policy was trained on (its
    config's `hand`; a policy without one is not checked)."""
    from tacdex.tactile import as_hand

    from .leap_joints import joint_order_mismatch

    trained = getattr(getattr(policy, "cfg", None), "hand", None)
    if trained is None:
        return
    mismatch = joint_order_mismatch(as_hand(trained), rig.hand_model)
    if mismatch:
        raise JointMismatch(f"the policy's joints are not the rig's hand's: {mismatch}; its actions would move the "
                            "wrong joints (deploy it on a hand description with the policy's joint_order)")


def policy_control_hz(policy) -> float:
    """The control rate the policy's demonstrations ran at (its config's), 0 where unknown."""
    return float(getattr(getattr(policy, "cfg", None), "control_hz", 0.0) or 0.0)


def check_control_rate(policy, config: DeployConfig) -> None:
    """RateMismatch (one line, both rates) when `config.hz` is not the policy's rate, unless forced."""
    trained = policy_control_hz(policy)
    if trained <= 0 or config.force_hz or abs(config.hz - trained) <= config.rate_tolerance * trained:
        return
    raise RateMismatch(f"--hz {config.hz:g} is not the policy's control rate, {trained:g} Hz (its demonstrations'): "
                       f"each step would last {1 / config.hz:.3g} s where it learned {1 / trained:.3g} s; drop --hz "
                       "or give --force-hz")


def rig_policy_obs(obs: RigObservation, rig: Rig, fit: Optional[FrameFit] = None, wrist_pose=None) -> dict:
    """A rig observation as the sim task's observation, then the rollouts' mapping to the
    policy's keys: one mapping for the simulator's evaluations and the rig. `fit` makes the
    camera frame the size the policy was trained on (`tacdex.rig.frames`); `wrist_pose`
    stands in for the arm's reading on a rig without one."""
    counts = obs.tactile.counts if obs.tactile is not None else np.zeros((int(rig.hand_model.num_taxels), 3), np.int16)
    if obs.arm is not None:
        pose7 = obs.arm.pose7
    else:
        pose7 = np.asarray(wrist_pose if wrist_pose is not None else (0, 0, 0, 1, 0, 0, 0), float)
    task_obs = {"joints": obs.hand.position, "tactile": counts,
                "proprio": np.concatenate([pose7, obs.hand.position])}
    if obs.camera is not None:
        task_obs["image"] = obs.camera.color if fit is None else fit.apply(obs.camera.color)
    return policy_obs(task_obs, getattr(rig, "env", None) or _NoSimulator)


def read_locked(rig: Rig, locks: DeviceLocks) -> RigObservation:
    """`Rig.read`, each component under its lock (the same order: tactile first, camera last)."""
    t_ns = rig.clock.now_ns()
    parts = {}
    for name in ("tactile", "hand", "arm", "camera"):
        device = getattr(rig, name)
        if device is not None:
            with getattr(locks, name):
                parts[name] = device.read()
    return RigObservation(t_ns=t_ns, **parts)


def oldest_reading(obs: RigObservation, now_ns: int) -> tuple[str, int]:
    """(component, age ns) of the oldest reading in `obs`."""
    stamps = {c: getattr(obs, c).t_ns for c in ("hand", "arm", "camera", "tactile") if getattr(obs, c) is not None}
    name = min(stamps, key=stamps.get)
    return name, now_ns - stamps[name]


def deploy(rig: Rig, policy, out: str | os.PathLike, config: DeployConfig = DeployConfig(),
           keys: Optional[KeySource] = None) -> DeployResult:
    """Run one episode of `policy` (a `tacdex.policy.Policy`, or anything with `reset(seed)`
    and `act(obs) -> (7 + J,)`) on `rig`, logged to `out` (a .mcap file)."""
    return DeployLoop(rig, policy, out, config, keys).run()


class DeployLoop:
    """One deployed episode: the set-up in `__init__`, the steps in `run`."""

    def __init__(self, rig: Rig, policy, out: str | os.PathLike, config: DeployConfig, keys: Optional[KeySource]):
        check_rig_for(rig, policy, config.wrist_pose)
        check_joint_order(policy, rig)
        check_control_rate(policy, config)
        self.rig, self.policy, self.config, self.keys = rig, policy, config, keys
        self.out = Path(out)
        self.period_s = 1.0 / config.hz
        safety = config.safety
        self.box = safety.workspace or workspace_from_policy(policy, safety.workspace_margin)
        if self.box is None and rig.arm is not None:
            raise ValueError("no workspace box: this policy has no training range to take it from; give one "
                             "(SafetyConfig.workspace, --workspace x0,y0,z0,x1,y1,z1)")
        self.deadlines = safety.deadlines(self.period_s)
        self.max_age_ns = int(safety.max_age_s(self.period_s) * 1e9)
        self.locks = DeviceLocks.for_rig(rig)
        self.stop = SafeStop(rig, self.locks, safety.stop_timeout_s)
        self.guard = MotionGuard(rig, self.box, self.period_s, safety)
        self.fit = frame_fit_for(policy)  # camera frames at the policy's training size
        self.budget = LatencyBudget()
        self.env = getattr(rig, "env", None)  # a SimRig's task: its success rule
        self.success_held = 0
        # each chunk `act` samples, for the log (`tacdex view` shows a rollout's predicted chunks)
        self.chunks = ChunkTap(policy)

    def run(self) -> DeployResult:
        rig, config = self.rig, self.config
        rig.begin_episode(config.seed)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        task = getattr(getattr(rig, "config", None), "task", "") or ""
        self.log = EpisodeLog(self.out, rig, {
            "source": "tacdex deploy", "task": task, "seed": str(config.seed), "control_hz": str(config.hz),
            **self._arm_metadata()})
        if rig.arm is None and config.verbose:
            print(f"deploy: the rig has no arm: the wrist half of each action is not sent, and the policy sees the "
                  f"wrist fixed at {list(np.round(self._wrist_pose(), 4))}", file=sys.stderr, flush=True)
        cause, code = "step limit", ExitCode.DONE
        self.approach_steps = 0
        with StopSignals() as self.signals, DeadlineWatchdog(self.stop) as self.watchdog:
            try:
                first, target = self._warm_up()
                pacer = Pacer(rig.clock, config.hz)
                if config.safety.approach:
                    self.approach_steps = approach(self.guard, target, first, lambda: self._observe({}),
                                                   lambda a: self._send(a, {}), lambda: self._wait(pacer))
                if config.verbose:  # the warm-up can take seconds: say when control starts
                    print(f"deploy: warmed up; stepping at {config.hz:g} Hz (after {self.approach_steps} ticks of "
                          "approach)", file=sys.stderr, flush=True)
                for _ in range(config.max_steps):
                    ended = self._stop_requested() or self._step()
                    if ended:
                        cause = ended
                        if self.signals.received:
                            code = ExitCode[self.signals.received]
                        break
                    self._wait(pacer)
            except (SafetyFault, DeviceError) as e:
                cause, code = str(e) if isinstance(e, SafetyFault) else f"{type(e).__name__}: {e}", exit_code_of(e)
            except BaseException as e:  # a bug or an interrupt: stop safely, keep the log, then raise
                self.stop("error")
                self.log.finish(True, self._metadata(f"error: {type(e).__name__}: {e}"))
                raise
            finally:
                self.stop("end of episode")
        self.log.finish(True, self._metadata(cause))
        success = None if self.env is None else bool(self.env.success())
        result = DeployResult(str(self.out), self.log.steps, cause, code in (ExitCode.SAFETY_STOP, ExitCode.DEVICE_FAULT),
                              success, self.guard.counts, self.budget.summary(), list(self.stop.notes), int(code),
                              self.approach_steps)
        if config.verbose:
            self._report(result)
        return result

    def _arm_metadata(self) -> dict[str, str]:
        if self.rig.arm is None:
            return {"arm": "none: the wrist half of the action was not sent", "wrist_pose": json.dumps(self._wrist_pose())}
        return {"workspace": json.dumps({"lo": self.box.lo, "hi": self.box.hi})}

    def _wrist_pose(self) -> list[float]:
        return list(self.config.wrist_pose or (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))

    def _policy_obs(self, obs: RigObservation) -> dict:
        return rig_policy_obs(obs, self.rig, self.fit, self.config.wrist_pose)

    def _warm_up(self) -> tuple[RigObservation, np.ndarray]:
        """The first reading and the policy's first action on it (the approach's target)."""
        # a first reading outside the deadlines: a camera's first frame, a renderer's
        # context, a bus's first answer all take longer than the steady state
        first = read_locked(self.rig, self.locks)
        self.stop.hold_position = first.hand.position
        self.guard.start(first)
        # so do a policy's first sampling calls (allocations, the TorchScript trace's first runs)
        self.policy.reset(self.config.seed)
        target, seconds = None, []
        for _ in range(max(1, self.config.warmup_acts)):
            t = time.perf_counter()
            target = np.asarray(self.policy.act(self._policy_obs(first)), dtype=np.float64)
            seconds.append(time.perf_counter() - t)
            self.policy.reset(self.config.seed)
        self.chunks.take()  # the warm-up's chunks are not the episode's
        self._check_rate(seconds)
        return first, target

    def _check_rate(self, act_seconds: list[float]) -> None:
        """CannotKeepRate when a warmed-up act() (not the first call: allocations, traces)
        would miss its deadline: refused before anything moves, not stopped mid-episode."""
        warm = act_seconds[1:]
        deadline = self.deadlines["policy"]
        if warm and max(warm) > self.config.rate_margin * deadline:
            raise CannotKeepRate(
                f"this machine cannot keep the rate: policy.act takes {max(warm) * 1e3:.0f} ms here (a warmed-up "
                f"sampling call), past {self.config.rate_margin:.0%} of its {deadline * 1e3:.0f} ms deadline at "
                f"{self.config.hz:g} Hz; lower --hz, use a faster machine or fewer sampling steps, or (on the "
                "simulator only, whose clock waits for the policy) raise --policy-deadline")

    def _wait(self, pacer: Pacer) -> None:
        with self.locks.clock:
            self.budget.late += pacer.wait() > 0

    def _send(self, safe: RigAction, phase: dict) -> SentAction:
        """Send a guarded action under the command deadline."""
        self.watchdog.arm("command", self.deadlines["command"])
        with self.locks.arm, self.locks.hand:  # the safe stop's order
            sent = send_action(self.rig, safe)
        phase["command"] = self.watchdog.disarm()
        return sent

    def _stop_requested(self) -> Optional[str]:
        pressed = self.keys.poll() if self.keys is not None else []
        if any(k in pressed for k in (EpisodeKey.STOP, EpisodeKey.QUIT, EpisodeKey.DISCARD, EpisodeKey.SUCCESS)):
            return "stop key"
        if self.signals.received:
            return f"signal {self.signals.received}"
        return None

    def _step(self) -> Optional[str]:
        """One control step; returns "success" when the simulator's success rule has held."""
        phase = {}
        obs = self._observe(phase)
        t = time.perf_counter_ns()
        pobs = self._policy_obs(obs)
        phase["map"] = time.perf_counter_ns() - t
        self.watchdog.arm("policy", self.deadlines["policy"])
        raw = self.policy.act(pobs)
        phase["policy"] = self.watchdog.disarm()
        _check(self.watchdog)  # a late action is never sent
        t = time.perf_counter_ns()
        safe = self.guard.apply(raw, obs)  # UnsafeAction (NaN, inf, a wrong shape) before anything is sent
        raw = np.asarray(raw, dtype=np.float64)
        phase["clamp"] = time.perf_counter_ns() - t
        sent = self._send(safe, phase)
        t = time.perf_counter_ns()
        self.log.write_step(obs, sent, safe)
        self.log.write_action(POLICY_ACTION_TOPIC, sent.t_ns, raw)
        chunk = self.chunks.take()
        if chunk is not None:
            self.log.write_chunk(sent.t_ns, chunk)
        phase["record"] = time.perf_counter_ns() - t
        self.budget.add(phase, oldest_reading(obs, sent.t_ns)[1])
        _check(self.watchdog)
        if self.env is not None and self.config.success_hold:
            self.success_held = self.success_held + 1 if self.env.success() else 0
            if self.success_held >= self.config.success_hold:
                return "success"
        return None

    def _observe(self, phase: dict) -> RigObservation:
        """Read every component under the read deadline; refuse a stale reading or a wrist
        outside the workspace."""
        self.watchdog.arm("read", self.deadlines["read"])
        obs = read_locked(self.rig, self.locks)
        phase["read"] = self.watchdog.disarm()
        self.stop.hold_position = obs.hand.position
        _check(self.watchdog)
        component, age = oldest_reading(obs, self.rig.clock.now_ns())
        if age > self.max_age_ns:
            raise SafetyFault(f"the {component} reading is {age / 1e6:.0f} ms old, past the "
                              f"{self.max_age_ns / 1e6:.0f} ms limit (stale or stalled component)")
        margin = self.config.safety.workspace_margin
        if obs.arm is not None and not self.box.contains(obs.arm.position, margin):
            raise SafetyFault(f"the measured wrist {np.round(obs.arm.position, 3).tolist()} m is outside the "
                              f"workspace box {list(self.box.lo)}..{list(self.box.hi)} by more than {margin} m")
        return obs

    def _metadata(self, cause: str) -> dict[str, str]:
        success = "" if self.env is None else str(bool(self.env.success())).lower()
        return {"cause": cause, "steps": str(self.log.steps), "success": success}

    def _report(self, result: DeployResult) -> None:
        print(self.budget.table(self.period_s * 1e3), file=sys.stderr)
        print(f"deploy: {result.steps} steps, {result.cause}"
              + ("" if result.success is None else f", success {result.success}")
              + f"; clamps {asdict(result.clamps)}; log {result.log}", file=sys.stderr)
        for n in result.notes:
            print(f"deploy: safe stop: {n}", file=sys.stderr)
        withheld = getattr(self.rig, "withheld", None)
        if withheld is not None:
            print(f"deploy: dry run: nothing sent ({withheld.hand} hand targets, {withheld.arm} arm targets and "
                  f"{withheld.arm_stops} arm stops withheld; /action in the log is what would have been sent)",
                  file=sys.stderr)


def _check(watchdog: DeadlineWatchdog) -> None:
    if watchdog.tripped:
        raise SafetyFault(f"watchdog: {watchdog.tripped}")
