"""The LeRobot codebase v2.1 layout (what lerobot 0.3.x reads), from a checked
`features.ExportJob`: one parquet file per episode (``data/chunk-000/episode_000000.parquet``)
with the images inside as PNG, and per-episode statistics in ``meta/episodes_stats.jsonl``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ...runstate import atomic_write, atomic_write_text
from .features import (CHUNK_SIZE, ExportJob, Feature, episode_columns, feature_table, image_stats, parquet_schema,
                       vector_stats, write_info)

V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"


def _write_parquet(path: Path, features: list[Feature], cols: dict[str, np.ndarray]) -> None:
    table = feature_table(features, cols, parquet_schema(features))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def _write_jsonl(path: Path, rows: list[dict]) -> None:
    atomic_write_text("".join(json.dumps(r) + "\n" for r in rows), path)


def write_v21(partial: Path, job: ExportJob) -> dict:
    """The v2.1 layout in `partial`: one parquet file per episode, per-episode stats."""
    from tqdm.auto import tqdm

    buffer, features, fps = job.buffer, job.features, job.fps
    lengths = [int(n) for n in buffer.episode_lengths]
    stats_rows = []
    for ep in tqdm(range(len(lengths)), desc="episodes", disable=not job.progress):
        sl = buffer.episode_slice(ep)
        cols = episode_columns(features, buffer, sl, ep, fps)
        _write_parquet(partial / V21_DATA_PATH.format(episode_chunk=ep // CHUNK_SIZE, episode_index=ep), features, cols)
        stats = {f.name: image_stats(cols[f.name]) if f.dtype == "image" else vector_stats(cols[f.name]) for f in features}
        stats_rows.append({"episode_index": ep, "stats": stats})
    info = {
        "codebase_version": "v2.1",
        "robot_type": job.robot_type,
        "total_episodes": len(lengths),
        "total_frames": buffer.n_steps,
        "total_tasks": 1,
        "total_videos": 0,
        "total_chunks": math.ceil(len(lengths) / CHUNK_SIZE),
        "chunks_size": CHUNK_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": V21_DATA_PATH,
        "video_path": None,
        "features": {f.name: f.info() for f in features},
    }
    _write_jsonl(partial / "meta" / "tasks.jsonl", [{"task_index": 0, "task": job.task}])
    _write_jsonl(partial / "meta" / "episodes.jsonl",
                 [{"episode_index": i, "tasks": [job.task], "length": n} for i, n in enumerate(lengths)])
    _write_jsonl(partial / "meta" / "episodes_stats.jsonl", stats_rows)
    # info.json last: a directory with it is a finished export (what --overwrite checks)
    write_info(partial / "meta" / "info.json", info)
    return info
