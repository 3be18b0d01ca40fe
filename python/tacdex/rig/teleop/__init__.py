"""Teleoperation of the LEAP hand (and the arm) from a tracked human hand (docs/rig.md,
"Teleoperation"):

    from tacdex.rig import open_rig
    from tacdex.rig.teleop import LeapRetargeter, ReplayKeypointSource, TeleopCommands, run_teleop
    with open_rig("sim") as rig:
        keypoints = ReplayKeypointSource("hand.npz", rig.clock)   # or KeypointFileSource, TrackerSource,
        # LiveTrackerSource (mediapipe_hands.mediapipe_source("0", rig.clock): MediaPipe on a camera)
        commands = TeleopCommands(rig, keypoints, LeapRetargeter(rig.hand_model))
        run_teleop(rig, commands, rate_hz=30)   # or: action = commands() -> TeleopAction

Keypoints (`HandKeypoints`: 21 MediaPipe-order points in the wrist frame) come from a
`KeypointSource`; `LeapRetargeter` turns them into joint targets in the driver's order
with dex-retargeting (tacdex[teleop]); a `WristSource` (hold, tracked, SpaceMouse) gives
the arm's target."""
from __future__ import annotations

from .errors import (HandNotTracked, KeypointError, KeypointFileError, KeypointsEnded, RetargetingUnavailable,
                     TrackerLost, TrackerStale)
from .keypoints import HandKeypoints, keypoints_from_tracker, wrist_frame
from .live import LiveTrackerSource
from .loop import TeleopAction, TeleopCommands, TeleopRun, run_teleop
from .retarget import LeapRetargeter, RetargetConfig
from .sequence import KeypointSequence, load_keypoints, save_keypoints
from .sources import KeypointFileSource, KeypointSource, ReplayKeypointSource, TrackerSource
from .wrist import HoldWrist, SpaceMouseWrist, TrackedWrist, WristSource

__all__ = ["HandKeypoints", "HandNotTracked", "HoldWrist", "KeypointError", "KeypointFileError", "KeypointFileSource",
           "KeypointSequence", "KeypointSource", "KeypointsEnded", "LeapRetargeter", "LiveTrackerSource",
           "ReplayKeypointSource", "RetargetConfig", "RetargetingUnavailable", "SpaceMouseWrist", "TeleopAction",
           "TeleopCommands", "TeleopRun", "TrackedWrist", "TrackerLost", "TrackerSource", "TrackerStale", "WristSource",
           "keypoints_from_tracker", "load_keypoints", "run_teleop", "save_keypoints", "wrist_frame"]
