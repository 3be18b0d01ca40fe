"""The README's shell blocks (```sh / ```bash) run as written.

A block without a marker runs command by command, in README order, in an empty directory of
its own (each command reads what the one before it wrote), and every command must exit 0.
A block preceded by `<!-- flags only: why -->` holds commands too long for a test (hours of
training, the test suite itself) or needing hardware (sensors on serial ports); each of its
commands is checked without running it, so a renamed or misspelt flag still fails here:
- `tacdex ...` and `python -m MODULE ...`: parsed by the program's own argparse parser, and
  where it has `--print-config`, run with it (which also checks every `--set` key and value);
- `torchrun ... -m MODULE ...`: torchrun's parser, then the module as above;
- `tacdex-log ...` (clap): run with `--help` appended, which clap accepts only after flags
  it knows;
- `make TARGET`: `make -n TARGET` (the target exists and its recipe expands)."""
from __future__ import annotations

import argparse
import os
import re
import runpy
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCK = re.compile(r"(?P<marker><!--[^>]*-->\s*\n)?```(?:sh|bash)\n(?P<code>.*?)```", re.S)
FLAGS_ONLY = re.compile(r"<!-- flags only: \S.*-->")


def commands(code: str, first_line: int) -> list[tuple[int, str]]:
    """(README line, command text) of each command of a block: `\\` continues a command on
    the next line; a line that starts with `#` is a comment of the command above it."""
    out, pending = [], None
    for i, line in enumerate(code.splitlines()):
        if pending is None and (not line.strip() or line.lstrip().startswith("#")):
            continue
        text = line.rstrip()
        if pending is None:
            pending = (first_line + i, "")
        pending = (pending[0], pending[1] + text.removesuffix("\\") + (" " if text.endswith("\\") else ""))
        if not text.endswith("\\"):
            out.append(pending)
            pending = None
    assert pending is None, f"README.md:{first_line}: a block ends in a continuation"
    return out


def shell_blocks() -> list[tuple[int, list[tuple[int, str]], str | None]]:
    """(line, commands, marker or None) of every shell block."""
    blocks = []
    for m in BLOCK.finditer(README):
        line = README[:m.start("code")].count("\n") + 1
        blocks.append((line, commands(m["code"], line), m["marker"] and m["marker"].strip()))
    return blocks


RUNNABLE = [(line, cmds) for line, cmds, marker in shell_blocks() if marker is None]
FLAG_CHECKED = [cmd for _, cmds, marker in shell_blocks() if marker is not None for cmd in cmds]


def bin_env() -> dict[str, str]:
    """This environment's console scripts (tacdex, tacdex-log, torchrun) and python first on
    PATH, and no display: `tacdex view` writes its .rrd instead of opening a viewer."""
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        env.pop(name, None)
    return env


def test_every_block_is_run_or_says_why_not():
    for line, cmds, marker in shell_blocks():
        assert cmds, f"README.md:{line}: a shell block with no command"
        if marker is not None:
            assert FLAGS_ONLY.fullmatch(marker), f"README.md:{line}: marker {marker!r}, not <!-- flags only: why -->"
    assert RUNNABLE and FLAG_CHECKED


def test_commands_are_split_as_bash_reads_them():
    code = "a --x 1   # trailing\n    # a comment line\nb --y \\\n    --z 2\n\nc\n"
    assert commands(code, 10) == [(10, "a --x 1   # trailing"), (12, "b --y      --z 2"), (15, "c")]


class Parsed(BaseException):
    """Raised by the patched parse_args: the command line parsed, stop before it runs."""


def check_parses(monkeypatch, capsys, run, argv0: str, args: list[str], where: str) -> None:
    """run() with sys.argv = [argv0, *args] and argparse stopped once it has parsed them; a
    parser with --print-config goes on with it set, so the command prints its config."""
    original = argparse.ArgumentParser.parse_args
    parsed = []

    def parse_then_stop(self, args=None, namespace=None):
        ns = original(self, args, namespace)
        parsed.append(ns)
        if hasattr(ns, "print_config"):
            ns.print_config = True
            return ns
        raise Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.setattr(sys, "argv", [argv0, *args])
    try:
        status = run()
    except Parsed:
        return
    except SystemExit as exit_:
        status = exit_.code
    err = capsys.readouterr().err
    assert status in (0, None), f"{where}: exit status {status}\n{err[-2000:]}"
    assert parsed, f"{where}: the program ran without argparse's parse_args, so nothing was checked"


def run_module(monkeypatch, name: str):
    # As `python -m` does: the module runs as __main__ without an imported copy beside it.
    monkeypatch.delitem(sys.modules, name, raising=False)
    return lambda: runpy.run_module(name, run_name="__main__", alter_sys=True)


@pytest.mark.parametrize("line, command", FLAG_CHECKED, ids=[f"README.md:{line}" for line, _ in FLAG_CHECKED])
def test_flags_only_commands_parse(line, command, monkeypatch, capsys, tmp_path):
    where = f"README.md:{line}: {command}"
    words = shlex.split(command, comments=True)
    monkeypatch.chdir(tmp_path)  # --print-config must write nothing; if it did, not here
    if words[0] == "make":
        proc = subprocess.run(["make", "-n", *words[1:]], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, f"{where}\n{proc.stderr[-2000:]}"
    elif words[0] == "tacdex-log":
        proc = subprocess.run([*words, "--help"], env=bin_env(), capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, f"{where}\n{proc.stderr[-2000:]}"
    elif words[0] == "tacdex":
        from tacdex.cli import main

        check_parses(monkeypatch, capsys, lambda: main(words[1:]), "tacdex", words[1:], where)
    elif words[:2] == ["python", "-m"]:
        check_parses(monkeypatch, capsys, run_module(monkeypatch, words[2]), words[2], words[3:], where)
    elif words[0] == "torchrun":
        from torch.distributed.run import get_args_parser

        launch = get_args_parser().parse_args(words[1:])
        assert launch.module, f"{where}: torchrun without -m"
        check_parses(monkeypatch, capsys, run_module(monkeypatch, launch.training_script), launch.training_script,
                     launch.training_script_args, where)
    else:
        pytest.fail(f"{where}: no flag check for {words[0]!r}; run the block or add one here")
    assert not list(tmp_path.iterdir()), f"{where}: checking the flags wrote {sorted(tmp_path.iterdir())}"


@pytest.mark.slow
@pytest.mark.parametrize("line, cmds", RUNNABLE, ids=[f"README.md:{line}" for line, _ in RUNNABLE])
def test_readme_block_runs_as_written(line, cmds, tmp_path):
    env = bin_env()
    for at, command in cmds:
        proc = subprocess.run(command, shell=True, executable="/bin/bash", cwd=tmp_path, env=env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=1200)
        assert proc.returncode == 0, f"README.md:{at}: {command}\n{proc.stdout[-1500:]}\n{proc.stderr[-3000:]}"
