"""The exit status of every rig command that moves the robot (`tacdex deploy`, `tacdex
teleop`, `tacdex collect`), one per stop cause; docs/rig.md's "Exit codes" table lists the
same (a test keeps the two equal)."""
from __future__ import annotations

import signal
from enum import IntEnum

from .errors import DeviceError, SafetyFault


class ExitCode(IntEnum):
    DONE = 0  # the run ended as asked: step limit, success, a stop key, the source finished
    SAFETY_STOP = 1  # a safety rule: a bad action, a deadline, a stale reading, the wrist out of its box
    USAGE = 2  # a bad flag, file or description, or a tare refused as a touch (nothing moved)
    DEVICE_FAULT = 3  # a component failed: a servo not answering or in a hardware error, a camera gone
    CANNOT_KEEP_RATE = 4  # refused at start: this machine cannot keep the control rate (nothing moved)
    RATE_MISMATCH = 5  # refused at start: --hz is not the policy's control rate (nothing moved)
    JOINT_MISMATCH = 6  # refused at start: the rig's hand orders or names its joints unlike the policy's (nothing moved)
    SIGINT = 128 + signal.SIGINT  # stopped by Ctrl-C (the shells' 128 + signal number)
    SIGTERM = 128 + signal.SIGTERM


class CannotKeepRate(SafetyFault):
    """Refused at start: a phase of the loop takes longer on this machine than its deadline."""


class RateMismatch(SafetyFault):
    """Refused at start: the loop would step at another rate than the policy was trained at
    (each of its steps, and each step of its action chunks, would last the wrong time)."""


class JointMismatch(SafetyFault):
    """Refused at start: the rig's hand drives another joint than the policy's hand at some
    driver position (each action would move the wrong joints)."""


def exit_code_of(error: BaseException) -> ExitCode:
    """The exit status for a run that `error` ended."""
    if isinstance(error, CannotKeepRate):
        return ExitCode.CANNOT_KEEP_RATE
    if isinstance(error, RateMismatch):
        return ExitCode.RATE_MISMATCH
    if isinstance(error, JointMismatch):
        return ExitCode.JOINT_MISMATCH
    if isinstance(error, SafetyFault):
        return ExitCode.SAFETY_STOP
    if isinstance(error, DeviceError):
        return ExitCode.DEVICE_FAULT
    return ExitCode.USAGE

