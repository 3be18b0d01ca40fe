"""A dry run on the robot: every device opened and read, the policy (or the command
source) run, and nothing sent to an actuator. `open_rig(..., dry_run=True)` opens the hand
and the arm read-only (the Dynamixel hand without a write: no torque-on, no gains, no goal;
the UR arm without its control interface; the xArm without servo mode), then `dry_run`
puts a `WithheldHand` and a `WithheldArm` in their place: their `command()` checks and
clips a target as the real one does, and keeps it instead of sending it, so the log's
/action is what would have been sent."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .devices import ArmDevice, HandDevice
from .rig import Rig
from .states import ArmState, HandState


@dataclass
class Withheld:
    """What a dry run kept from the actuators."""

    hand: int = 0  # hand targets
    arm: int = 0  # arm targets
    arm_stops: int = 0  # stop() calls (the safe stop's)


class WithheldHand(HandDevice):
    """Reads the hand; keeps every target (checked and clipped by `command()`) unsent."""

    def __init__(self, inner: HandDevice, withheld: Withheld):
        super().__init__(inner.hand, inner.clock)
        self.inner, self.withheld = inner, withheld
        self.lower, self.upper = inner.lower, inner.upper  # the adapter's (a joint found past a limit widens it)

    def read(self) -> HandState:
        return self.inner.read()

    def _send(self, position: np.ndarray) -> None:
        self.withheld.hand += 1

    def _close(self) -> None:
        self.inner.close()


class WithheldArm(ArmDevice):
    """Reads the arm; keeps every target and stop unsent."""

    def __init__(self, inner: ArmDevice, withheld: Withheld):
        super().__init__(inner.clock)
        self.inner, self.withheld = inner, withheld

    def read(self) -> ArmState:
        return self.inner.read()

    def _send(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        self.withheld.arm += 1

    def stop(self) -> None:
        self.withheld.arm_stops += 1

    def _close(self) -> None:
        self.inner.close()


def dry_run(rig: Rig) -> Rig:
    """`rig` with its hand and arm withholding every command (in place; returned).
    `rig.withheld` counts what was kept back."""
    rig.withheld = Withheld()
    rig.hand = WithheldHand(rig.hand, rig.withheld)
    if rig.arm is not None:
        rig.arm = WithheldArm(rig.arm, rig.withheld)
    return rig


def is_dry_run(rig: Rig) -> bool:
    return isinstance(getattr(rig, "withheld", None), Withheld)
