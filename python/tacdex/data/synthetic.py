"""Tiny synthetic demonstration sets for tests and benchmarks (no simulator needed).

Each episode moves the arm and the hand smoothly from a start to a goal drawn per episode;
the image shows a coloured square whose position encodes the goal, raw forces rise when the
hand "closes" (so the tactile input carries information), and the action at step t is the
state at step t+1 (position control). `privileged` is the goal itself (the state a privileged
baseline would be given). Joint and taxel counts are the hand's (``hand``: a
``tacdex_core.Hand``, a name or a description path; default the shipped hand)."""
from __future__ import annotations

import numpy as np

from ..geometry import quat_yaw
from ..tactile import HandLike, as_hand


def synthetic_episode(rng: np.random.Generator, length: int = 32, image_size: tuple = (96, 96),
                      hand: HandLike = None) -> dict[str, np.ndarray]:
    hand = as_hand(hand)
    J, T = int(hand.num_joints), int(hand.num_taxels)
    H, W = image_size
    s = np.linspace(0.0, 1.0, length + 1)[:, None]
    smooth = 3 * s**2 - 2 * s**3
    arm0, arm1 = rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3)
    arm = arm0 + (arm1 - arm0) * smooth  # (L+1, 3)
    yaw = rng.uniform(-0.5, 0.5) * smooth[:, 0]
    quat = quat_yaw(yaw)
    q0, q1 = rng.uniform(0.0, 0.3, J), rng.uniform(0.6, 1.2, J)
    joints = q0 + (q1 - q0) * smooth  # (L+1, J)
    state = np.concatenate([arm, quat, joints], axis=1).astype(np.float32)

    closure = np.clip((smooth[:, 0] - 0.4) / 0.6, 0.0, 1.0)
    pattern = rng.uniform(0.5, 1.0, (T, 3)) * np.array([20.0, 20.0, 120.0])
    raw = (closure[:, None, None] * pattern[None]).round()[:length]
    raw[..., :2] *= np.sign(rng.standard_normal((1, T, 2)))

    img = np.zeros((length, H, W, 3), dtype=np.uint8)
    img[..., 2] = 40
    cy, cx = int((arm1[0] + 0.2) / 0.4 * (H - 17)) + 8, int((arm1[1] + 0.2) / 0.4 * (W - 17)) + 8
    colour = (rng.uniform(100, 255, 3)).astype(np.uint8)
    for t in range(length):
        img[t, cy - 6 : cy + 6, cx - 6 : cx + 6] = colour
        # the hand: a grey bar whose height follows the closure
        h = int(closure[t] * (H // 3))
        img[t, H - h :, : W // 4] = 128
    return {
        "image": img,
        "joints": state[:length, 7:].copy(),
        "raw_force": raw.astype(np.float32),
        "arm_pose": state[:length, :7].copy(),
        "action": state[1:, :].copy(),
        "privileged": np.repeat(arm1[None].astype(np.float32), length, axis=0),
    }


def synthetic_episodes(n: int = 4, length: int = 32, image_size: tuple = (96, 96), seed: int = 0,
                       hand: HandLike = None) -> list[dict]:
    rng = np.random.default_rng(seed)
    hand = as_hand(hand)
    return [synthetic_episode(rng, length, image_size, hand) for _ in range(n)]


def synthetic_buffer(n: int = 4, length: int = 32, image_size: tuple = (96, 96), seed: int = 0, path=None,
                     hand: HandLike = None):
    from .replay_buffer import ReplayBuffer

    return ReplayBuffer.from_episodes(synthetic_episodes(n, length, image_size, seed, hand), path)
