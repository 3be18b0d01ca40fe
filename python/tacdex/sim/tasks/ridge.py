"""ridge: sort a block by the direction of a ridge that only the thumb can feel.

The touch task whose answer lies in *where* the pads are pressed, not how hard. It is sort's
scene (the same block, pinch, lift and two zones) with the hidden variable moved from the
mass into the shape of the face the thumb presses:

- the block's -x face carries one ridge, 16 mm long, 2 mm high, centred where the thumb's
  tip pad lands: either **horizontal** (along y) -> the +y zone (blue), or **vertical**
  (along z) -> the -y zone (yellow). The two ridges are the same length around the same
  centre, so the pressure's centre, and with it the net torque, is the same for both; only
  the pattern's orientation differs (its second moment).
- the mass is drawn independently of the ridge, uniform over 40-170 g, so the load, the net
  force, the grip and every per-pad total are distractors.
- the camera (at +x, -y) never sees the -x face: the image at reset does not depend on the
  ridge (a test checks it), and during the grasp the thumb covers it.

The scene is compiled once per env, so both ridges are built (chains of 1.5 mm spheres, each
its own contact, so a ridge presses a line into the pad and not a single point); `place`
makes the episode's one solid and visible and the other neither.

Expert: sort's pinch, lift and hold; during the hold it reads the thumb tip pad ten times
(raw counts, and the taxels' world positions by forward kinematics of the measured wrist and
joints: what a policy has) and measures the pressure pattern's spread along the world's
vertical against the horizontal (`line_ratio`, log of the two weighted variances). A
horizontal ridge presses one row of taxels, a vertical one a column. The privileged state
places the grasp and the carry, as in the other experts, never the decision.
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from .base import ActionNoise
from .sort import HALF, START, START_JITTER, Sort, touch_counts

#: the ridge's centre on the -x face (block frame y, z): the middle of the thumb tip pad's
#: contacts with sort's plain face in the hold (seeds 0-5: y -5..+0.3 mm, z -9..+1.6 mm)
RIDGE_CENTER = (-0.0015, -0.0025)
RIDGE_HALF_LENGTH = 0.008  # 16 mm: wider than the pad's 3 columns (9 mm), within its rows
RIDGE_HEIGHT = 0.002  # how far the ridge stands out of the face
STUD_RADIUS = 0.0015
STUD_PITCH = 0.002
DIRECTIONS = ("horizontal", "vertical")
PAD = "thumb_tip"
CLOSEUP_CAMERA = "ridge_closeup"


def stud_offsets(direction: str) -> np.ndarray:
    """(K, 3) stud centres in the block frame for a ridge running `direction`."""
    n = int(round(2 * RIDGE_HALF_LENGTH / STUD_PITCH)) + 1
    along = np.linspace(-RIDGE_HALF_LENGTH, RIDGE_HALF_LENGTH, n)
    x = -HALF[0] + RIDGE_HEIGHT - STUD_RADIUS
    y0, z0 = RIDGE_CENTER
    if direction == "horizontal":
        return np.stack([np.full(n, x), y0 + along, np.full(n, z0)], axis=1)
    return np.stack([np.full(n, x), np.full(n, y0), z0 + along], axis=1)


def line_ratio(counts: np.ndarray, world_taxels: np.ndarray, floor: float = 1.0) -> float:
    """log(vertical / horizontal spread) of one pad's pressure: normal counts (15,) as weights
    (less `floor`, the noise) over its taxels' world positions (15, 3). Negative: the pressure
    lies along a horizontal line; positive: along a vertical one. NaN without contact."""
    w = np.clip(np.asarray(counts, float) - floor, 0.0, None)
    if w.sum() <= 0:
        return float("nan")
    p = np.asarray(world_taxels, float)
    c = (w[:, None] * p).sum(0) / w.sum()
    d = p - c
    horizontal = float((w * (d[:, 0] ** 2 + d[:, 1] ** 2)).sum() / w.sum())
    vertical = float((w * d[:, 2] ** 2).sum() / w.sum())
    return float(np.log((vertical + 1e-9) / (horizontal + 1e-9)))


class Ridge(Sort):
    name = "ridge"
    default_params = {"mass_g": (40.0, 170.0), "friction": 1.0, "rgba": (0.8, 0.5, 0.2, 1.0)}
    unseen = {"green_block": {"rgba": (0.2, 0.7, 0.3, 1.0)}, "slippery_block": {"friction": 0.7}}
    privileged_names = ("horizontal", "block_x", "block_y", "block_z")
    # sort's grasp variation, with the grip targets varied +-0.04 rad instead of 0.12: sort varies
    # them to keep the mass out of the joints, which here is a distractor anyway, and at 0.12 the
    # thumb's pad rolled onto one end of the ridge or off it (8/40 wrong zones, against 0/40)
    variation = dict(Sort.variation, grip=0.04)
    # DART drift in the carry only (3 cm, mostly sideways, from just after the decision): sort's
    # window (from the closed pinch through the weighing) drags the block sideways while the
    # thumb feels it, and the ridge's direction then shows in the fingers' shear (a linear
    # readout of the pads' summed counts read it at 0.78 on 100 held-out demonstrations, 0.53
    # with the hold left clean; results/ridge); with this window the expert succeeds 151/160 (seeds 0-159)
    demo_noise = ActionNoise(0.03, 1.0, until_s=6.5, from_s=4.6, axes=(0.3, 1.0, 0.3))
    #: the line ratio between the classes (seeds 0-199: horizontal mean -0.48, at most 0.18;
    #: vertical mean 0.65, at least -0.84; docs/tasks_sim.md)
    threshold = 0.0

    def scene(self, spec: mujoco.MjSpec) -> None:
        super().scene(spec)
        block = spec.body("block")
        # a close-up of the ridge's face for the task's pictures (docs/tasks_ridge_hidden.png); the
        # policies' camera is the scene's default one, which faces the block's +x side
        z = HALF[2] + RIDGE_CENTER[1]  # sort's scene puts the block on a table at z = 0
        cam = spec.worldbody.add_camera(name=CLOSEUP_CAMERA, pos=[-0.13, -0.05, z], fovy=30.0)
        cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
        cam.alt.xyaxes = [0.4, -0.917, 0.0, 0.0, 0.0, 1.0]
        for direction in DIRECTIONS:
            for k, pos in enumerate(stud_offsets(direction)):
                g = block.add_geom(name=f"ridge_{direction}_{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[STUD_RADIUS, 0, 0],
                                   pos=pos.tolist(), mass=1e-6, rgba=list(self.params["rgba"]))
                g.friction = [self.params["friction"], 0.005, 0.0001]

    def sample(self, rng: np.random.Generator) -> dict:
        # the ridge and the mass from separate draws: the mass says nothing of the ridge
        direction = DIRECTIONS[int(rng.integers(2))]
        grams = rng.uniform(*self.params["mass_g"])
        xy = np.asarray(START) + rng.uniform(-START_JITTER, START_JITTER, 2)
        return {"ridge": direction, "mass": round(float(grams) / 1000, 4), "block_xy": [float(xy[0]), float(xy[1])]}

    def place(self, sim: HandSim, init: dict) -> None:
        m = sim.model
        for direction in DIRECTIONS:
            on = direction == init["ridge"]
            for k in range(len(stud_offsets(direction))):
                g = m.geom(f"ridge_{direction}_{k}").id
                m.geom_contype[g] = m.geom_conaffinity[g] = 1 if on else 0
                m.geom_rgba[g, 3] = 1.0 if on else 0.0
        super().place(sim, init)

    def plus_y(self, init: dict) -> bool:
        return init["ridge"] == "horizontal"

    def describe(self, sim: HandSim, init: dict) -> dict:
        p, _ = sim.body_pose("block")
        return {"ridge": init["ridge"], "block_xyz": [round(float(v), 3) for v in p]}

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        p, _ = sim.body_pose("block")
        return np.array([float(self.plus_y(init)), float(p[0]), float(p[1]), float(p[2])])

    # ---- expert's touch decision ---------------------------------------------------------
    def read_touch(self, sim: HandSim):
        s = sim.layout.names.index(PAD)
        k = sim.layout.taxels.shape[1]
        counts = touch_counts(sim)[s * k:(s + 1) * k, 2]
        xyz = sim.fk_taxels(*sim.wrist_pose(), sim.joints())[s * k:(s + 1) * k]
        return counts.astype(float), xyz

    def decide(self, sim: HandSim, readings: list) -> tuple[bool, dict]:
        counts = np.mean([c for c, _ in readings], axis=0)
        xyz = np.mean([p for _, p in readings], axis=0)
        ratio = line_ratio(counts, xyz)
        horizontal = bool(ratio < self.threshold) if np.isfinite(ratio) else False
        return horizontal, {"horizontal": horizontal, "line_ratio": round(ratio, 3) if np.isfinite(ratio) else None}


__all__ = ["DIRECTIONS", "Ridge", "line_ratio", "stud_offsets"]
