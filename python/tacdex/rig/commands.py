"""What drives a rig during demonstration capture: a `CommandSource` yields one commanded
action per control step, given the step's observation. Teleoperation (`tacdex teleop`'s
keypoints -> retargeting -> wrist) is one; so are the simulator's scripted experts
(`SimExpertSource`) and a log's actions played back (`LogActionSource`).

An action is the layout the policies use and the sim demos log on /action: wrist target
position (3, m) and wxyz quaternion (4), then the hand's joint targets in driver order
(`ACTION_NAMES_WRIST` + the hand's joint names)."""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional, Protocol, runtime_checkable

import numpy as np

from .errors import UnsafeAction
from .rig import Rig
from .states import ArmCommand, HandCommand, RigObservation

#: The wrist part of an action, as `tacdex.sim.tasks.base.WRIST_ACTION_NAMES` and the
#: policy's `arm_hand.ARM_POSE_NAMES` name it (a test keeps the three equal; importing either here
#: would import MuJoCo or torch).
ACTION_NAMES_WRIST = ("wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz")


@dataclass(frozen=True)
class RigAction:
    wrist_position: np.ndarray  # (3,) m, arm base frame
    wrist_quaternion: np.ndarray  # (4,) wxyz
    hand: np.ndarray  # (J,) rad, driver order

    @classmethod
    def from_vector(cls, a, n_joints: int) -> "RigAction":
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (7 + n_joints,):
            raise ValueError(f"an action is ({7 + n_joints},) = wrist position 3 + wxyz quaternion 4 + {n_joints} joint "
                             f"targets, got shape {a.shape}")
        return cls(a[:3].copy(), a[3:7].copy(), a[7:].copy())

    @classmethod
    def checked(cls, a, joint_names: Sequence[str]) -> "RigAction":
        """An action (a RigAction, a TeleopAction or a (7 + J,) vector) that may be sent:
        `UnsafeAction` for a wrong shape or a NaN or infinite value, naming the part."""
        if hasattr(a, "vector"):
            a = a.vector()
        try:
            v = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise UnsafeAction(f"the action is not an array of numbers ({e})") from e
        n = len(joint_names)
        if v.shape != (7 + n,):
            raise UnsafeAction(f"the action has shape {v.shape}, not ({7 + n},) = wrist position 3 + wxyz "
                               f"quaternion 4 + {n} joint targets: nothing sent")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            parts = [ACTION_NAMES_WRIST[i] if i < 7 else f"joint {joint_names[i - 7]!r}" for i in bad]
            raise UnsafeAction(f"the action has non-finite values ({', '.join(f'{p} = {v[i]}' for p, i in zip(parts, bad))}): "
                               "nothing sent")
        if np.linalg.norm(v[3:7]) < 1e-9:
            raise UnsafeAction("the action's wrist quaternion has zero length: nothing sent")
        return cls(v[:3].copy(), v[3:7].copy(), v[7:].copy())

    def vector(self) -> np.ndarray:
        return np.concatenate([self.wrist_position, self.wrist_quaternion, self.hand])


@dataclass(frozen=True)
class SentAction:
    """An action as the rig was told it: the hand's targets after clipping, the quaternion
    normalised, each stamped when sent. `arm` is None on a rig without an arm."""

    hand: HandCommand
    arm: Optional[ArmCommand]

    @property
    def t_ns(self) -> int:
        return self.hand.t_ns

    def vector(self, requested: RigAction) -> np.ndarray:
        """The logged /action: what was sent, in the action layout (on a rig without an arm,
        the wrist part is the one asked for, as no arm changed it)."""
        pose = (np.concatenate([requested.wrist_position, requested.wrist_quaternion]) if self.arm is None
                else np.concatenate([self.arm.position, self.arm.quaternion]))
        return np.concatenate([pose, self.hand.position])


def send_action(rig: Rig, action: RigAction) -> SentAction:
    """Send the hand's and the arm's targets, both checked first (`RigAction.checked`): a
    bad action reaches neither."""
    action = RigAction.checked(action, rig.hand.joint_names)
    hand = rig.hand.command(action.hand)
    arm = rig.arm.command(action.wrist_position, action.wrist_quaternion) if rig.arm is not None else None
    return SentAction(hand, arm)


@runtime_checkable
class CommandSource(Protocol):
    """One commanded action per control step of an episode."""

    def begin(self, rig: Rig, seed: int) -> None:
        """A new episode starts (after `rig.begin_episode(seed)`)."""

    def next(self, obs: RigObservation) -> Optional[RigAction]:
        """The action for this step, or None when the source has finished the episode."""


class SimExpertSource:
    """The simulated task's scripted expert (`make_task(name).expert(env)`) on a `SimRig`
    opened with that task: the demonstrations `tacdex sim demos` writes, through the rig.
    It runs on the simulator only, so its actions are sent as they are (`guarded`): its
    demos stay step for step those of `tacdex sim demos`."""

    guarded = False

    def __init__(self):
        self.expert = None
        self.env = None

    def begin(self, rig: Rig, seed: int) -> None:
        env = getattr(rig, "env", None)
        if env is None:
            raise ValueError("the scripted expert needs a SimRig opened with a task ([sim] task = \"...\")")
        self.env = env
        self.n_joints = len(rig.hand.joint_names)
        self.expert = env.task.expert(env)

    def next(self, obs: RigObservation) -> Optional[RigAction]:
        try:
            a = next(self.expert)
        except StopIteration:
            return None
        # experts read the step count (sort's decision step); TaskEnv.step counts it
        self.env.t += 1
        return RigAction.from_vector(a, self.n_joints)


class LogActionSource:
    """The /action stream of a tacdex log played back, one action per step, open loop."""

    def __init__(self, path: str | os.PathLike):
        from tacdex.io import read_episode

        ep = read_episode(path)
        rows = np.isfinite(ep.actions).all(axis=1) if ep.actions.size else np.zeros(len(ep), bool)
        self.actions = ep.actions[rows]
        if not len(self.actions):
            raise ValueError(f"{path}: no /action messages to replay")
        self.path = os.fspath(path)
        self.k = 0

    def begin(self, rig: Rig, seed: int) -> None:
        self.n_joints = len(rig.hand.joint_names)
        self.k = 0

    def wrist_targets(self) -> np.ndarray:
        """(N, 3) the log's wrist target positions (m): collect boxes the replay's workspace
        around them (`safety.workspace_of_targets`)."""
        return self.actions[:, :3]

    def next(self, obs: RigObservation) -> Optional[RigAction]:
        if self.k >= len(self.actions):
            return None
        a = self.actions[self.k]
        self.k += 1
        return RigAction.from_vector(a, self.n_joints)
