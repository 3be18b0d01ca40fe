"""Open box: a box with a hinged lid, placed at random in an 18 x 12 cm area.

The lid hinges on the box's back (-x) top edge and has a tab (handle edge) overhanging the
front face, so a fingertip can get under it. Success: the lid opened past 60 degrees and
the box moved less than 3 cm from where it started. The box is free on the table (0.5 kg,
friction 1.0); the lid is 30 g on a lightly damped hinge (0-120 degrees).
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from ...geometry import quat_yaw
from .base import Motion, Task, TaskEnv

HALF = (0.05, 0.04, 0.025)  # box base half-extents
LID_T = 0.003  # lid half-thickness
TAB = (0.0125, 0.02)  # tab half-length (x), half-width (y) beyond the front face
AREA = (0.18, 0.12)
CENTER = (0.0, 0.0)
OPEN_DEG = 60.0
PUSHED_M = 0.03


#: The object's physical and visual parameters (the defaults are the training objects);
#: `UNSEEN` holds variants for generalisation tests (colour, mass, friction, hinge).
DEFAULT_PARAMS = {"box_mass": 0.5, "box_friction": 1.0, "lid_mass": 0.025, "hinge_damping": 0.002, "hinge_stiffness": 0.0,
                  "box_rgba": (0.2, 0.45, 0.75, 1.0), "lid_rgba": (0.85, 0.75, 0.3, 1.0)}
UNSEEN = {
    "red_box": {"box_rgba": (0.75, 0.2, 0.2, 1.0), "lid_rgba": (0.3, 0.3, 0.3, 1.0)},
    "light_slippery": {"box_mass": 0.25, "box_friction": 0.5},
    "heavy_lid": {"lid_mass": 0.06},
    "stiff_hinge": {"hinge_damping": 0.01, "hinge_stiffness": 0.002},
}


class OpenBox(Task):
    name = "open_box"
    start_wrist = (0.25, 0.0, 0.3)

    default_params = DEFAULT_PARAMS
    unseen = UNSEEN

    def scene(self, spec: mujoco.MjSpec) -> None:
        box = spec.worldbody.add_body(name="box", pos=[0, 0, HALF[2]])
        box.add_freejoint(name="box_free")
        P = self.params
        g = box.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(HALF), mass=P["box_mass"], rgba=list(P["box_rgba"]))
        g.friction = [P["box_friction"], 0.005, 0.0001]
        lid = box.add_body(name="lid", pos=[-HALF[0], 0, HALF[2] + LID_T])
        lid.add_joint(name="lid_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0], range=[0, np.deg2rad(120)],
                      damping=P["hinge_damping"], stiffness=P["hinge_stiffness"], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
        plate = lid.add_geom(name="lid_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[HALF[0], HALF[1], LID_T], pos=[HALF[0], 0, 0],
                             mass=P["lid_mass"], rgba=list(P["lid_rgba"]))
        plate.friction = [0.8, 0.005, 0.0001]
        tab = lid.add_geom(name="tab_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[TAB[0], TAB[1], LID_T],
                           pos=[2 * HALF[0] + TAB[0], 0, 0], mass=0.005, rgba=[0.9, 0.3, 0.2, 1])
        tab.friction = [0.8, 0.005, 0.0001]
        spec.add_exclude(bodyname1="box", bodyname2="lid")

    def sample(self, rng: np.random.Generator) -> dict:
        xy = np.asarray(CENTER) + rng.uniform(-0.5, 0.5, 2) * np.asarray(AREA)
        return {"box_xy": [float(xy[0]), float(xy[1])]}

    def place(self, sim: HandSim, init: dict) -> None:
        x, y = init["box_xy"]
        self.set_free(sim, "box_free", [x, y, HALF[2] + 0.0005], [1, 0, 0, 0])
        sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint("lid_hinge").id]] = 0.0

    # ---- privileged state ----------------------------------------------------------
    @staticmethod
    def lid_angle(sim: HandSim) -> float:
        return float(np.rad2deg(sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint("lid_hinge").id]]))

    @staticmethod
    def box_shift(sim: HandSim, init: dict) -> float:
        p, _ = sim.body_pose("box")
        return float(np.linalg.norm(p[:2] - np.asarray(init["box_xy"])))

    def success(self, sim: HandSim, init: dict) -> bool:
        return self.lid_angle(sim) > OPEN_DEG and self.box_shift(sim, init) < PUSHED_M

    def failure(self, sim: HandSim, init: dict) -> str:
        if self.box_shift(sim, init) >= PUSHED_M:
            return "box_pushed"
        if self.lid_angle(sim) > 15:
            return "lid_partly_open"
        return "lid_shut"

    def describe(self, sim: HandSim, init: dict) -> dict:
        return {"lid_deg": round(self.lid_angle(sim), 1), "box_shift_m": round(self.box_shift(sim, init), 4)}

    # ---- expert ----------------------------------------------------------------------
    privileged_names = ("box_x", "box_y", "box_z", "box_cos_yaw", "box_sin_yaw", "lid_deg")

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        return np.array(self.body_state(sim, "box") + [self.lid_angle(sim)])

    def expert(self, env: TaskEnv):
        sim = env.sim
        m = Motion(env)
        quat = quat_yaw(np.pi)  # fingers pointing -x, towards the hinge
        fingers = env.open_hand()  # straight fingers, thumb folded
        tip = sim.sensor_names.index("index_tip")
        rel = sim.fk_taxels(np.zeros(3), quat, fingers).reshape(-1, 15, 3)[tip].mean(axis=0)  # index tip pad centre - wrist
        top = np.array([0.0, 0.0, 0.012])  # the tip's back (dorsal side) above its pad centre

        def wrist_for(point):  # wrist position putting the tip's back at `point`
            return np.asarray(point) - rel - top

        box, _ = sim.body_pose("box")
        hinge = box + [-HALF[0], 0.0, HALF[2] + LID_T]
        r = 2 * HALF[0] + TAB[0]  # radius of the tab's middle from the hinge
        under = hinge + [r, 0.0, -LID_T - 0.006]
        yield from m.move(m.pos, quat, fingers, 0.8)  # turn round up high, clear of the box
        yield from m.move(wrist_for(under + [0.03, 0, 0.04]), quat, fingers, 1.0)
        yield from m.move(wrist_for(under + [0.03, 0, -0.008]), quat, fingers, 1.0)
        yield from m.move(wrist_for(under + [0.0, 0, -0.008]), quat, fingers, 0.8)
        yield from m.move(wrist_for(under), quat, fingers, 0.5)
        # lift the tab along the lid's arc, leading the measured lid angle
        for _ in range(120):
            theta = np.deg2rad(self.lid_angle(sim))
            if theta > np.deg2rad(105):
                break
            phi = min(theta + np.deg2rad(12), np.deg2rad(110))
            radial = np.array([np.cos(phi), 0.0, np.sin(phi)])
            normal = np.array([-np.sin(phi), 0.0, np.cos(phi)])  # the lid's outer (top) side
            target = hinge + r * radial - (LID_T + 0.004) * normal
            yield from m.move(wrist_for(target), quat, fingers, 0.1)
        yield from m.move(m.pos + [0.0, 0, 0.03], quat, fingers, 0.6)
        yield from m.move(m.pos + [0.08, 0, 0.03], quat, fingers, 0.8)
        yield from m.hold(1.0)
