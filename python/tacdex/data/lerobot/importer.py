"""Read a LeRobot dataset (codebase v3.0) back into a tacdex replay buffer, for `tacdex train`:

    from tacdex.data.lerobot.importer import import_lerobot
    buffer, summary = import_lerobot("lerobot/flip", "demos/flip.zarr")
    tacdex import-lerobot --data lerobot/flip --out demos/flip.zarr && tacdex train --data demos/flip.zarr ...

The reverse of the names in `features`: ``observation.image`` -> ``image`` (from the MP4 or
the parquet's PNG), ``observation.state`` -> ``arm_pose`` + ``joints`` (split by the names
``arm.*`` / ``hand.*``, or the first 7 values where there are no names),
``observation.tactile.raw_force`` -> ``raw_force`` (shaped by ``info.source_shape``, else
(T, 3)), ``action``, ``next.reward/done/success`` -> ``reward/done/success``,
``observation.images.<k>`` and ``observation.<k>`` -> ``<k>``. Any dataset with these fields
loads, whether tacdex wrote it or not; the frame columns (index, timestamp, ...) are dropped.
"""
from __future__ import annotations

import io
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ...runstate import replace_directory
from ..replay_buffer import POLICY_KEYS, ReplayBuffer
from .features import EXTRA_NAMES, FRAME_COLUMNS

ARM_DIMS = 7  # position + quaternion, where the state's names do not say
BUFFER_NAMES = {"observation.image": "image", "observation.tactile.raw_force": "raw_force", "action": "action",
                **{v: k for k, v in EXTRA_NAMES.items()}}


@dataclass(frozen=True)
class ImportSummary:
    source: Path
    out: Optional[Path]  # None: the buffer is in memory
    episodes: int
    frames: int
    fps: int
    keys: list[str]  # replay buffer keys written
    tasks: list[str]


@dataclass(frozen=True)
class FieldMap:
    """Where one LeRobot feature goes in the buffer."""
    feature: str
    dtype: str
    keys: tuple[str, ...]  # one key, or (arm_pose, joints) for the state
    sizes: tuple[int, ...] = ()  # how many values each key takes (the state's split)
    shape: Optional[tuple[int, ...]] = None  # per-step shape to restore


def _buffer_key(name: str) -> Optional[str]:
    if name in BUFFER_NAMES:
        return BUFFER_NAMES[name]
    for prefix in ("observation.images.", "observation."):
        if name.startswith(prefix):
            return name[len(prefix):].replace(".", "_")
    return None


def _state_split(ft: dict) -> tuple[int, int]:
    n = int(ft["shape"][0])
    names = ft.get("names")
    if isinstance(names, list) and len(names) == n and any(str(x).startswith("arm.") for x in names):
        arm = sum(1 for x in names if str(x).startswith("arm."))
        if names[:arm] != [x for x in names if str(x).startswith("arm.")]:
            raise ValueError("observation.state names the arm values after some hand values; expected arm.* first")
        return arm, n - arm
    if n <= ARM_DIMS:
        raise ValueError(f"observation.state has {n} values: too few for a {ARM_DIMS}-value arm pose and the hand joints")
    return ARM_DIMS, n - ARM_DIMS


def plan_fields(features: dict[str, dict]) -> list[FieldMap]:
    """The buffer keys of a dataset's features; raises ValueError if one the policy reads is missing."""
    fields = []
    for name, ft in features.items():
        if name in FRAME_COLUMNS:
            continue
        if name == "observation.state":
            arm, hand = _state_split(ft)
            fields.append(FieldMap(name, ft["dtype"], ("arm_pose", "joints"), (arm, hand)))
            continue
        key = _buffer_key(name)
        if key is None:  # e.g. a "next.*" field tacdex has no name for
            continue
        shape = (ft.get("info") or {}).get("source_shape")
        if name == "observation.tactile.raw_force" and shape is None:
            shape = [-1, 3]  # taxels x force axes, as every tactile array in tacdex
        fields.append(FieldMap(name, ft["dtype"], (key,), (), tuple(shape) if shape else None))
    keys = {k for f in fields for k in f.keys}
    missing = [k for k in POLICY_KEYS if k not in keys]
    if missing:
        raise ValueError(f"the dataset has no field for the buffer keys {missing} (features: {sorted(features)}); "
                         "expected observation.image, observation.state, observation.tactile.raw_force and action")
    return fields


def _column_values(col: pa.ChunkedArray, dtype: str) -> np.ndarray:
    """(n,) or (n, D) values of a parquet column, in the feature's dtype (not via Python lists,
    which would widen float32 to float64)."""
    col = col.combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        values = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1)
    else:
        values = col.to_numpy(zero_copy_only=False)
    return values.astype({"float32": np.float32, "float64": np.float64, "int64": np.int64, "bool": np.bool_}.get(dtype, values.dtype))


def _decode_png(cell: dict) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"))


class _VideoCursor:
    """Frames of one video key, read forward; reopens a file only when an episode lies in
    another file or before the last frame read."""

    def __init__(self, root: Path, template: str, key: str, fps: int):
        self.root, self.template, self.key, self.fps = root, template, key, fps
        self.path: Optional[Path] = None
        self.frames: Optional[Iterator] = None
        self.next_index = 0

    def take(self, chunk: int, file: int, from_s: float, n: int) -> np.ndarray:
        from .video import read_frames

        path = self.root / self.template.format(video_key=self.key, chunk_index=chunk, file_index=file)
        start = round(from_s * self.fps)
        if path != self.path or start < self.next_index:
            if not path.is_file():
                raise FileNotFoundError(f"video {path} of {self.key} is missing")
            self.path, self.frames, self.next_index = path, read_frames(path), 0
        out = []
        for t, frame in self.frames:
            index = round(t * self.fps)
            self.next_index = index + 1
            if index < start:
                continue
            out.append(frame)
            if len(out) == n:
                return np.stack(out)
        raise ValueError(f"{path} ends after {len(out)} of the {n} frames from {from_s:.3f} s")


def _episode_rows(root: Path) -> list[dict]:
    paths = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not paths:
        raise FileNotFoundError(f"{root} has no meta/episodes/*/*.parquet")
    rows = []
    for p in paths:
        cols = [c for c in pq.read_schema(p).names if not c.startswith("stats/")]
        rows += pq.read_table(p, columns=cols).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def read_info(root: str | os.PathLike) -> dict:
    root = Path(root)
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    info = json.loads(path.read_text())
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3."):
        raise ValueError(f"{root} is a LeRobot {version} dataset; this reads v3.0 (re-export it with "
                         "`tacdex export-lerobot`, or convert it with lerobot's convert_dataset_v21_to_v30)")
    return info


def iter_episodes(root: str | os.PathLike) -> Iterator[dict[str, np.ndarray]]:
    """Each episode of the v3.0 dataset at `root` as replay buffer arrays, in episode order."""
    root = Path(root)
    info = read_info(root)
    fields = plan_fields(info["features"])
    fps = int(info["fps"])
    columns = [f.feature for f in fields if f.dtype != "video"] + ["episode_index"]
    videos = {f.feature: _VideoCursor(root, info["video_path"], f.feature, fps) for f in fields if f.dtype == "video"}
    table_path, table = None, None
    for row in _episode_rows(root):
        path = root / info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        if path != table_path:
            table_path, table = path, pq.read_table(path, columns=columns)
            episode_of = table.column("episode_index").to_numpy()
        rows = np.flatnonzero(episode_of == row["episode_index"])
        n = int(row["length"])
        if len(rows) != n:
            raise ValueError(f"{path} holds {len(rows)} frames of episode {row['episode_index']}; meta/episodes says {n}")
        ep: dict[str, np.ndarray] = {}
        for f in fields:
            if f.dtype == "video":
                v = f"videos/{f.feature}/"
                values = videos[f.feature].take(row[v + "chunk_index"], row[v + "file_index"], row[v + "from_timestamp"], n)
            elif f.dtype == "image":
                values = np.stack([_decode_png(c) for c in table.column(f.feature).take(rows).to_pylist()])
            else:
                values = _column_values(table.column(f.feature).take(rows), f.dtype)
            if len(f.keys) == 2:  # the state: arm pose, then hand joints
                ep[f.keys[0]], ep[f.keys[1]] = values[:, : f.sizes[0]], values[:, f.sizes[0]:]
            else:
                ep[f.keys[0]] = values.reshape((n, *f.shape)) if f.shape else values
        yield ep


def import_lerobot(data: str | os.PathLike, out: Optional[str | os.PathLike] = None, overwrite: bool = False,
                   progress: bool = True) -> tuple[ReplayBuffer, ImportSummary]:
    """Read the LeRobot v3.0 dataset `data` into a replay buffer: a zarr directory at `out`
    (built in ``<out>.partial``, renamed when complete), or in memory without `out`."""
    from tqdm.auto import tqdm

    data = Path(data)
    info = read_info(data)
    tasks = []
    if (data / "meta" / "tasks.parquet").is_file():
        t = pq.read_table(data / "meta" / "tasks.parquet")
        text = "__index_level_0__" if "__index_level_0__" in t.column_names else "task"
        tasks = [str(x) for x in t.column(text).to_pylist()] if text in t.column_names else []
    target = None
    if out is not None:
        target = Path(os.path.abspath(out))
        if target.exists():
            if not overwrite:
                raise FileExistsError(f"{target} already exists; pass overwrite=True (--overwrite) to replace it")
            if not (target / "meta" / "episode_ends").exists() and not (target / ".zgroup").exists():
                raise ValueError(f"{target} exists and is not a replay buffer; refusing to replace it")
        partial = target.with_name(target.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)  # left by an import that was killed
        buffer = ReplayBuffer.create(partial)
    else:
        buffer = ReplayBuffer.create()
    try:
        for ep in tqdm(iter_episodes(data), total=info.get("total_episodes"), desc="episodes", disable=not progress):
            buffer.add_episode(ep)
    except BaseException:
        if target is not None:
            shutil.rmtree(partial, ignore_errors=True)
        raise
    if target is not None:
        replace_directory(partial, target)
        buffer = ReplayBuffer.open(target)
    summary = ImportSummary(source=data, out=target, episodes=buffer.n_episodes, frames=buffer.n_steps,
                            fps=int(info["fps"]), keys=buffer.keys(), tasks=tasks)
    return buffer, summary
