"""Tracked hand keypoints: 21 points in the MediaPipe Hands order, expressed in the wrist
frame, stamped on the rig's clock.

MediaPipe order: 0 wrist; thumb 1 CMC, 2 MCP, 3 IP, 4 tip; index 5 MCP, 6 PIP, 7 DIP, 8 tip;
middle 9-12; ring 13-16; pinky 17-20 (same four per finger). HaMeR and other MANO-based
trackers give the same 21 joints in this order (MANO's 16 joints plus its 5 fingertip
vertices, reordered), so any tracker that produces (21, 3) points plugs in here.

The wrist frame (right hand): origin at the wrist (point 0); +x from the wrist to the
middle finger's MCP (9); +y from the ring MCP (13) towards the index MCP (5), made
orthogonal to x; +z = x cross y, out of the back of the hand. The ring finger, not the
pinky, sets y because the LEAP hand has no pinky: the same construction on the robot's
own landmarks then gives the robot's wrist frame (`leap_landmarks.py`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...geometry import matrix_to_quaternion
from .errors import KeypointError

NUM_KEYPOINTS = 21
WRIST, THUMB_TIP, INDEX_MCP, INDEX_TIP, MIDDLE_MCP, MIDDLE_TIP, RING_MCP, RING_TIP = 0, 4, 5, 8, 9, 12, 13, 16
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def finger_keypoints(finger: str) -> list[int]:
    """The four keypoint indices of a finger, from the palm out (thumb: CMC, MCP, IP, tip)."""
    first = 1 + 4 * FINGERS.index(finger)
    return list(range(first, first + 4))


@dataclass(frozen=True)
class HandKeypoints:
    """One tracked hand. `points` are in the wrist frame; the wrist's own pose, in the
    tracker's frame (the camera's, for a camera tracker), is there when the tracker gives
    it: it is what drives the arm in tracked-wrist teleoperation."""

    t_ns: int
    points: np.ndarray  # (21, 3) m, wrist frame, MediaPipe order
    wrist_position: Optional[np.ndarray] = None  # (3,) m, tracker frame
    wrist_quaternion: Optional[np.ndarray] = None  # (4,) wxyz, the wrist frame's orientation in the tracker frame

    def __post_init__(self):
        check_points(self.points, "keypoints")
        if (self.wrist_position is None) != (self.wrist_quaternion is None):
            raise KeypointError("a wrist pose needs both its position and its quaternion")


def check_points(points: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.shape != (NUM_KEYPOINTS, 3):
        raise KeypointError(f"{what} must be ({NUM_KEYPOINTS}, 3) points in MediaPipe order, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise KeypointError(f"{what} has non-finite points at indices {np.flatnonzero(~np.isfinite(p).all(1)).tolist()}")
    return p


def wrist_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), R (3, 3)) of the wrist frame in the points' frame: R's columns are the
    wrist frame's x, y, z axes."""
    p = check_points(points, "keypoints")
    x = p[MIDDLE_MCP] - p[WRIST]
    across = p[INDEX_MCP] - p[RING_MCP]
    if np.linalg.norm(x) < 1e-6 or np.linalg.norm(np.cross(x, across)) < 1e-9:
        raise KeypointError("keypoints are degenerate: the wrist, middle MCP, index MCP and ring MCP "
                            "do not span a palm (a lost track?)")
    x = x / np.linalg.norm(x)
    y = across - x * (across @ x)
    y = y / np.linalg.norm(y)
    return p[WRIST].copy(), np.stack([x, y, np.cross(x, y)], axis=1)


def keypoints_from_tracker(points: np.ndarray, t_ns: int) -> HandKeypoints:
    """A tracker's points (in its own frame, e.g. a camera's, metres) as `HandKeypoints`:
    moved into the wrist frame, with the wrist's pose in the tracker's frame kept."""
    origin, r = wrist_frame(points)
    local = (np.asarray(points, dtype=np.float64) - origin) @ r
    return HandKeypoints(int(t_ns), local, origin, matrix_to_quaternion(r))
