"""The built wheel, installed into a fresh virtual environment, runs the README's Python
tour: what a user gets from `pip install tacdex-*.whl` holds every module, the compiled
core, the shipped hand and the stubs, without the source tree.

The third-party packages (torch and the rest, ~3 GB) are not installed again: the fresh
environment reads them from this environment's site-packages through a path entry. That
entry adds the directory only, not the `.pth` files in it, so the editable install of the
source tree (`maturin develop`) stays invisible and `tacdex` can only come from the wheel.
Which distributions the wheel's extras name is tests/test_packaging.py's check."""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from test_readme import RUNNABLE

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fresh_env(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    maturin = Path(sys.executable).with_name("maturin")
    build = subprocess.run([str(maturin), "build", "--release", "-q", "-o", str(tmp / "dist")], cwd=ROOT,
                           capture_output=True, text=True, timeout=3600)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel = next((tmp / "dist").glob("tacdex-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("tacdex_core/__init__.pyi", "tacdex_core/py.typed", "tacdex/__init__.py"):
        assert needed in names, f"{wheel.name} lacks {needed}"
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=600)
    py = venv / "bin" / "python"
    inst = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, timeout=600)
    assert inst.returncode == 0, inst.stderr[-3000:]
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    ours = sysconfig.get_paths()["purelib"]
    (Path(purelib) / "third_party_from_dev_env.pth").write_text(ours + "\n")
    return py, tmp


def test_the_wheel_imports_from_itself(fresh_env):
    py, tmp = fresh_env
    out = subprocess.run([str(py), "-c", "import tacdex, tacdex_core; print(tacdex.__file__); print(tacdex_core.__file__); "
                          "print(tacdex.load_hand().num_taxels)"], cwd=tmp, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    files = out.stdout.split()
    assert all(str(tmp / "venv") in f for f in files[:2]), files  # not the source tree
    assert int(files[2]) > 0


@pytest.mark.parametrize("line, code", RUNNABLE, ids=[f"README.md:{line}" for line, _ in RUNNABLE])
def test_the_readme_tour_runs_from_the_wheel(fresh_env, line, code, tmp_path):
    py, _ = fresh_env
    script = tmp_path / "block.py"
    script.write_text("import torch\ntorch.set_num_threads(1)\n" + code)
    out = subprocess.run([str(py), str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=1800,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert out.returncode == 0, f"README.md:{line}\n{out.stderr[-3000:]}"
