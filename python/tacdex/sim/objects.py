"""Rigid objects for the hand to touch: primitive shapes with randomised size, mass,
friction and colour, added to a scene spec before compiling."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..geometry import quat_mul, quat_yaw

SHAPES = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
_GEOM = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}


@dataclass
class ObjectSpec:
    """One free rigid body. `size` is MuJoCo's geom size (half-extents / radius, half-length);
    `pos` the body position on the table (world), `quat` wxyz."""

    name: str = "object"
    shape: str = "box"
    size: tuple[float, ...] = (0.02, 0.02, 0.02)
    mass: float = 0.1
    friction: float = 0.8
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.02)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fixed: bool = False  # welded to the world (no free joint)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def geom_name(self) -> str:
        return self.name + "_geom"

    @property
    def half_height(self) -> float:
        """Half its vertical extent in the resting orientation it is created with."""
        s = self.size
        if self.shape in ("box", "ellipsoid"):
            return s[2]
        if self.shape == "cylinder":
            return s[1]
        return s[0]  # sphere; capsule lying on its side (see random_object)


def add_object(spec: mujoco.MjSpec, obj: ObjectSpec) -> None:
    """Add `obj` to the spec's world: a body named obj.name (free joint obj.name + "_free"
    unless fixed) with one geom obj.geom_name."""
    if obj.shape not in _GEOM:
        raise ValueError(f"unknown shape {obj.shape!r}: use one of {SHAPES}")
    body = spec.worldbody.add_body(name=obj.name, pos=list(obj.pos), quat=list(obj.quat))
    if not obj.fixed:
        body.add_freejoint(name=obj.name + "_free")
    size = list(obj.size) + [0.0] * (3 - len(obj.size))
    g = body.add_geom(name=obj.geom_name, type=_GEOM[obj.shape], size=size, mass=obj.mass, rgba=list(obj.rgba))
    g.friction = [obj.friction, 0.005, 0.0001]
    g.condim = 4 if obj.shape in ("sphere", "ellipsoid") else 3


def random_object(rng: np.random.Generator, name: str = "object", center=(0.0, 0.0), spread=(0.03, 0.03), shapes=SHAPES) -> ObjectSpec:
    """A graspable object with random shape, size (2-6 cm across), mass (20-300 g),
    friction (0.4-1.2) and colour, resting on the table near `center`."""
    shape = str(rng.choice(list(shapes)))
    if shape == "box":
        size = tuple(rng.uniform([0.012, 0.012, 0.012], [0.028, 0.028, 0.03]))
    elif shape == "cylinder":
        size = (float(rng.uniform(0.012, 0.028)), float(rng.uniform(0.015, 0.04)))
    elif shape == "sphere":
        size = (float(rng.uniform(0.015, 0.03)),)
    elif shape == "capsule":
        size = (float(rng.uniform(0.01, 0.022)), float(rng.uniform(0.015, 0.035)))
    else:
        size = tuple(rng.uniform([0.015, 0.015, 0.012], [0.03, 0.03, 0.025]))
    yaw = float(rng.uniform(-np.pi, np.pi))
    qyaw = quat_yaw(yaw)
    if shape == "capsule":  # lying on its side: axis along x, then yaw
        qside = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
        quat = quat_mul(qyaw, qside)
    else:
        quat = qyaw
    obj = ObjectSpec(
        name=name,
        shape=shape,
        size=tuple(float(v) for v in size),
        mass=float(rng.uniform(0.02, 0.3)),
        friction=float(rng.uniform(0.4, 1.2)),
        rgba=tuple(float(v) for v in rng.uniform(0.15, 0.95, 3)) + (1.0,),
        quat=tuple(float(v) for v in quat),
    )
    xy = np.asarray(center, float) + rng.uniform(-1, 1, 2) * np.asarray(spread, float)
    obj.pos = (float(xy[0]), float(xy[1]), obj.half_height + 0.0005)
    return obj


def objects_scene(objects: list[ObjectSpec]):
    """A scene hook adding the objects (for HandSim(scene=...))."""

    def scene(spec: mujoco.MjSpec) -> None:
        for o in objects:
            add_object(spec, o)

    return scene
