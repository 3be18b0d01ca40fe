"""Reorientation: turn a bottle standing on the table to a target yaw (within 10 degrees)
without toppling it. The bottle (8 cm tall, 4 cm across, 300 g: a filled bottle, friction 1.0) is free; it
starts at a random position in the 18 x 12 cm area with a random yaw, and the target is
30-90 degrees away either way. A red label on its side shows its yaw to the camera.
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from .base import PAINT, Motion, Task, TaskEnv, quat_yaw, up_of, wrap, yaw_of
from .grasp import Grasp

RADIUS, HALF_H = 0.02, 0.04
MASS = 0.3
#: Yaw the bottle turns by as the hand lets go of it (measured: +19..+24 deg on seeds 0-5),
#: which the expert leaves out of each turn and then corrects on the measured yaw.
RELEASE_SPIN = np.deg2rad(21.0)
AREA = (0.18, 0.12)
TOL_DEG = 10.0
UPRIGHT_DEG = 20.0


class Reorient(Task):
    name = "reorient"
    start_wrist = (0.0, 0.0, 0.25)

    def scene(self, spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name="bottle", pos=[0, 0, HALF_H])
        b.add_freejoint(name="bottle_free")
        g = b.add_geom(name="bottle_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[RADIUS, HALF_H, 0], mass=MASS,
                       rgba=[0.3, 0.7, 0.4, 1])
        g.friction = [1.0, 0.005, 0.0001]
        label = b.add_geom(name="bottle_label", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.002, 0.008, 0.015],
                           pos=[RADIUS, 0, 0.01], rgba=[0.9, 0.15, 0.1, 1], **PAINT, mass=0.0)
        label.group = 1

    def sample(self, rng: np.random.Generator) -> dict:
        xy = rng.uniform(-0.5, 0.5, 2) * np.asarray(AREA)
        yaw = float(rng.uniform(-np.pi, np.pi))
        delta = float(rng.uniform(np.deg2rad(30), np.deg2rad(90)) * rng.choice([-1, 1]))
        return {"bottle_xy": [float(xy[0]), float(xy[1])], "yaw": yaw, "target_yaw": wrap(yaw + delta)}

    def place(self, sim: HandSim, init: dict) -> None:
        x, y = init["bottle_xy"]
        self.set_free(sim, "bottle_free", [x, y, HALF_H + 0.0005], quat_yaw(init["yaw"]))

    @staticmethod
    def yaw_error(sim: HandSim, init: dict) -> float:
        return float(np.rad2deg(abs(wrap(yaw_of(sim.body_pose("bottle")[1]) - init["target_yaw"]))))

    @staticmethod
    def tilt(sim: HandSim) -> float:
        return float(np.rad2deg(np.arccos(np.clip(up_of(sim.body_pose("bottle")[1])[2], -1, 1))))

    def standing(self, sim: HandSim) -> bool:
        p, _ = sim.body_pose("bottle")
        return self.tilt(sim) < UPRIGHT_DEG and p[2] < HALF_H + 0.01

    def success(self, sim: HandSim, init: dict) -> bool:
        return self.standing(sim) and self.yaw_error(sim, init) < TOL_DEG

    def failure(self, sim: HandSim, init: dict) -> str:
        if self.tilt(sim) >= UPRIGHT_DEG:
            return "toppled"
        if not self.standing(sim):
            return "still_held"
        return "wrong_yaw"

    def describe(self, sim: HandSim, init: dict) -> dict:
        return {"yaw_error_deg": round(self.yaw_error(sim, init), 1), "tilt_deg": round(self.tilt(sim), 1)}

    privileged_names = ("bottle_x", "bottle_y", "bottle_z", "bottle_cos_yaw", "bottle_sin_yaw", "target_cos_yaw", "target_sin_yaw")

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        t = init["target_yaw"]
        return np.array(self.body_state(sim, "bottle") + [float(np.cos(t)), float(np.sin(t))])

    def expert(self, env: TaskEnv):
        """Grasp the bottle where it stands (no lift: the table carries its weight), turn
        the wrist about its axis by the measured error less the release spin, let go, and
        repeat on the measured yaw until within half the tolerance (at most 4 turns)."""
        sim, init = env.sim, env.init
        m = Motion(env)
        grasp = Grasp(env, "bottle", height=2 * HALF_H * 0.5)
        for _attempt in range(4):
            err = wrap(init["target_yaw"] - yaw_of(sim.body_pose("bottle")[1]))
            if abs(np.rad2deg(err)) < 0.5 * TOL_DEG or not self.standing(sim):
                break
            yield from grasp.pick(m, 0.0, lift=0.0)
            for _ in range(2):  # the grasp itself turns the bottle a little: measure again
                left = wrap(init["target_yaw"] - yaw_of(sim.body_pose("bottle")[1]) - RELEASE_SPIN)
                if abs(left) < np.deg2rad(2):
                    break
                yield from grasp.turn(m, left, seconds=max(0.6, 1.5 * abs(left)))
                yield from m.hold(0.3)
            yield from m.move(q=grasp.open_q, seconds=0.8)
            yield from m.move(m.pos + [0, 0, 0.08], seconds=0.8)
            yield from m.hold(0.3)
        yield from m.hold(0.5)
