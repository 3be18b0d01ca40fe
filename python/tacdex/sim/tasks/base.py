"""Common machinery of the simulated tasks: the environment loop, observations, actions,
the scripted-expert helpers and episode records.

Timing: the policy acts at `CONTROL_HZ` = 10 Hz (50 physics steps of 2 ms per action) with a
step limit of `STEP_LIMIT` = 300 actions (30 s simulated). The paper's limit is 600 steps
at 5 Hz (120 s on the real robot); the simulated tasks are set up closer to the hand and the
experts finish in under 15 s, so 30 s keeps a >2x margin while keeping episodes cheap.

Observation (the real system's): `image` (H,W,3) uint8 from the diagonal camera (the hand
occludes the contact, nothing is hidden from the render), `tactile` (T,3) int16 raw
counts, `proprio` (7 + J,) = wrist position 3 + wxyz quaternion 4 + the hand's J joints
(driver order; J = 16 for the LEAP hand), and `joints` (J,).
Action (7 + J,): wrist target position 3 + wxyz quaternion 4, then J joint targets (driver
order), the layout `tacdex.policy` uses.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Iterator, Optional

import mujoco
import numpy as np

from ...geometry import quat_rotate
from ..env import HandSim
from ..model import SimConfig
from ..taxels import TaxelConfig

#: Geom flags of markings that are only paint (labels, target zones): contype 0 and a
#: conaffinity bit no geom's contype has, so they touch nothing. contype = conaffinity = 0
#: would make them "visual" geoms, which the compiler drops without a word: importing the
#: hand's URDF turns `discardvisual` on.
PAINT = {"contype": 0, "conaffinity": 1 << 5}

CONTROL_HZ = 10.0
STEP_LIMIT = 300
WRIST_ACTION_NAMES = ["wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz"]


def yaw_of(q) -> float:
    """Yaw (rad) of a body's x axis in the world."""
    x = quat_rotate(q, [1.0, 0.0, 0.0])
    return float(np.arctan2(x[1], x[0]))


def up_of(q) -> np.ndarray:
    """The body's z axis in the world."""
    return quat_rotate(q, [0.0, 0.0, 1.0])


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class Task:
    """One task: its scene, initial conditions, success rule, failure causes and expert.

    Subclasses define `name`, `scene(spec)`, `sample(rng) -> dict` (initial conditions,
    JSON-able), `place(sim, init)` (set the objects' state), `success(sim, init)`,
    `failure(sim, init, trace) -> str` and `expert(env) -> iterator of actions`."""

    name = "task"
    step_limit = STEP_LIMIT
    start_wrist = (0.0, 0.0, 0.25)
    default_params: dict = {}  # the training object's physical and visual parameters
    unseen: dict = {}  # variant name -> parameter changes, for generalisation tests
    # the DART noise (ActionNoise) this task's demonstrations are made with where the caller
    # asks for the task's own (`tacdex sim demos --task-noise`, the bench); None: no window of its own
    demo_noise: Optional["ActionNoise"] = None
    # SimConfig camera fields (camera_pos, camera_lookat, camera_fovy) of this task's own view:
    # a task whose decision is a small object's yaw frames its area closer than the scene's
    # default diagonal view, so that the yaw covers enough of the 96 x 96 image to be learnt
    camera: dict = {}

    def __init__(self, **params):
        unknown = set(params) - set(self.default_params)
        if unknown:
            raise ValueError(f"unknown {self.name} parameters {sorted(unknown)}: use {sorted(self.default_params)}")
        self.params = self.default_params | params

    def scene(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def sample(self, rng: np.random.Generator) -> dict:
        raise NotImplementedError

    def place(self, sim: HandSim, init: dict) -> None:
        raise NotImplementedError

    def success(self, sim: HandSim, init: dict) -> bool:
        raise NotImplementedError

    def failure(self, sim: HandSim, init: dict) -> str:
        """The cause of a failed episode (called at the end when `success` is False)."""
        raise NotImplementedError

    def expert(self, env: "TaskEnv") -> Iterator[np.ndarray]:
        raise NotImplementedError

    def describe(self, sim: HandSim, init: dict) -> dict:
        """The privileged quantities the success rule looks at (for reports)."""
        return {}

    def labels_usable(self) -> bool:
        """After an expert-labelled (DAgger) episode: whether the expert's script still fitted
        the states the policy led it to (e.g. its grasp held). The default trusts it."""
        return True

    #: names of the `privileged` vector's entries
    privileged_names: tuple = ()

    def privileged(self, sim: HandSim, init: dict) -> np.ndarray:
        """The simulator state a privileged policy is given (object pose, the task's hidden
        variable): the "privileged" baseline row, which shows what the task allows when
        perception is solved. Logged with the demonstrations, never read by a real method."""
        raise NotImplementedError

    @staticmethod
    def body_state(sim: HandSim, body: str) -> list:
        """A free body's position and the cosine and sine of its yaw (no wrap-around)."""
        p, q = sim.body_pose(body)
        yaw = yaw_of(q)
        return [float(p[0]), float(p[1]), float(p[2]), float(np.cos(yaw)), float(np.sin(yaw))]

    # helpers
    @staticmethod
    def set_free(sim: HandSim, joint: str, pos, quat) -> None:
        j = sim.model.joint(joint)
        a = sim.model.jnt_qposadr[j.id]
        sim.data.qpos[a : a + 3] = pos
        sim.data.qpos[a + 3 : a + 7] = np.asarray(quat, float) / np.linalg.norm(quat)
        v = sim.model.jnt_dofadr[j.id]
        sim.data.qvel[v : v + 6] = 0.0


@dataclass
class StepRecord:
    t_ns: int
    joints: np.ndarray
    tactile: np.ndarray
    action: np.ndarray
    image: np.ndarray | None
    arm_pose: np.ndarray | None = None  # measured wrist position + wxyz quaternion (7,)
    privileged: np.ndarray | None = None  # Task.privileged at this step


@dataclass
class EpisodeResult:
    task: str
    seed: int
    init: dict
    success: bool
    cause: str  # "success" or the failure cause
    steps: int
    final: dict = field(default_factory=dict)  # task.describe() at the end
    records: list[StepRecord] = field(default_factory=list)


class TaskEnv:
    """A task's environment: `reset(seed)`, `step(action)` at CONTROL_HZ, observations."""

    def __init__(self, task: Task, config: SimConfig | None = None, taxel_config: TaxelConfig | None = None,
                 *, image: bool = True, taxels: bool = True):
        self.task = task
        # the task owns its view; the caller's config sets everything else
        config = replace(config or SimConfig(), **task.camera) if task.camera else config
        self.sim = HandSim(config, taxel_config, scene=task.scene, taxels=taxels)
        self.image = image
        self.substeps = max(1, int(round(1.0 / CONTROL_HZ / self.sim.config.timestep)))
        self.init: dict = {}
        self.t = 0
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> dict:
        self.rng = np.random.default_rng([seed, 7])
        self.init = self.task.sample(np.random.default_rng(seed))
        self.sim.reset(wrist_pos=self.task.start_wrist, joints=self.open_hand(), seed=seed)
        self.task.place(self.sim, self.init)
        mujoco.mj_forward(self.sim.model, self.sim.data)
        self.sim.step(100)  # settle the objects
        self.t = 0
        return self.observation()

    def open_hand(self) -> np.ndarray:
        return self.sim.driver_vector({"12": 1.4, "14": -0.2, "15": -0.2})

    def proprio(self) -> np.ndarray:
        p, q = self.sim.wrist_pose()
        return np.concatenate([p, q, self.sim.joints()])

    def current_action(self) -> np.ndarray:
        p, q = self.sim.wrist_target()
        return np.concatenate([p, q, self.sim.joint_targets()])

    def observation(self) -> dict:
        obs = {"joints": self.sim.joints(), "tactile": self.sim.tactile(), "proprio": self.proprio()}
        if self.image:
            obs["image"] = self.sim.render()
        return obs

    def step(self, action) -> tuple[dict, bool]:
        a = np.asarray(action, float)
        width = len(WRIST_ACTION_NAMES) + len(self.sim.joint_names)
        if a.shape != (width,):
            raise ValueError(f"action must be ({width},) = wrist pos 3 + quat 4 + {width - 7} joint targets, got {a.shape}")
        self.sim.set_wrist(a[:3], a[3:7])
        self.sim.set_joint_targets(a[7:])
        self.sim.step(self.substeps)
        self.t += 1
        return self.observation(), self.t >= self.task.step_limit

    def success(self) -> bool:
        return bool(self.task.success(self.sim, self.init))


@dataclass(frozen=True)
class ActionNoise:
    """Noise added to the wrist position the expert commands, while the clean command is what
    is recorded (DART, Laskey et al. 2017). A cloned policy drifts off the expert's path in
    closed loop; without noise the demonstrations never show a state off the path, so the
    policy has not seen how to come back, and it follows its own drift (on sort it carried
    the block to the side it had drifted to, whatever the flag said). With it, every
    demonstration shows states up to a few cm off the path and the commands that lead back.

    The noise is an Ornstein-Uhlenbeck process per axis: stationary std `wrist_m`, time
    constant `tau_s` (slow drifts, not jitter: jitter would only shake the weighing).

    `until_s` confines it to the start of the episode: from then on the offset decays to zero
    with time constant `fade_s`. Why: on sort, a policy drifts sideways before the weighing and
    then follows its drift (results/sort-clock), so the demonstrations need large offsets
    before the decision, but the same noise kept on while the block is set down makes the
    expert miss the zone (3 cm over the whole episode: 20 failed seeds in a row).

    `from_s` starts it later, and `axes` scales it per axis (x, y, z). Why: drift during the
    grasp makes the expert take the block off-centre (3 cm until 4.3 s: 9/30 succeed), while
    the policy's own drift that matters on sort is sideways (y) between the grasp and the
    decision; a window after the grasp, mostly on y, puts such states in the data with
    the commands that lead back and then to the side the weight says."""

    wrist_m: float = 0.0
    tau_s: float = 1.0
    until_s: Optional[float] = None
    fade_s: float = 0.5
    from_s: float = 0.0
    axes: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if self.wrist_m < 0 or self.tau_s <= 0:
            raise ValueError(f"action noise needs wrist_m >= 0 and tau_s > 0, got {self.wrist_m}, {self.tau_s}")
        if (self.until_s is not None and self.until_s < 0) or self.fade_s <= 0:
            raise ValueError(f"action noise needs until_s >= 0 (or None) and fade_s > 0, got {self.until_s}, {self.fade_s}")
        if self.from_s < 0 or (self.until_s is not None and self.until_s <= self.from_s and self.from_s > 0):
            raise ValueError(f"action noise needs 0 <= from_s < until_s, got from_s={self.from_s}, until_s={self.until_s}")
        if len(self.axes) != 3 or min(self.axes) < 0:
            raise ValueError(f"action noise needs 3 non-negative axis scales (x, y, z), got {self.axes}")
        object.__setattr__(self, "axes", tuple(float(v) for v in self.axes))

    def offsets(self, seed: int) -> Iterator[np.ndarray]:
        """The wrist offsets (3,) of successive control steps, from `seed`. With `from_s` the
        offset is zero until then and the drift starts from zero (it grows in over `tau_s`, so
        the onset is no jump)."""
        rng = np.random.default_rng([seed, 11])
        a = float(np.exp(-1.0 / (CONTROL_HZ * self.tau_s)))
        fade = float(np.exp(-1.0 / (CONTROL_HZ * self.fade_s)))
        start = int(round(self.from_s * CONTROL_HZ))
        stop = None if self.until_s is None else int(round(self.until_s * CONTROL_HZ))
        scale = np.asarray(self.axes)
        n = rng.normal(0.0, self.wrist_m, 3) if start == 0 else np.zeros(3)
        gain, k = 1.0, 0
        while True:
            yield gain * scale * n
            if k + 1 >= start:
                n = a * n + np.sqrt(1.0 - a * a) * rng.normal(0.0, self.wrist_m, 3)
            k += 1
            if stop is not None and k >= stop:
                gain *= fade


def run_episode(task: Task, seed: int, env: TaskEnv | None = None, record: bool = False, image: bool | None = None,
                policy: Callable[[dict], np.ndarray] | None = None, noise: ActionNoise | None = None,
                expert_labels: bool = False) -> EpisodeResult:
    """Roll out the task's expert (or `policy(obs) -> action`) from `seed` until it ends or
    the step limit; returns the outcome and, with `record`, every step: the observation at
    step k (joints, tactile, image) with the action chosen at step k, at time k / CONTROL_HZ.
    With `noise`, the executed wrist position carries it and the record the clean action.

    `expert_labels` (with a `policy`): DAgger (Ross et al. 2011). The policy acts, and the
    expert runs beside it on the states the policy visits: it reads the same sensors at the
    same moments (the touch it weighs with, the measured wrist it plans from), and its action
    is what the record keeps. The episode ends when the expert's script does."""
    if expert_labels and policy is None:
        raise ValueError("expert_labels needs a policy to act (the expert only labels)")
    env = env or TaskEnv(task, image=bool(image) if image is not None else record, taxels=record)
    obs = env.reset(seed)
    records: list[StepRecord] = []
    expert = task.expert(env) if policy is None or expert_labels else None
    offsets = noise.offsets(seed) if noise is not None and noise.wrist_m > 0 else None
    period_ns = int(1e9 / CONTROL_HZ)
    t0 = 1_700_000_000_000_000_000 + int(seed) * 10**12
    for k in range(task.step_limit):
        if expert is not None:
            try:
                a = next(expert)
            except StopIteration:  # the expert is done: the episode ends here
                break
        if policy is not None:
            executed = policy(obs)
            a = a if expert_labels else executed
        else:
            executed = a
        if record:  # what was observed at step k, with the action taken on it (BC pairs)
            records.append(StepRecord(t0 + k * period_ns, obs["joints"], obs["tactile"], np.asarray(a, float), obs.get("image"),
                                      np.asarray(obs["proprio"][:7], float), np.asarray(task.privileged(env.sim, env.init), float)))
        if offsets is not None:
            executed = np.array(executed, float)
            executed[:3] += next(offsets)
        obs, done = env.step(executed)
        if done:
            break
    ok = env.success()
    cause = "success" if ok else task.failure(env.sim, env.init)
    return EpisodeResult(task.name, seed, env.init, ok, cause, env.t, task.describe(env.sim, env.init), records)


class Motion:
    """Scripted motion helpers for experts: smooth moves of the commanded action."""

    def __init__(self, env: TaskEnv):
        self.env = env
        self.pos, self.quat = (np.asarray(x, float) for x in env.sim.wrist_target())
        self.q = env.sim.joint_targets()

    def action(self) -> np.ndarray:
        return np.concatenate([self.pos, self.quat, self.q])

    def move(self, pos=None, quat=None, q=None, seconds: float = 1.0) -> Iterator[np.ndarray]:
        p0, q0, j0 = self.pos.copy(), self.quat.copy(), self.q.copy()
        p1 = p0 if pos is None else np.asarray(pos, float)
        r1 = q0 if quat is None else np.asarray(quat, float)
        if np.dot(q0, r1) < 0:
            r1 = -r1
        j1 = j0 if q is None else np.asarray(q, float)
        n = max(1, int(round(seconds * CONTROL_HZ)))
        for i in range(n):
            u = (i + 1) / n
            u = u * u * (3 - 2 * u)
            self.pos = (1 - u) * p0 + u * p1
            r = (1 - u) * q0 + u * r1
            self.quat = r / np.linalg.norm(r)
            self.q = (1 - u) * j0 + u * j1
            yield self.action()

    def hold(self, seconds: float) -> Iterator[np.ndarray]:
        for _ in range(max(1, int(round(seconds * CONTROL_HZ)))):
            yield self.action()


def policy_obs(obs: dict, env) -> dict:
    """A task observation in the keys `Policy.act` reads (with the privileged state, which
    only the privileged baseline reads)."""
    out = {"joints": obs["joints"], "raw_force": obs["tactile"], "arm_pose": obs["proprio"][:7],
           "privileged": np.asarray(env.task.privileged(env.sim, env.init), float)}
    if "image" in obs:
        out["image"] = obs["image"]
    return out
