"""Generated play data for tests and smoke runs (until real / simulated logs exist), for
any hand (``hand``: a ``tacdex_core.Hand``, a name or a description path; default the
shipped hand).

Joint trajectories: smooth random walks between random waypoints within the hand's joint
limits. Raw forces: contact events on a few sensors at a time, each a Gaussian blob over
the sensor's taxels (distances in its canonical coordinates, where every sensor spans a
diagonal of 2) whose amplitude rises and falls smoothly (raised cosine); the normal force
is raw z (unsigned, 0..255 counts), shear raw x / y (signed, -128..127) proportional to the
normal force along a per-contact direction. Counts are integers.
"""
from __future__ import annotations

import numpy as np

from ..tactile import HandLike, as_hand

# the synthetic test graph of grid_edge_index: a grid per block, no edges between blocks
NUM_SENSORS, ROWS, COLS = 8, 3, 5
TAXELS_PER_SENSOR = ROWS * COLS


def joint_limits(hand: HandLike = None) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the hand's joints, driver order."""
    lim = np.asarray(as_hand(hand).joint_limits, dtype=np.float64)
    return lim[:, 0].copy(), lim[:, 1].copy()


def uniform_frames(hand: HandLike, n: int, seed: int = 0, counts: tuple[int, int] = (-40, 120)) -> tuple[np.ndarray, np.ndarray]:
    """n unrelated frames, (n, J) joints uniform within the limits and (n, T, 3) int16 raw
    counts uniform in [counts): inputs that reach every joint and sign, for checks and
    timings of the features (not play-like: no contacts, no smoothness)."""
    h = as_hand(hand)
    rng = np.random.default_rng(seed)
    lo, hi = joint_limits(h)
    joints = rng.uniform(lo, hi, size=(n, h.num_joints))
    raw = rng.integers(*counts, size=(n, h.num_taxels, 3)).astype(np.int16)
    return joints, raw


def grid_edge_index(num_sensors: int = NUM_SENSORS, rows: int = ROWS, cols: int = COLS, self_loops: bool = True) -> np.ndarray:
    """A plain 4-neighbour grid graph per sensor (taxel t = row * cols + col), no edges
    between sensors. For tests only: the shipped hand's graph (tacdex_core) differs on the
    curved tips."""
    edges = []
    n = rows * cols
    for s in range(num_sensors):
        for r in range(rows):
            for c in range(cols):
                i = s * n + r * cols + c
                if self_loops:
                    edges.append((i, i))
                for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols:
                        edges.append((s * n + rr * cols + cc, i))
    return np.asarray(edges, dtype=np.int64).T.copy()


def synthetic_joints(n: int, rng: np.random.Generator, hand: HandLike = None, waypoint_every: int = 40) -> np.ndarray:
    lo, hi = joint_limits(hand)
    k = max(2, n // waypoint_every + 2)
    way = rng.uniform(lo, hi, size=(k, lo.size))
    t = np.linspace(0, k - 1, n)
    i = np.clip(np.floor(t).astype(int), 0, k - 2)
    u = t - i
    u = 0.5 - 0.5 * np.cos(np.pi * u)  # smooth step between waypoints
    return (way[i] * (1 - u[:, None]) + way[i + 1] * u[:, None]).astype(np.float64)


def synthetic_raw_force(n: int, rng: np.random.Generator, contacts_per_100: float = 6.0,
                        max_normal: float = 200.0, hand: HandLike = None) -> np.ndarray:
    """(n, T, 3) raw integer counts (float64 array of integers) for the hand's T taxels."""
    hand = as_hand(hand)
    canonical = np.asarray(hand.canonical_taxels, dtype=np.float64)
    blocks = [(int(a), int(k)) for a, k in hand.sensor_taxels]
    force = np.zeros((n, int(hand.num_taxels), 3))
    n_contacts = rng.poisson(contacts_per_100 * n / 100.0 * len(blocks) / 2) + 1
    for _ in range(n_contacts):
        first, count = blocks[int(rng.integers(len(blocks)))]
        cells = canonical[first:first + count]
        dur = int(rng.integers(10, 60))
        t0 = int(rng.integers(-dur // 2, n))
        ts = np.arange(max(t0, 0), min(t0 + dur, n))
        if ts.size == 0:
            continue
        env = np.sin(np.pi * (ts - t0 + 0.5) / dur) ** 2  # rises and falls smoothly
        amp = rng.uniform(20, max_normal)
        centre = cells[int(rng.integers(count))] + rng.normal(0, 0.1, size=3)
        sig = rng.uniform(0.2, 0.6)  # canonical units (a sensor's diagonal is 2)
        # the contact slides a little over its lifetime
        drift = rng.normal(0, 0.01, size=3)
        shear_dir = rng.normal(size=2)
        shear_dir /= np.linalg.norm(shear_dir) + 1e-9
        shear = rng.uniform(0, 0.35)
        for k, t in enumerate(ts):
            blob = np.exp(-np.sum((cells - (centre + drift * k)) ** 2, axis=1) / (2 * sig ** 2))
            fz = amp * env[k] * blob
            force[t, first:first + count, 2] += fz
            force[t, first:first + count, 0] += shear * shear_dir[0] * fz
            force[t, first:first + count, 1] += shear * shear_dir[1] * fz
    force += rng.normal(0, 0.4, size=force.shape)  # sensor noise, rounds to 0 mostly
    force = np.rint(force)
    force[..., 0:2] = np.clip(force[..., 0:2], -128, 127)
    force[..., 2] = np.clip(force[..., 2], 0, 255)
    return force


def synthetic_episodes(num_episodes: int, frames: int, seed: int = 0, hand: HandLike = None) -> list[dict]:
    """Episodes as arrays: ``{"joints": (N, J), "raw_force": (N, T, 3)}`` for the hand."""
    rng = np.random.default_rng(seed)
    hand = as_hand(hand)
    return [{"joints": synthetic_joints(frames, rng, hand), "raw_force": synthetic_raw_force(frames, rng, hand=hand)}
            for _ in range(num_episodes)]
