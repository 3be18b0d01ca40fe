"""The `tacdex` command line as a whole: every area's subcommands are there, and an area
whose module fails to import breaks the CLI loudly instead of vanishing from it."""
from __future__ import annotations

import pytest

from tacdex import cli


def test_every_area_contributes_its_commands():
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert {"demo", "pretrain", "train", "sim", "bench", "export-lerobot", "view"} <= set(sub.choices)


def test_version_is_the_packages(capsys):
    import tomllib
    from pathlib import Path

    import tacdex

    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert capsys.readouterr().out.strip() == f"tacdex {tacdex.__version__}" == f"tacdex {pyproject['project']['version']}"


def test_a_module_that_fails_to_import_is_an_error(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", cli.COMMAND_MODULES + ("tacdex.no_such_area",))
    with pytest.raises(ModuleNotFoundError, match="tacdex.no_such_area"):
        cli.build_parser()


# Runs in a fresh interpreter: `tacdex --help` and every `tacdex <command> [<subcommand>] --help`,
# then prints the heavy modules that got imported (torch; rerun and mujoco, which their commands import on use).
HELP_WITHOUT_TORCH = """
import argparse, contextlib, io, sys
from tacdex import cli

def commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,)
                yield from commands(sub, prefix + (name,))

argvs = [()] + list(commands(cli.build_parser()))
for argv in argvs:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        cli.main([*argv, "--help"])
print(len(argvs), [m for m in ("torch", "torchvision", "rerun", "mujoco") if m in sys.modules])
"""


def test_help_does_not_import_torch():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", HELP_WITHOUT_TORCH], capture_output=True, text=True, check=True).stdout
    count, imported = out.split(" ", 1)
    assert int(count) > 6  # the top level and every command and sim subcommand were asked for their help
    assert imported.strip() == "[]", f"`tacdex ... --help` imported {imported.strip()}"


def test_policy_package_names_are_its_functions():
    """tacdex.policy imports its names lazily; its `train` stays the function even after the
    submodule of that name is imported."""
    import importlib

    import tacdex.policy

    module = importlib.import_module("tacdex.policy.train")
    assert tacdex.policy.train is module.train and callable(tacdex.policy.train)
    from tacdex.policy import Policy, train
    from tacdex.policy.policy import Policy as defined

    assert train is module.train and Policy is defined
    with pytest.raises(AttributeError, match="no_such_name"):
        tacdex.policy.no_such_name
