"""Teleoperation's errors. Bad keypoint data is an input error (a ValueError, printed as one
line by the CLI); a source that ends or a tracker that loses the hand is a device error
(an OSError), like a camera that goes away, so a capture loop stops the same way."""
from __future__ import annotations

from tacdex.errors import InputError

from ..errors import DeviceUnavailable


class KeypointError(InputError):
    """Keypoints that cannot be used: wrong shape, non-finite, or degenerate (no palm)."""


class KeypointFileError(KeypointError):
    """A keypoint file (npz or json) that cannot be read: the message names the file and key."""


class KeypointsEnded(DeviceUnavailable):
    """A keypoint source has no more frames (the end of a file or replay)."""

    def __init__(self, source: str, message: str):
        super().__init__("keypoints", f"{source}: {message}")


class HandNotTracked(DeviceUnavailable):
    """A live tracker has not seen a hand for longer than its source allows."""

    def __init__(self, seconds: float):
        super().__init__("keypoints", f"the tracker has seen no hand for {seconds:.2f} s: "
                                      "is the hand in the camera's view?")


class RetargetingUnavailable(InputError):
    """dex-retargeting (tacdex[teleop]) is not installed, or the hand has no retargeting spec."""


class TrackerLost(DeviceUnavailable):
    """A live tracker's process ended (crashed, or its camera went away): the message has
    its exit status and the last lines of its stderr."""

    def __init__(self, message: str):
        super().__init__("tracker", message)


class TrackerStale(DeviceUnavailable):
    """A live tracker's process runs but has sent no frame for longer than its source allows
    (a hung camera or tracker): the message says for how long, with its stderr's last lines."""

    def __init__(self, message: str):
        super().__init__("tracker", message)
