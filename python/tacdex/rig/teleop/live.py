"""A live tracker as a keypoint source: a tracker process printing one JSON line a frame
(tracker/mediapipe_track.py --camera N --stream, in its own environment:
`mediapipe_hands.mediapipe_source` starts it), read by a thread that keeps the newest
frame, so the control loop never waits on the camera or the tracker:

    with mediapipe_source("0", rig.clock) as keypoints:   # a camera's index, or a video played as one
        run_teleop(rig, TeleopCommands(rig, keypoints, LeapRetargeter(rig.hand_model)))

A line is `{"t_ns": int, "clock": "monotonic" | "video", "keypoints": [[x, y, z] x 21] | null}`
(points in the tracker's frame, a camera's, metres). `read()` returns at once:

- the newest hand, in the wrist frame, stamped on the rig's clock at its capture: a
  "monotonic" stamp (CLOCK_MONOTONIC, which a real rig's clock is) is carried over as the
  frame's age, so on the robot the stamp is the capture time itself; other stamps count
  from the line's arrival;
- after a frame without a hand (or with a degenerate palm): the last hand, with its own
  stamp, for up to `max_age_s`, then `HandNotTracked`;
- no line for `stale_s`: `TrackerStale`; the process ended: `TrackerLost`, with its exit
  status and its stderr's last lines (exit 0, the end of a played video: `KeypointsEnded`).

`wait_ready()` (`TeleopCommands.begin` calls it, before the loop's clock starts) blocks until
the tracker is up and sees a hand, up to `start_timeout_s`: MediaPipe takes seconds to load.
`close()` stops the process (SIGTERM, then SIGKILL), as do the source's garbage collection
and the interpreter's exit; a tracker whose parent was killed exits at its next frame (its
stdout pipe breaks)."""
from __future__ import annotations

import json
import subprocess
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np

from ..clock import Clock
from .errors import HandNotTracked, KeypointError, KeypointsEnded, TrackerLost, TrackerStale
from .keypoints import HandKeypoints, check_points, keypoints_from_tracker, wrist_frame
from .sources import KeypointSource


def monotonic_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


@dataclass(frozen=True)
class TrackerFrame:
    """One line of the stream, as the reader thread took it."""

    seq: int  # lines taken so far, this one included
    points: Optional[np.ndarray]  # (21, 3) tracker frame; None: no hand (or an unusable one)
    capture_ns: int  # CLOCK_MONOTONIC: the tracker's capture stamp, else the arrival
    arrival_ns: int  # CLOCK_MONOTONIC when the line was read


class _Stream:
    """What the reader threads share with the source (and nothing that holds the source,
    so that its garbage collection can stop the process)."""

    def __init__(self, stderr_lines: int):
        self.changed = threading.Condition()
        self.newest: Optional[TrackerFrame] = None
        self.newest_hand: Optional[TrackerFrame] = None  # the newest frame that had a hand
        self.hands = 0  # frames with a hand
        self.ended = False  # stdout closed: the process exited (or closed it)
        self.noise = 0  # stdout lines that were not frames
        self.stderr: deque[str] = deque(maxlen=stderr_lines)

    def take(self, line: str, now: int) -> None:
        try:
            obj = json.loads(line)
            kp, t_ns = obj.get("keypoints"), obj.get("t_ns")
        except (ValueError, AttributeError):
            with self.changed:
                self.noise += 1
                self.stderr.append(f"(stdout) {line.rstrip()[:200]}")
            return
        points = None
        if kp is not None:
            try:
                points = check_points(np.asarray(kp, dtype=np.float64), "tracked keypoints")
                wrist_frame(points)
            except (KeypointError, TypeError, ValueError):
                points = None  # a degenerate palm is a lost hand, not a stop
        capture = now
        if obj.get("clock") == "monotonic" and isinstance(t_ns, int) and 0 <= now - t_ns < 60e9:
            capture = t_ns
        with self.changed:
            seq = 1 if self.newest is None else self.newest.seq + 1
            self.newest = TrackerFrame(seq, points, capture, now)
            if points is not None:
                self.newest_hand = self.newest
                self.hands += 1
            self.changed.notify_all()

    def end(self) -> None:
        with self.changed:
            self.ended = True
            self.changed.notify_all()


def _read_stdout(pipe, stream: _Stream) -> None:
    try:
        for line in pipe:
            stream.take(line, monotonic_ns())
    except (OSError, ValueError):
        pass  # the pipe closed under us
    finally:
        stream.end()
        pipe.close()


def _read_stderr(pipe, stream: _Stream) -> None:
    try:
        for line in pipe:
            if line.strip():
                with stream.changed:
                    stream.stderr.append(line.rstrip()[:300])
    except (OSError, ValueError):
        pass
    finally:
        pipe.close()


def _stop(proc: subprocess.Popen, timeout_s: float) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class TrackerProcess:
    """A tracker subprocess and the threads reading its stdout (frames) and stderr (kept,
    its last `stderr_lines` lines, for the error that reports it)."""

    def __init__(self, command: Sequence[str], env: Optional[Mapping[str, str]] = None, name: str = "the tracker",
                 stderr_lines: int = 20, stop_timeout_s: float = 2.0):
        self.name = name
        self.command = [str(c) for c in command]
        self.stream = _Stream(stderr_lines)
        try:
            # its own session: a terminal's Ctrl-C reaches this process, whose close() stops it
            self.proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, env=None if env is None else dict(env), text=True,
                                         bufsize=1, start_new_session=True)
        except OSError as e:
            raise TrackerLost(f"{name} could not start ({e}): {' '.join(self.command)}") from e
        self._stopper = weakref.finalize(self, _stop, self.proc, stop_timeout_s)
        self._threads = [threading.Thread(target=_read_stdout, args=(self.proc.stdout, self.stream), daemon=True,
                                          name="tracker-stdout"),
                         threading.Thread(target=_read_stderr, args=(self.proc.stderr, self.stream), daemon=True,
                                          name="tracker-stderr")]
        for t in self._threads:
            t.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def newest(self) -> Optional[TrackerFrame]:
        with self.stream.changed:
            return self.stream.newest

    def newest_hand(self) -> Optional[TrackerFrame]:
        with self.stream.changed:
            return self.stream.newest_hand

    def wait_newer(self, seq: int, deadline_ns: int) -> Optional[TrackerFrame]:
        """The newest frame once there is one after `seq` (or the stream ended, or the deadline passed)."""
        with self.stream.changed:
            self.stream.changed.wait_for(
                lambda: self.stream.ended or (self.stream.newest is not None and self.stream.newest.seq > seq),
                timeout=max(0.0, (deadline_ns - monotonic_ns()) / 1e9))
            return self.stream.newest

    @property
    def ended(self) -> bool:
        with self.stream.changed:
            return self.stream.ended

    def stderr_tail(self, lines: int = 5) -> str:
        self._threads[1].join(timeout=0.5 if self.proc.poll() is not None else 0.0)  # the last words of a dead one
        with self.stream.changed:
            tail = list(self.stream.stderr)[-lines:]
        return " | ".join(tail) if tail else "nothing on its stderr"

    def failure(self) -> Exception:
        """The error for a stream that ended: `KeypointsEnded` for exit 0, else `TrackerLost`."""
        try:
            rc = self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            return TrackerLost(f"{self.name} closed its output but still runs: {self.stderr_tail()}")
        with self.stream.changed:
            frames = 0 if self.stream.newest is None else self.stream.newest.seq
            seen = f"{frames} frames ({self.stream.hands} with a hand)"
        if rc == 0:
            return KeypointsEnded(self.name, f"its stream ended after {seen}")
        status = f"was killed by signal {-rc}" if rc < 0 else f"exited with status {rc}"
        return TrackerLost(f"{self.name} {status} after {seen}: {self.stderr_tail()}")

    def close(self) -> None:
        """Stop the process (SIGTERM, then SIGKILL after the stop timeout); idempotent."""
        self._stopper()
        for t in self._threads:
            t.join(timeout=1.0)


class LiveTrackerSource(KeypointSource):
    """A streaming tracker process as a keypoint source (this module's docstring)."""

    def __init__(self, command: Sequence[str], clock: Clock, *, env: Optional[Mapping[str, str]] = None,
                 name: str = "the tracker", max_age_s: float = 0.5, stale_s: float = 1.0,
                 start_timeout_s: float = 60.0, stop_timeout_s: float = 2.0):
        super().__init__(clock)
        self.name = name
        self.max_age_s = max_age_s
        self.stale_s = stale_s
        self.start_timeout_s = start_timeout_s
        self.process = TrackerProcess(command, env, name, stop_timeout_s=stop_timeout_s)
        self._ready = False
        self._held: Optional[HandKeypoints] = None  # the newest hand, converted
        self._held_seq = 0

    def wait_ready(self, timeout_s: Optional[float] = None) -> None:
        """Block until the tracker sends a hand (at once when its newest frame has one):
        `TrackerStale` when it sends nothing in time, `HandNotTracked` when it runs but sees
        no hand, `TrackerLost` when it exits."""
        start = monotonic_ns()
        deadline = start + int(1e9 * (self.start_timeout_s if timeout_s is None else timeout_s))
        seen = 0
        while True:
            frame = self.process.newest()
            if frame is not None and frame.points is not None and monotonic_ns() - frame.arrival_ns <= self.stale_s * 1e9:
                self._ready = True
                return
            if self.process.ended:
                raise self.process.failure()
            now = monotonic_ns()
            if now >= deadline:
                if frame is None:
                    raise TrackerStale(f"{self.name} sent no frame in {(now - start) / 1e9:.1f} s of waiting for "
                                       f"it: {self.process.stderr_tail()}")
                self._check_fresh(frame, now)
                raise HandNotTracked((now - start) / 1e9)
            seen = frame.seq if frame is not None else seen
            self.process.wait_newer(seen, deadline)

    def read(self) -> HandKeypoints:
        if not self._ready:
            self.wait_ready()
        if self.process.ended:
            raise self.process.failure()
        frame, hand = self.process.newest(), self.process.newest_hand()
        now = monotonic_ns()
        self._check_fresh(frame, now)
        if hand.seq != self._held_seq:  # a new hand: into the wrist frame, stamped at its capture
            stamp = self.clock.now_ns() - max(0, now - hand.capture_ns)
            if self._held is not None:
                stamp = max(stamp, self._held.t_ns)  # stamps never go back
            self._held = keypoints_from_tracker(hand.points, stamp)
            self._held_seq = hand.seq
        if frame is not hand:  # no hand in the newest frame: the last one, held for max_age_s
            age_s = (now - hand.capture_ns) / 1e9
            if age_s > self.max_age_s:
                raise HandNotTracked(age_s)
        return self._held

    def _check_fresh(self, frame: TrackerFrame, now: int) -> None:
        silent_s = (now - frame.arrival_ns) / 1e9
        if silent_s > self.stale_s:
            raise TrackerStale(f"{self.name} has sent no frame for {silent_s:.2f} s (after {frame.seq} frames): "
                               f"{self.process.stderr_tail()}")

    @property
    def frames(self) -> int:
        """Lines taken from the tracker so far."""
        frame = self.process.newest()
        return 0 if frame is None else frame.seq

    def close(self) -> None:
        self.process.close()
