"""`tacdex train`: train a policy method on demonstrations.

    tacdex train --data demos/ --method ours --pretrained runs/pre/encoder --out runs/ours --steps 5000
    torchrun --nproc_per_node 2 -m tacdex.policy.cli --data demos/ --method dp --out runs/dp
    tacdex train ... --resume      # continue a killed run (same settings; see tacdex.runstate)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config_overrides import add_run_flags, apply_flags
from ..errors import InputError

# The flags that stand for a config key: (flag's dest, key), as `tacdex pretrain` has them.
FLAG_KEYS = (("steps", "train.num_steps"), ("batch_size", "train.batch_size"), ("device", "train.device"))


def train_parser_kw() -> dict:
    from .methods import METHODS, method_names

    names = method_names(trained=True)
    return dict(
        description="Train a diffusion policy (methods: " + ", ".join(names) + ") on demonstrations. "
        "Overrides are --set section.field=value, e.g. --set train.lr=3e-4 --set unet.down_dims=[256,512,1024] "
        "(keys as --print-config shows them); each run saves its resolved config as OUT/config.json.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(f"  {k:12s} {METHODS[k].summary}" for k in names),
    )


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    from .config import DEFAULT_PRESET, PRESETS
    from .methods import method_names

    p.add_argument("--data", required=True, help="replay buffer (zarr directory) or a directory of MCAP episodes")
    p.add_argument("--method", required=True, choices=list(method_names(trained=True)), help="the method configuration")
    p.add_argument("--pretrained", default=None,
                   help="tactile encoder from `tacdex pretrain --out DIR`: DIR/encoder (or a checkpoint such as DIR/best.pt)")
    p.add_argument("--out", required=True, help="output directory (checkpoints, the policy directory policy/, loss curve)")
    p.add_argument("--config", default=None, help="a config.json to start from (e.g. of an earlier run)")
    p.add_argument("--preset", choices=list(PRESETS), default=None,
                   help=f"settings to start from: cpu (sample prediction, a small spatial-softmax vision encoder: "
                        f"learns in thousands of steps) or paper (the published settings, a GPU's budget); "
                        f"default: {DEFAULT_PRESET}, on any machine (the run's config.json records it)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in OUT (its latest.pt) with the same settings; without it a directory "
                        "holding a run is refused")
    p.add_argument("--val-ratio", type=float, default=0.0, help="fraction of episodes held out for validation")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set train.lr=3e-4 (repeatable)")
    add_run_flags(p, steps="train.num_steps", batch_size="train.batch_size (per process under torchrun)",
                  device="train.device")
    p.set_defaults(func=run_train)


def add_commands(subparsers) -> None:
    add_train_arguments(subparsers.add_parser("train", help="train a visuo-tactile diffusion policy", **train_parser_kw()))


def resolve_config(args):
    """The run's config: --config or the --preset, then --steps/--batch-size/--device and the
    --set overrides (a flag and a --set of the same key must agree), validated."""
    cfg = _base_config(args)
    apply_flags(cfg, args, FLAG_KEYS, args.overrides)
    cfg.validate()
    return cfg


def _base_config(args):
    from .config import DEFAULT_PRESET, PolicyConfig, apply_overrides
    from .methods import method_config

    if args.config:
        if args.preset is not None:
            raise InputError("--preset and --config exclude each other: a saved config holds every setting")
        try:
            with open(args.config) as f:
                base = PolicyConfig.from_dict(json.load(f))
        except (ValueError, TypeError, AttributeError) as err:  # not JSON, or not a PolicyConfig's layout
            raise InputError(f"--config {args.config}: not a policy config ({err})") from err
        if base.method != args.method:
            raise InputError(f"--config {args.config} is for method {base.method!r}, not --method {args.method!r}")
        if args.pretrained:
            base.tactile.pretrained = args.pretrained
        return apply_overrides(base, args.overrides)
    return method_config(args.method, args.overrides, pretrained=args.pretrained, preset=args.preset or DEFAULT_PRESET)


def run_train(args) -> int:
    from .train import POLICY_DIR, train

    cfg = resolve_config(args)
    if args.print_config:
        print(cfg.to_json())
        return 0
    if not 0.0 <= args.val_ratio < 1.0:
        raise InputError(f"--val-ratio {args.val_ratio}: must be in [0, 1)")
    if args.config:
        print(f"[preset] {cfg.preset or 'none recorded'}, as in --config {args.config}")
    else:
        print(f"[preset] {cfg.preset}" + (" (the default; --preset paper for the published settings)" if args.preset is None else ""))
    # checked before any data loads: a missing file should not cost the minutes that loading takes
    if cfg.tactile.pretrained and not Path(cfg.tactile.pretrained).exists():
        raise InputError(f"--pretrained {cfg.tactile.pretrained}: no such file or directory "
                         f"(make one with `tacdex pretrain --out DIR`: DIR/encoder)")
    if not Path(args.data).exists():
        raise InputError(f"--data {args.data}: no such file or directory")
    try:
        result = train(cfg, args.data, args.out, resume=args.resume, progress=not args.no_progress, val_ratio=args.val_ratio)
    except KeyError as err:  # the data lack a key the method reads
        raise InputError(f"--data {args.data}: {err.args[0] if err.args else err}") from err
    hist = result["history"]
    print(f"trained {cfg.method} to step {result['step']}; last loss {hist[-1][1] if hist else float('nan'):.4f}; "
          f"policy in {Path(result['out']) / POLICY_DIR}")
    return 0


def main(argv=None) -> int:
    """`python -m tacdex.policy.cli` (what torchrun starts on every rank): `tacdex train`."""
    from tacdex.cli import run_reporting_errors

    p = argparse.ArgumentParser(prog="tacdex-train", **train_parser_kw())
    add_train_arguments(p)
    return run_reporting_errors(run_train, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
