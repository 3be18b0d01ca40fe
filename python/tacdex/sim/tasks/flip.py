"""Flip: turn a cap (a short cylinder, 5 cm across, 2.4 cm tall, 50 g, rolling friction 3 mm) upside down.

The cap starts at a fixed position on the table with a random yaw; a red disk marks its
top. Success: the cap rests on the table with its top facing down (axis within 30 degrees
of straight down) and the hand no longer holds it. The expert closes the top-down grasp low
on the cap and lifts: the fingertips under its rim raise one side while the thumb, pressed
on the top, slips off and flicks the cap over (it lands top down, typically 5-25 cm
away). If the cap is left on its rim it is tipped over towards its top face with two
finger pads; if it is left top up the scoop is repeated (up to four tries, all on the
measured state).
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from .base import PAINT, Motion, Task, TaskEnv, quat_yaw, up_of
from .grasp import Grasp

RADIUS, HALF_H = 0.025, 0.012
POS = (0.0, 0.0)
FLIP_DEG = 30.0


#: The cap's physical and visual parameters (the defaults are the training object);
#: `UNSEEN` holds variants for generalisation tests (colour, mass, friction).
DEFAULT_PARAMS = {"mass": 0.05, "friction": 1.0, "rolling_friction": 0.003, "rgba": (0.25, 0.35, 0.8, 1.0)}
UNSEEN = {
    "green_cap": {"rgba": (0.2, 0.7, 0.3, 1.0)},
    "heavy_cap": {"mass": 0.12},
    "slippery_cap": {"friction": 0.5},
    "light_cap": {"mass": 0.02},
}


class Flip(Task):
    name = "flip"
    start_wrist = (0.0, 0.0, 0.25)
    scoop_close = {"12": 1.4, "0": 1.6, "2": 0.6, "3": 0.3, "4": 1.6, "6": 0.6, "7": 0.3, "14": 0.7, "15": 0.7}
    scoop_height = 0.8  # of the cap's half-height: where the fingers close (tuned on seeds 0-7)

    default_params = DEFAULT_PARAMS
    unseen = UNSEEN

    def scene(self, spec: mujoco.MjSpec) -> None:
        P = self.params
        b = spec.worldbody.add_body(name="cap", pos=[POS[0], POS[1], HALF_H])
        b.add_freejoint(name="cap_free")
        g = b.add_geom(name="cap_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[RADIUS, HALF_H, 0], mass=P["mass"],
                       rgba=list(P["rgba"]))
        g.friction = [P["friction"], 0.005, P["rolling_friction"]]
        g.condim = 6  # rolling friction: a ribbed cap on its rim doesn't roll away like a wheel
        mark = b.add_geom(name="cap_top_mark", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.6 * RADIUS, 0.0008, 0],
                          pos=[0, 0, HALF_H], rgba=[0.9, 0.15, 0.1, 1], **PAINT, mass=0.0)
        mark.group = 1
        side = b.add_geom(name="cap_side_mark", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.002, 0.006, 0.6 * HALF_H],
                          pos=[RADIUS, 0, 0], rgba=[0.95, 0.9, 0.2, 1], **PAINT, mass=0.0)
        side.group = 1

    def sample(self, rng: np.random.Generator) -> dict:
        return {"cap_xy": list(POS), "yaw": float(rng.uniform(-np.pi, np.pi))}

    def place(self, sim: HandSim, init: dict) -> None:
        self.set_free(sim, "cap_free", [*init["cap_xy"], HALF_H + 0.0005], quat_yaw(init["yaw"]))

    @staticmethod
    def tilt(sim: HandSim) -> float:
        """Angle (deg) of the cap's axis from straight up: 0 upright, 180 flipped."""
        return float(np.rad2deg(np.arccos(np.clip(up_of(sim.body_pose("cap")[1])[2], -1, 1))))

    @staticmethod
    def resting(sim: HandSim) -> bool:
        p, _ = sim.body_pose("cap")
        return p[2] < RADIUS + 0.005

    def success(self, sim: HandSim, init: dict) -> bool:
        p, _ = sim.body_pose("cap")
        return self.tilt(sim) > 180 - FLIP_DEG and 0.0 < p[2] < HALF_H + 0.005 and self.on_table(sim)

    @staticmethod
    def on_table(sim: HandSim) -> bool:
        p, _ = sim.body_pose("cap")
        return bool(p[2] > -0.005 and np.all(np.abs(p[:2]) < 0.34))

    def failure(self, sim: HandSim, init: dict) -> str:
        if not self.on_table(sim):
            return "off_table"
        if not self.resting(sim):
            return "still_held"
        t = self.tilt(sim)
        if t < FLIP_DEG:
            return "not_flipped"
        if t < 180 - FLIP_DEG:
            return "on_edge"
        return "held_flipped"

    def describe(self, sim: HandSim, init: dict) -> dict:
        p, _ = sim.body_pose("cap")
        return {"tilt_deg": round(self.tilt(sim), 1), "cap_xyz": [round(float(v), 3) for v in p]}

    privileged_names = ("cap_x", "cap_y", "cap_z", "cap_cos_yaw", "cap_sin_yaw", "cap_up_z")

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        return np.array(self.body_state(sim, "cap") + [float(up_of(sim.body_pose("cap")[1])[2])])

    def expert(self, env: TaskEnv):
        """Stand the cap on its rim by closing the grasp on it, then tip it over towards its
        top face with the index and middle pads; repeat on the measured state."""
        sim = env.sim
        m = Motion(env)
        v = sim.driver_vector
        grasp = Grasp(env, "cap", height=HALF_H * self.scoop_height)
        grasp.close_q = v(self.scoop_close)
        pusher_q = v({"0": 1.57, "4": 1.57, "12": 0.0})
        names = sim.sensor_names
        for _attempt in range(4):
            t = self.tilt(sim)
            if t > 180 - FLIP_DEG or not self.on_table(sim):
                break
            if t < 45:  # flat, top up: scoop it onto its rim
                yield from grasp.pick(m, 0.0, lift=0.06)
                yield from m.move(q=grasp.open_q, seconds=0.4)
                yield from m.move(m.pos + [0, 0, 0.08], seconds=0.6)
                yield from m.hold(0.3)
                continue
            # on its rim: push its upper half towards where its top faces
            c, quat = sim.body_pose("cap")
            u = up_of(quat)
            u = np.array([u[0], u[1], 0.0])
            u /= max(np.linalg.norm(u), 1e-6)
            hq = quat_yaw(float(np.arctan2(-u[1], -u[0])))  # hand -x (the pads' side) along u
            pads = sim.fk_taxels(np.zeros(3), hq, pusher_q).reshape(-1, 15, 3)
            tips = np.concatenate([pads[names.index("index_tip")], pads[names.index("middle_tip")]])
            face = tips.mean(axis=0)
            face = face - u * max(0.0, float(np.max((tips - face) @ u)))  # the pads' surface
            start = c - u * (HALF_H + 0.015) + [0, 0, 0.6 * RADIUS - c[2] + RADIUS]
            yield from m.move(start - face + [0, 0, 0.06], hq, pusher_q, 1.0)
            yield from m.move(start - face, hq, pusher_q, 0.6)
            yield from m.move(start - face + u * 0.05, hq, pusher_q, 1.0)
            yield from m.move(m.pos + [0, 0, 0.08], seconds=0.6)
            yield from m.hold(0.5)
        yield from m.hold(0.5)
