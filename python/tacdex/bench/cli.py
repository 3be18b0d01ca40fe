"""`tacdex bench`: the whole pipeline for every method, side by side, in simulation.

    tacdex bench --scale small --out out/bench_small          # two tasks, Table I + baselines (104 min, 2 cores)
    tacdex bench --scale paper --out runs/paper                # all four tasks, GPU-sized settings
    tacdex bench --scale small --tasks flip --methods ours,dp --set train_steps=1000 --out runs/x
    tacdex bench --scale paper --out /shared/paper --executor ray --set executor.ray_address=auto --set workers=64
    tacdex bench --scale paper --out /shared/paper --executor slurm --set executor.slurm_partition=gpu --set executor.gpus=1
"""
from __future__ import annotations

import argparse
import json


def add_commands(subparsers) -> None:
    from .config import EXECUTORS, SCALES

    p = subparsers.add_parser("bench", help="play data, pretraining, demos, every method trained and evaluated; the paper's tables",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", default="small", choices=list(SCALES), help="settings preset (tiny: tests; small: this CPU; paper: a GPU)")
    p.add_argument("--out", required=True, help="run directory (a killed run resumes from it)")
    p.add_argument("--tasks", help="comma list of tasks (default: the scale's)")
    p.add_argument("--methods", help="comma list of methods to train (default: all nine)")
    p.add_argument("--ablations", help="comma list of evaluation-time ablations of ours (spatial,force; '' for none)")
    p.add_argument("--seeds", help="held-out evaluation seeds 'A:B' (half-open range)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="any key of the bench config, e.g. --set train_steps=800 (repeatable; keys as --print-config shows them)")
    p.add_argument("--executor", choices=list(EXECUTORS),
                   help="where the jobs run: local (this machine's processes, the default), ray (a Ray cluster), slurm (a SLURM "
                        "queue through submitit); their settings are executor.* (--print-config), --out must be shared storage")
    p.add_argument("--stop-after", choices=["pretrain", "demos", "train"], help="end after this stage (a later run resumes)")
    p.add_argument("--export", metavar="DIR", help="also copy the tables, pictures, GIFs and configuration here (e.g. results/small)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def resolve(args: argparse.Namespace):
    from ..config_overrides import apply_flags
    from .config import SCALES, make_config

    over: dict = {}
    if args.tasks:
        over["tasks"] = tuple(x for x in args.tasks.split(",") if x)
    if args.methods:
        over["methods"] = tuple(x for x in args.methods.split(",") if x)
    if args.ablations is not None:
        over["eval_ablations"] = tuple(x for x in args.ablations.split(",") if x)
    if args.seeds:
        a, sep, b = args.seeds.partition(":")
        if not sep or int(b) <= int(a):
            raise ValueError(f"--seeds {args.seeds!r} must be 'A:B' with B > A")
        over["eval_seed"], over["eval_episodes"] = int(a), int(b) - int(a)
    if "tasks" in over and not any(s.startswith("generalisation_tasks=") for s in args.sets):
        over["generalisation_tasks"] = tuple(t for t in SCALES[args.scale].generalisation_tasks if t in over["tasks"])
    if "methods" in over and not any(s.startswith("generalisation_methods=") for s in args.sets):
        over["generalisation_methods"] = tuple(m for m in SCALES[args.scale].generalisation_methods if m in over["methods"])
    # (--executor's choices are the valid names)
    return apply_flags(make_config(args.scale, over, args.sets), args, [("executor", "executor.name")], args.sets)


def run(args: argparse.Namespace) -> int:
    cfg = resolve(args)
    if args.print_config:
        print(cfg.to_json())
        return 0
    from .pipeline import run_bench

    summary = run_bench(cfg, args.out, progress=not args.no_progress, stop_after=args.stop_after)
    if summary is None:
        print(json.dumps({"out": args.out, "stopped_after": args.stop_after}))
        return 0
    if args.export:
        from .report import export_results

        export_results(args.out, args.export)
    print(json.dumps({"out": args.out, "table_I": {r["label"]: f"{r['successes']}/{r['n']}" for r in summary["table_I"]}}))
    return 0
