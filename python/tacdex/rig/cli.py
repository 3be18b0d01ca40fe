"""`tacdex collect` (demonstrations on a rig) and `tacdex deploy` (a trained policy on a
rig), on the robot (`--rig rig.toml`) or the simulator (`--rig sim`).

    tacdex collect --rig sim --task assembly --source expert --episodes 20 --out demos/assembly
    tacdex collect --rig sim --task sort --source replay:demos/sort/episode_0000.mcap --out demos/replayed
    tacdex train --data demos/assembly --method dp --out runs/assembly
    tacdex deploy --policy runs/assembly --rig sim --task assembly --out rollouts/assembly_0.mcap
    tacdex deploy --policy runs/assembly --rig rig.toml --workspace=-0.3,-0.3,0.05,0.3,0.3,0.4 --out r.mcap

Parsers only here: the rig, MuJoCo and torch are imported when a command runs."""
from __future__ import annotations

import argparse
import functools
import sys

SOURCES_HELP = ("what drives the rig: 'expert' (the sim task's scripted expert), 'replay:LOG.mcap' (a log's "
                "actions, open loop), 'teleop:KEYPOINTS' (a keypoint file retargeted by tacdex.rig.teleop, "
                "wrist held), 'teleop:mediapipe:CAMERA' (live: MediaPipe Hands on a camera's index or a video "
                "played as one, its own environment: make tracker; wrist held); other trackers plug in as a "
                "tacdex.rig.commands.CommandSource")


def reporting_stops(func):
    """A command's `func(args)` with a safety stop or a device fault as one line on stderr
    and its exit code (`tacdex.rig.exits`; the CLI's own handler gives 2 for other user errors)."""

    @functools.wraps(func)
    def run(args) -> int:
        from tacdex.cli import error_line

        from .errors import DeviceError, SafetyFault
        from .exits import exit_code_of

        try:
            return int(func(args) or 0)
        except (SafetyFault, DeviceError) as e:
            print(error_line(e), file=sys.stderr)
            return int(exit_code_of(e))

    return run


def add_workspace_argument(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--workspace", default=None, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help=f"the wrist's box, m, written with '=' (--workspace=-0.3,...) ({default})")


def workspace_safety(args):
    """The safety layer's defaults with the command's --workspace, if given."""
    from .safety import SafetyConfig, WorkspaceBox

    return SafetyConfig(workspace=WorkspaceBox.parse(args.workspace) if args.workspace else None)


def add_rig_arguments(p: argparse.ArgumentParser, hz_help: str = "control rate (default 10, the sim tasks' rate)",
                      hz: float | None = 10.0) -> None:
    p.add_argument("--rig", required=True, help="a rig description (.toml) or 'sim' (the simulated rig)")
    p.add_argument("--task", default="", help="the simulated task's scene ([sim] task of the description)")
    p.add_argument("--hz", type=float, default=hz, help=hz_help)
    p.add_argument("--seed", type=int, default=0, help="the first episode's seed (scene, sampling noise)")
    add_dry_run_argument(p)


def add_tare_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tare", type=int, default=0, metavar="N",
                   help="before the run, average N readings of every PaXini pad with nothing touching and subtract "
                   "that offset from every later reading, the policy's and the log's (0: off, the default)")
    p.add_argument("--tare-max-force", type=float, default=None, metavar="NEWTONS",
                   help="a tare reading above this on any taxel is refused as a touch (default 2)")


def tare_cli_rig(rig, args) -> None:
    """`--tare N`: the rig's pads tared before anything runs, with one line saying so."""
    if args.tare == 0:
        return
    from .devices import TARE_MAX_FORCE_N
    from .errors import RigConfigError

    if rig.tactile is None:
        raise RigConfigError(f"--tare {args.tare}: the rig has no tactile sensors to tare")
    max_force = TARE_MAX_FORCE_N if args.tare_max_force is None else args.tare_max_force
    tare = rig.tactile.tare(args.tare, max_force)
    print(f"{args.command}: tactile tare over {tare.frames} readings a pad: offsets {int(tare.offset.min())} to "
          f"{int(tare.offset.max())} counts, subtracted from every reading (the logs' tactile_tare)", file=sys.stderr)


def add_dry_run_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dry-run", action="store_true",
                   help="open and read every device and log what would be sent, sending nothing: no torque-on, no "
                   "joint goal, no arm motion (the hand and the arm opened read-only)")


def add_commands(subparsers) -> None:
    c = subparsers.add_parser(
        "collect", help="record demonstrations on a rig (MCAP, the sim demos' format)",
        description="Drive a rig from a command source and record every stream (camera, tactile, joints, wrist "
        "pose, commanded actions) per episode in the sim demos' format, for `tacdex train --data OUT`. On a "
        "terminal: space/s start, y success, e stop (keep), d discard, q quit; without one (or with --auto) "
        "every episode starts at once and ends with its source.")
    add_rig_arguments(c)
    c.add_argument("--source", default="expert", help=SOURCES_HELP)
    c.add_argument("--episodes", type=int, default=0, help="stop after this many kept episodes (0: until q)")
    c.add_argument("--max-steps", type=int, default=600, help="an episode ends here")
    c.add_argument("--auto", action="store_true", help="no keys: start each episode at once")
    c.add_argument("--out", required=True, help="directory for episode_NNNN.mcap and demos.json")
    add_workspace_argument(c, "default: a replayed log's range of wrist targets + 3 cm; else 0.2 m around the start")
    add_tare_arguments(c)
    c.set_defaults(func=reporting_stops(run_collect))

    d = subparsers.add_parser(
        "deploy", help="run a trained policy on a rig with safety limits, recording the rollout",
        description="Run a policy at its control rate on a rig: joint-limit and speed clamps, a workspace box for "
        "the wrist, a watchdog on every phase's deadline (holds the hand, stops the arm), stop on a key or "
        "SIGINT/SIGTERM; the rollout is logged (the demos' format) up to whatever stopped it, and the loop's "
        "latency budget is printed.")
    add_rig_arguments(d, "control rate (default: the policy's, its demonstrations' rate; 10 for a policy that does "
                      "not record one); another rate than the policy's is refused (exit 5) without --force-hz", None)
    d.add_argument("--force-hz", action="store_true", help="step at --hz even where the policy records another rate")
    d.add_argument("--policy", required=True,
                   help="a policy directory (a run's OUT/policy), a run directory, or an earlier run's policy.pt")
    d.add_argument("--out", required=True, help="the rollout's .mcap log")
    d.add_argument("--max-steps", type=int, default=300, help="the episode's length in steps")
    d.add_argument("--success-hold", type=int, default=10,
                   help="sim with a task: stop once its success rule held this many steps (0: never)")
    add_workspace_argument(d, "default: the policy's training range + --workspace-margin")
    d.add_argument("--workspace-margin", type=float, default=0.03, help="m (default 0.03)")
    d.add_argument("--max-joint-speed", type=float, default=4.0, help="rad/s (default 4)")
    d.add_argument("--max-wrist-speed", type=float, default=0.25, help="m/s (default 0.25)")
    d.add_argument("--max-wrist-turn-speed", type=float, default=1.0,
                   help="rad/s: the angle between consecutive wrist targets (default 1)")
    d.add_argument("--no-approach", action="store_true",
                   help="no slow move to the first target (default: 1 rad/s, 0.05 m/s, 0.25 rad/s)")
    d.add_argument("--policy-deadline", type=float, default=None, help="s per act() call (default: one period)")
    d.add_argument("--read-deadline", type=float, default=None, help="s to read every component (default: one period)")
    d.add_argument("--max-age", type=float, default=None, help="s: the oldest reading allowed (default: one period)")
    d.add_argument("--no-arm", action="store_true",
                   help="deploy with the hand alone (as a rig description without [arm]): the wrist half of each "
                   "action is not sent and the policy sees --wrist-pose")
    d.add_argument("--wrist-pose", default=None, metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="without an arm: the fixed wrist pose the policy is shown (m, wxyz; e.g. its demonstrations' "
                   "start pose), written with '=' when it starts with '-'")
    add_tare_arguments(d)
    d.add_argument("--no-keys", action="store_true",
                   help="do not read stop keys (e, y, d, q) from the terminal (read by default when stdin is one)")
    from tacdex.view.live import add_view_argument

    add_view_argument(d)
    d.set_defaults(func=reporting_stops(run_deploy))

    r = subparsers.add_parser("reboot-servos", help="reboot the LEAP hand's Dynamixel servos (clears a hardware error)",
                              description="Send Protocol 2.0 REBOOT to servos on the hand's bus, without setting the "
                              "hand up: a servo in a hardware error (overload, overheating) keeps its torque off until "
                              "rebooted. Fix the cause first.")
    r.add_argument("--rig", required=True, help="a rig description (.toml) with [hand] adapter = \"dynamixel\"")
    r.add_argument("--ids", required=True, help="servo ids, comma-separated (e.g. 6 or 6,7)")
    r.set_defaults(func=reporting_stops(run_reboot_servos))

    h = subparsers.add_parser("release-hand", help="turn the LEAP hand's torque off (it goes limp: take out what it holds)",
                              description="A run leaves the hand holding its last position with torque on (the safe "
                              "stop's grip; [hand] torque_off_on_close = true makes it go limp at close instead). This "
                              "turns every servo's torque off, without setting the hand up.")
    h.add_argument("--rig", required=True, help="a rig description (.toml) with [hand] adapter = \"dynamixel\"")
    h.set_defaults(func=reporting_stops(run_release_hand))


def open_cli_rig(rig: str, task: str, seed: int, dry_run: bool = False, no_arm: bool = False):
    from dataclasses import replace

    from .description import load_rig_description
    from .errors import RigConfigError
    from .open import open_rig

    if rig == "sim":
        from .configs import SimRigConfig
        from .dryrun import dry_run as withhold
        from .sim import SimRig

        sim = SimRig(SimRigConfig(task=task, seed=seed), arm=not no_arm)
        return withhold(sim) if dry_run else sim
    description = load_rig_description(rig)
    if task:
        if not description.is_sim:
            raise RigConfigError(f"--task {task}: {rig} is a real rig (the operator sets its scene); --task is for sim")
        description = replace(description, sim=replace(description.sim, task=task))
    if no_arm:  # the hand alone: the arm is left unopened (and unmoved)
        description = replace(description, arm=None)
    return open_rig(description, dry_run=dry_run)


def command_source(spec: str):
    from .commands import LogActionSource, SimExpertSource

    if spec == "expert":
        return SimExpertSource()
    if spec.startswith("replay:"):
        return LogActionSource(spec[len("replay:"):])
    if spec.startswith("teleop:mediapipe:"):
        from .teleop.loop import LiveTeleop
        from .teleop.mediapipe_hands import mediapipe_source, tracker_python, tracker_script

        tracker_python(), tracker_script()  # a missing environment is said before the rig opens
        return LiveTeleop(functools.partial(mediapipe_source, spec[len("teleop:mediapipe:"):]))
    if spec.startswith("teleop:"):
        from .teleop.loop import KeypointFileTeleop

        return KeypointFileTeleop(spec[len("teleop:"):])
    raise ValueError(f"--source {spec!r}: use 'expert', 'replay:LOG.mcap', 'teleop:KEYPOINTS' or "
                     "'teleop:mediapipe:CAMERA'")


def run_collect(args) -> int:
    from .collect import CollectConfig, collect
    from .keys import AutoKeys, key_help, terminal_or_auto

    source = command_source(args.source)
    keys = AutoKeys() if args.auto else terminal_or_auto()
    if not isinstance(keys, AutoKeys):
        print(f"collect: {key_help()}", file=sys.stderr)
    config = CollectConfig(hz=args.hz, episodes=args.episodes, max_steps=args.max_steps, seed=args.seed,
                           source_name=args.source.split(":")[0], safety=workspace_safety(args))
    try:
        with open_cli_rig(args.rig, args.task, args.seed, args.dry_run) as rig:
            tare_cli_rig(rig, args)
            results = collect(rig, source, keys, args.out, config)
    finally:
        if hasattr(source, "close"):  # a live tracker's process
            source.close()
    kept = [r for r in results if r.kept]
    dry = " (dry run: nothing sent; the logs say dry_run)" if args.dry_run else ""
    print(f"collect: {len(kept)} episodes kept ({sum(r.success for r in kept)} successes) in {args.out}{dry}")
    return 0


def _deploy_view(args, rig):
    """`--view`: the rollout's log (written under its temporary name by this process until
    the episode ends) followed into the viewer by a child process, off the control loop."""
    import os
    from pathlib import Path

    from tacdex.view.live import FollowSpec, follow_in_background

    return follow_in_background(args.view, FollowSpec("file", args.out, writer_pid=os.getpid()), Path(args.out),
                                rig.hand_model, "tacdex deploy")


def run_deploy(args) -> int:
    from .deploy import DeployConfig, deploy, policy_control_hz
    from .keys import TerminalKeys
    from .safety import SafetyConfig, WorkspaceBox

    from tacdex.policy import Policy

    safety = SafetyConfig(max_joint_speed=args.max_joint_speed, max_wrist_speed=args.max_wrist_speed,
                          max_wrist_turn_speed=args.max_wrist_turn_speed, approach=not args.no_approach,
                          workspace=WorkspaceBox.parse(args.workspace) if args.workspace else None,
                          workspace_margin=args.workspace_margin, read_deadline_s=args.read_deadline,
                          policy_deadline_s=args.policy_deadline, max_observation_age_s=args.max_age)
    policy = Policy.load(args.policy, seed=args.seed)
    trained_hz = policy_control_hz(policy)
    hz = args.hz if args.hz is not None else trained_hz or 10.0
    if not trained_hz:
        print(f"deploy: the policy does not record its control rate (trained before tacdex recorded it): stepping at "
              f"{hz:g} Hz, as --hz says; check it is its demonstrations' rate", file=sys.stderr)
    config = DeployConfig(hz=hz, max_steps=args.max_steps, seed=args.seed, success_hold=args.success_hold,
                          safety=safety, wrist_pose=parse_numbers(args.wrist_pose, 7, "--wrist-pose"),
                          force_hz=args.force_hz)
    keys = TerminalKeys() if sys.stdin.isatty() and not args.no_keys else None
    if keys is not None:
        print("deploy: e, y, d or q stops the episode; so do Ctrl-C and SIGTERM (twice: at once)", file=sys.stderr)
    try:
        with open_cli_rig(args.rig, args.task, args.seed, args.dry_run, args.no_arm) as rig, _deploy_view(args, rig):
            tare_cli_rig(rig, args)
            result = deploy(rig, policy, args.out, config, keys)
    finally:
        if keys is not None:
            keys.close()
    dry = " (dry run: nothing sent)" if args.dry_run else ""
    print(f"deploy: {result.steps} steps, {result.cause}; log {result.log}{dry}")
    return result.exit_code


def dynamixel_description(rig: str, doing: str):
    """The rig description of a Dynamixel hand, for a command on its bus alone."""
    from .configs import DynamixelHandConfig
    from .description import load_rig_description
    from .errors import RigConfigError

    description = load_rig_description(rig)
    if not isinstance(description.hand.config, DynamixelHandConfig):
        raise RigConfigError(f"{rig}: [hand] is not a Dynamixel hand; nothing to {doing}")
    return description


def parse_numbers(text, n: int, flag: str):
    """`text` as `n` comma-separated numbers (None for None); a ValueError naming the flag."""
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise ValueError(f"{flag} must be {n} numbers, comma-separated, got {text!r}")
    return values


def run_reboot_servos(args) -> int:
    from .errors import RigConfigError

    config = dynamixel_description(args.rig, "reboot").hand.config
    try:
        ids = [int(v) for v in args.ids.split(",")]
    except ValueError:
        raise RigConfigError(f"--ids {args.ids!r}: give servo ids as numbers, comma-separated") from None
    from .dynamixel.leap import reboot_servos

    reboot_servos(config, ids)
    print(f"reboot-servos: rebooted {ids} on {config.port}")
    return 0


def run_release_hand(args) -> int:
    import tacdex

    from .dynamixel.leap import release_servos

    description = dynamixel_description(args.rig, "release")
    release_servos(description.hand.config, int(tacdex.load_hand(description.hand_description).num_joints))
    print(f"release-hand: torque off on every servo on {description.hand.config.port}: the hand is limp")
    return 0
