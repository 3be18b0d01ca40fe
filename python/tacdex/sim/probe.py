"""A rigid spherical indenter pressing a pad with a known force: the calibration rig of the
taxel model (tests, the docs figure, and anyone checking a changed pad or kernel)."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .env import HandSim
from .model import SimConfig, taxel_normals
from .taxels import TaxelConfig

PROBE = "probe"
HOLD = "probe_hold"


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
    """World position of a taxel and the pad's outward surface normal there (the link's -x
    on the flat part of a pad, tilted up to ~50 degrees on the tips' distal end)."""
    d = sim.data
    b = sim.sensor_bodies[sensor]
    rot = d.xmat[b].reshape(3, 3)
    p = d.xpos[b] + rot @ (sim.layout.origins[sensor] + sim.layout.taxels[sensor][taxel])
    return p, rot @ taxel_normals(sim.layout.taxels[sensor])[taxel]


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
    hold: bool = True,
) -> PressResult:
    """Press a sphere of `radius` with `force` newtons into a pad at one of its taxels,
    along the pad's inward normal (or `direction`, world), and let it settle. The sphere
    slides on a frictionless rail, so at rest the contact carries exactly `force` along it.

    `hold` clamps the pressed pad's link to the world where it was aimed at, as a bench rig
    clamps the finger. Without it the servos and the wrist weld yield to the press (at the
    default kp a 3 N press turns the finger's joints by up to 120 mrad), the rail then
    crosses the pad 2-3 mm proximally (+y) of the aimed taxel, and the peak reads on the
    taxel before it in its column, or is split between the two."""
    cfg = config or SimConfig()
    base = HandSim(cfg, taxel_config, taxels=True)
    s = base.sensor_names.index(sensor) if isinstance(sensor, str) else int(sensor)
    base.reset(wrist_pos=wrist_pos, joints=joints)
    target, normal = pad_point(base, s, taxel)
    link = base.sensor_bodies[s]
    link_name, link_pos, link_quat = base.model.body(link).name, base.data.xpos[link].copy(), base.data.xquat[link].copy()
    base.close()
    axis = -normal if direction is None else np.asarray(direction, float) / np.linalg.norm(direction)
    start = target - axis * (radius + 0.0015)

    def scene(spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name=PROBE, pos=start.tolist(), gravcomp=1.0)
        b.add_joint(name="probe_rail", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=2.0)
        b.add_geom(name="probe_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=0.01, rgba=[0.2, 0.5, 0.9, 1])
        if hold:
            eq = spec.add_equality(name=HOLD, type=mujoco.mjtEq.mjEQ_WELD, name1="world", name2=link_name, objtype=mujoco.mjtObj.mjOBJ_BODY)
            eq.data = np.concatenate([np.zeros(3), link_pos, link_quat, [1.0], np.zeros(len(eq.data) - 11)])
            # As stiff as MuJoCo lets a constraint be at this timestep: the link then gives
            # way by under 15 um and 0.2 mrad at 10 N (the defaults let it turn 7 mrad at 3 N).
            eq.solref = [2 * cfg.timestep, 1.0]
            eq.solimp = [0.99, 0.999, 0.001, 0.5, 2.0]

    sim = HandSim(cfg, taxel_config, scene=scene, taxels=True)
    sim.reset(wrist_pos=wrist_pos, joints=joints)
    pb = sim.model.body(PROBE).id
    for _ in range(settle_steps):
        sim.data.xfrc_applied[pb, :3] = axis * force
        sim.step()
    return PressResult(sim, s, sim.tactile(noise=True), sim.taxel_forces(), sim.pad_forces(), target, normal)
