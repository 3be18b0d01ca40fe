"""Generated play data for tests and smoke runs (until real / simulated logs exist).

Joint trajectories: smooth random walks between random waypoints within the joint limits.
Raw forces: contact events on a few sensors at a time, each a Gaussian blob over the
sensor's 3 x 5 taxel grid whose amplitude rises and falls smoothly (raised cosine); the
normal force is raw z (unsigned, 0..255 counts), shear raw x / y (signed, -128..127)
proportional to the normal force along a per-contact direction. Counts are integers.
"""
from __future__ import annotations

import numpy as np

NUM_SENSORS, ROWS, COLS = 8, 3, 5
TAXELS_PER_SENSOR = ROWS * COLS

# LEAP hand joint ranges (rad), driver order, used when the hand description gives none
_LEAP_LOWER = np.array([-1.047, -0.314, -0.506, -0.366] * 3 + [-0.349, -0.47, -1.20, -1.34])
_LEAP_UPPER = np.array([1.047, 2.23, 1.885, 2.042] * 3 + [2.094, 2.443, 1.90, 1.88])


def joint_limits(hand=None) -> tuple[np.ndarray, np.ndarray]:
    for attr in ("joint_limits", "joint_lower_upper"):
        lim = getattr(hand, attr, None) if hand is not None else None
        if lim is not None:
            lim = np.asarray(lim() if callable(lim) else lim, dtype=np.float64)
            if lim.shape == (16, 2):
                return lim[:, 0], lim[:, 1]
            if lim.shape == (2, 16):
                return lim[0], lim[1]
    return _LEAP_LOWER.copy(), _LEAP_UPPER.copy()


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


def synthetic_joints(n: int, rng: np.random.Generator, hand=None, waypoint_every: int = 40) -> np.ndarray:
    lo, hi = joint_limits(hand)
    k = max(2, n // waypoint_every + 2)
    way = rng.uniform(lo, hi, size=(k, lo.size))
    t = np.linspace(0, k - 1, n)
    i = np.clip(np.floor(t).astype(int), 0, k - 2)
    u = t - i
    u = 0.5 - 0.5 * np.cos(np.pi * u)  # smooth step between waypoints
    return (way[i] * (1 - u[:, None]) + way[i + 1] * u[:, None]).astype(np.float64)


def synthetic_raw_force(n: int, rng: np.random.Generator, contacts_per_100: float = 6.0,
                        max_normal: float = 200.0) -> np.ndarray:
    """(n, 120, 3) raw integer counts (float64 array of integers)."""
    force = np.zeros((n, NUM_SENSORS, ROWS, COLS, 3))
    rr, cc = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")
    n_contacts = rng.poisson(contacts_per_100 * n / 100.0 * NUM_SENSORS / 2) + 1
    for _ in range(n_contacts):
        s = rng.integers(NUM_SENSORS)
        dur = int(rng.integers(10, 60))
        t0 = int(rng.integers(-dur // 2, n))
        ts = np.arange(max(t0, 0), min(t0 + dur, n))
        if ts.size == 0:
            continue
        env = np.sin(np.pi * (ts - t0 + 0.5) / dur) ** 2  # rises and falls smoothly
        amp = rng.uniform(20, max_normal)
        r0, c0 = rng.uniform(-0.3, ROWS - 0.7), rng.uniform(-0.3, COLS - 0.7)
        sig = rng.uniform(0.5, 1.5)
        # the contact slides a little over its lifetime
        drift = rng.normal(0, 0.02, size=2)
        shear_dir = rng.normal(size=2)
        shear_dir /= np.linalg.norm(shear_dir) + 1e-9
        shear = rng.uniform(0, 0.35)
        for k, t in enumerate(ts):
            rc, ccen = r0 + drift[0] * k, c0 + drift[1] * k
            blob = np.exp(-((rr - rc) ** 2 + (cc - ccen) ** 2) / (2 * sig ** 2))
            fz = amp * env[k] * blob
            force[t, s, :, :, 2] += fz
            force[t, s, :, :, 0] += shear * shear_dir[0] * fz
            force[t, s, :, :, 1] += shear * shear_dir[1] * fz
    force += rng.normal(0, 0.4, size=force.shape)  # sensor noise, rounds to 0 mostly
    force = np.rint(force)
    force[..., 0:2] = np.clip(force[..., 0:2], -128, 127)
    force[..., 2] = np.clip(force[..., 2], 0, 255)
    return force.reshape(n, NUM_SENSORS * TAXELS_PER_SENSOR, 3)


def synthetic_episodes(num_episodes: int, frames: int, seed: int = 0, hand=None) -> list[dict]:
    """Episodes as arrays: ``{"joints": (N,16), "raw_force": (N,120,3)}``."""
    rng = np.random.default_rng(seed)
    return [{"joints": synthetic_joints(frames, rng, hand), "raw_force": synthetic_raw_force(frames, rng)}
            for _ in range(num_episodes)]
