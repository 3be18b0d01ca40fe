"""A rigid spherical indenter pressing a pad with a known force: the calibration rig of the
taxel model (tests, the docs figure, and anyone checking a changed pad or kernel)."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .env import HandSim
from .model import SimConfig
from .taxels import TaxelConfig

PROBE = "probe"


@dataclass
class PressResult:
    sim: HandSim
    sensor: int
    counts: np.ndarray  # (120,3) int16
    taxel_forces: np.ndarray  # (120,3) link axes N, before quantisation
    pad_forces: np.ndarray  # (S,3) link axes N, straight from the contacts
    target_world: np.ndarray  # the pressed point on the pad surface (world)
    normal_world: np.ndarray  # the pad's outward normal there (world)


def pad_point(sim: HandSim, sensor: int, taxel: int) -> tuple[np.ndarray, np.ndarray]:
    """World position of a taxel and its pad's outward normal (the link's -x)."""
    d = sim.data
    b = sim.sensor_bodies[sensor]
    rot = d.xmat[b].reshape(3, 3)
    p = d.xpos[b] + rot @ (sim.layout.origins[sensor] + sim.layout.taxels[sensor][taxel])
    return p, rot @ np.array([-1.0, 0.0, 0.0])


def press(
    sensor: str | int,
    force: float,
    *,
    taxel: int = 7,
    joints=None,
    wrist_pos=(0.0, 0.0, 0.25),
    radius: float = 0.004,
    direction=None,
    settle_steps: int = 400,
    config: SimConfig | None = None,
    taxel_config: TaxelConfig | None = None,
) -> PressResult:
    """Press a sphere of `radius` with `force` newtons into a pad at one of its taxels,
    along the pad's inward normal (or `direction`, world), and let it settle. The sphere
    slides on a frictionless rail, so at rest the contact carries exactly `force` along it."""
    cfg = config or SimConfig()
    base = HandSim(cfg, taxel_config, taxels=True)
    s = base.sensor_names.index(sensor) if isinstance(sensor, str) else int(sensor)
    base.reset(wrist_pos=wrist_pos, joints=joints)
    target, normal = pad_point(base, s, taxel)
    base.close()
    axis = -normal if direction is None else np.asarray(direction, float) / np.linalg.norm(direction)
    start = target - axis * (radius + 0.0015)

    def scene(spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name=PROBE, pos=start.tolist(), gravcomp=1.0)
        b.add_joint(name="probe_rail", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=2.0)
        b.add_geom(name="probe_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=0.01, rgba=[0.2, 0.5, 0.9, 1])

    sim = HandSim(cfg, taxel_config, scene=scene, taxels=True)
    sim.reset(wrist_pos=wrist_pos, joints=joints)
    pb = sim.model.body(PROBE).id
    for _ in range(settle_steps):
        sim.data.xfrc_applied[pb, :3] = axis * force
        sim.step()
    return PressResult(sim, s, sim.tactile(noise=True), sim.taxel_forces(), sim.pad_forces(), target, normal)
