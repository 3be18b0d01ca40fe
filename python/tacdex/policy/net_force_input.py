"""The net-force input: the hand's net force and torque, averaged over the last K frames.

Why it exists. On the touch task (sort: a block's mass, no visual cue) the deciding quantity
is the weight the pads carry: the sum over all taxels of each taxel's force rotated by its
sensor's pose. Measured on 100 DART demonstrations (session 6, `results/sort-net-force`):

- a linear read-out of the core's `net_force` tells heavy from light on 82-85 % of the
  frames around the weighing, against 70-77 % from the raw counts and 58-62 % from the
  trained GAT embedding, whose pretraining (250 steps on CPU) predicts the net force with
  an error of 62 counts where the two masses differ by about 12;
- averaging it over the last 4-8 frames (the expert averages 10 readings) lifts that to
  97-99 %: a single reading is ±0.4 N of sensor noise against a 1 N difference.

A sum of rotated forces over 120 taxels is exact and cheap in the Rust core and slow for a
network to learn at CPU budgets, and no policy can average noise it sees in two frames. So
a tactile policy can read it directly: with `tactile.net_force_frames = K > 0`, every
observation frame carries [net force (3) | net torque (3)] in the palm frame (feature units:
raw counts / the layout's divisor; torque in those units times metres), each the mean over
that frame and the K - 1 before it in the episode (fewer at its start). The same two
functions serve training (`episode_windowed_mean` over a replay buffer) and rollouts
(`NetForceHistory`, one frame per control step), so they agree exactly.

The values are compressed by a signed logarithm, sign(x) log(1 + |x| / s), with s = 0.1 for
the force (5 counts at the PaXini divisor) and 0.005 for the torque, before the policy's
range normaliser sees them. Without it the normaliser's range is set by the squeeze of the
grasp (net force z up to 15 units) while the two masses differ by 0.23 units in the carry:
0.03 of the normalised range, which the policy trained on it ignored (sort: 16/50, every
failure but one the wrong zone or a missed zone; session 6). After the logarithm the gap is
about ten times wider.

A seventh component, `load.z`, is the vertical load in the world frame: the pads' summed
forces rotated by their poses (forward kinematics of the measured joints, then the measured
wrist orientation from `arm_pose`), with only the pads in contact counted (summed normal
counts >= CONTACT_COUNTS). That is the quantity the sort task's expert weighs by
(`sim.tasks.sort.vertical_load`: the same value, in newtons, times NEWTONS_PER_UNIT to
1e-4). The palm-frame force z mixes the weight with the hand's tilt, and every pad adds its
clipped noise (a bias of 0.06-0.08 units when summed over all pads, against a 0.2-unit gap
between the two masses). It is not read by default (`tactile.net_force_components`).

It is an input beside the tactile encoder, not part of the paper's method; every tactile
method gets it under the same setting, so comparing encoders stays fair (`tacdex bench`
sets it for all tactile methods through `tactile_overrides`).
"""
from __future__ import annotations

import collections
from typing import Sequence

import numpy as np

from ..geometry import quat_matrices
from ..tactile import as_hand
from .observation import InputReader, NormalizerSpec, ObservationInput

KEYS = ("net_force", "net_torque")
DIM = 7
NAMES = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z", "load.z")
#: what a policy reads unless told otherwise: the palm-frame force and torque
DEFAULT_COMPONENTS = NAMES[:6]
KINDS = ("tactile_force",) * 3 + ("tactile_torque",) * 3 + ("tactile_force",)
#: the signed logarithm's scale per component (feature units; torque: units times metres)
LOG_SCALE = np.array([0.1] * 3 + [0.005] * 3 + [0.1])
#: a pad counts towards `load.z` when its taxels' normal counts sum to at least this
CONTACT_COUNTS = 5.0
#: newtons per feature unit of `load.z` on the simulated PaXini pads (measured, see above)
NEWTONS_PER_UNIT = 5.0


def compress(values: np.ndarray) -> np.ndarray:
    """sign(x) log(1 + |x| / s) per component (see the module docstring)."""
    v = np.asarray(values, dtype=np.float64)
    return (np.sign(v) * np.log1p(np.abs(v) / LOG_SCALE)).astype(np.float32)


def frame_values(hand, joints: np.ndarray, raw_force: np.ndarray, arm_pose: np.ndarray) -> np.ndarray:
    """(N, J) joints + (N, T, 3) raw counts + (N, 7) wrist poses (position, wxyz quaternion)
    -> (N, 7) [net force | net torque, palm frame | vertical load, world frame] per frame
    (not compressed: the window averages forces, then `compress` applies)."""
    joints = np.ascontiguousarray(joints, dtype=np.float64)
    raw_force = np.ascontiguousarray(raw_force, dtype=np.float64)
    arm_pose = np.asarray(arm_pose, dtype=np.float64).reshape(len(joints), 7)
    f = hand.featurize(joints, raw_force, keys=list(KEYS) + ["sensor_net_force"])
    n = len(joints)
    out = np.empty((n, DIM), dtype=np.float32)
    out[:, :3] = np.asarray(f["net_force"]).reshape(n, 3)
    out[:, 3:6] = np.asarray(f["net_torque"]).reshape(n, 3)
    # world z of each pad's force: row 2 of the wrist's rotation applied to the palm-frame force
    up = quat_matrices(arm_pose[:, 3:7])[:, 2, :]                             # (N, 3)
    pad_z = np.einsum("nj,nsj->ns", up, np.asarray(f["sensor_net_force"], dtype=np.float64))
    normal = np.stack([raw_force[:, s:s + k, 2].sum(axis=1) for s, k in hand.sensor_taxels], axis=1)
    out[:, 6] = -np.where(normal >= CONTACT_COUNTS, pad_z, 0.0).sum(axis=1)
    return out


def episode_windowed_mean(values: np.ndarray, episode_ends: Sequence[int], frames: int) -> np.ndarray:
    """Per row, the mean of that row and the `frames - 1` rows before it, not crossing an
    episode's start. values (N, D); episode_ends as in a replay buffer. Summed in float64 one
    episode at a time, returned as float32."""
    if frames < 1:
        raise ValueError(f"the window must be >= 1 frame, got {frames}")
    values = np.asarray(values)
    out = np.empty(values.shape, dtype=np.float32)
    start = 0
    for end in np.asarray(episode_ends, dtype=np.int64):
        end = int(end)
        seg = values[start:end].astype(np.float64)
        c = np.concatenate([np.zeros((1,) + seg.shape[1:]), np.cumsum(seg, axis=0)])
        i = np.arange(end - start)
        lo = np.maximum(0, i - frames + 1)
        out[start:end] = (c[i + 1] - c[lo]) / (i + 1 - lo)[:, None]
        start = end
    if start != len(values):
        raise ValueError(f"episode_ends end at {start} but there are {len(values)} frames")
    return out


class NetForceHistory:
    """The rollout side: push one frame's values per control step, get the window's
    compressed mean (what `buffer_input` gives for that step in training)."""

    def __init__(self, frames: int):
        if frames < 1:
            raise ValueError(f"the net-force window must be >= 1 frame, got {frames}")
        self.frames = frames
        self.reset()

    def reset(self) -> None:
        self._window: collections.deque = collections.deque(maxlen=self.frames)

    def push(self, value: np.ndarray) -> np.ndarray:
        self._window.append(np.asarray(value, dtype=np.float64).reshape(DIM))
        return compress(np.mean(self._window, axis=0))


def buffer_input(buffer, frames: int, hand=None, chunk: int = 4096) -> np.ndarray:
    """The net-force input of every step of a replay buffer (N, 7): windowed per episode,
    then compressed."""
    hand = as_hand(hand)
    joints, raw, arm = buffer["joints"], buffer["raw_force"], buffer["arm_pose"]
    n = buffer.n_steps
    values = (np.concatenate([frame_values(hand, joints[i : i + chunk], raw[i : i + chunk], arm[i : i + chunk])
                              for i in range(0, n, chunk)]) if n else np.zeros((0, DIM), np.float32))
    return compress(episode_windowed_mean(values, buffer.episode_ends, frames))


class NetForceInput(ObservationInput):
    """The net-force input as the policy declares it (`observation.ObservationInput`): on
    with `tactile.net_force_frames` = K > 0; the components `tactile.net_force_components`
    of the normalised values, times `tactile.net_force_gain`, are its features."""

    name, label = "net_force", "net force"
    setting = "tactile.net_force_frames"
    observation_keys = buffer_keys = ("joints", "raw_force", "arm_pose")
    monitored = True
    missing = "this policy reads the net-force input (tactile.net_force_frames > 0): the observation needs 'net_force'"

    def __init__(self, cfg):
        super().__init__(cfg)
        # the components the policy reads (the normaliser keeps all seven)
        self.index = [NAMES.index(c) for c in cfg.tactile.net_force_components]

    @classmethod
    def enabled(cls, cfg) -> bool:
        return bool(cfg.tactile.net_force_frames)

    def width(self, encoder) -> int:
        return len(self.index)

    def normalizer_spec(self) -> NormalizerSpec:
        return NormalizerSpec(list(KINDS), list(NAMES))

    def frame_array(self, buffer, hand) -> np.ndarray:
        return buffer_input(buffer, self.cfg.tactile.net_force_frames, as_hand(hand))

    def features(self, encoder, value):
        return value[..., self.index] * self.cfg.tactile.net_force_gain

    def reader(self, policy) -> InputReader:
        return _NetForceReader(self.cfg.tactile.net_force_frames, policy._hand_source)


class _NetForceReader(InputReader):
    """Each step's net force and torque (the sensors at `sensor_joints` and `sensor_arm_pose`,
    see `FrameObservation`) pushed to the window of the last K frames."""

    def __init__(self, frames: int, hand_source):
        self.history = NetForceHistory(frames)
        self.hand_source = hand_source

    def reset(self) -> None:
        self.history.reset()

    def read(self, frame) -> np.ndarray:
        value = frame_values(self.hand_source.hand, frame.sensor_joints()[None], frame.raw_force(), frame.sensor_arm_pose()[None])[0]
        return self.history.push(value)
