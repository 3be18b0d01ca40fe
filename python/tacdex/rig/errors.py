"""The rig's errors. Each names the component, the port or servo, and what to check, so a
control loop can stop safely and the operator knows which cable to look at.

`RigConfigError` is a bad rig description (a ValueError, like every tacdex input error);
the others are hardware that does not answer or answers wrongly (OSErrors: a serial port,
a network arm, a camera)."""
from __future__ import annotations

from collections.abc import Sequence

from tacdex.errors import InputError, TacdexError


class RigConfigError(InputError):
    """A rig description (TOML) that cannot be used: the message names the file and key."""


class LeapUrdfMismatch(RigConfigError):
    """A URDF offered as LEAP-derived whose joints are not LEAP's official ones: a name
    missing, a joint between other links than LEAP's joint of that name (two swapped), or
    limits off LEAP's. The message names the first such joint."""


class TareRefused(InputError):
    """A tactile tare refused before it was stored: a pad was pressed (the message names it).
    Nothing moved; take the object or the hand off the pad and tare again."""


class DeviceError(TacdexError, OSError):
    """A component failed: not there, not answering, or answering with an error."""

    def __init__(self, component: str, message: str):
        super().__init__(f"{component}: {message}")
        self.component = component


class DeviceUnavailable(DeviceError):
    """The component cannot be opened, or went away (unplugged, powered off, end of a replay)."""


class SdkMissing(DeviceUnavailable):
    """The vendor SDK the adapter is built on is not installed."""

    def __init__(self, component: str, module: str, install: str):
        super().__init__(component, f"the adapter needs the Python module {module!r}, which is not installed ({install})")
        self.module = module


class ServoNotResponding(DeviceError):
    """Dynamixel servos that did not answer: `ids` are their bus ids (= driver joint indices)."""

    def __init__(self, component: str, port: str, ids: Sequence[int], joint_names: Sequence[str], during: str):
        names = ", ".join(f"id {i} (joint {n!r})" for i, n in zip(ids, joint_names))
        noun = "servo" if len(ids) == 1 else "servos"
        super().__init__(component, f"{noun} {names} on {port} did not answer during {during}: "
                                    "check its power and the daisy-chain cable to it")
        self.ids = list(ids)
        self.port = port


class ServoHardwareError(DeviceError):
    """Dynamixel servos whose Hardware Error Status is set (the status packets' alert bit):
    `causes` maps each bus id to its errors ("overload", "overheating", ...). Most turn the
    servo's torque off until a reboot (`DynamixelHand.reboot(ids)`, `tacdex reboot-servos`)."""

    def __init__(self, component: str, port: str, causes: dict[int, list[str]], joint_names: Sequence[str],
                 during: str):
        names = "; ".join(f"servo id {i} (joint {n!r}) on {port}: {', '.join(c)}"
                          for (i, c), n in zip(causes.items(), joint_names))
        ids = ",".join(str(i) for i in causes)
        super().__init__(component, f"hardware error during {during}: {names}. The torque is off until a reboot: "
                                    f"fix the cause (load, heat, supply), then `tacdex reboot-servos --rig RIG --ids {ids}`")
        self.ids = list(causes)
        self.causes = dict(causes)
        self.port = port


class CommunicationError(DeviceError):
    """Packets that came back damaged or with an error status, after the retries."""


class SafetyFault(TacdexError):
    """A safety rule stopped the motion (the message says which): a deadline missed, a stale
    reading, the wrist out of its workspace, an action that must not be sent."""


class UnsafeAction(SafetyFault):
    """An action refused before any of it was sent: a wrong shape, or a NaN or infinite
    value (the message names the part: wrist position, wrist quaternion, or the joint)."""
