"""Demonstrations in a zarr replay buffer (diffusion_policy's layout: ``data/<key>`` arrays of
all steps concatenated, ``meta/episode_ends`` the exclusive end index of each episode), and
fixed-length sequence sampling with edge padding.

Keys the policy reads (per step), for a hand of J joints and T taxels (`tacdex_core.Hand`'s
`num_joints` and `num_taxels`; LEAP: 16 and 120): ``image`` (H,W,3) uint8, ``joints`` (J,)
hand joints in driver order, ``raw_force`` (T,3) raw sensor counts, ``arm_pose`` (7,) arm
position + quaternion (w, x, y, z as given by the source), ``action`` (7+J,) target arm pose
(3+4) then J hand joint targets. Any source (simulator arrays, MCAP logs via `tacdex.io.read_episode`)
goes in through `ReplayBuffer.add_episode`; `tacdex.data.logs` maps logs to these keys.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Mapping, Optional

import numpy as np
import torch
import zarr

from ..errors import InputError, MissingInputError

POLICY_KEYS = ("image", "joints", "raw_force", "arm_pose", "action")
OBS_KEYS = ("image", "joints", "raw_force", "arm_pose")
#: Optional per-step key: the simulator's privileged state (`Task.privileged`), read only by
#: the privileged baseline.
PRIVILEGED_KEY = "privileged"


class ReplayBuffer:
    def __init__(self, root: zarr.Group):
        self.root = root
        if root.read_only:
            self.data, self.meta = root["data"], root["meta"]
            return
        self.data = root.require_group("data")
        self.meta = root.require_group("meta")
        if "episode_ends" not in self.meta:
            self.meta.zeros("episode_ends", shape=(0,), dtype=np.int64, chunks=(1024,), overwrite=False)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, path: Optional[str | os.PathLike] = None) -> "ReplayBuffer":
        """A new empty buffer on disk at `path` (a zarr directory, must not exist) or in memory."""
        if path is None:
            return cls(zarr.group(store=zarr.MemoryStore()))
        p = Path(path)
        if p.exists():
            raise FileExistsError(f"replay buffer {p} already exists; open it with ReplayBuffer.open()")
        return cls(zarr.group(store=zarr.DirectoryStore(str(p))))

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r", verify: bool = True) -> "ReplayBuffer":
        """Open a zarr replay buffer. `verify` checks it first (`verify_store`): a deleted chunk
        would otherwise read as zeros, and a damaged one fail deep inside training."""
        p = Path(path)
        if not (p / "meta").exists() or not (p / "data").exists():
            raise MissingInputError(f"{p} is not a replay buffer (expected data/ and meta/episode_ends in a zarr directory)")
        try:
            rb = cls(zarr.open_group(str(p), mode=mode))
        except (ValueError, KeyError, zarr.errors.GroupNotFoundError) as err:  # folders, but not a zarr group
            raise InputError(f"{p} is not a replay buffer (not a zarr group: {err})") from err
        if verify:
            verify_store(rb, p)
        return rb

    @classmethod
    def from_episodes(cls, episodes: Iterable[Mapping[str, np.ndarray]], path=None) -> "ReplayBuffer":
        rb = cls.create(path)
        for ep in episodes:
            rb.add_episode(ep)
        return rb

    def copy_to_memory(self) -> "ReplayBuffer":
        store = zarr.MemoryStore()
        zarr.copy_store(self.root.store, store)
        return ReplayBuffer(zarr.group(store=store))

    # -- properties -----------------------------------------------------------------------
    @property
    def episode_ends(self) -> np.ndarray:
        return self.meta["episode_ends"][:]

    @property
    def n_episodes(self) -> int:
        return int(self.meta["episode_ends"].shape[0])

    @property
    def n_steps(self) -> int:
        e = self.meta["episode_ends"]
        return int(e[-1]) if e.shape[0] else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends]))

    @property
    def control_hz(self) -> float:
        """The demonstrations' control rate, Hz, where their source said (0: unknown)."""
        return float(self.meta.attrs.get("control_hz", 0.0))

    def set_control_hz(self, hz: float) -> None:
        self.meta.attrs["control_hz"] = float(hz)

    def keys(self) -> list[str]:
        return sorted(self.data.array_keys())

    def __getitem__(self, key: str):
        return self.data[key]

    def episode_slice(self, i: int) -> slice:
        ends = self.episode_ends
        if not -len(ends) <= i < len(ends):
            raise IndexError(f"episode {i} out of range ({len(ends)} episodes)")
        i %= len(ends)
        return slice(int(ends[i - 1]) if i > 0 else 0, int(ends[i]))

    def get_episode(self, i: int) -> dict[str, np.ndarray]:
        sl = self.episode_slice(i)
        return {k: self.data[k][sl] for k in self.keys()}

    # -- writing --------------------------------------------------------------------------
    def add_episode(self, episode: Mapping[str, np.ndarray], chunk_len: int = 256) -> None:
        ep = {k: np.asarray(v) for k, v in episode.items()}
        if not ep:
            raise ValueError("episode has no arrays")
        lengths = {k: v.shape[0] if v.ndim else None for k, v in ep.items()}
        n = next(iter(lengths.values()))
        if any(v is None for v in lengths.values()) or len(set(lengths.values())) != 1:
            raise ValueError(f"episode arrays must share their first (time) dimension, got lengths {lengths}")
        if n == 0:
            raise ValueError("episode is empty (0 steps)")
        have = set(self.data.array_keys())
        if have and have != set(ep):
            raise ValueError(f"episode keys {sorted(ep)} differ from the buffer's {sorted(have)}")
        for k, v in ep.items():
            if not np.issubdtype(v.dtype, np.number) and v.dtype != np.bool_:
                raise ValueError(f"episode array {k!r} has non-numeric dtype {v.dtype}")
            if v.dtype.kind == "f" and not np.isfinite(v).all():
                raise ValueError(f"episode array {k!r} contains NaN or inf")
            if k not in have:
                self.data.zeros(k, shape=(0, *v.shape[1:]), dtype=v.dtype, chunks=(chunk_len, *v.shape[1:]))
            arr = self.data[k]
            if arr.shape[1:] != v.shape[1:]:
                raise ValueError(f"episode array {k!r} has step shape {v.shape[1:]}, buffer has {arr.shape[1:]}")
            arr.append(v.astype(arr.dtype, copy=False))
        self.meta["episode_ends"].append(np.array([self.n_steps + n], dtype=np.int64))


def _chunk_keys(arr) -> list[str]:
    import itertools

    sep = getattr(arr, "_dimension_separator", None) or "."
    return [sep.join(map(str, idx)) for idx in itertools.product(*(range(n) for n in arr.cdata_shape))]


def _verify_array(arr, where: Path) -> None:
    """Every chunk of `arr` is there and decodes."""
    if arr.nchunks_initialized < arr.nchunks:
        # zarr reads a missing chunk as the fill value: zeros that would train silently
        present = set(arr.store.listdir(arr.path))
        missing = [k for k in _chunk_keys(arr) if k.split("/")[0] not in present][:3]
        raise InputError(f"{where}: {arr.nchunks - arr.nchunks_initialized} of {arr.nchunks} chunks are missing "
                         f"(first: {', '.join(missing) or '?'}); the replay buffer is incomplete")
    rows = arr.chunks[0] if arr.ndim else 1
    for start in range(0, arr.shape[0] if arr.ndim else 1, rows):
        try:
            arr[start:start + rows] if arr.ndim else arr[...]
        except Exception as err:  # noqa: BLE001 - codecs raise RuntimeError, ValueError, ... on damaged bytes
            raise InputError(f"{where}: the chunk holding rows {start}-{min(start + rows, arr.shape[0]) - 1} "
                             f"does not decode ({type(err).__name__}: {err}); the file is damaged") from err


def verify_store(rb: ReplayBuffer, path: Path) -> None:
    """Check a buffer read from `path`: episode_ends is a 1-D increasing integer array ending at
    the length of every data array, and every chunk is present and decodes."""
    if "episode_ends" not in rb.meta:
        raise InputError(f"{path}/meta: no episode_ends array; not a replay buffer")
    ends_arr = rb.meta["episode_ends"]
    where = path / "meta" / "episode_ends"
    _verify_array(ends_arr, where)
    ends = ends_arr[:]
    if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer):
        raise InputError(f"{where}: expected a 1-D integer array, got shape {ends.shape} of {ends.dtype}")
    if len(ends) and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        at = 0 if ends[0] <= 0 else int(np.flatnonzero(np.diff(ends) <= 0)[0]) + 1
        raise InputError(f"{where}: episode ends must be positive and increasing; entry {at} is {int(ends[at])}"
                         + (f" after {int(ends[at - 1])}" if at else ""))
    n = int(ends[-1]) if len(ends) else 0
    for key in rb.keys():
        arr = rb.data[key]
        if arr.shape[0] != n:
            raise InputError(f"{path}/data/{key}: {arr.shape[0]} steps, but episode_ends ends at {n}")
        _verify_array(arr, path / "data" / key)


# -- sampling -----------------------------------------------------------------------------
def sequence_indices(episode_ends: np.ndarray, horizon: int, pad_before: int, pad_after: int, episode_mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Rows (buffer_start, buffer_end, sample_start, sample_end): the buffer range copied into
    positions [sample_start, sample_end) of a length-`horizon` window; the rest is edge padding.
    A window starts from `pad_before` steps before an episode to `pad_after` steps past the
    last full window, so every step is seen as the current observation."""
    rows = []
    start = 0
    for i, end in enumerate(np.asarray(episode_ends)):
        end = int(end)
        if episode_mask is None or episode_mask[i]:
            length = end - start
            for s in range(-pad_before, length - horizon + pad_after + 1):
                b0, b1 = max(s, 0) + start, min(s + horizon, length) + start
                rows.append((b0, b1, b0 - (s + start), b1 - (s + start)))
        start = end
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def window_index(row, length: int) -> np.ndarray:
    """Buffer indices of the first `length` positions of a window row, edges repeated."""
    b0, b1, s0, _ = (int(v) for v in row)
    return np.clip(b0 - s0 + np.arange(length), b0, b1 - 1)


def split_episodes(n_episodes: int, val_ratio: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Boolean train / validation masks over episodes (at least one training episode)."""
    rng = np.random.default_rng(seed)
    n_val = int(round(n_episodes * val_ratio))
    n_val = min(n_val, n_episodes - 1)
    val = np.zeros(n_episodes, dtype=bool)
    if n_val > 0:
        val[rng.choice(n_episodes, n_val, replace=False)] = True
    return ~val, val


class PolicyDataset(torch.utils.data.Dataset):
    """Windows of `horizon` steps: the first `n_obs_steps` rows of each per-frame array and
    all `horizon` actions.

    The arrays are the buffer's `keys` (what the policy's inputs read from it) and
    `frame_arrays` (inputs computed from the buffer, one row per buffer step: proprioception,
    the net force, the clock; `tacdex.policy.train.policy_dataset` gives both for a config).
    Items: action (horizon, 7+J) and (To, ...) of each array, as float32 but for an image,
    (To, 3, H, W) uint8, and a frame cache (`attach_frame_cache`), as it is."""

    def __init__(self, buffer: ReplayBuffer, horizon: int, n_obs_steps: int, n_action_steps: int,
                 episode_mask: Optional[np.ndarray] = None, keys: Iterable[str] = (),
                 frame_arrays: Optional[Mapping[str, np.ndarray]] = None):
        self.horizon, self.n_obs = horizon, n_obs_steps
        wanted = list(dict.fromkeys(["action", *keys]))
        missing = [k for k in wanted if k not in buffer.keys()]
        if missing:
            raise KeyError(f"replay buffer lacks {missing} (has {buffer.keys()})")
        self.arrays = {k: buffer[k][:] for k in wanted}  # numpy in memory
        for k, arr in (frame_arrays or {}).items():
            if k in self.arrays or len(arr) != buffer.n_steps:
                raise ValueError(f"derived input {k!r}: needs a new name and {buffer.n_steps} rows, got {len(arr)}")
            self.arrays[k] = np.asarray(arr, dtype=np.float32)
        self.frame_arrays = {k: self.arrays[k] for k in frame_arrays or {}}
        self._as_is: set = set()
        self.episode_ends = np.asarray(buffer.episode_ends)
        self.indices = sequence_indices(self.episode_ends, horizon, n_obs_steps - 1, n_action_steps - 1, episode_mask)
        if len(self.indices) == 0:
            raise ValueError(f"no training windows: episodes too short for horizon {horizon} or none selected")

    def attach_frame_cache(self, key: str, arr: np.ndarray) -> None:
        """A per-frame array (one row per buffer step) that items carry as they are, neither
        converted nor normalised: e.g. a frozen encoder's features, kept in float16."""
        if key in self.arrays or len(arr) != len(self.arrays["action"]):
            raise ValueError(f"frame cache {key!r}: needs a new name and {len(self.arrays['action'])} rows, got {len(arr)}")
        self.arrays[key] = arr
        self._as_is.add(key)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        row = self.indices[i]
        act_idx = window_index(row, self.horizon)
        obs_idx = act_idx[: self.n_obs]
        out = {}
        for k, arr in self.arrays.items():
            t = torch.from_numpy(np.ascontiguousarray(arr[act_idx if k == "action" else obs_idx]))
            out[k] = t.permute(0, 3, 1, 2).contiguous() if k == "image" else t if k in self._as_is else t.float()
        return out

    def normalizer_data(self, keys: Iterable[str]) -> dict[str, np.ndarray]:
        """What the policy's normaliser is fitted on: the actions and each of `keys` (the
        normalised inputs' arrays), every frame as float32."""
        return {k: self.arrays[k].astype(np.float32, copy=False) for k in ("action", *keys)}
