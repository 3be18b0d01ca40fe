"""MediaPipe Hands as a hand tracker, run in its own environment (`make tracker`:
.venv-tracker from tracker/requirements.txt: mediapipe 0.10.21 with the hand models its
wheel ships, numpy < 2 and protobuf < 5, which the project's environment cannot hold), so
it lives outside the tacdex package and imports nothing of it; `tacdex track`
(`tacdex.rig.teleop.mediapipe_hands`) runs it as a subprocess:

    .venv-tracker/bin/python tracker/mediapipe_track.py --video V --out K.npz   # a recorded video
    .venv-tracker/bin/python tracker/mediapipe_track.py --camera 0 --stream     # live: JSON lines
    .venv-tracker/bin/python tracker/mediapipe_track.py --camera V --stream     # a video played as a camera

A video is a file OpenCV reads (.mp4, .avi, ...), a directory of images (in name order),
or an .npz with `frames` (N, H, W, 3) uint8 RGB and optionally `t_ns` (N,). Each frame's
hand (the first found, or the one of `--hand`) is written as MediaPipe's 21 world
landmarks (metres, about the hand's centre, in the camera's axes): the keypoint file of
`tacdex.rig.teleop.sequence` with frame "tracker", plus `frame_index` (the video frame each
row is from; frames without a hand are left out and counted). `--stream` prints one JSON
object a frame, `{"t_ns": ..., "clock": ..., "keypoints": [[x, y, z] x 21] or null}`, and
flushes it; "clock" says what t_ns counts: "monotonic" (CLOCK_MONOTONIC at capture, the rig's
clock: a camera, or a video played as one) or "video" (the video's own time, from 0).

`--camera` takes a camera's index or a video (file, image directory, .npz) played as a live
camera would deliver it: each frame at its time (its `t_ns`, else `--fps`) from the start,
stamped CLOCK_MONOTONIC when delivered, a frame the tracker is too slow for dropped (a
camera's reader sees only its newest frames), from the start again with `--loop`; a test's
or a demo's stand-in for a webcam (`tacdex teleop --tracker mediapipe --camera V`)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def frames_of(video: str, fps: float):
    """(t_ns, RGB uint8 frame) of a video file, an image directory or an .npz of frames."""
    path = Path(video)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            frames = z["frames"]
            t_ns = z["t_ns"] if "t_ns" in z.files else (np.arange(len(frames)) * 1e9 / fps).astype(np.int64)
        for t, f in zip(t_ns, frames):
            yield int(t), np.ascontiguousarray(f[..., :3], dtype=np.uint8)
        return
    import cv2

    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        for i, p in enumerate(files):
            yield int(i * 1e9 / fps), cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
        return
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SystemExit(f"mediapipe_track: cannot open video {video}")
    rate = cap.get(cv2.CAP_PROP_FPS) or fps
    i = 0
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        yield int(i * 1e9 / rate), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        i += 1
    cap.release()


def monotonic_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def played_frames(video: str, fps: float, loop: bool):
    """(t_ns on CLOCK_MONOTONIC when delivered, RGB frame) of a video played in real time
    as a camera: each frame waited for until its time, one more than a frame late dropped."""
    start, base = monotonic_ns(), 0
    while True:
        first = previous = None
        for t, rgb in frames_of(video, fps):
            first = t if first is None else first
            due = start + base + t - first
            gap = t - previous if previous is not None else int(1e9 / fps)
            previous = t
            now = monotonic_ns()
            if now - due > gap:  # the next frame is due too: this one went by unseen
                continue
            if due > now:
                time.sleep((due - now) / 1e9)
            yield monotonic_ns(), rgb
        if first is None:
            raise SystemExit(f"mediapipe_track: no frames in {video}")
        if not loop:
            return
        base += previous - first + int(1e9 / fps)


def camera_frames(camera: str, fps: float = 30.0, loop: bool = False):
    """(t_ns on CLOCK_MONOTONIC, the rig's clock; RGB frame) from a live camera (an index)
    or a video played as one (a path)."""
    if not camera.isdigit():
        if not Path(camera).exists():
            raise SystemExit(f"mediapipe_track: --camera {camera}: not a camera index, and no such video")
        yield from played_frames(camera, fps, loop)
        return
    import cv2

    index = int(camera)
    cap = cv2.VideoCapture(index)
    if not cap.isOpened():
        raise SystemExit(f"mediapipe_track: cannot open camera {index}")
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                raise SystemExit(f"mediapipe_track: camera {index} delivered no frame")
            yield monotonic_ns(), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()


class Tracker:
    """MediaPipe Hands (the solutions API, whose models are in the wheel: nothing is
    downloaded). `hand`: "right", "left" or "" (the first found), of a camera's (unmirrored)
    image. MediaPipe labels the hands of a mirrored (selfie) image, as its Hands docstring
    says, so each frame is mirrored before it and its landmarks mirrored back (x -> -x):
    the labels are then the hands' own, and the landmarks those of the hand in the frame.
    (Unmirrored, MediaPipe 0.10.21 calls the rendered right hand of
    `tacdex.rig.teleop.rendered_hand` "Left" in every frame once it has a palm's cues.)
    A mirrored (selfie) image: pass the other hand."""

    def __init__(self, static: bool, hand: str, min_confidence: float):
        import mediapipe as mp

        self.hands = mp.solutions.hands.Hands(static_image_mode=static, max_num_hands=2, model_complexity=1,
                                              min_detection_confidence=min_confidence,
                                              min_tracking_confidence=min_confidence)
        self.hand = hand

    def __call__(self, rgb: np.ndarray):
        """(21, 3) world landmarks of the hand in `rgb`, or None."""
        r = self.hands.process(np.ascontiguousarray(rgb[:, ::-1]))  # mirrored, as MediaPipe labels hands
        if not r.multi_hand_world_landmarks:
            return None
        for world, label in zip(r.multi_hand_world_landmarks, r.multi_handedness):
            seen = label.classification[0].label.lower()
            if not self.hand or seen == self.hand:
                return np.array([[-p.x, p.y, p.z] for p in world.landmark], dtype=np.float64)  # mirrored back
        return None

    def close(self) -> None:
        self.hands.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="mediapipe_track", description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="a video file, an image directory or an .npz of frames")
    src.add_argument("--camera", help="a live camera's index (OpenCV), or a video played as a camera")
    ap.add_argument("--out", help="the keypoint file to write (.npz or .json)")
    ap.add_argument("--stream", action="store_true", help="print one JSON line a frame")
    ap.add_argument("--fps", type=float, default=30.0, help="a video's frame rate where it gives none")
    ap.add_argument("--loop", action="store_true", help="with --camera VIDEO: start over at the end")
    ap.add_argument("--hand", choices=("right", "left", ""), default="right")
    ap.add_argument("--static", action="store_true", help="detect in every frame (no tracking between frames)")
    ap.add_argument("--min-confidence", type=float, default=0.5)
    args = ap.parse_args(argv)
    if not args.out and not args.stream:
        ap.error("give --out, --stream or both")
    if args.loop and (args.video or args.camera.isdigit()):
        ap.error("--loop goes with --camera VIDEO")
    tracker = Tracker(args.static, args.hand, args.min_confidence)
    stamps, points, index, n = [], [], [], 0
    frames = frames_of(args.video, args.fps) if args.video else camera_frames(args.camera, args.fps, args.loop)
    clock = "video" if args.video else "monotonic"
    try:
        for n, (t_ns, rgb) in enumerate(frames, start=1):
            p = tracker(rgb)
            if args.stream:
                sys.stdout.write(json.dumps({"t_ns": t_ns, "clock": clock, "keypoints": None if p is None else p.tolist()}) + "\n")
                sys.stdout.flush()
            if p is not None and args.out:
                stamps.append(t_ns)
                points.append(p)
                index.append(n - 1)
    except (KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        tracker.close()
    if args.out:
        if not points:
            print(f"mediapipe_track: no hand found in {n} frames", file=sys.stderr)
            return 3
        data = {"t_ns": np.asarray(stamps, np.int64), "keypoints": np.stack(points), "frame": "tracker",
                "frame_index": np.asarray(index, np.int64)}
        out = Path(args.out)
        tmp = out.with_name(out.name + ".tmp" + out.suffix)
        if out.suffix == ".json":
            tmp.write_text(json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in data.items()}))
        else:
            np.savez(tmp, **data)
        os.replace(tmp, out)
        print(json.dumps({"frames": n, "tracked": len(points), "out": str(out)}), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
