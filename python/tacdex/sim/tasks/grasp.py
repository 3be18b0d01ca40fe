"""The experts' top-down grasp: thumb on one side, index and middle fingers on the other,
wrist palm-down above the object, placed and turned on privileged object poses."""
from __future__ import annotations

import numpy as np

from ...geometry import quat_mul, quat_rotate, quat_yaw
from .base import Motion, TaskEnv

#: Wrist offset from the object's centre (hand frame, palm-down) for the grasp, measured.
GRASP_OFFSET = np.array([0.015, 0.0])
PALM_TO_PINCH_Z = 0.13  # wrist height above the fingers' closing height


class Grasp:
    def __init__(self, env: TaskEnv, body: str, height: float, offset=GRASP_OFFSET):
        self.env, self.body, self.height, self.offset = env, body, height, np.asarray(offset, float)
        v = env.sim.driver_vector
        self.open_q = env.open_hand()
        self.close_q = v({"12": 1.4, "0": 1.6, "2": 0.6, "3": 0.3, "4": 1.6, "6": 0.6, "7": 0.3, "14": 0.7, "15": 0.7})
        self.table = env.sim.config.table_height

    def wrist_over(self, hand_yaw: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        c, _ = self.env.sim.body_pose(self.body)
        quat = quat_yaw(hand_yaw)
        off = quat_rotate(quat, np.r_[self.offset, 0.0])
        return np.array([c[0] + off[0], c[1] + off[1], z]), quat

    def pick(self, m: Motion, hand_yaw: float, lift: float = 0.03):
        z = self.table + self.height + PALM_TO_PINCH_Z
        w, quat = self.wrist_over(hand_yaw, z + 0.06)
        yield from m.move(w, quat, self.open_q, 1.0)
        w, quat = self.wrist_over(hand_yaw, z)
        yield from m.move(w, quat, self.open_q, 0.8)
        yield from m.move(q=self.close_q, seconds=0.8)
        yield from m.move(m.pos + [0, 0, lift], seconds=0.6)

    def turn(self, m: Motion, angle: float, seconds: float = 1.0):
        """Turn the held object about its vertical axis by `angle` (rad), wrist with it."""
        c, _ = self.env.sim.body_pose(self.body)
        r = quat_yaw(angle)
        pos = c + quat_rotate(r, m.pos - c)
        pos[2] = m.pos[2]
        yield from m.move(pos, quat_mul(r, m.quat), seconds=seconds)
