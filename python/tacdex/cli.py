"""The `tacdex` command line. Each area adds its own subcommands from its `cli` module,
so areas never edit one shared file: a module listed here provides
`add_commands(subparsers)`, and each subcommand sets `func` to a callable taking the args."""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute subcommands; missing ones (areas not installed yet) are skipped.
COMMAND_MODULES = (
    "tacdex.demo",
    "tacdex.pretrain.cli",
    "tacdex.policy.cli",
    "tacdex.sim.cli",
    "tacdex.bench.cli",
)


def optional_modules(names):
    """The modules among `names` that exist. A module that is missing is skipped; one that
    exists but fails to import (a missing dependency inside it) raises."""
    for name in names:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name and (name == err.name or name.startswith(err.name + ".")):
                continue
            raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tacdex", description="3D tactile representation, pretraining and policies")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in optional_modules(COMMAND_MODULES):
        module.add_commands(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
