"""`tacdex sim demos`: expert demonstrations of a task as MCAP episodes."""
from __future__ import annotations

import argparse
import json
import time


def add_sim_commands(sub) -> None:
    from . import TASK_NAMES

    p = sub.add_parser("demos", help="scripted-expert demonstrations of a task (MCAP logs with actions)")
    p.add_argument("--task", required=True, choices=sorted(TASK_NAMES))
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", required=True, help="output directory (episode_XXXX.mcap, demos.json)")
    p.add_argument("--seed", type=int, default=0, help="first seed (episodes use seed, seed+1, ...)")
    p.add_argument("--only-success", action="store_true", help="skip seeds where the expert fails")
    p.add_argument("--noise-wrist-m", type=float, default=0.0,
                   help="DART noise: std (m) of a slow drift added to the executed wrist position; the logs keep the clean actions")
    p.add_argument("--noise-tau-s", type=float, default=1.0, help="time constant (s) of that drift")
    p.add_argument("--noise-until-s", type=float, default=None,
                   help="the drift only until this episode time (s), then it fades out (--noise-fade-s); default: all episode")
    p.add_argument("--noise-fade-s", type=float, default=0.5, help="time constant (s) of that fade")
    p.add_argument("--noise-from-s", type=float, default=0.0, help="the drift starts (from zero) at this episode time (s)")
    p.add_argument("--noise-axes", type=_axes, default=(1.0, 1.0, 1.0), metavar="X,Y,Z",
                   help="scale of the drift on each wrist axis, e.g. 0.3,1,0.3 (default 1,1,1)")
    p.add_argument("--task-noise", action="store_true",
                   help="the task's own DART window instead of the --noise-* flags (sort: 5 cm, mostly sideways, 2.7-5.0 s)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_demos)

    e = sub.add_parser("experts", help="success rates of the scripted experts on a seed set, failures by cause")
    e.add_argument("--task", default="all", help="a task name or 'all'")
    e.add_argument("--seeds", default="100:150", help="'A:B' (half-open range) or a comma list")
    e.add_argument("--out", default=None, help="also write the results as JSON here")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=_experts)


def _axes(text: str) -> tuple:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers X,Y,Z, got {text!r}") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers X,Y,Z, got {text!r}")
    return v


def _demos(args: argparse.Namespace) -> int:
    from . import task_class
    from .base import ActionNoise
    from .demos import generate

    t0 = time.perf_counter()
    if args.task_noise:
        if args.noise_wrist_m != 0:
            raise ValueError("--task-noise and --noise-wrist-m exclude each other")
        noise = task_class(args.task).demo_noise
        if noise is None:
            raise ValueError(f"--task-noise: task {args.task!r} has no DART window of its own; use the --noise-* flags")
    else:
        noise = (ActionNoise(args.noise_wrist_m, args.noise_tau_s, args.noise_until_s, args.noise_fade_s,
                             args.noise_from_s, args.noise_axes)
                 if args.noise_wrist_m != 0 else None)  # a negative std is refused
    rows = generate(args.task, args.episodes, args.out, seed=args.seed, progress=not args.no_progress, only_success=args.only_success,
                    noise=noise)
    causes: dict[str, int] = {}
    for r in rows:
        causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    print(json.dumps({"task": args.task, "episodes": len(rows), "out": str(args.out), "success_rate": round(sum(r["success"] for r in rows) / max(len(rows), 1), 3),
                      "causes": causes, "seconds": round(time.perf_counter() - t0, 1)}))
    return 0


def _experts(args: argparse.Namespace) -> int:
    from tacdex.runstate import atomic_write_json

    from . import TASK_NAMES
    from .evaluate import evaluate, parse_seeds

    names = sorted(TASK_NAMES) if args.task == "all" else [args.task]
    seeds = parse_seeds(args.seeds)
    results = [evaluate(n, seeds, progress=not args.no_progress) for n in names]
    for r in results:
        print(json.dumps({k: v for k, v in r.items() if k != "failed"} | {"failed_seeds": [f["seed"] for f in r["failed"]]}))
    if args.out:
        atomic_write_json({"seeds": args.seeds, "results": results}, args.out)
    return 0
