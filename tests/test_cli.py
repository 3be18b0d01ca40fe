"""The `tacdex` command line as a whole: every area's subcommands are there, and an area
whose module fails to import breaks the CLI loudly instead of vanishing from it."""
from __future__ import annotations

import pytest

from tacdex import cli


def test_every_area_contributes_its_commands():
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert {"demo", "pretrain", "train", "sim", "bench", "export-lerobot"} <= set(sub.choices)


def test_a_module_that_fails_to_import_is_an_error(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", cli.COMMAND_MODULES + ("tacdex.no_such_area",))
    with pytest.raises(ModuleNotFoundError, match="tacdex.no_such_area"):
        cli.build_parser()
