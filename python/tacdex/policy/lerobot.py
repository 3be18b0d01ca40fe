"""Export a demonstration replay buffer as a LeRobot dataset (codebase version "v2.1").

    from tacdex.policy.lerobot import export_lerobot
    summary = export_lerobot("demos/flip.zarr", "lerobot/flip", fps=10, task="flip the object")

One parquet file per episode under ``data/chunk-XXX/``, images stored in the parquet as PNG
(the Hugging Face ``datasets`` Image layout, no videos), and the ``meta/`` files LeRobot reads:
``info.json``, ``episodes.jsonl``, ``tasks.jsonl``, ``episodes_stats.jsonl``. Buffer keys map to
LeRobot names: ``image`` -> ``observation.image``, ``arm_pose`` + ``joints`` ->
``observation.state``, ``raw_force`` -> ``observation.tactile.raw_force`` (flattened),
``action`` -> ``action``; any other key goes along as ``observation.<key>`` (see `EXTRA_NAMES`).
The layout is described in docs/lerobot.md.
"""
from __future__ import annotations

import io
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..runstate import replace_directory
from .replay_buffer import ReplayBuffer

CODEBASE_VERSION = "v2.1"
CHUNK_SIZE = 1000
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
REQUIRED_KEYS = ("image", "joints", "raw_force", "arm_pose", "action")
# buffer keys with a LeRobot name of their own; other extra keys become observation.<key>
EXTRA_NAMES = {"reward": "next.reward", "done": "next.done", "success": "next.success"}
FRAME_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass(frozen=True)
class Feature:
    """One LeRobot feature: the info.json entry plus where its values come from."""
    name: str
    dtype: str  # LeRobot dtype: "image", "float32", "int64", "bool"
    shape: tuple[int, ...]
    names: Optional[list[str]]
    sources: tuple[str, ...] = ()  # buffer keys concatenated into it (empty: a frame column)
    source_shape: Optional[tuple[int, ...]] = None  # recorded where the values were flattened

    def info(self) -> dict:
        d = {"dtype": self.dtype, "shape": list(self.shape), "names": self.names}
        if self.source_shape is not None:
            d["info"] = {"source_shape": list(self.source_shape)}
        return d


@dataclass(frozen=True)
class ExportSummary:
    out: Path
    episodes: int
    frames: int
    chunks: int
    fps: int
    task: str
    features: dict[str, dict] = field(default_factory=dict)  # as written to meta/info.json


# -- feature layout -----------------------------------------------------------------------
def _arm_names(n: int) -> list[str]:
    # the buffer's arm pose is position then quaternion (w, x, y, z)
    return [f"arm.{a}" for a in ("x", "y", "z", "qw", "qx", "qy", "qz")] if n == 7 else [f"arm.{i}" for i in range(n)]


def _is_image(shape: tuple[int, ...], dtype: np.dtype) -> bool:
    return dtype == np.uint8 and len(shape) == 3 and shape[-1] == 3


def _value_dtype(dtype: np.dtype) -> str:
    # parquet and LeRobot's loaders handle these three well; narrower types widen losslessly
    # (float64 narrows to float32, which is what policies train on anyway)
    if dtype == np.bool_:
        return "bool"
    if np.issubdtype(dtype, np.integer):
        return "int64"
    return "float32"


def plan_features(buffer: ReplayBuffer) -> list[Feature]:
    """The LeRobot features of `buffer`, checked: raises ValueError naming what is wrong."""
    keys = buffer.keys()
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        raise ValueError(f"replay buffer lacks the keys {missing} (has {keys})")
    shapes = {k: tuple(buffer[k].shape[1:]) for k in keys}
    dtypes = {k: np.dtype(buffer[k].dtype) for k in keys}
    if not _is_image(shapes["image"], dtypes["image"]):
        raise ValueError(f"buffer key 'image' must be (H, W, 3) uint8 per step, got {shapes['image']} {dtypes['image']}")
    for k in ("joints", "arm_pose", "action"):
        if len(shapes[k]) != 1:
            raise ValueError(f"buffer key {k!r} must be a vector per step, got shape {shapes[k]}")

    h, w, _ = shapes["image"]
    state_names = _arm_names(shapes["arm_pose"][0]) + [f"hand.joint_{i:02d}" for i in range(shapes["joints"][0])]
    n_action = shapes["action"][0]
    # the buffer's action is laid out like the state (target arm pose, then hand joint targets)
    action_names = state_names if n_action == len(state_names) else [f"action_{i:02d}" for i in range(n_action)]
    force_shape = shapes["raw_force"]
    force_names = None
    if len(force_shape) == 2 and force_shape[1] == 3:
        force_names = [f"taxel_{t:03d}.{a}" for t in range(force_shape[0]) for a in "xyz"]
    features = [
        Feature("observation.image", "image", (h, w, 3), ["height", "width", "channel"], ("image",)),
        Feature("observation.state", "float32", (len(state_names),), state_names, ("arm_pose", "joints")),
        Feature("observation.tactile.raw_force", "float32", (int(np.prod(force_shape)),), force_names, ("raw_force",),
                force_shape if len(force_shape) != 1 else None),
        Feature("action", "float32", (n_action,), action_names, ("action",)),
    ]
    for k in keys:
        if k in REQUIRED_KEYS:
            continue
        if _is_image(shapes[k], dtypes[k]):
            features.append(Feature(f"observation.images.{k}", "image", shapes[k], ["height", "width", "channel"], (k,)))
            continue
        size = int(np.prod(shapes[k]))
        flat = shapes[k] if len(shapes[k]) > 1 else None
        features.append(Feature(EXTRA_NAMES.get(k, f"observation.{k}"), _value_dtype(dtypes[k]), (size,), None, (k,), flat))
    features += [Feature("timestamp", "float32", (1,), None)] + [Feature(c, "int64", (1,), None) for c in FRAME_COLUMNS[1:]]
    names = [f.name for f in features]
    clash = sorted({n for n in names if names.count(n) > 1})
    if clash:
        raise ValueError(f"buffer keys map to LeRobot feature names more than once: {clash}")
    return features


# -- encoding -----------------------------------------------------------------------------
def encode_png(image: np.ndarray) -> bytes:
    """An (H, W, 3) uint8 image as PNG bytes (lossless), with Pillow as the rest of tacdex."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8), "RGB").save(buf, format="PNG")
    return buf.getvalue()


def _hf_feature(f: Feature) -> dict:
    # the `datasets` feature description stored in each parquet file's schema metadata, so
    # `datasets.load_dataset("parquet")` (what LeRobot calls) decodes images to PIL and keeps
    # vectors fixed-length; "Sequence" rather than the newer "List" so older versions read it
    if f.dtype == "image":
        return {"_type": "Image"}
    value = {"dtype": f.dtype, "_type": "Value"}
    return value if f.shape == (1,) else {"feature": value, "length": f.shape[0], "_type": "Sequence"}


def _arrow_type(f: Feature) -> pa.DataType:
    if f.dtype == "image":  # what `datasets.Image` stores: encoded bytes, or a path to a file
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    value = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[f.dtype]
    return value if f.shape == (1,) else pa.list_(value, f.shape[0])


def _episode_columns(features: list[Feature], buffer: ReplayBuffer, sl: slice, episode: int, fps: int) -> dict[str, np.ndarray]:
    """Each feature's values for the steps in `sl`: (n, *shape) arrays, images (n, H, W, 3)."""
    n = sl.stop - sl.start
    frame = np.arange(n, dtype=np.int64)
    cols = {
        "timestamp": (frame / fps).astype(np.float32),
        "frame_index": frame,
        "episode_index": np.full(n, episode, np.int64),
        "index": sl.start + frame,
        "task_index": np.zeros(n, np.int64),
    }
    for f in features:
        if not f.sources:
            continue
        parts = [np.asarray(buffer[k][sl]) for k in f.sources]
        if f.dtype == "image":
            cols[f.name] = parts[0]
        else:
            np_dtype = {"float32": np.float32, "int64": np.int64, "bool": np.bool_}[f.dtype]
            cols[f.name] = np.concatenate([p.reshape(n, -1) for p in parts], axis=1).astype(np_dtype)
    return cols


def _write_parquet(path: Path, features: list[Feature], cols: dict[str, np.ndarray]) -> None:
    arrays = []
    for f in features:
        v = cols[f.name]
        if f.dtype == "image":
            png = pa.array([encode_png(im) for im in v], pa.binary())
            arrays.append(pa.StructArray.from_arrays([png, pa.nulls(len(v), pa.string())], names=["bytes", "path"]))
        elif f.shape == (1,):
            arrays.append(pa.array(v.reshape(-1), _arrow_type(f)))
        else:
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), f.shape[0]))
    hf = {"info": {"features": {f.name: _hf_feature(f) for f in features}}}
    schema = pa.schema([(f.name, _arrow_type(f)) for f in features], metadata={"huggingface": json.dumps(hf)})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), path)


# -- statistics ---------------------------------------------------------------------------
def image_stats(images: np.ndarray) -> dict[str, list]:
    """Per-channel min/max/mean/std of (n, H, W, 3) uint8 frames scaled to [0, 1], shaped
    (3, 1, 1) as LeRobot keeps them. Over every pixel of every frame (LeRobot samples frames),
    from a 256-bin histogram per channel: exact, and no float copy of the images."""
    hist = np.stack([np.bincount(images[..., c].ravel(), minlength=256) for c in range(3)]).astype(np.float64)
    levels = np.arange(256) / 255.0
    total = hist.sum(axis=1)
    mean = hist @ levels / total
    std = np.sqrt((hist * (levels[None, :] - mean[:, None]) ** 2).sum(axis=1) / total)
    lo = np.array([levels[np.flatnonzero(h)[0]] for h in hist])
    hi = np.array([levels[np.flatnonzero(h)[-1]] for h in hist])
    shaped = lambda a: a.reshape(3, 1, 1).tolist()  # noqa: E731
    return {"min": shaped(lo), "max": shaped(hi), "mean": shaped(mean), "std": shaped(std), "count": [len(images)]}


def vector_stats(values: np.ndarray) -> dict[str, list]:
    """Per-dimension min/max/mean/std over the frames of (n,) or (n, D) values; (n,) gives
    length-1 lists, as LeRobot writes its scalar columns."""
    v = values.reshape(len(values), -1)
    return {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0, dtype=np.float64).tolist(),
        "std": v.std(axis=0, dtype=np.float64).tolist(),
        "count": [len(v)],
    }


# -- export -------------------------------------------------------------------------------
def _write_jsonl(path: Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _clear_target(out: Path, overwrite: bool) -> None:
    if not out.exists():
        return
    if not overwrite:
        raise FileExistsError(f"{out} already exists; pass overwrite=True (--overwrite) to replace it")
    # --overwrite replaces an earlier export, never some other directory given by mistake
    if not out.is_dir() or (any(out.iterdir()) and not (out / "meta" / "info.json").is_file()):
        raise ValueError(f"{out} exists and is not a LeRobot dataset (no meta/info.json); refusing to replace it")


def export_lerobot(data: str | os.PathLike | ReplayBuffer, out: str | os.PathLike, fps: int = 10,
                   task: Optional[str] = None, robot_type: Optional[str] = None, overwrite: bool = False,
                   progress: bool = True) -> ExportSummary:
    """Write the replay buffer `data` (a zarr directory or an open buffer) to `out` as a LeRobot
    v2.1 dataset, every episode labelled with `task` (default: the buffer directory's name).

    Built in ``<out>.partial`` and renamed into place when complete, so an interrupted export
    never leaves something at `out` that looks finished. Raises FileNotFoundError (not a replay
    buffer), ValueError (missing keys, bad shapes, empty buffer, bad fps) or FileExistsError."""
    from tqdm.auto import tqdm

    if isinstance(data, ReplayBuffer):
        buffer, default_task, where = data, "tacdex demonstration", "the replay buffer"
    else:
        where = str(data)
        try:
            buffer = ReplayBuffer.open(data)
        except ValueError as err:  # data/ and meta/ folders, but not a zarr group
            raise FileNotFoundError(f"{data} is not a replay buffer (not a zarr group: {err})") from err
        default_task = Path(data).resolve().stem
    if "episode_ends" not in buffer.meta:
        raise FileNotFoundError(f"{where} is not a replay buffer: no meta/episode_ends")
    if buffer.n_episodes == 0:
        raise ValueError(f"{where} is empty (0 episodes)")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or fps <= 0:
        raise ValueError(f"fps must be a positive integer, got {fps!r}")
    fps = int(fps)
    task = default_task if task is None else task
    if not task.strip():
        raise ValueError("task must be a non-empty text")
    features = plan_features(buffer)
    n_steps = buffer.n_steps
    short = [k for k in buffer.keys() if buffer[k].shape[0] != n_steps]
    if short:
        raise ValueError(f"arrays {short} of {where} do not hold the {n_steps} steps meta/episode_ends says")

    out = Path(os.path.abspath(out))  # "." or "x/" still name a sibling for the .partial folder
    _clear_target(out, overwrite)
    partial = out.with_name(out.name + ".partial")
    if partial.exists():  # left by an export that was killed
        shutil.rmtree(partial)
    lengths = [int(n) for n in buffer.episode_lengths]
    try:
        (partial / "meta").mkdir(parents=True)
        stats_rows = []
        for ep in tqdm(range(len(lengths)), desc="episodes", disable=not progress):
            sl = buffer.episode_slice(ep)
            cols = _episode_columns(features, buffer, sl, ep, fps)
            _write_parquet(partial / DATA_PATH.format(episode_chunk=ep // CHUNK_SIZE, episode_index=ep), features, cols)
            stats = {f.name: image_stats(cols[f.name]) if f.dtype == "image" else vector_stats(cols[f.name]) for f in features}
            stats_rows.append({"episode_index": ep, "stats": stats})
        n_chunks = math.ceil(len(lengths) / CHUNK_SIZE)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": len(lengths),
            "total_frames": n_steps,
            "total_tasks": 1,
            "total_videos": 0,
            "total_chunks": n_chunks,
            "chunks_size": CHUNK_SIZE,
            "fps": fps,
            "splits": {"train": f"0:{len(lengths)}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": {f.name: f.info() for f in features},
        }
        _write_jsonl(partial / "meta" / "tasks.jsonl", [{"task_index": 0, "task": task}])
        _write_jsonl(partial / "meta" / "episodes.jsonl",
                     [{"episode_index": i, "tasks": [task], "length": n} for i, n in enumerate(lengths)])
        _write_jsonl(partial / "meta" / "episodes_stats.jsonl", stats_rows)
        # info.json last: a directory with it is a finished export (what --overwrite checks)
        (partial / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise

    replace_directory(partial, out)
    return ExportSummary(out=out, episodes=len(lengths), frames=n_steps, chunks=n_chunks, fps=fps, task=task,
                         features=info["features"])
