"""Sort: weigh a block by touch and put it in the zone for its weight.

The deciding variable, the block's mass, is hidden from the camera and (within the limits
measured below) from proprioception, and revealed by touch. The block (4 x 6 x 7 cm,
friction 1.0, one colour) starts upright at (0, 0) +-1 cm; it is light (40-60 g) or heavy
(130-170 g), 50/50 by the seed. The scene is compiled once per env, so `place()` writes the
episode's mass (and the box inertia for it) into the model and reruns `mj_setConst`.
Heavy and light render pixel-equal at reset: MuJoCo's contacts are mass-normalised, so the
resting block is in exactly the same place. Two painted zones (9 x 9 cm, collide with
nothing) lie 13 cm left and right: heavy -> +y (blue), light -> -y (yellow). Success: the
block rests on the table, untouched by the hand, with its centre inside its zone. Failure
causes: `off_table`, `still_held` (in the hand or not resting), `wrong_zone`, `not_moved`
(within 3 cm of its start), `missed_zone` (moved, in neither zone).

Expert: a pinch (index and middle fingers bent down on the block's +x face, the thumb's
pad on its -x face), lift 3-5 cm, hold 0.3 s, then weigh for 1 s: the mean over 10
readings of the net downward force on the pads in contact, from the raw counts rotated
into the world with the pads' orientation (forward kinematics of the measured wrist and
joints, which a policy has too; `vertical_load`). It never reads the mass or the label:
above `threshold_n` = 0.9 N (92 g) is heavy. It then carries the block over the chosen
zone (positions from the privileged block pose, as in the other experts), sets it down
and opens. 86 steps (8.6 s) every episode. Measured on seeds 0-199 with the pads of session
16 (every taxel on the pad's surface, the fingertip boxes sunk under the pads): 200/200
success, every touch decision right; the load reads 0.46 N mean (0.13-0.85) for light,
1.44 N (1.06-3.31) for heavy, weight error -0.04 +- 0.19 N, d' = 4.6. (Before that change:
200/200, also 100/100 on seeds 200-299; 0.46 N (0.10-0.82) and 1.45 N (1.00-2.83), -0.03 +-
0.18 N, d' = 5.2; one reading alone: +-0.4 N of noise, ~90% right.) Unseen variants (seeds
100-119): 20/20 each, before the change.

Proprioception. The weight does move the hand: the same grasp on 150 g instead of 50 g
shifts the block 0-2 mm towards the thumb and tilts it up to ~1.4 deg in the pads, which
moves the finger joints by up to ~10 mrad and the thumb's by 5-25 mrad; the welded wrist sags
18 um (vs 8 um) and tilts 0.5 mrad (vs 0.2) off its command. To keep that out of the
proprioception the expert varies its grasp every episode (`variation`, from the env's
expert rng): placement +-4 mm, height +-8 mm, lift 4 +-1 cm, wrist tilt up to 1.7 deg,
and every joint's grip target +-0.12 rad (x0.3 on the outer finger joints, x0.5 sideways),
which spreads the joints by 19-72 mrad (std) and the wrist height by 7.6 mm. Measured
(wrist pose + 16 joints at the decision step, leave-one-out, standardised logistic
regression / best single-feature threshold): seeds 0-39: proprio 0.55 / 0.72, joints 0.60
/ 0.60, majority 0.62; tactile load threshold 1.00. Seeds 0-199 (majority 0.56): proprio
0.585 at L2 1, but 0.75 at L2 0.1 and 0.815 at L2 0.01: with enough data a linear readout
of the simulated joints finds the weight (the thumb against the fingers), and it survives
quantising them to the servos' 4096 counts/rev (0.82 at L2 0.01): a real leak, weaker than
touch but there. Proprio minus the commanded wrist pose separates perfectly (the weld's
sag), but a policy is not given the command. More variation (grip +-0.15 rad, placement
+-6 mm) cut it to 0.62 at L2 0.01, but then 15 of 200 grasps caught the block on a pad
edge or a finger link and the weighing failed (`wrong_zone`).
Simplifications: a fixed block orientation, a top-down pinch placed on the privileged
block pose, and the zones' side is fixed (the camera shows which is which).
"""
from __future__ import annotations

import mujoco
import numpy as np

from ..env import HandSim
from ...geometry import quat_axis_angle
from .base import PAINT, ActionNoise, Motion, Task, TaskEnv
from .grasp import PALM_TO_PINCH_Z

HALF = (0.02, 0.03, 0.035)  # block half-extents: 4 cm deep (x, the pinch), 6 cm wide, 7 cm tall
START = (0.0, 0.0)
START_JITTER = 0.01  # +- on x and y
ZONE_Y = 0.13  # the zones' centres at (0, +-ZONE_Y)
ZONE_HALF = 0.045  # square zones, 9 x 9 cm
HEAVY_SIDE = 1.0  # heavy -> the +y zone, light -> the -y zone
ZONE_RGBA = {"heavy": (0.15, 0.15, 0.5, 1.0), "light": (0.95, 0.9, 0.4, 1.0)}
MOVED_M = 0.03

#: The block's physical and visual parameters (the defaults are the training object);
#: `UNSEEN` holds variants for generalisation tests.
DEFAULT_PARAMS = {"light_g": (40.0, 60.0), "heavy_g": (130.0, 170.0), "friction": 1.0, "rgba": (0.8, 0.5, 0.2, 1.0)}
UNSEEN = {
    "green_block": {"rgba": (0.2, 0.7, 0.3, 1.0)},
    "slippery_block": {"friction": 0.7},
    "closer_masses": {"light_g": (60.0, 80.0), "heavy_g": (110.0, 130.0)},
}


def zone_center(heavy: bool) -> np.ndarray:
    return np.array([0.0, ZONE_Y * (HEAVY_SIDE if heavy else -HEAVY_SIDE)])


def touch_counts(sim: HandSim) -> np.ndarray:
    """The raw counts (120,3) a policy would read. Evaluation envs run with taxels=False
    for speed; the expert still needs the counts, so it runs the same model here."""
    if sim.taxels_enabled:
        return sim.tactile()
    return sim.taxel_model.counts(sim.taxel_forces(), sim.rng)


def vertical_load(sim: HandSim, counts: np.ndarray, contact_counts: float = 5.0) -> float:
    """Net downward force (N) the block puts on the pads, from raw counts and the pads'
    orientation (forward kinematics of the measured wrist and joints: what a policy has).
    Only pads in contact (summed normal counts >= `contact_counts`) are summed: the others
    add noise only, and a bias (their normal counts are noise clipped at 0)."""
    lay = sim.layout
    c = np.asarray(counts, float).reshape(len(lay.names), -1, 3).sum(axis=1)  # per pad, sensor axes
    c[c[:, 2] < contact_counts] = 0.0
    f_link = np.einsum("sij,sj->si", lay.force_axes, c) * lay.newtons_per_count[:, None]
    # the measured wrist and joints' kinematics, as a policy's featurizer computes it: the
    # sim's own link poses lag the reported joints by a step (up to 3 mN, 0.4 %, in the grasp)
    rot = sim.fk(*sim.wrist_pose(), sim.joints()).xmat[sim.sensor_bodies].reshape(-1, 3, 3)
    f_world = np.einsum("sij,sj->si", rot, f_link)  # force the block exerts on each pad
    return float(-f_world[:, 2].sum())


class Sort(Task):
    name = "sort"
    start_wrist = (0.0, 0.0, 0.25)
    default_params = DEFAULT_PARAMS
    unseen = UNSEEN
    privileged_names = ("heavy", "block_x", "block_y", "block_z")
    # 5 cm of drift, mostly sideways, from the closed pinch (2.7 s) until the carry (5.0 s): a
    # policy's own sideways drift before the weighing then lies inside the demonstrations,
    # which show the way back and then to the side the weight says (results/sort-ydart).
    # About 7 % of the expert's episodes fail under it; keep the successful ones.
    demo_noise = ActionNoise(0.05, 1.0, until_s=5.0, from_s=2.7, axes=(0.3, 1.0, 0.3))

    # the expert's pinch: the index and middle fingertips bent down onto the block's +x face,
    # the thumb (turned to stand between them, 12 = 1.7) flat on its -x face; the wrist sits
    # this far (x, y) from the block's centre
    grasp_offset = (0.044, 0.015)
    open_q = {"12": 1.7, "14": -0.2, "15": -0.2}
    close_q = {"0": 1.6, "2": 0.2, "4": 1.6, "6": 0.2, "12": 1.7, "14": 0.3, "15": 0.2}
    release_q = {"0": 1.0, "2": 0.3, "4": 1.0, "6": 0.3, "12": 1.7, "14": -0.2, "15": -0.2}
    lift_m = 0.04
    weigh_s = 1.0
    variation = {"x": 0.004, "y": 0.004, "z": 0.008, "lift": 0.01, "grip": 0.12, "tilt": 0.03}
    #: how much of the grip variation each joint gets (the rest 1): abduction and thumb rotation
    #: move the pads sideways, and the fingers' outer joints tip the nail boxes onto the block
    grip_scale = {"1": 0.5, "5": 0.5, "9": 0.5, "12": 0.5, "13": 0.5, "2": 0.3, "3": 0.3, "6": 0.3, "7": 0.3}
    threshold_n = 0.9  # between the classes' loads on seeds 0-199: light <= 0.82 N, heavy >= 1.00 N

    def __init__(self, **params):
        super().__init__(**params)
        # the expert's last touch decision: {"plus_y", "step", "lifted"} and what `decide` found
        # (sort: "heavy", "load_n"), for tests, reports and DAgger
        self.decision: dict | None = None

    def scene(self, spec: mujoco.MjSpec) -> None:
        P = self.params
        b = spec.worldbody.add_body(name="block", pos=[START[0], START[1], HALF[2]])
        b.add_freejoint(name="block_free")
        g = b.add_geom(name="block_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(HALF), mass=0.1,  # place() sets it
                       rgba=list(P["rgba"]))
        g.friction = [P["friction"], 0.005, 0.0001]
        # the zones are paint (base.PAINT: they touch nothing, and are not dropped as visual)
        for kind, rgba in ZONE_RGBA.items():
            spec.worldbody.add_geom(name=f"zone_{kind}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[ZONE_HALF, ZONE_HALF, 0.0005],
                                    pos=[*zone_center(kind == "heavy"), 0.0005], rgba=list(rgba), **PAINT)

    def sample(self, rng: np.random.Generator) -> dict:
        heavy = bool(rng.integers(2))
        grams = rng.uniform(*self.params["heavy_g" if heavy else "light_g"])
        xy = np.asarray(START) + rng.uniform(-START_JITTER, START_JITTER, 2)
        return {"heavy": heavy, "mass": round(float(grams) / 1000, 4), "block_xy": [float(xy[0]), float(xy[1])]}

    def place(self, sim: HandSim, init: dict) -> None:
        # the scene is compiled once per env: the episode's mass goes into the model here
        m = sim.model
        b = m.body("block").id
        mass = float(init["mass"])
        hx, hy, hz = HALF
        m.body_mass[b] = mass
        m.body_inertia[b] = mass / 3.0 * np.array([hy * hy + hz * hz, hx * hx + hz * hz, hx * hx + hy * hy])
        q = sim.data.qpos.copy()
        mujoco.mj_setConst(m, sim.data)  # derived constants (invweights, subtree masses); it resets qpos to qpos0
        sim.data.qpos[:] = q
        self.set_free(sim, "block_free", [*init["block_xy"], HALF[2] + 0.0005], [1, 0, 0, 0])

    # ---- privileged state ----------------------------------------------------------
    @staticmethod
    def in_zone(sim: HandSim, plus_y: bool) -> bool:
        p, _ = sim.body_pose("block")
        return bool(np.all(np.abs(p[:2] - zone_center(plus_y)) < ZONE_HALF))

    def plus_y(self, init: dict) -> bool:
        """Whether the block of this episode belongs in the +y zone (the hidden variable's answer)."""
        return bool(init["heavy"])

    @staticmethod
    def on_table(sim: HandSim) -> bool:
        p, _ = sim.body_pose("block")
        return bool(p[2] > -0.005 and np.all(np.abs(p[:2]) < 0.34))

    @staticmethod
    def touching_hand(sim: HandSim) -> bool:
        b = sim.model.body("block").id
        for i in range(sim.data.ncon):
            c = sim.data.contact[i]
            bodies = {int(sim.model.geom_bodyid[c.geom1]), int(sim.model.geom_bodyid[c.geom2])}
            if b in bodies and bodies & sim.hand_bodies:
                return True
        return False

    def resting(self, sim: HandSim) -> bool:
        p, _ = sim.body_pose("block")
        return p[2] < max(HALF) + 0.005 and not self.touching_hand(sim)

    def success(self, sim: HandSim, init: dict) -> bool:
        return self.on_table(sim) and self.resting(sim) and self.in_zone(sim, self.plus_y(init))

    def failure(self, sim: HandSim, init: dict) -> str:
        p, _ = sim.body_pose("block")
        if not self.on_table(sim):
            return "off_table"
        if not self.resting(sim):
            return "still_held"
        if self.in_zone(sim, not self.plus_y(init)):
            return "wrong_zone"
        if np.linalg.norm(p[:2] - np.asarray(init["block_xy"])) < MOVED_M:
            return "not_moved"
        return "missed_zone"

    def describe(self, sim: HandSim, init: dict) -> dict:
        p, _ = sim.body_pose("block")
        return {"heavy": bool(init["heavy"]), "block_xyz": [round(float(v), 3) for v in p]}

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        p, _ = sim.body_pose("block")
        return np.array([float(init["heavy"]), float(p[0]), float(p[1]), float(p[2])])

    # ---- expert ----------------------------------------------------------------------
    def labels_usable(self) -> bool:
        # the weighing and the carry presume the block is in the hand: where the policy
        # dropped or missed it, the labels after the grasp describe another episode
        return self.decision is not None and self.decision["lifted"]

    def grasp_variation(self, rng: np.random.Generator) -> dict:
        """This episode's grasp: placement, height, lift, grip targets and wrist tilt, drawn
        from `variation` (see the module docstring for why the expert varies them)."""
        V = self.variation
        u = lambda h: float(rng.uniform(-h, h))
        return {"x": u(V["x"]), "y": u(V["y"]), "z": u(V["z"]), "lift": self.lift_m + u(V["lift"]),
                "grip": rng.uniform(-V["grip"], V["grip"], 16),
                "tilt": float(rng.uniform(0, V["tilt"])), "tilt_dir": float(rng.uniform(-np.pi, np.pi))}

    def read_touch(self, sim: HandSim):
        """One reading during the hold, from the sensors and the measured kinematics only."""
        return vertical_load(sim, touch_counts(sim))

    def decide(self, sim: HandSim, readings: list) -> tuple[bool, dict]:
        """The touch decision from the hold's readings: (+y zone?, what was found, for reports)."""
        load = float(np.mean(readings))
        heavy = load > self.threshold_n
        return heavy, {"heavy": bool(heavy), "load_n": round(load, 3)}

    def expert(self, env: TaskEnv):
        """Pinch the block, lift it, weigh it on the pads (the decision: touch only), carry
        it over the chosen zone (positions: privileged, as the other experts), set it down,
        let go. The decision is left in `self.decision`."""
        sim = env.sim
        v = sim.driver_vector
        m = Motion(env)
        self.decision = None
        g = self.grasp_variation(env.rng)
        tilt = quat_axis_angle([np.cos(g["tilt_dir"]), np.sin(g["tilt_dir"]), 0.0], g["tilt"])
        c, _ = sim.body_pose("block")
        over = c + np.r_[np.asarray(self.grasp_offset) + [g["x"], g["y"]], 0.0]
        over[2] = sim.config.table_height + HALF[2] + g["z"] + PALM_TO_PINCH_Z
        close = v(self.close_q) + g["grip"] * v(self.grip_scale, default=1.0)
        yield from m.move(over + [0, 0, 0.06], tilt, v(self.open_q), 1.0)
        yield from m.move(over, tilt, v(self.open_q), 0.8)
        yield from m.move(q=close, seconds=0.8)
        yield from m.move(over + [0, 0, g["lift"]], seconds=0.6)
        yield from m.hold(0.3)  # let the lift's swing die out
        readings = []
        for a in m.hold(self.weigh_s):  # feel: one reading is noisy (+-0.4 N of load), so take 10
            yield a
            readings.append(self.read_touch(sim))
        plus_y, found = self.decide(sim, readings)
        # lifted: the block is off the table in the hand (DAgger keeps an episode's labels only then)
        lifted = bool(sim.body_pose("block")[0][2] > HALF[2] + 0.01 and self.touching_hand(sim))
        self.decision = found | {"plus_y": bool(plus_y), "step": env.t, "lifted": lifted}
        z = m.pos[2]
        # the block over the zone's centre, from the measured wrist: under DART drift the
        # command and the wrist differ, and the block keeps its place in the hand, not the command
        goal = zone_center(plus_y) + (sim.wrist_pose()[0][:2] - sim.body_pose("block")[0][:2])
        yield from m.move([goal[0], goal[1], z + 0.01], seconds=1.5)
        yield from m.move([goal[0], goal[1], over[2] + 0.003], seconds=0.8)
        yield from m.move(q=v(self.release_q), seconds=0.6)
        yield from m.move(m.pos + [0, 0, 0.08], seconds=0.8)
        yield from m.hold(0.4)
