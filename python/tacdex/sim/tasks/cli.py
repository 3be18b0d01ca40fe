"""`tacdex sim demos`: expert demonstrations of a task as MCAP episodes."""
from __future__ import annotations

import argparse
import json
import time


def add_sim_commands(sub) -> None:
    from . import TASKS

    p = sub.add_parser("demos", help="scripted-expert demonstrations of a task (MCAP logs with actions)")
    p.add_argument("--task", required=True, choices=sorted(TASKS))
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", required=True, help="output directory (episode_XXXX.mcap, demos.json)")
    p.add_argument("--seed", type=int, default=0, help="first seed (episodes use seed, seed+1, ...)")
    p.add_argument("--only-success", action="store_true", help="skip seeds where the expert fails")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_demos)


def _demos(args: argparse.Namespace) -> int:
    from .demos import generate

    t0 = time.perf_counter()
    rows = generate(args.task, args.episodes, args.out, seed=args.seed, progress=not args.no_progress, only_success=args.only_success)
    causes: dict[str, int] = {}
    for r in rows:
        causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    print(json.dumps({"task": args.task, "episodes": len(rows), "out": str(args.out), "success_rate": round(sum(r["success"] for r in rows) / max(len(rows), 1), 3),
                      "causes": causes, "seconds": round(time.perf_counter() - t0, 1)}))
    return 0
