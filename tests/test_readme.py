"""The README's Python code blocks run as written (each block in a fresh namespace, in an
empty directory); a block preceded by an `<!-- not run: why -->` comment is left out, and
must say why. The `python -m` entry points the README names (torchrun's) start."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCK = re.compile(r"(?P<marker><!--[^>]*-->\s*\n)?```python\n(?P<code>.*?)```", re.S)


def python_blocks() -> list[tuple[int, str, str | None]]:
    """(line, code, the not-run marker or None) of every ```python block."""
    return [(README[:m.start("code")].count("\n") + 1, m["code"], m["marker"]) for m in BLOCK.finditer(README)]


RUNNABLE = [(line, code) for line, code, marker in python_blocks() if marker is None]


def test_every_skipped_block_says_why():
    for line, _, marker in python_blocks():
        if marker is not None:
            assert re.match(r"<!-- not run: \S.*-->", marker.strip()), f"README.md:{line}: marker {marker.strip()!r}"
    assert len(RUNNABLE) >= 2


@pytest.mark.parametrize("line, code", RUNNABLE, ids=[f"README.md:{line}" for line, _ in RUNNABLE])
def test_readme_block_runs(line, code, tmp_path, monkeypatch):
    import torch

    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"README.md:{line}", "exec"), {"__name__": "__readme__"})


@pytest.mark.parametrize("module", sorted(set(re.findall(r"torchrun [^\n]*?-m (\S+)", README))))
def test_torchrun_modules_in_the_readme_start(module):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and "--out" in proc.stdout, proc.stderr[-2000:]
