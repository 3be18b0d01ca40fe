"""The experts' top-down grasp: thumb on one side, index and middle fingers on the other,
wrist palm-down above the object, placed and turned on privileged object poses."""
from __future__ import annotations

import numpy as np

from .base import Motion, TaskEnv, quat_mul, quat_yaw, rotate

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
        off = rotate(quat, np.r_[self.offset, 0.0])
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
        pos = c + rotate(r, m.pos - c)
        pos[2] = m.pos[2]
        yield from m.move(pos, quat_mul(r, m.quat), seconds=seconds)

    def place(self, m: Motion, rest_z: float, drop: float = 0.03):
        """Lower until the object's centre is just above `rest_z` (at most `drop`), let go."""
        for _ in range(int(drop / 0.002)):
            c, _ = self.env.sim.body_pose(self.body)
            if c[2] < rest_z + 0.002:
                break
            yield from m.move(m.pos - [0, 0, 0.002], seconds=0.1)
        yield from m.hold(0.2)
        yield from m.move(q=self.open_q, seconds=0.8)
        yield from m.move(m.pos + [0, 0, 0.08], seconds=0.8)


def pad_centres(sim, pos, quat, q) -> np.ndarray:
    return sim.fk_taxels(pos, quat, q).reshape(-1, 15, 3).mean(axis=1)


def radial_release(env: TaskEnv, m: Motion, body: str, steps: int = 12, step_m: float = 0.004, lift_m: float = 0.0):
    """Open the hand by moving every pad straight away from the object's vertical axis
    (damped least squares on the pads' kinematics), so letting go doesn't spin it."""
    sim = env.sim
    for _ in range(steps):
        c, _ = sim.body_pose(body)
        q = m.q.copy()
        p0 = pad_centres(sim, m.pos, m.quat, q)
        radial = p0[:, :2] - c[:2]
        dist = np.linalg.norm(radial, axis=1, keepdims=True)
        want = np.zeros_like(p0)
        near = dist[:, 0] < 0.08
        want[near, :2] = step_m * radial[near] / np.maximum(dist[near], 1e-6)
        jac = np.zeros((p0.size, q.size))
        eps = 1e-3
        for j in range(q.size):
            dq = q.copy()
            dq[j] += eps
            jac[:, j] = (pad_centres(sim, m.pos, m.quat, dq) - p0).reshape(-1) / eps
        w = np.repeat(np.where(near, 1.0, 0.05), 3)  # pads far from the object: keep still-ish
        jw = jac * w[:, None]
        dq = np.linalg.solve(jw.T @ jw + 1e-4 * np.eye(q.size), jw.T @ (want.reshape(-1) * w))
        yield from m.move(m.pos + [0, 0, lift_m / steps], q=q + dq, seconds=0.1)
