"""The `tacdex` command line. Each area adds its own subcommands from its `cli` module,
so areas never edit one shared file: a module listed here provides
`add_commands(subparsers)`, and each subcommand sets `func` to a callable taking the args."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__
from .errors import TacdexError
from .extras import missing_extra_message

# Modules that contribute subcommands. Every one is part of the package: one that fails to
# import is a bug, so its ImportError propagates instead of the subcommand vanishing.
COMMAND_MODULES = (
    "tacdex.demo",
    "tacdex.pretrain.cli",
    "tacdex.policy.cli",
    "tacdex.data.cli",
    "tacdex.sim.cli",
    "tacdex.bench.cli",
    "tacdex.view.cli",
    "tacdex.rig.cli",
    "tacdex.rig.teleop.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tacdex", description="3D tactile representation, pretraining and policies")
    # tacdex.__version__ is the extension's (the Cargo workspace version, which pyproject.toml repeats)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(subparsers)
    return parser


# What a bad file, directory or flag raises. Bugs raise other types and keep their traceback;
# TACDEX_TRACEBACK=1 shows the traceback of these too.
USER_ERRORS = (TacdexError, ValueError, OSError)


def error_line(err: BaseException) -> str:
    msg = err
    if isinstance(err, OSError) and not isinstance(err, TacdexError) and err.filename and err.strerror:
        msg = f"{err.filename}: {err.strerror}"
    return " ".join(f"tacdex: error: {msg}".split())


def run_reporting_errors(func, args) -> int:
    """func(args) as an exit status; a user error becomes one line on stderr and status 2."""
    try:
        return int(func(args) or 0)
    except ModuleNotFoundError as err:
        line = missing_extra_message(err)
        if line is None or os.environ.get("TACDEX_TRACEBACK"):
            raise
        print(error_line(line), file=sys.stderr)
        return 2
    except USER_ERRORS as err:
        if os.environ.get("TACDEX_TRACEBACK"):
            raise
        print(error_line(err), file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return run_reporting_errors(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
