"""MediaPipe Hands from the project's environment: the tracker runs in its own environment
(`make tracker` makes .venv-tracker: mediapipe 0.10.21, whose wheel ships the hand models,
needs numpy < 2 and protobuf < 5, which the project's pins exclude), as a subprocess
(the checkout's tracker/mediapipe_track.py): offline, writing the keypoint file that
`tacdex teleop --keypoints` and `tacdex collect --source teleop:KEYPOINTS` read; live,
streaming a camera's landmarks into a `live.LiveTrackerSource` (`mediapipe_source`).

    tacdex track --render --out hand.npz       # a rendered hand video, tracked, retargeted, round-trip error
    tacdex track --video hand.mp4 --out hand.npz
    tacdex teleop --rig sim --tracker mediapipe --camera 0          # live, from a webcam
    tacdex collect --rig sim --source teleop:mediapipe:0 --out demos"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from tacdex.errors import InputError

REPO = Path(__file__).resolve().parents[4]


class TrackerUnavailable(InputError):
    """The tracker's environment is not there."""


def tracker_python() -> Path:
    """The tracker environment's interpreter: $TACDEX_TRACKER_PYTHON, else the checkout's
    .venv-tracker (`make tracker`)."""
    given = os.environ.get("TACDEX_TRACKER_PYTHON")
    python = Path(given) if given else REPO / ".venv-tracker" / "bin" / "python"
    if not python.exists():
        raise TrackerUnavailable(f"no MediaPipe tracker environment at {python}: run `make tracker` in {REPO} "
                                 "(or set TACDEX_TRACKER_PYTHON to a Python with mediapipe 0.10.21)")
    return python


def tracker_script() -> Path:
    """The tracker: $TACDEX_TRACKER_SCRIPT, else the checkout's tracker/mediapipe_track.py."""
    script = Path(os.environ.get("TACDEX_TRACKER_SCRIPT") or REPO / "tracker" / "mediapipe_track.py")
    if not script.exists():
        raise TrackerUnavailable(f"no MediaPipe tracker script at {script}: it ships in the tacdex checkout "
                                 "(tracker/), or set TACDEX_TRACKER_SCRIPT")
    return script


def tracker_env() -> dict:
    """The tracker's environment: this one, with MediaPipe's and TFLite's info logs off."""
    return dict(os.environ, GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="2")


def stream_command(camera: str | int, *, hand: str = "right", fps: float = 30.0, loop: bool = False,
                   static: bool = False, min_confidence: float = 0.5) -> list[str]:
    """The tracker streaming `camera` (an index, or a video played as a camera at its own
    times or `fps`, from the start again with `loop`) as JSON lines."""
    return [str(tracker_python()), "-u", "-P", str(tracker_script()), "--camera", str(camera), "--stream",
            "--hand", hand, "--fps", str(fps), "--min-confidence", str(min_confidence)] + \
        (["--loop"] if loop else []) + (["--static"] if static else [])


def mediapipe_source(camera: str | int, clock, *, hand: str = "right", fps: float = 30.0, loop: bool = False,
                     static: bool = False, min_confidence: float = 0.5, **options):
    """MediaPipe Hands live: a `LiveTrackerSource` over the tracker streaming `camera`
    (`stream_command`); `options` are the source's (max_age_s, stale_s, start_timeout_s)."""
    from .live import LiveTrackerSource

    command = stream_command(camera, hand=hand, fps=fps, loop=loop, static=static, min_confidence=min_confidence)
    return LiveTrackerSource(command, clock, env=tracker_env(), name=f"the MediaPipe tracker (camera {camera})",
                             **options)


def track_video(video: str | os.PathLike, out: str | os.PathLike, *, hand: str = "right", static: bool = True,
                min_confidence: float = 0.5, timeout_s: float = 600.0) -> dict:
    """Track the hand in `video` (a video file, an image directory or an .npz of frames) into
    the keypoint file `out` (frame "tracker"); returns {frames, tracked, out}."""
    cmd = [str(tracker_python()), "-P", str(tracker_script()), "--video", str(video), "--out", str(out), "--hand", hand,
           "--min-confidence", str(min_confidence)] + (["--static"] if static else [])
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=tracker_env())
    summary = next((line for line in reversed(done.stderr.splitlines()) if line.startswith("{")), None)
    if done.returncode != 0 or summary is None:
        tail = " | ".join(done.stderr.strip().splitlines()[-3:])
        raise InputError(f"the MediaPipe tracker failed on {video} (exit {done.returncode}): {tail}")
    return json.loads(summary)


@dataclass(frozen=True)
class RoundTrip:
    """A tracked video against its ground truth, frame by frame (the tracked frames), in two
    parts: what the tracker gets wrong (its keypoints against the true ones, and the LEAP
    targets they give against those the true keypoints give) and what retargeting alone
    cannot do (the LEAP pose retargeted from the true keypoints, whose wrist-to-keypoint
    vectors, the 12 the retargeter matches, still differ from the human hand's), beside the
    two together (the pose retargeted from the tracked keypoints, the same vectors against
    the true hand's)."""

    frames: int
    tracked: int
    keypoint_mm: np.ndarray  # (tracked, 21) tracked vs true keypoint, wrist frame, mm
    joint_rad: np.ndarray  # (tracked, 16) LEAP targets from the tracked vs from the true keypoints
    retarget_truth_mm: np.ndarray  # (tracked, 12) the LEAP pose from the true keypoints vs them (the floor)
    retarget_tracked_mm: np.ndarray  # (tracked, 12) the LEAP pose from the tracked keypoints vs the true ones

    def summary(self) -> dict:
        j = np.abs(self.joint_rad)
        return {"frames": self.frames, "tracked": self.tracked,
                "keypoint_mm": {"mean": round(float(self.keypoint_mm.mean()), 1),
                                "tips_mean": round(float(self.keypoint_mm[:, 4::4].mean()), 1),
                                "max": round(float(self.keypoint_mm.max()), 1)},
                "joint_rad": {"mean": round(float(j.mean()), 3), "p95": round(float(np.percentile(j, 95)), 3),
                              "max": round(float(j.max()), 3)},
                "retarget_mm": {which: {"mean": round(float(e.mean()), 1), "max": round(float(e.max()), 1)}
                                for which, e in (("truth", self.retarget_truth_mm),
                                                 ("tracked", self.retarget_tracked_mm))}}

    def describe(self) -> str:
        """The round trip in words: the retargeting's floor, then what the tracker adds."""
        s = self.summary()
        r = s["retarget_mm"]
        return (f"round trip over the {self.tracked} of {self.frames} frames the tracker found: the LEAP pose "
                f"retargeted from the true keypoints is {r['truth']['mean']} mm from the human hand on average (the "
                f"retargeter's 12 wrist-to-keypoint vectors, at the human hand's size: what retargeting alone "
                f"leaves), from the tracked keypoints {r['tracked']['mean']} mm; the tracker's keypoints are "
                f"{s['keypoint_mm']['mean']} mm from the true ones ({s['keypoint_mm']['tips_mean']} at the "
                f"fingertips) and move the LEAP targets {s['joint_rad']['mean']} rad on average "
                f"(p95 {s['joint_rad']['p95']}) from those of the true keypoints")


def round_trip(truth: np.ndarray, keypoint_file: str | os.PathLike, hand=None, hand_length_m: float = 0.189) -> RoundTrip:
    """Retarget the tracked keypoints and the true ones (`truth`, (N, 21, 3), any frame)
    to LEAP joint targets and compare (`RoundTrip`): the error the tracker adds to
    teleoperation, beside the one retargeting leaves on the true keypoints."""
    from .keypoints import keypoints_from_tracker
    from .leap_landmarks import driver_to_urdf, landmark_positions
    from .retarget import VECTOR_TASK_KEYPOINTS, LeapRetargeter, RetargetConfig

    z = np.load(keypoint_file, allow_pickle=False)
    index, tracked = z["frame_index"], z["keypoints"]
    retarget = LeapRetargeter(hand, RetargetConfig(human_hand_length_m=hand_length_m))
    true_kp = [keypoints_from_tracker(truth[i], 0) for i in index]

    def leap_vectors(q: np.ndarray) -> np.ndarray:
        """The retargeter's vectors on the LEAP at `q`, at the human hand's size (palm_lower frame)."""
        p = landmark_positions(retarget.hand.robot, driver_to_urdf(retarget.hand, q))
        return np.array([p[k] - p[0] for k in VECTOR_TASK_KEYPOINTS]) / retarget.scaling

    try:
        q_of, vec_err = {}, {}
        for which, points in (("truth", true_kp), ("tracked", [keypoints_from_tracker(p, 0) for p in tracked])):
            retarget.reset()
            q_of[which] = np.stack([retarget.retarget(kp) for kp in points])
            vec_err[which] = np.stack([1e3 * np.linalg.norm(leap_vectors(q) - retarget.reference_vectors(kp), axis=1)
                                       for q, kp in zip(q_of[which], true_kp)])
        kp_err = [1e3 * np.linalg.norm(keypoints_from_tracker(p, 0).points - kp.points, axis=1)
                  for p, kp in zip(tracked, true_kp)]
    finally:
        retarget.close()
    return RoundTrip(len(truth), len(index), np.stack(kp_err), q_of["tracked"] - q_of["truth"],
                     vec_err["truth"], vec_err["tracked"])


def main_track(args) -> int:
    """`tacdex track`."""
    out = Path(args.out)
    video, truth = args.video, None
    if args.render:
        from .rendered_hand import render_hand_video

        rendered = render_hand_video(frames_between=args.frames_between, seed=args.seed)
        video = rendered.save(out.with_name(out.stem + "_video.npz"))
        truth = rendered.truth
    elif video is None:
        raise InputError("give --video VIDEO or --render")
    elif Path(video).suffix == ".npz":
        with np.load(video, allow_pickle=False) as z:
            truth = z["truth"] if "truth" in z.files else None
    result = track_video(video, out, hand=args.hand, static=not args.tracking, min_confidence=args.min_confidence)
    report = {"video": str(video), **result}
    if truth is not None and result["tracked"]:
        trip = round_trip(truth, out, hand_length_m=args.hand_length)
        report["round_trip"] = trip.summary()
        print(f"tacdex track: {trip.describe()}", file=sys.stderr)
    print(json.dumps(report))
    return 0
