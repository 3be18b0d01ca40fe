"""Assembly: slide a peg into a socket, both at fixed positions (small random offsets).

Simplified from the paper's part-in-part insertion to a planar one: the socket is a fixed
channel on the table (two side walls, an end wall and a chamfered mouth, 3 mm clearance per
side); the peg, a free 6 x 5 x 3 cm block (100 g, friction 0.6), lies 3 cm in front of the
mouth with up to +-4 mm and +-8 degrees of random offset. Success: the peg is at least
3.5 cm deep in the channel and square to it (yaw within 10 degrees).
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from ...geometry import quat_yaw
from .base import Motion, Task, TaskEnv, yaw_of, wrap

PEG = (0.03, 0.025, 0.015)  # half-extents
CLEAR = 0.003
MOUTH_X = 0.0  # the channel runs from the mouth towards -x
DEPTH = 0.055
WALL_H = 0.02  # half-height of the walls
WALL_T = 0.005
PEG_START_X = MOUTH_X + 0.03 + PEG[0]  # peg centre: its front 3 cm before the mouth
INSERT_M = 0.035
YAW_TOL = 10.0


class Assembly(Task):
    name = "assembly"
    steer_m_per_rad = 0.12  # tuned on seeds 0-39
    center_gain = 1.0  # the pull point on the channel axis (0.5 left 4 of seeds 100:200 stuck at the mouth)
    start_wrist = (0.15, 0.0, 0.2)

    def scene(self, spec: mujoco.MjSpec) -> None:
        w = spec.worldbody
        col = [0.55, 0.55, 0.6, 1]
        inner = PEG[1] + CLEAR
        box = mujoco.mjtGeom.mjGEOM_BOX
        for side in (-1, 1):
            w.add_geom(name=f"socket_wall_{'lr'[side > 0]}", type=box, size=[DEPTH / 2, WALL_T, WALL_H],
                       pos=[MOUTH_X - DEPTH / 2, side * (inner + WALL_T), WALL_H], rgba=col)
            # chamfer: a short wall at 35 degrees opening the mouth
            ang = side * np.deg2rad(35)
            L = 0.012
            c = [MOUTH_X + L * np.cos(ang) * 1.0, side * (inner + WALL_T) + np.sin(abs(ang)) * L * side, WALL_H]
            w.add_geom(name=f"socket_chamfer_{'lr'[side > 0]}", type=box, size=[L, WALL_T, WALL_H], pos=c,
                       quat=quat_yaw(ang).tolist(), rgba=col)
        w.add_geom(name="socket_end", type=box, size=[WALL_T, inner + 2 * WALL_T, WALL_H],
                   pos=[MOUTH_X - DEPTH - WALL_T, 0, WALL_H], rgba=col)
        b = w.add_body(name="peg", pos=[PEG_START_X, 0, PEG[2]])
        b.add_freejoint(name="peg_free")
        g = b.add_geom(name="peg_geom", type=box, size=list(PEG), mass=0.1, rgba=[0.85, 0.45, 0.15, 1])
        g.friction = [0.6, 0.005, 0.0001]

    def sample(self, rng: np.random.Generator) -> dict:
        dx, dy = rng.uniform(-0.004, 0.004, 2)
        yaw = float(np.deg2rad(rng.uniform(-8, 8)))
        return {"peg_xy": [PEG_START_X + float(dx), float(dy)], "peg_yaw": yaw}

    def place(self, sim: HandSim, init: dict) -> None:
        x, y = init["peg_xy"]
        self.set_free(sim, "peg_free", [x, y, PEG[2] + 0.0005], quat_yaw(init["peg_yaw"]))

    @staticmethod
    def depth(sim: HandSim) -> float:
        p, _ = sim.body_pose("peg")
        return float(MOUTH_X - (p[0] - PEG[0]))

    @staticmethod
    def peg_yaw(sim: HandSim) -> float:
        return float(np.rad2deg(abs(wrap(yaw_of(sim.body_pose("peg")[1])))))

    def success(self, sim: HandSim, init: dict) -> bool:
        p, _ = sim.body_pose("peg")
        return self.depth(sim) >= INSERT_M and self.peg_yaw(sim) < YAW_TOL and p[2] < 2 * WALL_H

    def failure(self, sim: HandSim, init: dict) -> str:
        p, _ = sim.body_pose("peg")
        if p[2] >= 2 * WALL_H or abs(p[1]) > 0.06:
            return "peg_off_socket"
        if self.depth(sim) < 0:
            return "not_entered"
        if self.peg_yaw(sim) >= YAW_TOL:
            return "jammed_crooked"
        return "not_deep_enough"

    def describe(self, sim: HandSim, init: dict) -> dict:
        return {"depth_m": round(self.depth(sim), 4), "yaw_deg": round(self.peg_yaw(sim), 1)}

    privileged_names = ("peg_x", "peg_y", "peg_z", "peg_cos_yaw", "peg_sin_yaw")

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        return np.array(self.body_state(sim, "peg"))

    def expert(self, env: TaskEnv):
        """The index finger bent down behind the peg, pulling it into the channel with its
        pad; the pull point is steered by the peg's measured yaw and lateral offset."""
        sim = env.sim
        m = Motion(env)
        v = sim.driver_vector
        quat = np.array([1.0, 0, 0, 0])
        q = v({"0": 1.57, "12": 0.0})  # index bent down; thumb out to the side, clear of the peg
        pads = sim.fk_taxels(np.zeros(3), quat, q).reshape(-1, 15, 3)
        names = sim.sensor_names
        tips = pads[names.index("index_tip")]
        face = np.array([tips[:, 0].min(), tips[:, 1].mean(), tips[:, 2].min()])  # pads' pulling line, rel. to wrist

        def wrist_for(point):
            return np.asarray(point) - face

        p, _ = sim.body_pose("peg")
        back = p + [PEG[0] + 0.012, 0.0, -PEG[2] + 0.006]  # behind the peg's back face, low
        yield from m.move(wrist_for(back + [0.02, 0, 0.06]), quat, q, 1.2)
        yield from m.move(wrist_for(back + [0.0, 0, 0.0]), quat, q, 0.8)
        history: list[float] = []
        nudge, stalls = 0.0, 0
        for _ in range(140):
            p, _ = sim.body_pose("peg")
            depth = self.depth(sim)
            if depth > INSERT_M + 0.008:
                break
            history.append(depth)
            if len(history) > 10 and history[-1] - history[-11] < 0.0005 and stalls < 4:
                # stalled at the mouth: back off, then pull off-centre (alternating sides)
                # for a while to turn the peg's front corner off the edge it caught on
                stalls += 1
                history.clear()
                yield from m.move(m.pos + [0.012, 0, 0], quat, q, 0.3)
                nudge = (1 if stalls % 2 else -1) * np.sign(p[1] or 1.0) * 0.012
            # a point pull: off the peg's centre line against its yaw (squares it up), and
            # towards the channel's axis
            psi = wrap(yaw_of(sim.body_pose("peg")[1]))
            d = float(np.clip(-self.steer_m_per_rad * psi, -0.015, 0.015))
            target = np.array([p[0] + PEG[0] - 0.006, p[1] + d - self.center_gain * p[1] + nudge, m.pos[2]])
            if len(history) > 6:
                nudge = 0.0
            goal = wrist_for([target[0] - 0.01, target[1], back[2]])
            yield from m.move(goal, quat, q, 0.1)
        yield from m.move(m.pos + [0.02, 0, 0.0], quat, q, 0.4)
        yield from m.move(m.pos + [0.0, 0, 0.06], quat, q, 0.6)
        yield from m.hold(0.5)
