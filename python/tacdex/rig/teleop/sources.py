"""Where keypoints come from. A `KeypointSource` returns the newest `HandKeypoints` on each
`read()`, stamped on the rig's clock; teleoperation uses nothing else, so a file, a replay
and a live tracker are interchangeable:

- `KeypointFileSource`: a keypoint file, one frame per read (offline retargeting, tests);
- `ReplayKeypointSource`: a sequence played in time on the rig's clock, as a live tracker
  would deliver it (the frame whose capture time has come);
- `TrackerSource`: any tracker as a function returning (21, 3) points in its own frame,
  or None when it sees no hand. This is how HaMeR (or any MANO-based tracker) plugs in:
  `TrackerSource(lambda: hamer_points(camera.read().color), rig.clock)`;
- `live.LiveTrackerSource`: a tracker process streaming JSON lines, read by a thread, the
  newest frame kept: MediaPipe Hands in its own environment
  (`mediapipe_hands.mediapipe_source`, `tacdex teleop --tracker mediapipe --camera N`)."""
from __future__ import annotations

import os
from abc import ABC, abstractmethod
from typing import Callable, Optional

import numpy as np

from ..clock import Clock
from .errors import HandNotTracked, KeypointsEnded
from .keypoints import HandKeypoints, keypoints_from_tracker
from .sequence import KeypointSequence, load_keypoints


class KeypointSource(ABC):
    def __init__(self, clock: Clock):
        self.clock = clock

    @abstractmethod
    def read(self) -> HandKeypoints:
        """The newest keypoints; `KeypointsEnded` when there will be no more."""

    def wait_ready(self, timeout_s: Optional[float] = None) -> None:
        """Block until the source can deliver (a live tracker: up, and seeing a hand);
        teleoperation calls it before its clock starts. Default: ready at once."""

    def close(self) -> None:
        """Release the tracker (override)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sequence(source: KeypointSequence | str | os.PathLike) -> tuple[KeypointSequence, str]:
    if isinstance(source, KeypointSequence):
        return source, "keypoint sequence"
    return load_keypoints(source), str(source)


class KeypointFileSource(KeypointSource):
    """Frame after frame of a file (or a `KeypointSequence`), each stamped when it is read."""

    def __init__(self, source: KeypointSequence | str | os.PathLike, clock: Clock):
        super().__init__(clock)
        self.sequence, self.name = _sequence(source)
        self._next = 0

    def read(self) -> HandKeypoints:
        if self._next >= len(self.sequence):
            raise KeypointsEnded(self.name, f"all {len(self.sequence)} frames read")
        self._next += 1
        return self.sequence.frame(self._next - 1, self.clock.now_ns())


class ReplayKeypointSource(KeypointSource):
    """A sequence played at its own pace on `clock`, from the first read on: each read gets
    the newest frame whose capture time (relative to the first frame) has passed. At the end
    it starts over (`loop`) or ends."""

    def __init__(self, source: KeypointSequence | str | os.PathLike, clock: Clock, loop: bool = False):
        super().__init__(clock)
        self.sequence, self.name = _sequence(source)
        self.loop = loop
        self._offsets = self.sequence.t_ns - self.sequence.t_ns[0]
        self._start_ns: Optional[int] = None

    def read(self) -> HandKeypoints:
        now = self.clock.now_ns()
        if self._start_ns is None:
            self._start_ns = now
        elapsed, span = now - self._start_ns, int(self._offsets[-1])
        if elapsed > span:
            if not self.loop:
                raise KeypointsEnded(self.name, f"replay ended after {len(self.sequence)} frames ({span / 1e9:.2f} s)")
            elapsed %= max(span, 1)
        i = int(np.searchsorted(self._offsets, elapsed, side="right")) - 1
        return self.sequence.frame(i, self._start_ns + int(self._offsets[i]))


class TrackerSource(KeypointSource):
    """A tracker function as a source. When it sees no hand (returns None) the last
    keypoints are returned, stamped when they were seen, for up to `max_age_s`: a blink of
    the tracker holds the pose instead of stopping the operator."""

    def __init__(self, track: Callable[[], Optional[np.ndarray]], clock: Clock, max_age_s: float = 0.5,
                 close: Optional[Callable[[], None]] = None):
        super().__init__(clock)
        self.track = track
        self.max_age_s = max_age_s
        self._close = close
        self._last: Optional[HandKeypoints] = None
        self._since_ns = clock.now_ns()

    def read(self) -> HandKeypoints:
        now = self.clock.now_ns()
        points = self.track()
        if points is not None:
            self._last = keypoints_from_tracker(points, now)
            return self._last
        age_s = (now - (self._last.t_ns if self._last is not None else self._since_ns)) / 1e9
        if self._last is None or age_s > self.max_age_s:  # nothing to hold yet, or held too long
            raise HandNotTracked(age_s)
        return self._last

    def close(self) -> None:
        if self._close is not None:
            self._close()
