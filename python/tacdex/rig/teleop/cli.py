"""`tacdex teleop`: drive the LEAP hand (and the arm) from a tracked human hand.

    tacdex teleop --rig sim --keypoints synthetic          # a LEAP-sized grasp motion, in the simulator
    tacdex teleop --rig rig.toml --keypoints hand.npz --replay --wrist tracked
    tacdex teleop --rig sim --keypoints hand.json --wrist spacemouse --method dexpilot
    tacdex teleop --rig sim --tracker mediapipe --camera 0        # live: MediaPipe Hands on a webcam
    tacdex teleop --rig sim --tracker mediapipe --camera hand.mp4 --loop   # a video played as the camera

Keypoint files (.npz or .json: t_ns, keypoints (N, 21, 3), frame) are described in
tacdex/rig/teleop/sequence.py and docs/rig.md. `tacdex track` makes one from a video with
MediaPipe Hands (its own environment: make tracker), which `--tracker mediapipe` runs live
(tacdex.rig.teleop.live); a tracker such as HaMeR plugs in through
tacdex.rig.teleop.TrackerSource."""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys


TRACK_HELP = """MediaPipe Hands (0.10.21, its bundled models: offline) on a video, into a keypoint file
(frame "tracker") for `tacdex teleop --keypoints` and `tacdex collect --source teleop:`.
It runs in its own environment, made once by `make tracker` (.venv-tracker).

    tacdex track --render --out hand.npz      # a rendered hand, tracked, retargeted: the round-trip error
    tacdex track --video hand.mp4 --out hand.npz"""


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("teleop", help="teleoperate the hand (and arm) from hand keypoints, on SimRig or the robot",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", default="sim", help="a rig description (.toml) or 'sim' (default)")
    given = p.add_mutually_exclusive_group(required=True)
    given.add_argument("--keypoints",
                       help="a keypoint file (.npz/.json), or 'synthetic' for a built-in motion (open, power grasp, thumb and index curl)")
    given.add_argument("--tracker", choices=("mediapipe",),
                       help="a live tracker: MediaPipe Hands on --camera (its own environment: make tracker)")
    p.add_argument("--replay", action="store_true",
                   help="play the file at its own timestamps (default: one frame per control step)")
    p.add_argument("--loop", action="store_true", help="with --replay or a --camera video: start over at the end")
    p.add_argument("--camera", default="0",
                   help="with --tracker: a camera's index (default 0), or a video (file, image directory, .npz of "
                        "frames) played as a camera")
    p.add_argument("--camera-fps", type=float, default=30.0, help="a --camera video's frame rate where it gives none")
    p.add_argument("--track-hand", choices=("right", "left", ""), default="right",
                   help="with --tracker: the operator's hand ('' = the first found; a mirrored image: the other)")
    p.add_argument("--tracker-wait", type=float, default=60.0,
                   help="with --tracker: seconds to wait for the tracker to start and see a hand (default 60)")
    p.add_argument("--wrist", choices=("hold", "tracked", "spacemouse"), default="hold",
                   help="what moves the arm: nothing, the tracked wrist, or a SpaceMouse (default hold)")
    p.add_argument("--method", choices=("vector", "dexpilot"), default="vector", help="dex-retargeting optimiser")
    p.add_argument("--hand-length", type=float, default=0.185,
                   help="operator's hand, wrist crease to middle fingertip, m (sets the scale; default 0.185)")
    p.add_argument("--smoothing", type=float, default=1.0,
                   help="low-pass alpha on the joint targets, (0, 1]; 1 = none (default)")
    p.add_argument("--rate", type=float, default=30.0, help="control rate, Hz (default 30)")
    p.add_argument("--steps", type=int, help="stop after this many steps (default: when the keypoints end)")
    from ..cli import add_dry_run_argument, add_workspace_argument, reporting_stops

    add_workspace_argument(p, "default: 0.2 m around where the wrist starts")
    add_dry_run_argument(p)
    from tacdex.view.live import add_view_argument

    add_view_argument(p)
    p.set_defaults(func=reporting_stops(run))

    t = subparsers.add_parser("track", help="MediaPipe Hands on a video (its own environment: make tracker) -> a keypoint file",
                              description=TRACK_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = t.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="a video file, an image directory, or an .npz of frames (with `truth`: the round trip)")
    src.add_argument("--render", action="store_true",
                     help="render a hand video with known keypoints (tacdex.rig.teleop.rendered_hand) and track that")
    t.add_argument("--out", required=True, help="the keypoint file to write (.npz)")
    t.add_argument("--hand", choices=("right", "left", ""), default="right", help="which hand to track ('' = the first found)")
    t.add_argument("--tracking", action="store_true", help="track between frames (default: detect in each)")
    t.add_argument("--min-confidence", type=float, default=0.5)
    t.add_argument("--frames-between", type=int, default=3, help="with --render: frames from one key pose to the next")
    t.add_argument("--seed", type=int, default=None,
                   help="with --render: random key poses and a camera moved a little, from this seed (default: the "
                        "fixed video)")
    t.add_argument("--hand-length", type=float, default=0.189,
                   help="for the round trip: the hand's length, wrist crease to middle fingertip, m")
    t.set_defaults(func=_track)


def _track(args) -> int:
    from .mediapipe_hands import main_track

    return main_track(args)


def _keypoint_source(args, rig):
    from .sources import KeypointFileSource, ReplayKeypointSource

    if args.tracker == "mediapipe":
        from .mediapipe_hands import mediapipe_source

        print(f"teleop: starting the MediaPipe tracker on camera {args.camera}; teleoperation begins once it "
              "sees your hand", file=sys.stderr)
        return mediapipe_source(args.camera, rig.clock, hand=args.track_hand, fps=args.camera_fps, loop=args.loop,
                                start_timeout_s=args.tracker_wait)
    if args.keypoints == "synthetic":
        from .synthetic import grasp_poses, interpolate_poses, keypoints_of_poses

        poses = interpolate_poses(grasp_poses(rig.hand_model), frames_between=int(args.rate))
        source = keypoints_of_poses(rig.hand_model, poses, args.hand_length, args.rate)
    else:
        source = args.keypoints
    if args.replay:
        return ReplayKeypointSource(source, rig.clock, loop=args.loop)
    return KeypointFileSource(source, rig.clock)


def _wrist(args, rig):
    from .wrist import HoldWrist, SpaceMouseWrist, TrackedWrist

    if args.wrist == "tracked":
        return TrackedWrist()
    if args.wrist == "spacemouse":
        return SpaceMouseWrist(rig.clock)
    return HoldWrist()


def withheld_summary(rig) -> dict:
    """A dry run's count of what it kept from the actuators; {} for a run that sent."""
    withheld = getattr(rig, "withheld", None)
    return {} if withheld is None else {"dry_run": dataclasses.asdict(withheld)}


def run(args: argparse.Namespace) -> int:
    from tacdex.errors import InputError

    from ..cli import workspace_safety
    from ..open import open_rig
    from .loop import TeleopCommands, run_teleop
    from .retarget import LeapRetargeter, RetargetConfig

    if args.tracker:
        if args.replay:
            raise InputError("--replay goes with --keypoints (a live tracker plays at its camera's pace)")
        if args.loop and args.camera.isdigit():
            raise InputError("--loop goes with a --camera video, not a camera")
    elif args.loop and not args.replay:
        raise InputError("--loop goes with --replay")
    config = RetargetConfig(method=args.method, human_hand_length_m=args.hand_length, low_pass_alpha=args.smoothing)
    target = None
    if args.view is not None:
        from tacdex.view.live import view_target

        target = view_target(args.view, None)  # teleop writes no log to put an .rrd beside
    with open_rig(args.rig, dry_run=args.dry_run) as rig, _keypoint_source(args, rig) as keypoints:
        commands = TeleopCommands(rig, keypoints, LeapRetargeter(rig.hand_model, config), _wrist(args, rig))
        view = None
        if args.view is not None:
            from ..view import RigView

            view = RigView(rig, target, "tacdex teleop")
        try:
            result = run_teleop(rig, commands, rate_hz=args.rate, max_steps=args.steps, safety=workspace_safety(args),
                                on_step=None if view is None else lambda action: view.step(rig.read(), action.vector()))
        finally:
            commands.close()
            if view is not None:
                view.close()
    print(json.dumps({"steps": result.steps, "seconds": round(result.seconds, 3), "overruns": result.overruns,
                      "retarget_ms": round(result.retarget_ms, 2), "ended": result.ended,
                      "approach_steps": result.approach_steps, "clamps": dataclasses.asdict(result.clamps),
                      **({"tracker_frames": keypoints.frames} if args.tracker else {}), **withheld_summary(rig)}))
    if result.overruns:
        print(f"tacdex teleop: {result.overruns} of {result.steps} steps missed their {1e3 / args.rate:.1f} ms deadline",
              file=sys.stderr)
    return 0
