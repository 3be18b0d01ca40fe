"""Which `pip install "tacdex[...]"` extra brings each third-party module the package imports,
so that a command run without it ends in one line that says what to install (tacdex.cli),
not a traceback. tests/test_packaging.py checks this table against pyproject.toml."""
from __future__ import annotations

import sys
from typing import Optional

#: top-level import name -> (distribution, the smallest extra that installs it)
MODULE_EXTRA: dict[str, tuple[str, str]] = {
    "mcap": ("mcap", "logs"), "PIL": ("pillow", "logs"),
    "mujoco": ("mujoco", "sim"), "matplotlib": ("matplotlib", "sim"), "tqdm": ("tqdm", "sim"),
    "torch": ("torch", "train"), "torch_geometric": ("torch-geometric", "train"), "diffusers": ("diffusers", "train"),
    "zarr": ("zarr", "train"), "onnxruntime": ("onnxruntime", "train"), "onnx": ("onnx", "train"),
    "threadpoolctl": ("threadpoolctl", "train"), "safetensors": ("safetensors", "train"),
    "pyarrow": ("pyarrow", "lerobot"), "av": ("av", "lerobot"), "transformers": ("transformers", "dinov2"),
    "rerun": ("rerun-sdk", "view"), "rerun_cli": ("rerun-sdk", "view"), "dynamixel_sdk": ("dynamixel-sdk", "rig"), "serial": ("pyserial", "rig"),
    "dex_retargeting": ("dex-retargeting", "teleop"),
    "ray": ("ray", "cluster"), "submitit": ("submitit", "cluster"),
}


#: distribution -> the first Python it does not install on: its extra carries the marker
#: `python_version < "X.Y"` (pyproject.toml), so that the extra and `tacdex[all]` resolve there
#: without it (tests/test_packaging.py checks the two agree)
PYTHON_BELOW: dict[str, tuple[int, int]] = {"dex-retargeting": (3, 13)}


def missing_extra_message(err: ModuleNotFoundError, python: tuple[int, int] = sys.version_info[:2]) -> Optional[str]:
    """The one line for a missing optional dependency; None for any other missing module (a bug)."""
    top = (err.name or "").split(".")[0]
    if top not in MODULE_EXTRA:
        return None
    dist, extra = MODULE_EXTRA[top]
    below = PYTHON_BELOW.get(dist)
    if below is not None and tuple(python) >= below:
        return (f"this command needs {dist}, which installs only on Python < {below[0]}.{below[1]} (this is "
                f"{python[0]}.{python[1]}): run it with an older Python and pip install \"tacdex[{extra}]\"")
    return f"this command needs {dist}, which is not installed: pip install \"tacdex[{extra}]\" (or \"tacdex[all]\")"
