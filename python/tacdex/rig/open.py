"""`open_rig`: a rig description (a path, a parsed `RigDescription`, or "sim") made into a
running `Rig`. Adapters are imported only when a description uses them, so a rig without a
RealSense never needs pyrealsense2. If one component fails to open, those already opened
are closed before the error propagates."""
from __future__ import annotations

import os

import tacdex

from .clock import MONOTONIC
from .description import RigDescription, load_rig_description
from .errors import DeviceUnavailable
from .rig import Rig


def open_rig(description: RigDescription | str | os.PathLike, dry_run: bool = False) -> Rig:
    """`dry_run`: the hand and the arm opened read-only and every command withheld
    (`tacdex.rig.dryrun`): read everything, move nothing."""
    rig = _open(description, dry_run)
    if dry_run:
        from .dryrun import dry_run as withhold

        withhold(rig)
    return rig


def _open(description: RigDescription | str | os.PathLike, read_only: bool) -> Rig:
    if isinstance(description, str) and description == "sim":
        from .sim import SimRig

        return SimRig()
    if not isinstance(description, RigDescription):
        description = load_rig_description(description)
    if description.is_sim:
        return _open_sim(description)
    hand_model = tacdex.load_hand(description.hand_description)
    opened = []
    try:
        hand = _open_hand(description, hand_model, read_only)
        opened.append(hand)
        parts = {}
        for comp, opener in (("tactile", _open_tactile), ("arm", _open_arm), ("camera", _open_camera)):
            spec = getattr(description, comp)
            if spec is not None:
                parts[comp] = opener(spec, hand_model, read_only)
                opened.append(parts[comp])
        return Rig(hand, MONOTONIC, description=description, **parts)
    except BaseException:
        for d in reversed(opened):
            try:
                d.close()
            except Exception:  # the original error is the one to report
                pass
        raise


def _open_sim(description: RigDescription) -> Rig:
    from .sim import SimRig

    if description.hand_description not in ("leap_paxini", str(tacdex.hand_description_path("leap_paxini"))):
        from .errors import RigConfigError

        raise RigConfigError(f"{description.path or 'rig description'}: the simulator models the shipped "
                             f"leap_paxini hand only, not {description.hand_description}")
    camera = description.camera.config if description.camera else False
    tactile = description.tactile.config if description.tactile else False
    return SimRig(description.sim, arm=description.arm is not None, camera=camera, tactile=tactile,
                  description=description)


def _open_hand(description: RigDescription, hand_model, read_only: bool):
    from .dynamixel.leap import DynamixelHand

    return DynamixelHand(description.hand.config, hand_model, MONOTONIC, read_only=read_only)


def _open_tactile(spec, hand_model, read_only: bool):
    from .tactile import PaxiniTactile

    return PaxiniTactile(spec.config, hand_model, MONOTONIC)


def _open_arm(spec, hand_model, read_only: bool):
    from . import arm

    if spec.adapter == "ur_rtde":
        return arm.UrRtdeArm(spec.config, MONOTONIC, read_only=read_only)
    if spec.adapter == "xarm":
        return arm.XArm(spec.config, MONOTONIC, read_only=read_only)
    raise DeviceUnavailable("arm", f"adapter {spec.adapter!r} (port {spec.config.port}) is not implemented yet: "
                                   "see docs/rig.md, 'The JAKA arm', for where it goes")


def _open_camera(spec, hand_model, read_only: bool):
    from . import camera

    if spec.adapter == "realsense":
        return camera.RealSenseCamera(spec.config, MONOTONIC)
    if spec.adapter == "opencv":
        return camera.OpenCVCamera(spec.config, MONOTONIC)
    return camera.ReplayCamera(spec.config, MONOTONIC, hand=hand_model)
