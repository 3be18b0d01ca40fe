"""`tacdex view LOG`: a tacdex log (or a policy rollout) in the rerun viewer.

    tacdex view run.mcap                     # writes run.rrd here (not beside the log); opens a viewer where there is a display
    tacdex view out/play --episode 3 --save ep3.rrd
    tacdex view run.mcap --screenshot run.png --frame 40   # headless render (a Vulkan adapter: GPU or Mesa lavapipe)
    tacdex view --rollout runs/ours/policy --task flip --seed 100 --save flip.rrd
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("view", help="show a tacdex log or a policy rollout in the rerun viewer (or write an .rrd)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", nargs="?", help="an MCAP log (tacdex-log record, sim play/demos, a rollout trace) or a directory of them")
    p.add_argument("--episode", type=int, help="which log of a directory (name order, from 0; default 0)")
    p.add_argument("--hand", help="hand description (shipped name or .toml; default: the shipped hand)")
    p.add_argument("--save", metavar="OUT.rrd", help="write the recording (with its layout) to this .rrd file (default: LOG's name .rrd in the current directory)")
    p.add_argument("--spawn", action="store_true", help="open a rerun viewer (needs a display; the default where there is one and no --save)")
    p.add_argument("--screenshot", metavar="OUT.png", help="render the viewer headless at --frame and save it as a PNG")
    p.add_argument("--frame", type=int, help="frame of --screenshot (default: the one with the largest net force)")
    r = p.add_argument_group("policy rollout (instead of LOG): roll a policy out in its sim task, write the trace, view it")
    r.add_argument("--rollout", metavar="POLICY", help="a policy directory (a run's OUT/policy; or replay:BUFFER) to roll out")
    r.add_argument("--task", help="the sim task (with --rollout)")
    r.add_argument("--seed", type=int, default=0, help="episode seed (with --rollout)")
    r.add_argument("--variant", help="an unseen-object variant of the task (with --rollout)")
    r.add_argument("--ablation", help="evaluation-time ablation of the policy (with --rollout)")
    r.add_argument("--step-limit", type=int, help="end the episode after this many steps (default: the task's limit)")
    r.add_argument("--trace", metavar="OUT.mcap", help="where the rollout's log goes (default: beside --save, or rollout_TASK_SEED.mcap)")
    p.set_defaults(func=run)


def _record_rollout(args: argparse.Namespace) -> Path:
    from ..bench.trace import record_rollout
    from ..errors import InputError

    if args.log:
        raise InputError("give a LOG or --rollout POLICY, not both")
    if not args.task:
        raise InputError("--rollout needs --task (the sim task the policy was trained on)")
    trace = Path(args.trace) if args.trace else (
        Path(args.save).with_suffix(".mcap") if args.save else Path(f"rollout_{args.task}_{args.seed}.mcap"))
    outcome = record_rollout(args.rollout, args.task, args.seed, trace, variant=args.variant, ablation=args.ablation,
                             step_limit=args.step_limit)
    print(json.dumps({"trace": str(trace), **outcome}), file=sys.stderr)
    return trace


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError

    if args.rollout:
        log = _record_rollout(args)
    elif args.log:
        log = Path(args.log)
    else:
        raise InputError("tacdex view needs a LOG (an .mcap file or a directory of them) or --rollout POLICY --task TASK")
    from .recording import has_display

    display = has_display()
    spawn = args.spawn or (args.save is None and args.screenshot is None and display)
    if spawn and not display:
        print("tacdex view: no display (DISPLAY / WAYLAND_DISPLAY unset): writing the .rrd without opening a viewer",
              file=sys.stderr)
        spawn = False
    from . import view_log

    out = view_log(log, save=args.save, spawn=spawn, hand=args.hand, episode=args.episode, screenshot=args.screenshot,
                   frame=args.frame)
    print(json.dumps({"log": str(log), **out}))
    if not spawn:
        print(f"open it with: rerun {out['rrd']}", file=sys.stderr)
    return 0
