"""`tacdex sim ...`: simulator commands. `play` is here; other areas add subcommands to the
same `sim` parser from the modules in SIM_COMMAND_MODULES (e.g. `demos` from the tasks),
each providing `add_sim_commands(sim_subparsers)`."""
from __future__ import annotations

import argparse
import json
import time

SIM_COMMAND_MODULES = ("tacdex.sim.tasks.cli",)


def add_commands(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="the simulated LEAP + PaXini hand: play data, demos")
    sub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    sim.set_defaults(func=lambda args: (sim.print_help(), 2)[1])

    play = sub.add_parser("play", help="generate tactile play data (MCAP logs in the driver's format)")
    play.add_argument("--episodes", type=int, default=10)
    play.add_argument("--out", required=True, help="output directory (episode_XXXX.mcap, play_config.json)")
    play.add_argument("--seed", type=int, default=0)
    play.add_argument("--steps", type=int, default=200, help="frames per episode")
    play.add_argument("--hz", type=float, default=20.0, help="frame rate")
    play.add_argument("--primitives", default="grasp,squeeze,rub,poke", help="comma-separated subset of grasp,squeeze,rub,poke")
    play.add_argument("--shapes", default="box,cylinder,sphere,capsule,ellipsoid")
    play.add_argument("--camera", action="store_true", help="also log the diagonal camera (PNG, --width x --height)")
    play.add_argument("--width", type=int, default=96)
    play.add_argument("--height", type=int, default=96)
    play.add_argument("--noise", type=float, default=None, help="taxel noise std in counts (default: TaxelConfig's)")
    play.add_argument("--foxglove-scene", action="store_true",
                      help="also write the taxels as a Foxglove 3D scene (/foxglove/taxels; docs/foxglove.md)")
    play.add_argument("--no-progress", action="store_true")
    play.set_defaults(func=_play)

    import importlib

    for name in SIM_COMMAND_MODULES:
        importlib.import_module(name).add_sim_commands(sub)
    for command in ("play", "demos"):
        if command in sub.choices:
            _add_live_view(sub.choices[command], f"tacdex sim {command}")


def _add_live_view(parser: argparse.ArgumentParser, kind: str) -> None:
    """`--view [OUT.rrd]` on a sim command that writes its episodes into --out DIR: each
    episode is shown as soon as it is written (a child process follows DIR; bare --view
    without a display writes DIR.rrd)."""
    from pathlib import Path

    from tacdex.view.live import FollowSpec, add_view_argument, follow_in_background

    add_view_argument(parser)
    run = parser.get_default("func")

    def run_viewed(args: argparse.Namespace) -> int:
        from .model import SimConfig  # MuJoCo: only when a command runs, not for --help

        with follow_in_background(args.view, FollowSpec("dir", args.out), Path(args.out), SimConfig().hand, kind) as view:
            code = run(args)
        return code or view.status  # a view that failed (the follower said why) fails the command too

    parser.set_defaults(func=run_viewed)


def play_config_from_args(args: argparse.Namespace):
    from .model import SimConfig
    from .play import PRIMITIVES, PlayConfig
    from .taxels import TaxelConfig

    prims = tuple(p.strip() for p in args.primitives.split(",") if p.strip())
    bad = set(prims) - set(PRIMITIVES)
    if bad or not prims:
        raise SystemExit(f"--primitives: unknown {sorted(bad)}; choose from {','.join(PRIMITIVES)}")
    taxels = TaxelConfig() if args.noise is None else TaxelConfig(noise_counts=args.noise)
    return PlayConfig(steps=args.steps, hz=args.hz, primitives=prims, shapes=tuple(s.strip() for s in args.shapes.split(",")),
                      camera=args.camera, sim=SimConfig(width=args.width, height=args.height), taxels=taxels)


def _play(args: argparse.Namespace) -> int:
    from .play import generate

    cfg = play_config_from_args(args)
    t0 = time.perf_counter()
    stats = {"frames": 0, "touch_frames": 0}

    def count(_i, ep):
        stats["frames"] += len(ep.t_ns)
        stats["touch_frames"] += int((ep.tactile[:, :, 2] >= 3).any(axis=1).sum())

    paths = generate(args.out, args.episodes, seed=args.seed, cfg=cfg, progress=not args.no_progress, on_episode=count,
                     foxglove_scene=args.foxglove_scene)
    dt = time.perf_counter() - t0
    print(json.dumps({"episodes": len(paths), "out": str(args.out), "frames": stats["frames"],
                      "frames_with_touch": round(stats["touch_frames"] / max(stats["frames"], 1), 3),
                      "seconds": round(dt, 2), "frames_per_s": round(stats["frames"] / dt, 1)}))
    return 0
