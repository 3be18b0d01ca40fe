"""Demonstrations from logs into a replay buffer: MCAP episodes (`tacdex.io.read_episode`; what
`tacdex sim demos` and `tacdex collect` write) and simulator arrays mapped to the buffer's keys
(`episode_from_log`), their control rate, and `open_data`, what `tacdex train --data` and
`tacdex export-lerobot --data` read (a zarr buffer, an .mcap file or a directory of them).

    from tacdex.data.logs import load_mcap_dir, open_data
    buffer = open_data("data/demos/sort")
    load_mcap_dir("out/exp/sort100_dart", out="out/exp/sort100_dart.zarr")
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np

from .replay_buffer import PRIVILEGED_KEY, ReplayBuffer


def episode_from_log(ep: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Map the arrays of `tacdex.io.read_episode` (or the simulator) to the buffer's keys."""
    def pick(*names):
        for n in names:
            if n in ep and ep[n] is not None:
                return np.asarray(ep[n])
        return None

    joints = pick("joints", "hand_joints")
    raw = pick("raw_force", "raw_forces", "forces")
    images = next((ep[k] for k in ("image", "images") if k in ep and ep[k] is not None), None)
    if isinstance(images, Mapping):  # {camera name: frames}: the first camera by name
        images = images[sorted(images)[0]] if images else None
    if images is not None and not (isinstance(images, np.ndarray) and images.dtype != object):
        seq = list(images)
        if any(im is None for im in seq):
            images = np.empty(len(seq), dtype=object)
            images[:] = seq
        else:
            images = np.stack([np.asarray(im) for im in seq])
    actions = pick("action", "actions")
    arm = pick("arm_pose", "wrist_pose", "ee_pose")
    privileged = pick(PRIVILEGED_KEY)
    missing = [n for n, v in (("joints", joints), ("raw_force", raw), ("images", images), ("actions", actions)) if v is None]
    if missing:
        raise ValueError(f"episode lacks {missing} (has {sorted(ep)})")
    n = len(joints)
    # rows the log could not fill (read_episode: NaN joints/actions, None images, force_valid False)
    valid = np.isfinite(np.asarray(joints, dtype=np.float64)).all(axis=1) & np.isfinite(np.asarray(actions, dtype=np.float64)).all(axis=1)
    for extra in (arm, privileged):
        if extra is not None:
            valid &= np.isfinite(np.asarray(extra, dtype=np.float64)).reshape(n, -1).all(axis=1)
    if images.dtype == object:
        valid &= np.array([im is not None for im in images])
    fv = pick("force_valid")
    if fv is not None:
        fv = np.asarray(fv).reshape(n, -1).all(axis=1)
        valid &= fv
    if not valid.any():
        raise ValueError("episode has no step with joints, forces, image and action all present")
    keep = np.flatnonzero(valid)
    joints, raw, actions = joints[keep], raw[keep], actions[keep]
    images = np.stack([np.asarray(images[i]) for i in keep]) if images.dtype == object else images[keep]
    if arm is not None:
        arm = arm[keep]
    if privileged is not None:
        privileged = np.asarray(privileged)[keep]
    if images.ndim == 5:  # (N, cams, H, W, 3): the first camera
        images = images[:, 0]
    if images.ndim == 4 and images.shape[1] == 3 and images.shape[-1] != 3:  # CHW -> HWC
        images = images.transpose(0, 2, 3, 1)
    n = joints.shape[0]
    if arm is None:
        expected = 7 + joints.shape[-1]  # arm pose 3 + 4, then the hand's joints
        if actions.shape[-1] != expected:
            raise ValueError(f"episode has no arm pose and actions of width {actions.shape[-1]} (expected {expected}: "
                             f"arm pose 7 + {joints.shape[-1]} joints)")
        # no measured arm pose: the commanded one (first 7 action columns) of the previous step.
        # A policy trained on it sees other inputs in closed loop (where the pose is measured).
        import warnings

        warnings.warn("episode has no measured arm pose (/wrist_pose): using the previous commanded pose instead; "
                      "log the measured pose so that training and rollouts see the same input", RuntimeWarning, stacklevel=2)
        arm = np.concatenate([actions[:1, :7], actions[:-1, :7]], axis=0)
    out = {
        "image": images.astype(np.uint8),
        "joints": joints.astype(np.float32),
        "raw_force": raw.astype(np.float32).reshape(n, -1, 3),
        "arm_pose": arm.astype(np.float32).reshape(n, 7),
        "action": actions.astype(np.float32).reshape(n, -1),
    }
    if privileged is not None:
        out[PRIVILEGED_KEY] = privileged.astype(np.float32).reshape(n, -1)
    return out


def load_mcap_dir(directory: str | os.PathLike, out: Optional[str | os.PathLike] = None, progress: bool = True,
                  hand=None) -> ReplayBuffer:
    """Every `*.mcap` under `directory` (sorted) read with `tacdex.io.read_episode`, in a buffer
    (in memory, or a zarr directory at `out`). `hand` (a Hand, name or description path) fixes
    the force layout: its sensor order and sizes; None: `read_episode`'s default."""
    from tqdm.auto import tqdm

    from tacdex.io import read_episode

    files = sorted(Path(directory).rglob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"no .mcap episodes under {directory}")
    rb = ReplayBuffer.create(out)
    rates = []
    for f in tqdm(files, desc="episodes", disable=not progress):
        ep = read_episode(str(f), hand=hand)
        rates.append(episode_control_hz(ep))
        rb.add_episode(episode_from_log(log_arrays(ep)))
    rb.set_control_hz(data_control_hz(rates, directory))
    return rb


def episode_control_hz(ep) -> float:
    """An episode log's control rate: its metadata's control_hz (tacdex sim demos, tacdex
    collect), else the median spacing of its timeline; 0 when neither says. Arrays (a Mapping,
    as `log_arrays` also takes) have no log timeline: only their "metadata" can say."""
    meta = (ep.get("metadata") or {}) if isinstance(ep, Mapping) else ep.metadata
    try:
        return float(meta.get("episode", {}).get("control_hz", ""))
    except ValueError:
        pass
    if isinstance(ep, Mapping):
        return 0.0
    steps = np.diff(np.asarray(ep.timestamps, dtype=np.int64))
    steps = steps[steps > 0]
    return 1e9 / float(np.median(steps)) if steps.size else 0.0


def data_control_hz(rates: Sequence[float], source) -> float:
    """The demonstrations' one control rate (the median of those known; 0 if none is), with a
    warning when they disagree by more than 2 %: a policy learns one step's length."""
    known = np.asarray([r for r in rates if r > 0], float)
    if not known.size:
        return 0.0
    hz = float(np.median(known))
    if np.abs(known - hz).max() > 0.02 * hz:
        import warnings

        warnings.warn(f"{source}: the episodes' control rates differ ({known.min():g} to {known.max():g} Hz); the "
                      f"policy records {hz:g} Hz", RuntimeWarning, stacklevel=3)
    return hz


def log_arrays(ep) -> Mapping:
    """A `tacdex.io.Episode` as the arrays `episode_from_log` takes: its numpy fields, and
    the first camera (by name) decoded to uint8 (H, W, 3) frames (None where missing)."""
    if isinstance(ep, Mapping):
        return ep
    arrays = {k: v for k, v in vars(ep).items() if isinstance(v, np.ndarray)}
    if ep.images:
        camera = sorted(ep.images)[0]
        arrays["images"] = [ep.image(camera, i) for i in range(len(ep.images[camera]))]
    return arrays


def open_data(path: str | os.PathLike, progress: bool = True, hand=None, in_memory: bool = True) -> ReplayBuffer:
    """A replay buffer from a zarr directory (`*.zarr` or one with meta/episode_ends) or a
    directory (or single file) of MCAP episodes, whose forces are laid out as `hand`'s (see
    `load_mcap_dir`): what `tacdex train --data` and `tacdex export-lerobot --data` read.
    Returned in memory; `in_memory=False` leaves a zarr buffer on disk (read as it is used:
    an export reads each step once, where training samples windows at random)."""
    p = Path(path)
    if p.is_dir() and (p / "meta").exists() and (p / "data").exists():
        rb = ReplayBuffer.open(p)
        return rb.copy_to_memory() if in_memory else rb
    if p.is_file() and p.suffix == ".mcap":
        from tacdex.io import read_episode

        ep = read_episode(str(p), hand=hand)
        rb = ReplayBuffer.from_episodes([episode_from_log(log_arrays(ep))])
        rb.set_control_hz(episode_control_hz(ep))
        return rb
    if p.is_dir():
        return load_mcap_dir(p, progress=progress, hand=hand)
    raise FileNotFoundError(f"--data {p}: not a replay buffer (zarr), an .mcap file or a directory of them")
