"""Play data: randomised hand motions touching varied objects (grasp, squeeze, rub, poke),
recorded in the real sensor format.

An episode is one random object on the table and a sequence of motion primitives, each a
list of keyframes (wrist target pose + servo targets) computed from the object's pose when
the primitive starts and played open-loop with smooth interpolation. Frames are sampled at
`hz`: joints (16,) in driver order, raw counts (120,3) int16, the commanded action, and
optionally the diagonal camera image.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..geometry import quat_mul, quat_yaw, rotation_matrix
from ..runstate import atomic_write, atomic_write_json
from .env import PALM_DOWN, HandSim
from .model import SimConfig
from .objects import SHAPES, ObjectSpec, objects_scene, random_object
from .taxels import TaxelConfig

PRIMITIVES = ("grasp", "squeeze", "rub", "poke")
#: Action vector layout: 16 servo targets (driver order) then the wrist target pose.
WRIST_ACTION_NAMES = ["wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz"]
#: Log timestamps start here (a fixed instant: play logs are reproducible byte for byte
#: in their content), one simulated second = one second of log time.
EPOCH_NS = 1_700_000_000_000_000_000


@dataclass
class PlayConfig:
    steps: int = 200  # frames per episode
    hz: float = 20.0  # frame rate (the tactile stream's rate in the log)
    primitives: tuple[str, ...] = PRIMITIVES
    shapes: tuple[str, ...] = SHAPES
    camera: bool = False  # also log /camera/<name> images
    hover_m: float = 0.04  # approach height above the working pose
    speed: tuple[float, float] = (0.7, 1.4)  # random time scale of every primitive
    sim: SimConfig = field(default_factory=SimConfig)
    taxels: TaxelConfig = field(default_factory=TaxelConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> "PlayConfig":
        """Values the simulation cannot run with, named by their `tacdex sim play` flag."""
        bad = [f"--steps {self.steps} (frames per episode, at least 1)" if self.steps < 1 else "",
               f"--hz {self.hz} (frame rate, above 0)" if not self.hz > 0 or not np.isfinite(self.hz) else "",
               f"--width {self.sim.width} (image width, at least 1)" if self.sim.width < 1 else "",
               f"--height {self.sim.height} (image height, at least 1)" if self.sim.height < 1 else ""]
        if any(bad):
            raise InputError("play data: " + "; ".join(b for b in bad if b))
        return self


@dataclass
class Keyframe:
    duration: float  # seconds to reach this keyframe from the previous one
    wrist_pos: np.ndarray
    wrist_quat: np.ndarray
    joints: np.ndarray  # servo targets, driver order


class Script:
    """Keyframes played back with smoothstep interpolation (quaternions by normalised lerp)."""

    def __init__(self, start: Keyframe):
        self.frames = [start]
        self.labels: list[tuple[float, str]] = []

    @property
    def duration(self) -> float:
        return float(sum(k.duration for k in self.frames[1:]))

    def add(self, label: str, frames: list[Keyframe]) -> None:
        self.labels.append((self.duration, label))
        self.frames.extend(frames)

    @property
    def last(self) -> Keyframe:
        return self.frames[-1]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0 = 0.0
        for a, b in zip(self.frames[:-1], self.frames[1:]):
            if t <= t0 + b.duration:
                u = 0.0 if b.duration <= 0 else (t - t0) / b.duration
                u = u * u * (3 - 2 * u)
                qa, qb = a.wrist_quat, b.wrist_quat
                if np.dot(qa, qb) < 0:
                    qb = -qb
                q = (1 - u) * qa + u * qb
                return (1 - u) * a.wrist_pos + u * b.wrist_pos, q / np.linalg.norm(q), (1 - u) * a.joints + u * b.joints
            t0 += b.duration
        k = self.frames[-1]
        return k.wrist_pos, k.wrist_quat, k.joints

    def label_at(self, t: float) -> str:
        name = "start"
        for t0, label in self.labels:
            if t >= t0:
                name = label
        return name


class PlayMotions:
    """The motion primitives, as keyframe generators on a live simulation."""

    def __init__(self, sim: HandSim, rng: np.random.Generator, cfg: PlayConfig, obj: ObjectSpec):
        self.sim, self.rng, self.cfg, self.obj = sim, rng, cfg, obj
        v = sim.driver_vector
        self.v = v
        r = rng.uniform
        self.open_q = v({"0": r(0.0, 0.3), "4": r(0.0, 0.3), "8": r(0.0, 0.3), "12": r(1.3, 1.6), "14": r(-0.4, -0.1), "15": r(-0.4, -0.1)})

    def _obj_pos(self) -> np.ndarray:
        return self.sim.body_pose(self.obj.name)[0]

    def _t(self, seconds: float) -> float:
        return seconds * self.rng.uniform(*self.cfg.speed)

    def _place_taxel(self, quat, q, sensors: list[int], target: np.ndarray, press: float) -> np.ndarray:
        """Wrist position that puts the lowest taxel of `sensors` `press` metres below
        target's height, and their mean above target in x,y."""
        xyz = self.sim.fk_taxels(np.zeros(3), quat, q).reshape(-1, 15, 3)[sensors]
        lowest = xyz[np.arange(len(sensors)), np.argmin(xyz[:, :, 2], axis=1)]  # each pad's lowest taxel
        low = lowest[np.argmin(lowest[:, 2])]
        mean = lowest.mean(axis=0)
        return np.array([target[0] - mean[0], target[1] - mean[1], target[2] - press - low[2]])

    def grasp(self, squeeze: bool = False) -> list[Keyframe]:
        rng, v = self.rng, self.v
        c = self._obj_pos()
        yaw = rng.uniform(-0.6, 0.6)
        quat = quat_yaw(yaw)
        # The object sits between the fingers (palm +x side) and the thumb (swung under the palm).
        grip = rotation_matrix(quat) @ np.array([-0.035 + rng.uniform(-0.01, 0.01), rng.uniform(-0.015, 0.01), 0.0])
        wrist = np.array([c[0] - grip[0], c[1] - grip[1], self.sim.config.table_height + rng.uniform(0.13, 0.145)])
        hover = wrist + [0, 0, self.cfg.hover_m]
        fingers = [f for f in (("0", "2", "3"), ("4", "6", "7"), ("8", "10", "11")) if rng.random() < 0.85] or [("0", "2", "3")]
        d = rng.uniform(0.1, 0.45)  # how far past contact the servos are driven: grip force
        close = {"12": self.open_q[self.sim.joint_names.index("12")], "14": 0.3 + d, "15": 0.3 + d}
        for mcp, pip, dip in fingers:
            close |= {mcp: 1.35 + d, pip: 0.3 + d, dip: rng.uniform(0.1, 0.4)}
        close_q = np.where(np.isin(self.sim.joint_names, list(close)), v(close), self.open_q)
        lift = wrist + [0, 0, rng.uniform(0.02, 0.06)]
        ks = [
            Keyframe(self._t(0.8), hover, quat, self.open_q),
            Keyframe(self._t(0.8), wrist, quat, self.open_q),
            Keyframe(self._t(0.6), wrist, quat, close_q),
            Keyframe(self._t(0.8), lift, quat, close_q),
        ]
        if squeeze:
            for _ in range(int(rng.integers(2, 4))):
                a = rng.uniform(0.15, 0.4)
                ks.append(Keyframe(self._t(0.35), lift, quat, close_q + a * (close_q != self.open_q)))
                ks.append(Keyframe(self._t(0.35), lift, quat, close_q - 0.5 * a * (close_q != self.open_q)))
        else:
            ks.append(Keyframe(self._t(0.5), lift, quat, close_q))
        ks += [
            Keyframe(self._t(0.8), wrist + [0, 0, 0.005], quat, close_q),
            Keyframe(self._t(0.5), wrist + [0, 0, 0.005], quat, self.open_q),
            Keyframe(self._t(0.6), hover, quat, self.open_q),
        ]
        return ks

    def squeeze(self) -> list[Keyframe]:
        return self.grasp(squeeze=True)

    def rub(self) -> list[Keyframe]:
        """Pads (tips or pulps) on the object's top, sliding back and forth."""
        rng, v = self.rng, self.v
        c = self._obj_pos()
        top = c + [0, 0, self.obj.half_height]
        quat = quat_yaw(rng.uniform(-np.pi, np.pi))
        tips = rng.random() < 0.5
        f = rng.uniform(0.0, 0.3) if not tips else rng.uniform(0.5, 0.9)
        q = v({"0": f, "4": f, "8": f, "2": 0.2 if tips else 0.0, "6": 0.2 if tips else 0.0, "10": 0.2 if tips else 0.0,
               "3": 0.3 if tips else 0.0, "7": 0.3 if tips else 0.0, "11": 0.3 if tips else 0.0, "12": 0.0, "13": 0.0})
        names = self.sim.sensor_names
        fingers = [s for s in ("index", "middle", "ring") if rng.random() < 0.5] or [str(rng.choice(["index", "middle", "ring"]))]
        sensors = [names.index(f"{s}_{'tip' if tips else 'pulp'}") for s in fingers]
        wrist = self._place_taxel(quat, q, sensors, top, press=rng.uniform(0.004, 0.009))
        hover = wrist + [0, 0, self.cfg.hover_m]
        ks = [Keyframe(self._t(0.8), hover, quat, q), Keyframe(self._t(0.7), wrist, quat, q)]
        direction = rng.normal(size=2)
        direction = np.r_[direction / np.linalg.norm(direction), 0.0]
        for _ in range(int(rng.integers(2, 4))):
            amp = rng.uniform(0.008, 0.02)
            ks.append(Keyframe(self._t(0.5), wrist + amp * direction, quat, q))
            ks.append(Keyframe(self._t(0.5), wrist - amp * direction, quat, q))
        ks += [Keyframe(self._t(0.4), wrist, quat, q), Keyframe(self._t(0.6), hover, quat, q)]
        return ks

    def poke(self) -> list[Keyframe]:
        """One finger extended and pitched down, poking the object's top (or side) a few times."""
        rng, v = self.rng, self.v
        c = self._obj_pos()
        top = c + [0, 0, self.obj.half_height]
        pitch = rng.uniform(0.3, 1.0)  # fingers pointing down-forward
        yaw = rng.uniform(-np.pi, np.pi)
        quat = quat_mul(quat_yaw(yaw), np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]))
        finger = str(rng.choice(["index", "middle", "ring"]))
        curl = {"index": ("0", "2", "3"), "middle": ("4", "6", "7"), "ring": ("8", "10", "11")}
        vals = {"12": 0.0, "13": 0.0, "14": 0.0, "15": 0.0}
        for name, (mcp, pip, dip) in curl.items():
            if name == finger:
                vals |= {mcp: rng.uniform(0.0, 0.4), pip: rng.uniform(0.0, 0.3), dip: rng.uniform(0.0, 0.4)}
            else:
                vals |= {mcp: 1.6, pip: 1.2, dip: 1.0}
        q = v(vals)
        names = self.sim.sensor_names
        sensors = [names.index(f"{finger}_tip")]
        ks = []
        for _ in range(int(rng.integers(2, 4))):
            target = top + np.r_[rng.uniform(-0.6, 0.6, 2) * self.obj.size[0], 0.0]
            wrist = self._place_taxel(quat, q, sensors, target, press=rng.uniform(0.004, 0.01))
            up = wrist + [0, 0, 0.03]
            ks += [Keyframe(self._t(0.6), up, quat, q), Keyframe(self._t(0.35), wrist, quat, q), Keyframe(self._t(0.25), wrist, quat, q),
                   Keyframe(self._t(0.35), up, quat, q)]
        ks.append(Keyframe(self._t(0.5), ks[-1].wrist_pos + [0, 0, self.cfg.hover_m], quat, q))
        return ks


@dataclass
class Episode:
    """One play episode in the real system's format, plus what made it."""

    t_ns: np.ndarray  # (N,) int64 log time
    joints: np.ndarray  # (N,16) float64 rad, driver order
    tactile: np.ndarray  # (N,120,3) int16 raw counts
    actions: np.ndarray  # (N,23) servo targets (driver order) + wrist target pose
    images: np.ndarray | None  # (N,H,W,3) uint8
    labels: list[str]  # primitive at each frame
    metadata: dict[str, str]


def run_episode(seed: int, cfg: PlayConfig | None = None, index: int = 0) -> Episode:
    """Simulate one play episode; deterministic for (seed, index, cfg)."""
    cfg = (cfg or PlayConfig()).validate()
    rng = np.random.default_rng([seed, index])
    obj = random_object(rng, "object", center=(0.0, 0.0), spread=(0.03, 0.03), shapes=cfg.shapes)
    sim = HandSim(cfg.sim, cfg.taxels, scene=objects_scene([obj]), seed=int(rng.integers(2**31)))
    try:
        motions = PlayMotions(sim, rng, cfg, obj)
        start = np.array([obj.pos[0] + 0.03, obj.pos[1], sim.config.table_height + 0.22])
        sim.reset(wrist_pos=start, joints=motions.open_q)
        script = Script(Keyframe(0.0, start, PALM_DOWN.copy(), motions.open_q))
        period = 1.0 / cfg.hz
        total = cfg.steps * period
        substeps = max(1, int(round(period / sim.config.timestep)))
        frames_j, frames_t, frames_a, frames_i, labels = [], [], [], [], []
        for k in range(cfg.steps):
            t = k * period
            while script.duration < t + period:
                name = str(rng.choice(list(cfg.primitives)))
                script.add(name, getattr(motions, name)())
            pos, quat, q = script.at(t)
            sim.set_wrist(pos, quat)
            sim.set_joint_targets(q)
            sim.step(substeps)
            frames_j.append(sim.joints())
            frames_t.append(sim.tactile())
            frames_a.append(np.concatenate([sim.joint_targets(), pos, quat]))
            labels.append(script.label_at(t))
            if cfg.camera:
                frames_i.append(sim.render())
    finally:
        sim.close()
    n = cfg.steps
    t_ns = EPOCH_NS + int(index) * 10**12 + np.round((np.arange(n) + 1) * period * 1e9).astype(np.int64)
    meta = {
        "source": "tacdex.sim play",
        "hand": cfg.sim.hand,
        "seed": str(seed),
        "episode": str(index),
        "object": json.dumps(obj.to_dict()),
        "primitives": json.dumps([lab for _, lab in script.labels]),
        "config": json.dumps(cfg.to_dict()),
    }
    return Episode(t_ns, np.asarray(frames_j), np.asarray(frames_t, dtype=np.int16), np.asarray(frames_a),
                   np.asarray(frames_i) if frames_i else None, labels, meta)


def write_episode(path: str | Path, ep: Episode, joint_names: list[str], sensor_names: list[str],
                  foxglove_scene=None) -> Path:
    """Write an episode as a tacdex MCAP log (docs/log_format.md), atomically; with the
    taxels drawn for Foxglove where `foxglove_scene` (the hand) is given."""
    from .logwriter import open_writer

    def write(tmp: Path) -> None:
        w = open_writer(tmp, metadata=ep.metadata, foxglove_scene=foxglove_scene)
        try:
            names = list(joint_names)
            action_names = names + WRIST_ACTION_NAMES
            for k in range(len(ep.t_ns)):
                t = int(ep.t_ns[k])
                w.joints(t, names, ep.joints[k])
                w.tactile_frame(t, sensor_names, ep.tactile[k])
                w.action(t, ep.actions[k], action_names)
                if ep.images is not None:
                    w.image(t, "diagonal", ep.images[k])
        finally:
            w.close()

    path = Path(path)
    atomic_write(path, write)
    return path


def generate(out: str | Path, episodes: int, seed: int = 0, cfg: PlayConfig | None = None, progress: bool = True,
             on_episode: Callable[[int, Episode], None] | None = None, foxglove_scene: bool = False) -> list[Path]:
    """Write `episodes` play episodes to out/episode_XXXX.mcap plus out/play_config.json;
    `foxglove_scene`: each log also carries the taxels as a Foxglove 3D scene."""
    from ..tactile import as_hand
    from .model import load_layout

    cfg = (cfg or PlayConfig()).validate()
    if episodes < 0:
        raise InputError(f"play data: --episodes {episodes} (at least 0)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    layout = load_layout(cfg.sim.hand)
    atomic_write_json({"seed": seed, "episodes": episodes, "play": cfg.to_dict()}, out / "play_config.json")
    scene_hand = as_hand(cfg.sim.hand) if foxglove_scene else None
    it = range(episodes)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="play episodes", unit="ep")
    paths = []
    for i in it:
        ep = run_episode(seed, cfg, i)
        paths.append(write_episode(out / f"episode_{i:04d}.mcap", ep, layout.joint_names, layout.names, scene_hand))
        if on_episode is not None:
            on_episode(i, ep)
    return paths
