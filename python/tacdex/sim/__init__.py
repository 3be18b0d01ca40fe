"""tacdex.sim: a MuJoCo LEAP hand with PaXini-like taxel pads, producing the real sensor
format (raw counts (120,3) + joints in driver order), and play data written as MCAP logs.

MuJoCo picks its GL backend when it is first imported, so this package sets an offscreen
default (EGL; `MUJOCO_GL=osmesa` also works) before importing it."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from .env import PALM_DOWN, HandSim, PadContact  # noqa: E402
from .model import DEFAULT_CAMERA, SensorLayout, SimConfig, build_spec, load_layout  # noqa: E402
from .objects import ObjectSpec, add_object, objects_scene, random_object  # noqa: E402
from .taxels import TaxelConfig, TaxelModel  # noqa: E402

__all__ = [
    "HandSim", "PadContact", "PALM_DOWN", "SimConfig", "SensorLayout", "build_spec", "load_layout",
    "ObjectSpec", "add_object", "objects_scene", "random_object", "TaxelConfig", "TaxelModel", "DEFAULT_CAMERA",
]
