"""Rig descriptions: a TOML file, kept beside the hand description, that says which adapter
each component uses and where it is plugged in. One table per component; `adapter` picks
the adapter, the other keys are that adapter's settings (`tacdex.rig.configs`), `port`
among them. For example (docs/rig.md has every key):

    hand_description = "leap_paxini"      # a shipped hand, or a .toml path beside this file

    [hand]
    adapter = "dynamixel"
    port = "/dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT7W91VW-if00-port0"

    [arm]
    adapter = "ur_rtde"
    port = "192.168.1.10"

    [camera]
    adapter = "realsense"
    port = "123456789"                    # serial number; "" = the only one

    [tactile]
    adapter = "paxini"
    ports = ["/dev/ttyUSB1", "/dev/ttyUSB2"]

`[hand]` is required; a rig without an arm, camera or tactile sensors leaves that table out.
`adapter = "sim"` (in every table there is) describes the simulator, set up by `[sim]`.
Every mistake is a `RigConfigError` naming the file, the table and the key."""
from __future__ import annotations

import dataclasses
import os
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from . import configs as c
from .errors import RigConfigError

COMPONENTS = ("hand", "arm", "camera", "tactile")
ADAPTERS: dict[str, dict[str, type]] = {
    "hand": {"dynamixel": c.DynamixelHandConfig, "sim": c.SimHandConfig},
    "arm": {"ur_rtde": c.UrRtdeArmConfig, "xarm": c.XArmConfig, "jaka": c.JakaArmConfig, "sim": c.SimArmConfig},
    "camera": {"realsense": c.RealSenseCameraConfig, "opencv": c.OpenCVCameraConfig, "replay": c.ReplayCameraConfig,
               "sim": c.SimCameraConfig},
    "tactile": {"paxini": c.PaxiniTactileConfig, "sim": c.SimTactileConfig},
}
#: adapters whose `port` is a file, resolved relative to the description
FILE_PORTS = {("camera", "replay")}
TOP_LEVEL = ("name", "hand_description", *COMPONENTS, "sim")


@dataclass(frozen=True)
class ComponentSpec:
    adapter: str
    config: Any  # the adapter's dataclass from tacdex.rig.configs


@dataclass(frozen=True)
class RigDescription:
    hand_description: str  # a shipped hand's name or an absolute description path
    hand: ComponentSpec
    arm: Optional[ComponentSpec] = None
    camera: Optional[ComponentSpec] = None
    tactile: Optional[ComponentSpec] = None
    sim: c.SimRigConfig = c.SimRigConfig()
    name: str = ""
    path: Optional[Path] = None  # the file it was read from

    def components(self) -> dict[str, ComponentSpec]:
        return {k: getattr(self, k) for k in COMPONENTS if getattr(self, k) is not None}

    @property
    def is_sim(self) -> bool:
        return self.hand.adapter == "sim"


def load_rig_description(path: str | os.PathLike) -> RigDescription:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise RigConfigError(f"rig description {path} does not exist") from None
    except OSError as e:
        raise RigConfigError(f"rig description {path} cannot be read: {e}") from None
    return parse_rig_description(text, where=str(path), base=path.resolve().parent, path=path)


def parse_rig_description(text: str, where: str = "rig description", base: Path | None = None,
                          path: Path | None = None) -> RigDescription:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RigConfigError(f"{where}: not valid TOML: {e}") from None
    unknown = sorted(set(raw) - set(TOP_LEVEL))
    if unknown:
        raise RigConfigError(f"{where}: unknown key {unknown[0]!r} at the top level; valid keys: {', '.join(TOP_LEVEL)}")
    if "hand" not in raw:
        raise RigConfigError(f"{where}: no [hand] table: a rig needs a hand (adapter = \"dynamixel\" or \"sim\")")
    base = base or Path.cwd()
    specs = {}
    for comp in COMPONENTS:
        if comp in raw:
            specs[comp] = _component(raw[comp], comp, where, base)
    sims = sorted(k for k, s in specs.items() if s.adapter == "sim")
    if sims and len(sims) != len(specs):
        real = sorted(set(specs) - set(sims))
        raise RigConfigError(f"{where}: [{sims[0]}] adapter is \"sim\" but [{real[0]}] adapter is "
                             f"{specs[real[0]].adapter!r}: the simulator drives every component or none")
    if "sim" in raw and not sims:
        raise RigConfigError(f"{where}: a [sim] table, but no component has adapter = \"sim\"")
    sim = _dataclass_from(c.SimRigConfig, _table(raw.get("sim", {}), "sim", where), "sim", where)
    hand_description = _hand_description(raw.get("hand_description", "leap_paxini"), where, base)
    name = raw.get("name", "")
    if not isinstance(name, str):
        raise RigConfigError(f"{where}: name must be a string, got {name!r}")
    return RigDescription(hand_description=hand_description, sim=sim, name=name, path=path, **specs)


def _table(value, section: str, where: str) -> dict:
    if not isinstance(value, dict):
        raise RigConfigError(f"{where}: {section} must be a table ([{section}]), got {value!r}")
    return value


def _component(value, comp: str, where: str, base: Path) -> ComponentSpec:
    table = dict(_table(value, comp, where))
    adapters = ADAPTERS[comp]
    adapter = table.pop("adapter", None)
    if adapter is None:
        raise RigConfigError(f"{where}: [{comp}] has no adapter; choose one of {', '.join(adapters)}")
    if adapter not in adapters:
        raise RigConfigError(f"{where}: [{comp}] adapter {adapter!r} is unknown; choose one of {', '.join(adapters)}")
    cls = adapters[adapter]
    if (comp, adapter) in FILE_PORTS and isinstance(table.get("port"), str):
        table["port"] = str((base / os.path.expanduser(table["port"])).resolve())
    return ComponentSpec(adapter, _dataclass_from(cls, table, comp, where, adapter))


def _dataclass_from(cls: type, table: dict, section: str, where: str, adapter: str = ""):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    label = f"[{section}]" + (f" (adapter {adapter!r})" if adapter else "")
    for key in table:
        if key not in fields:
            valid = ", ".join(["adapter", *fields] if adapter else fields) or "none"
            raise RigConfigError(f"{where}: {label} unknown key {key!r}; valid keys: {valid}")
    missing = [n for n, f in fields.items() if n not in table and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise RigConfigError(f"{where}: {label} needs {', '.join(repr(m) for m in missing)}")
    values = {k: _coerce(v, hints[k], f"{where}: {label} {k}") for k, v in table.items()}
    try:
        return cls(**values)
    except ValueError as e:  # a value of the right type out of its range (the settings' own checks)
        raise RigConfigError(f"{where}: {label} {e}") from None


def _coerce(value, hint, what: str):
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise RigConfigError(f"{what} must be true or false, got {value!r}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise RigConfigError(f"{what} must be an integer, got {value!r}")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise RigConfigError(f"{what} must be a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int) and not isinstance(value, bool):  # a camera index, port = 0
            return str(value)
        raise RigConfigError(f"{what} must be a string, got {value!r}")
    if typing.get_origin(hint) is tuple:
        item = typing.get_args(hint)[0]
        if isinstance(value, (str, int, float)) and not isinstance(value, bool) and item is str:
            value = [value]  # ports = "/dev/ttyUSB1" for a one-port hand
        if not isinstance(value, list):
            raise RigConfigError(f"{what} must be a list, got {value!r}")
        return tuple(_coerce(v, item, f"{what}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"{what}: no TOML reading for {hint!r}")  # a configs.py field type this parser lacks


def _hand_description(value, where: str, base: Path) -> str:
    import tacdex

    if not isinstance(value, str):
        raise RigConfigError(f"{where}: hand_description must be a shipped hand's name or a .toml path, got {value!r}")
    candidate = base / os.path.expanduser(value)
    target = str(candidate.resolve()) if value.endswith(".toml") or candidate.exists() else value
    try:
        tacdex.hand_description_path(target)
    except (OSError, ValueError) as e:
        raise RigConfigError(f"{where}: hand_description: {e}") from None
    return target
