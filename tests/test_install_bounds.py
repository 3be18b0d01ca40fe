"""The built wheel installs with its extras into a fresh virtual environment, every third-party
package resolved from the index (PyPI) by pip, and the README's tour runs there (its Python
blocks, as tests/test_readme.py picks them, and its shell blocks, as
tests/test_readme_commands.py picks them), at both ends of the bounds in pyproject.toml:

- "newest": a plain `pip install WHEEL[EXTRAS]`, so the bounds pick the newest releases
  they allow (what a user who installs today gets);
- "oldest": the same with a constraints file pinning every dependency pyproject.toml gives a
  lower bound to that bound (pip has no lowest-resolution flag; this is uv's
  `--resolution lowest-direct`: the direct dependencies at their floors, what they pull in at
  the newest those allow).

Unlike tests/test_wheel.py, nothing comes from this environment's site-packages. pip first
resolves against the index and saves every wheel into a wheelhouse kept between runs
(`pip wheel -w`, which skips a file already there: TACDEX_WHEELHOUSE, else the pytest
cache's `wheelhouse`, else ~/.cache/tacdex-wheelhouse), then installs from that wheelhouse
alone (`--no-index`), so a rerun does not download torch (~3 GB with its CUDA libraries from
PyPI) again. The wheelhouse stands in for pip's HTTP cache, which stores nothing where a
proxy drops the index's cache headers. Each variant takes 10-25 minutes on two cores, most
of it downloading and unpacking; `make test-all` runs them (`pytest -m slow`); the
constraints' own check is fast."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

import test_readme
import test_readme_commands

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
# Every extra but the test tools: the tour needs sim, train, view and teleop (tacdex teleop),
# and `tacdex[all]` is what the README tells a user to install, so its bounds are what is tried.
EXTRAS = "all"


def requirements(extras: str) -> list[Requirement]:
    """The requirements `pip install tacdex[extras]` starts from: the base dependencies and
    every extra's, following tacdex[...] references."""
    out = [Requirement(r) for r in PYPROJECT["dependencies"]]
    todo, seen = extras.split(","), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for text in PYPROJECT["optional-dependencies"][extra]:
            req = Requirement(text)
            if req.name == PYPROJECT["name"]:
                todo += sorted(req.extras)
            else:
                out.append(req)
    return out


def lowest_constraints(extras: str) -> list[str]:
    """A pip constraints file's lines pinning each requirement with a lower bound to it (the
    highest, where two extras bound one distribution), with the requirement's marker."""
    floors: dict[str, tuple[Version, str, str]] = {}
    for req in requirements(extras):
        lows = [Version(s.version) for s in req.specifier if s.operator in (">=", "~=", "==")]
        if not lows:
            continue
        low = max(lows)
        key = req.name.lower().replace("_", "-")
        marker = f"; {req.marker}" if req.marker else ""
        if key not in floors or low > floors[key][0]:
            floors[key] = (low, req.name, marker)
    return [f"{name}=={low}{marker}" for low, name, marker in (floors[k] for k in sorted(floors))]


def test_the_constraints_pin_every_floor():
    lines = lowest_constraints(EXTRAS)
    pins = {Requirement(line).name: Requirement(line) for line in lines}
    assert len(pins) == len(lines)  # one pin a distribution, the highest floor of those given
    for req in requirements(EXTRAS):
        floor = max(Version(s.version) for s in req.specifier if s.operator == ">=")
        assert Version(next(iter(pins[req.name].specifier)).version) >= floor, (req, pins[req.name])
    assert str(pins["numpy"].marker) == 'python_version < "3.13"'  # teleop's numpy 2.2, only where it installs
    unbounded = [str(r) for r in requirements(EXTRAS) if not any(s.operator in (">=", "~=", "==") for s in r.specifier)]
    assert not unbounded, f"dependencies without a lower bound (the oldest test cannot pin them): {unbounded}"


def clean_env(venv: Path) -> dict[str, str]:
    """The fresh environment's scripts first on PATH, nothing of this one's (no VIRTUAL_ENV,
    no PYTHONPATH), no display (`tacdex view` writes its .rrd), one thread."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME", "DISPLAY",
                                                              "WAYLAND_DISPLAY", "PIP_NO_CACHE_DIR")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    maturin = Path(sys.executable).with_name("maturin")
    build = subprocess.run([str(maturin), "build", "--release", "-q", "-o", str(dist)], cwd=ROOT,
                           capture_output=True, text=True, timeout=3600)
    assert build.returncode == 0, build.stderr[-3000:]
    found = next(dist.glob("tacdex-*.whl"))
    assert "tacdex/__init__.py" in zipfile.ZipFile(found).namelist()
    return found


@pytest.fixture(scope="module", params=["newest", "oldest"])
def installed(request, wheel, tmp_path_factory):
    """(python, env, `pip freeze`) of a fresh environment with WHEEL[EXTRAS] installed from
    PyPI at the given end of the bounds; removed afterwards (~7 GB)."""
    tmp = tmp_path_factory.mktemp(f"install-{request.param}")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=600)
    py = str(venv / "bin" / "python")
    env = clean_env(venv)
    up = subprocess.run([py, "-m", "pip", "install", "-q", "--upgrade", "pip"], env=env, capture_output=True, text=True,
                        timeout=600)
    assert up.returncode == 0, up.stderr[-3000:]
    cache = getattr(request.config, "cache", None)  # None under -p no:cacheprovider
    wheelhouse = Path(os.environ.get("TACDEX_WHEELHOUSE")
                      or (cache.mkdir("wheelhouse") if cache is not None else Path.home() / ".cache" / "tacdex-wheelhouse"))
    wheelhouse.mkdir(parents=True, exist_ok=True)
    pins = []
    if request.param == "oldest":
        constraints = tmp / "constraints.txt"
        constraints.write_text("\n".join(lowest_constraints(EXTRAS)) + "\n")
        pins = ["-c", str(constraints)]
    target = f"{wheel}[{EXTRAS}]"
    for command in ([py, "-m", "pip", "wheel", "--progress-bar", "off", "-w", str(wheelhouse), target, *pins],
                    [py, "-m", "pip", "install", "--progress-bar", "off", "--no-index", "-f", str(wheelhouse), target, *pins]):
        step = subprocess.run(command, env=env, cwd=tmp, capture_output=True, text=True, timeout=7200)
        assert step.returncode == 0, f"{' '.join(command)}\n{step.stdout[-3000:]}\n{step.stderr[-5000:]}"
    freeze = subprocess.run([py, "-m", "pip", "freeze"], env=env, capture_output=True, text=True, timeout=600).stdout
    (tmp / "freeze.txt").write_text(freeze)
    print(f"\n[{request.param}] pip freeze:\n{freeze}")
    yield py, env, freeze, request.param
    shutil.rmtree(venv, ignore_errors=True)


@pytest.mark.slow
def test_the_bounds_are_what_got_installed(installed):
    py, env, freeze, variant = installed
    got = {Requirement(line.split(" @ ")[0]).name.lower().replace("_", "-"): line for line in freeze.splitlines()
           if line and not line.startswith("#")}
    assert got.get("tacdex", "").startswith("tacdex @ file:"), "tacdex not from the wheel"
    if variant == "oldest":
        for pin in lowest_constraints(EXTRAS):
            req = Requirement(pin)
            if req.marker is not None and not req.marker.evaluate():
                continue
            line = got.get(req.name.lower().replace("_", "-"))
            assert line is not None and req.specifier.contains(line.split("==")[1]), (pin, line)
    out = subprocess.run([py, "-c", "import tacdex; print(tacdex.__file__)"], cwd=Path(py).parents[2], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and str(Path(py).parents[1]) in out.stdout, out.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("line, code", test_readme.RUNNABLE, ids=[f"README.md:{line}" for line, _ in test_readme.RUNNABLE])
def test_the_python_tour_runs(installed, line, code, tmp_path):
    py, env, freeze, variant = installed
    script = tmp_path / "block.py"
    script.write_text("import torch\ntorch.set_num_threads(1)\n" + code)
    out = subprocess.run([py, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, f"[{variant}] README.md:{line}\n{out.stderr[-3000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("line, cmds", test_readme_commands.RUNNABLE,
                         ids=[f"README.md:{line}" for line, _ in test_readme_commands.RUNNABLE])
def test_the_shell_tour_runs(installed, line, cmds, tmp_path):
    py, env, freeze, variant = installed
    for at, command in cmds:
        proc = subprocess.run(command, shell=True, executable="/bin/bash", cwd=tmp_path, env=env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=1800)
        assert proc.returncode == 0, f"[{variant}] README.md:{at}: {command}\n{proc.stdout[-1500:]}\n{proc.stderr[-3000:]}"
