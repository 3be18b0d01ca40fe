"""`tacdex pretrain`: force-based pretraining of the GAT tactile encoder.

    tacdex pretrain --data PLAY_DIR --out runs/pre [--config cfg.json] [--set optim.lr=3e-4 ...]
    tacdex pretrain --data PLAY_DIR --out runs/pre --resume       # continue a killed run
    tacdex pretrain --synthetic 20 --out runs/smoke --steps 200     # generated play data
    torchrun --nproc_per_node 2 -m tacdex.pretrain.cli --data PLAY_DIR --out runs/ddp

``--data`` is a directory (searched recursively) or file of MCAP logs / .npz episodes, or
an existing cache directory. Common settings have their own flags; anything else is
``--set section.key=value`` (sections: model, objective, augment, optim, data, run; with
``--method byol`` the keys of the BYOL config, ``--set steps=500``). ``--print-config``
prints the resolved config; each run saves it as ``<out>/config.json``.

A directory that holds a run (``last.pt``) is refused unless ``--resume`` is given, and a
run resumes only with the settings it was started with (threads, progress and how often it
logs, evaluates and saves may change); the error names each setting that differs.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config_overrides import add_run_flags, apply_flags, apply_overrides, from_dict, to_plain
from ..errors import InputError
from .config import PretrainConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="play data: MCAP / .npz episodes (file or directory) or a cache directory")
    src.add_argument("--synthetic", type=int, metavar="EPISODES",
                     help="generate this many synthetic play episodes (smoke runs, tests)")
    p.add_argument("--synthetic-frames", type=int, default=400, help="frames per synthetic episode (400)")
    p.add_argument("--method", choices=["force", "byol"], default="force",
                   help="force: 3DTacDex force-based pretraining of the GAT encoder (default); "
                        "byol: BYOL pretraining of the T-DEX tactile-image CNN (its keys: --set steps=VALUE, ...)")
    p.add_argument("--out", required=True, help="output directory (checkpoints, metrics.json, loss_curve.png)")
    p.add_argument("--config", help="a JSON config file (as written to <out>/config.json)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set objective.mask_rate=0.05 (repeatable; keys as "
                        "--print-config shows them)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    add_run_flags(p, steps="optim.steps", batch_size="optim.batch_size (global, split over DDP ranks)",
                  device="run.device (byol: device)")
    p.add_argument("--lr", type=float, help="optim.lr")
    p.add_argument("--objective", choices=["lf+nf", "lf", "nf"], help="objective.objective (ablations: lf, nf)")
    p.add_argument("--feature", choices=["canonical", "raw9", "no_cr"], help="model.feature")
    p.add_argument("--eval-every", type=int, help="run.eval_every")
    p.add_argument("--threads", type=int, help="run.num_threads")
    p.add_argument("--hand", help="hand description (name or .toml path); default: the shipped LEAP + PaXini")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in OUT (its last.pt) with the same settings; without it a directory "
                        "holding a run is refused")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# The flags that stand for a config key, per method: (flag's dest, key).
FLAG_KEYS = {
    "force": (("steps", "optim.steps"), ("batch_size", "optim.batch_size"), ("lr", "optim.lr"),
              ("objective", "objective.objective"), ("feature", "model.feature"), ("eval_every", "run.eval_every"),
              ("threads", "run.num_threads"), ("device", "run.device")),
    "byol": (("steps", "steps"), ("batch_size", "batch_size"), ("lr", "lr"), ("eval_every", "eval_every"),
             ("device", "device")),
}


def _with_flags(cfg, args: argparse.Namespace):
    for dest in ("objective", "feature"):
        if args.method == "byol" and getattr(args, dest) is not None:
            raise InputError(f"--{dest} applies to --method force only")
    return apply_flags(cfg, args, FLAG_KEYS[args.method], args.overrides)


def build_config(args: argparse.Namespace) -> PretrainConfig:
    cfg = _with_flags(PretrainConfig.load(args.config) if args.config else PretrainConfig(), args)
    if args.no_progress:
        cfg.run.progress = False
    cfg.override(args.overrides)
    if args.eval_every is not None and not any(o.startswith("run.save_every=") for o in args.overrides):
        cfg.run.save_every = args.eval_every
    return cfg


def build_byol_config(args: argparse.Namespace):
    from .byol import BYOLConfig

    if args.config:
        with open(args.config) as f:
            base = from_dict(BYOLConfig, json.load(f))
    else:
        base = BYOLConfig()
    cfg = apply_overrides(_with_flags(base, args), args.overrides)
    if args.no_progress:
        cfg.progress = False
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = build_byol_config(args) if args.method == "byol" else build_config(args)
    if args.print_config:
        print(json.dumps(to_plain(cfg), indent=2))
        return 0
    import tacdex

    from ..runtime import setup_distributed
    from .train import pretrain

    if args.synthetic is not None and (args.synthetic < 1 or args.synthetic_frames < 1):
        raise InputError(f"--synthetic {args.synthetic} --synthetic-frames {args.synthetic_frames}: "
                         "need at least one episode of at least one frame")
    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    if args.method == "force":
        setup_distributed(cfg.run.device)  # nccl on CUDA, gloo on the CPU
    hand = tacdex.load_hand(args.hand) if args.hand else tacdex.load_hand()
    data = args.data
    seed = cfg.seed if args.method == "byol" else cfg.run.seed
    if args.synthetic is not None:
        from .data import build_cache, PlayCache
        from .synthetic import synthetic_episodes
        cache_dir = Path(args.out) / f"synthetic_{args.synthetic}x{args.synthetic_frames}_seed{seed}"
        import torch.distributed as dist
        rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
        if rank == 0 and not (cache_dir / "meta.json").exists():
            Path(args.out).mkdir(parents=True, exist_ok=True)
            build_cache(synthetic_episodes(args.synthetic, args.synthetic_frames, seed=seed, hand=hand),
                        cache_dir, hand=hand, progress=not args.no_progress)
        if dist.is_available() and dist.is_initialized():
            dist.barrier()
        data = PlayCache(cache_dir)
    if args.method == "byol":
        from .byol import pretrain_byol
        from .data import open_play_data
        cache = data if not isinstance(data, (str, Path)) else open_play_data(data, hand=hand, out_dir=args.out,
                                                                             progress=not args.no_progress)
        metrics = pretrain_byol(cfg, cache, args.out, hand, resume=args.resume)
        print(f"done: step {metrics['step']}; best {metrics['best']}; outputs in {args.out}")
        return 0
    metrics = pretrain(cfg, data, args.out, hand=hand, resume=args.resume)
    if metrics:
        best = metrics.get("best") or {}
        shown = {k: round(v, 4) if isinstance(v, float) else v for k, v in best.items()}
        print(f"done: step {metrics['step']}; best {shown}; outputs in {args.out}")
    return 0


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("pretrain", help="force-based pretraining of the GAT tactile encoder",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="tacdex-pretrain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    from tacdex.cli import run_reporting_errors

    return run_reporting_errors(run, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
