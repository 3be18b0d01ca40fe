"""Reorientation: turn a squat bottle standing on the table to a target yaw (within 10
degrees) without toppling it.

The bottle is 7 cm across and 5 cm tall, 300 g (a filled jar), friction 1.0, free. It starts
at a random position in the 18 x 12 cm area with a random yaw, and the target is 30-90
degrees away either way. A red label on its side and a red stripe on its lid (from the
centre towards the label) show its yaw to the camera.

The target is shown to the camera: a painted arrow on the table beside the area (a white
shaft with a red head, 9 cm long), turned to the target yaw each episode. The bottle is
done when its label faces the way the arrow points, standing (tilt under 20 deg: it rests
at 0, so only a bottle leaning on the hand or knocked over fails it). The arrow is paint:
it touches nothing.

Why this bottle and this grasp (issue 30): an 8 x 4 cm bottle grasped with the experts'
full top-down close succeeded on every clean seed, but under 1 cm of DART drift all episode
long (a stand-in for a cloned policy's errors) it toppled on 49 of seeds 0-49. The full
close curls the fingertips under the bottle and lifts the thumb up its side: a few mm off,
that scoops the bottle up and tilts it, and released tilted it rolls on its rim and falls.
Here the fingers close only `CLOSE_FRACTION` of the way, so the pads meet the sides moving
sideways, and the bottle is squat (a side push at its half height slides it instead of
tipping it). Under 1 cm of drift all episode (seeds 0-49): 48/50; the same expert on the
8 x 4 cm bottle 15/50, the full close on this bottle 18/50.

The expert (privileged state): grasp the bottle where it stands, turn the wrist about its
axis by the measured error, let go, and repeat on the measured yaw until within 5 deg.
Clean, it takes one grasp (62 steps on average, at most 74): 200/200 on seeds 0-199, 50/50
on the bench's held-out seeds 100000-100049. Under DART drift all episode long on seeds
0-49: 50/50 at 5 mm, 48/50 at 1 cm (49/50 on 50-99, 50/50 on 100000-100049), 35/50 at
1.5 cm, 18/50 at 2 cm. (A flatter, 7 x 4 cm bottle: 85/100 on seeds 0-99 at 1.5 cm against
73/100, 96/100 at 1 cm against 97/100, slower clean; the 5 cm one was kept.) Seed 0's
demonstration replayed blind on 100000-100049 succeeds on 1 of 50 (seed 1's on 3): the
target and the start must be seen.
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from ...geometry import quat_yaw
from .base import PAINT, ActionNoise, Motion, Task, TaskEnv, up_of, wrap, yaw_of
from .grasp import PALM_TO_PINCH_Z, Grasp

RADIUS, HALF_H = 0.035, 0.025  # 7 cm across, 5 cm tall (why: the module docstring)
MASS = 0.3
AREA = (0.18, 0.12)
#: where the target arrow lies (its centre), beside the bottle's area on the camera's side
ARROW_POS = (0.15, -0.11)
ARROW_HALF = 0.045
TOL_DEG = 10.0
UPRIGHT_DEG = 20.0
#: How far the fingers close: this fraction of the way from the open hand to the experts'
#: full top-down grasp (`Grasp.close_q`). The full close curls the fingertips under the
#: bottle and the thumb up its side, which lifts and tilts it whenever the wrist is a few
#: mm off; stopped at 0.6 the pads meet the sides moving sideways. Under 1 cm of drift all
#: episode, seeds 0-49: 0.6 48/50, 0.65 48/50, 0.7 43/50, the full close 18/50 (0.55: 45/50
#: with 0.8 s moves); seeds 50-99: 0.6 49/50, 0.65 46/50. Clean, 0.6 is the quicker (62
#: steps on average on seeds 0-49 against 78: fewer second grasps).
CLOSE_FRACTION = 0.6
#: the expert stops turning once the measured error is below this (half the tolerance)
DONE_DEG = 0.5 * TOL_DEG
#: an attempt (grasp, turn, release) takes 4-7 s: none is started in the last 5 s
LAST_START_STEPS = 50
APPROACH_S = 1.0  # from the start pose to above the bottle
MOVE_S = 0.6  # each of: back over the bottle, down, close, open, up
RETREAT_M = 0.06  # how far the hand rises after letting go (and comes down from)
TURN_S_PER_RAD, MIN_TURN_S, SETTLE_S = 1.5, 0.6, 0.3


class Reorient(Task):
    name = "reorient"
    start_wrist = (0.0, 0.0, 0.25)
    # the area and the arrow framed 1.5x closer than the default view (session 22: at the
    # default view the bottle's yaw covered 0.2-0.35 % of the image and vision DP reached 10/50)
    camera = dict(camera_pos=(0.32, -0.28, 0.32), camera_lookat=(0.02, -0.02, 0.0))
    # DART drift of 1 cm all episode long: the expert still succeeds on 48 of seeds 0-49 (the
    # bench keeps only the successful demonstrations), so every phase, the grasp, the turn and
    # the release, is shown off the clean path with the commands that follow from there
    demo_noise = ActionNoise(0.01, 1.0)

    def scene(self, spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name="bottle", pos=[0, 0, HALF_H])
        b.add_freejoint(name="bottle_free")
        g = b.add_geom(name="bottle_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[RADIUS, HALF_H, 0], mass=MASS,
                       rgba=[0.3, 0.7, 0.4, 1])
        g.friction = [1.0, 0.005, 0.0001]
        # the label on the side and a stripe on the lid from the centre to it show the yaw
        for name, size, pos in (("bottle_label", [0.002, 0.014, 0.015], [RADIUS, 0, 0.0]),
                                ("bottle_lid_mark", [0.5 * RADIUS, 0.006, 0.0008], [0.5 * RADIUS, 0, HALF_H])):
            mark = b.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, rgba=[0.9, 0.15, 0.1, 1],
                              **PAINT, mass=0.0)
            mark.group = 1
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
        """Grasp the bottle where it stands (no lift: the table carries its weight), turn the
        wrist about its axis by the measured error, let go, and repeat on the measured yaw
        until within `DONE_DEG`."""
        sim, init = env.sim, env.init
        m = Motion(env)
        grasp = Grasp(env, "bottle", height=HALF_H)
        grasp.close_q = grasp.open_q + CLOSE_FRACTION * (grasp.close_q - grasp.open_q)
        z = grasp.table + HALF_H + PALM_TO_PINCH_Z  # the wrist's height for the grasp
        first = True
        while self.standing(sim) and self.yaw_error(sim, init) >= DONE_DEG and env.t < self.step_limit - LAST_START_STEPS:
            w, quat = grasp.wrist_over(0.0, z + RETREAT_M)
            yield from m.move(w, quat, grasp.open_q, APPROACH_S if first else MOVE_S)
            first = False
            w, quat = grasp.wrist_over(0.0, z)
            yield from m.move(w, quat, grasp.open_q, MOVE_S)
            yield from m.move(q=grasp.close_q, seconds=MOVE_S)
            for _ in range(2):  # the grasp itself turns the bottle a little: measure again
                left = wrap(init["target_yaw"] - yaw_of(sim.body_pose("bottle")[1]))
                if abs(left) < np.deg2rad(2):
                    break
                yield from grasp.turn(m, left, seconds=max(MIN_TURN_S, TURN_S_PER_RAD * abs(left)))
                yield from m.hold(SETTLE_S)
            # letting go turns the bottle by -5..+5 deg on clean runs, by up to 30 deg either way
            # under drift, at random: the next attempt corrects it on the measured yaw
            yield from m.move(q=grasp.open_q, seconds=MOVE_S)
            yield from m.move(m.pos + [0, 0, RETREAT_M], seconds=MOVE_S)
        yield from m.hold(0.5)
