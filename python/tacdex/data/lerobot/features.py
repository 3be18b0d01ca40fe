"""What both LeRobot layouts (`v30`, `v21`) share: the features a replay buffer maps to, their
columns as parquet tables (images as PNG), the statistics LeRobot keeps, and the checked export
request (`ExportJob`) that `export.export_lerobot` hands the layout writers.

Buffer keys map to LeRobot names: ``image`` -> ``observation.image``, ``arm_pose`` + ``joints``
-> ``observation.state``, ``raw_force`` -> ``observation.tactile.raw_force`` (flattened),
``action`` -> ``action``; any other key goes along as ``observation.<key>`` (see `EXTRA_NAMES`),
except the simulator's privileged state, which only ``include_privileged=True`` exports.
The layouts are described in docs/lerobot.md.
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import pyarrow as pa

from ...runstate import atomic_write_text
from ..replay_buffer import PRIVILEGED_KEY, ReplayBuffer

CHUNK_SIZE = 1000  # files per chunk directory (v3.0), episodes per chunk directory (v2.1)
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


def plan_features(buffer: ReplayBuffer, include_privileged: bool = False) -> list[Feature]:
    """The LeRobot features of `buffer`, checked: raises ValueError naming what is wrong. The
    privileged state (simulator state a policy is not given on the robot) is left out unless
    `include_privileged`."""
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
        if k in REQUIRED_KEYS or (k == PRIVILEGED_KEY and not include_privileged):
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


def _hf_feature(f: Feature, list_type: str) -> dict:
    # the `datasets` feature description stored in each parquet file's schema metadata, so
    # `datasets.load_dataset("parquet")` (what LeRobot calls) decodes images to PIL and keeps
    # vectors fixed-length. v2.1 says "Sequence", which older `datasets` read; v3.0 "List", as
    # lerobot 0.4 writes it with datasets 4
    if f.dtype == "image":
        return {"_type": "Image"}
    value = {"dtype": f.dtype, "_type": "Value"}
    return value if f.shape == (1,) else {"feature": value, "length": f.shape[0], "_type": list_type}


def _arrow_type(f: Feature) -> pa.DataType:
    if f.dtype == "image":  # what `datasets.Image` stores: encoded bytes, or a path to a file
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    value = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[f.dtype]
    return value if f.shape == (1,) else pa.list_(value, f.shape[0])


def episode_columns(features: list[Feature], buffer: ReplayBuffer, sl: slice, episode: int, fps: int) -> dict[str, np.ndarray]:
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
        if f.dtype in ("image", "video"):
            cols[f.name] = parts[0]
        else:
            np_dtype = {"float32": np.float32, "int64": np.int64, "bool": np.bool_}[f.dtype]
            cols[f.name] = np.concatenate([p.reshape(n, -1) for p in parts], axis=1).astype(np_dtype)
    return cols


def parquet_schema(features: list[Feature], list_type: str = "Sequence") -> pa.Schema:
    """The frames' parquet schema, with the `datasets` features in its metadata."""
    hf = {"info": {"features": {f.name: _hf_feature(f, list_type) for f in features}}}
    return pa.schema([(f.name, _arrow_type(f)) for f in features], metadata={"huggingface": json.dumps(hf)})


def feature_table(features: list[Feature], cols: dict[str, np.ndarray], schema: pa.Schema) -> pa.Table:
    """The columns of `episode_columns` as a table of `schema`, images encoded as PNG."""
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
    return pa.Table.from_arrays(arrays, schema=schema)


# -- statistics ---------------------------------------------------------------------------
#: the quantiles LeRobot 0.4 keeps beside min/max/mean/std (q01 ... q99; v3.0 only)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def quantile_key(q: float) -> str:
    return f"q{round(q * 100):02d}"


def image_histogram(images: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each channel's byte values over (n, H, W, 3) uint8 frames: what the
    image statistics are computed from, and what sums over episodes for the dataset's."""
    return np.stack([np.bincount(images[..., c].ravel(), minlength=256) for c in range(3)]).astype(np.int64)


def histogram_stats(hist: np.ndarray, frames: int, quantiles: bool = False) -> dict[str, list]:
    """Per-channel min/max/mean/std (and quantiles) of the pixels counted in `hist`, scaled to
    [0, 1] and shaped (3, 1, 1) as LeRobot keeps them; `count` is the number of frames."""
    hist = hist.astype(np.float64)
    levels = np.arange(256) / 255.0
    total = hist.sum(axis=1)
    mean = hist @ levels / total
    std = np.sqrt((hist * (levels[None, :] - mean[:, None]) ** 2).sum(axis=1) / total)
    lo = np.array([levels[np.flatnonzero(h)[0]] for h in hist])
    hi = np.array([levels[np.flatnonzero(h)[-1]] for h in hist])
    shaped = lambda a: np.asarray(a).reshape(3, 1, 1).tolist()  # noqa: E731
    out = {"min": shaped(lo), "max": shaped(hi), "mean": shaped(mean), "std": shaped(std), "count": [int(frames)]}
    if quantiles:
        cum = np.cumsum(hist, axis=1)
        for q in QUANTILES:  # the lowest level with at least a fraction q of the pixels at or below it
            out[quantile_key(q)] = shaped([levels[np.searchsorted(c, q * c[-1])] for c in cum])
    return out


def image_stats(images: np.ndarray, quantiles: bool = False) -> dict[str, list]:
    """Image statistics over every pixel of every frame (LeRobot samples frames), from a
    256-bin histogram per channel: exact, and no float copy of the images."""
    return histogram_stats(image_histogram(images), len(images), quantiles)


def vector_stats(values: np.ndarray, quantiles: bool = False) -> dict[str, list]:
    """Per-dimension min/max/mean/std (and quantiles) over the frames of (n,) or (n, D)
    values; (n,) gives length-1 lists, as LeRobot writes its scalar columns."""
    v = values.reshape(len(values), -1)
    out = {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0, dtype=np.float64).tolist(),
        "std": v.std(axis=0, dtype=np.float64).tolist(),
        "count": [len(v)],
    }
    if quantiles:
        qs = np.quantile(v.astype(np.float64), QUANTILES, axis=0)
        out.update({quantile_key(q): row.tolist() for q, row in zip(QUANTILES, qs)})
    return out


# -- the export request -------------------------------------------------------------------
def write_info(path: Path, info: dict) -> None:
    atomic_write_text(json.dumps(info, indent=4) + "\n", path)


@dataclass(frozen=True)
class ExportJob:
    """A checked export request: what the format writers are handed."""
    buffer: ReplayBuffer
    features: list[Feature]
    fps: int
    task: str
    robot_type: Optional[str]
    progress: bool
