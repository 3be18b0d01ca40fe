"""Reorientation: turn a bottle standing on the table to a target yaw (within 10 degrees)
without toppling it. The bottle (8 cm tall, 4 cm across, 300 g: a filled bottle, friction 1.0) is free; it
starts at a random position in the 18 x 12 cm area with a random yaw, and the target is
30-90 degrees away either way. A red label on its side shows its yaw to the camera.

The target is shown to the camera: a painted arrow on the table beside the area (a white
shaft with a red head, 9 cm long), turned to the target yaw each episode. The bottle is
done when its label faces the way the arrow points. The arrow is paint: it touches nothing.
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from .base import PAINT, ActionNoise, Motion, Task, TaskEnv, quat_yaw, up_of, wrap, yaw_of
from .grasp import Grasp

RADIUS, HALF_H = 0.02, 0.04
MASS = 0.3
#: Yaw the bottle turns by as the hand lets go of it (measured: +19..+24 deg on seeds 0-5),
#: which the expert leaves out of each turn and then corrects on the measured yaw.
RELEASE_SPIN = np.deg2rad(21.0)
AREA = (0.18, 0.12)
#: where the target arrow lies (its centre), beside the bottle's area on the camera's side
ARROW_POS = (0.15, -0.11)
ARROW_HALF = 0.045
TOL_DEG = 10.0
UPRIGHT_DEG = 20.0


class Reorient(Task):
    name = "reorient"
    start_wrist = (0.0, 0.0, 0.25)
    # DART drift (1 cm) on the approach only, fading out before the fingers close: the grasp at the
    # bottle's top topples it under any drift that lasts into the turn (seeds 0-19: 2/20 succeed
    # with 1 cm all episode long, 5/20 with 4 mm; 20/20 with this window)
    demo_noise = ActionNoise(0.01, 1.0, until_s=1.2, fade_s=0.3)

    def scene(self, spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name="bottle", pos=[0, 0, HALF_H])
        b.add_freejoint(name="bottle_free")
        g = b.add_geom(name="bottle_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[RADIUS, HALF_H, 0], mass=MASS,
                       rgba=[0.3, 0.7, 0.4, 1])
        g.friction = [1.0, 0.005, 0.0001]
        label = b.add_geom(name="bottle_label", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.002, 0.008, 0.015],
                           pos=[RADIUS, 0, 0.01], rgba=[0.9, 0.15, 0.1, 1], **PAINT, mass=0.0)
        label.group = 1
        # the target arrow, turned in place(); the head marks where the label should face. A mocap
        # body, because the compiler fuses a static body into the world and its pose with it
        arrow = spec.worldbody.add_body(name="target_arrow", pos=[*ARROW_POS, 0.0006], mocap=True)
        arrow.add_geom(name="arrow_shaft", type=mujoco.mjtGeom.mjGEOM_BOX, size=[ARROW_HALF, 0.005, 0.0005],
                       rgba=[0.95, 0.95, 0.95, 1], **PAINT)
        arrow.add_geom(name="arrow_head", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.012, 0.012, 0.0006],
                       pos=[ARROW_HALF, 0, 0.0001], quat=quat_yaw(np.pi / 4).tolist(), rgba=[0.9, 0.15, 0.1, 1], **PAINT)

    def sample(self, rng: np.random.Generator) -> dict:
        xy = rng.uniform(-0.5, 0.5, 2) * np.asarray(AREA)
        yaw = float(rng.uniform(-np.pi, np.pi))
        delta = float(rng.uniform(np.deg2rad(30), np.deg2rad(90)) * rng.choice([-1, 1]))
        return {"bottle_xy": [float(xy[0]), float(xy[1])], "yaw": yaw, "target_yaw": wrap(yaw + delta)}

    def place(self, sim: HandSim, init: dict) -> None:
        sim.data.mocap_quat[sim.model.body_mocapid[sim.model.body("target_arrow").id]] = quat_yaw(init["target_yaw"])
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
