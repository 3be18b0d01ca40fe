"""Export demonstrations as a LeRobot dataset: codebase version "v3.0" (what the lerobot
release on PyPI reads, 0.4 on) by default, or "v2.1" (lerobot 0.3.x). The input is what
`tacdex train --data` reads (`tacdex.data.logs.open_data`): a zarr replay buffer, or a directory
of MCAP episodes (`tacdex sim demos`, `tacdex collect`).

    from tacdex.data.lerobot.export import export_lerobot
    summary = export_lerobot("demos/flip.zarr", "lerobot/flip", fps=10, task="flip the object")
    summary = export_lerobot("data/demos/sort", "lerobot/sort21", format="v2.1")

v3.0 stores the episodes together (``data/chunk-000/file-000.parquet``, camera frames as MP4
under ``videos/<key>/``, ``meta/episodes/``, ``meta/tasks.parquet``, ``meta/stats.json``; written
by `v30`); v2.1 one parquet file per episode with the images inside as PNG (`v21`). This module
checks the request, loads the data, and builds the dataset beside `out` before it replaces it;
`features` holds the feature layout and statistics both share, `importer` reads a v3.0 dataset
back into a replay buffer.
"""
from __future__ import annotations

import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ...runstate import replace_directory
from ..logs import open_data
from ..replay_buffer import PRIVILEGED_KEY, ReplayBuffer
from .features import ExportJob, plan_features
from .v21 import write_v21
from .v30 import write_v30
from .video import check_frame_size

FORMATS = ("v3.0", "v2.1")  # the first is the default


@dataclass(frozen=True)
class ExportSummary:
    out: Path
    episodes: int
    frames: int
    chunks: int
    fps: int
    task: str
    features: dict[str, dict] = field(default_factory=dict)  # as written to meta/info.json
    format: str = FORMATS[0]  # LeRobot codebase version
    videos: int = 0  # video files written
    privileged_left_out: bool = False  # the data held privileged state and it was not exported


def _clear_target(out: Path, overwrite: bool) -> None:
    if not out.exists():
        return
    if not overwrite:
        raise FileExistsError(f"{out} already exists; pass overwrite=True (--overwrite) to replace it")
    # --overwrite replaces an earlier export, never some other directory given by mistake
    if not out.is_dir() or (any(out.iterdir()) and not (out / "meta" / "info.json").is_file()):
        raise ValueError(f"{out} exists and is not a LeRobot dataset (no meta/info.json); refusing to replace it")


def _open_buffer(data: str | os.PathLike | ReplayBuffer, progress: bool) -> tuple[ReplayBuffer, str, str]:
    """(buffer, default task, how to name it in errors)."""
    if isinstance(data, ReplayBuffer):
        buffer, default_task, where = data, "tacdex demonstration", "the replay buffer"
    else:
        where = str(data)
        # the loader of `tacdex train --data`, so that whatever trains also exports; a zarr
        # buffer stays on disk, as the export reads each step once
        buffer = open_data(data, progress=progress, in_memory=False)
        default_task = Path(data).resolve().stem
    if "episode_ends" not in buffer.meta:
        raise FileNotFoundError(f"{where} is not a replay buffer: no meta/episode_ends")
    if buffer.n_episodes == 0:
        raise ValueError(f"{where} is empty (0 episodes)")
    short = [k for k in buffer.keys() if buffer[k].shape[0] != buffer.n_steps]
    if short:
        raise ValueError(f"arrays {short} of {where} do not hold the {buffer.n_steps} steps meta/episode_ends says")
    return buffer, default_task, where


def export_lerobot(data: str | os.PathLike | ReplayBuffer, out: str | os.PathLike, fps: int = 10,
                   task: Optional[str] = None, robot_type: Optional[str] = None, overwrite: bool = False,
                   progress: bool = True, format: str = FORMATS[0], videos: Optional[bool] = None,
                   include_privileged: bool = False) -> ExportSummary:
    """Write the demonstrations `data` (what `tacdex train --data` reads: a zarr replay buffer,
    a directory of MCAP episodes or one .mcap file; or an open buffer) to `out` as a LeRobot
    dataset of codebase version `format` ("v3.0" or "v2.1"), every episode labelled with `task`
    (default: the directory's name). `videos` (v3.0 only; default on) stores the camera
    frames as MP4, as LeRobot records them; off, they go into the parquet as PNG.
    `include_privileged` adds the simulator's privileged state as ``observation.privileged``,
    with a warning: it is what a policy should find by touch (on `sort`, the heavy block), so a
    policy trained on it learns from an input the robot does not have.

    Built in ``<out>.partial`` and renamed into place when complete, so an interrupted export
    never leaves something at `out` that looks finished. Raises FileNotFoundError (neither a
    replay buffer nor MCAP episodes), ValueError (missing keys, bad shapes, empty buffer, bad
    fps or format) or FileExistsError."""
    if format not in FORMATS:
        raise ValueError(f"format {format!r}: LeRobot codebase versions written are {list(FORMATS)}")
    if videos is None:
        videos = format == "v3.0"
    if videos and format != "v3.0":
        raise ValueError("videos are written for format v3.0 only; the v2.1 export stores the frames as PNG")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or fps <= 0:
        raise ValueError(f"fps must be a positive integer, got {fps!r}")
    if task is not None and not task.strip():
        raise ValueError("task must be a non-empty text")
    out = Path(os.path.abspath(out))  # "." or "x/" still name a sibling for the .partial folder
    # before the data load: decoding a directory of MCAP episodes takes a while
    _clear_target(out, overwrite)
    buffer, default_task, where = _open_buffer(data, progress)
    task = default_task if task is None else task
    features = plan_features(buffer, include_privileged)
    has_privileged = PRIVILEGED_KEY in buffer.keys()
    if include_privileged and has_privileged:
        warnings.warn(f"{where}: exporting the simulator's privileged state as observation.{PRIVILEGED_KEY} "
                      "(hidden state a policy should find by touch; a policy trained on it reads what the robot "
                      "does not have)", UserWarning, stacklevel=2)
    if videos:
        for f in features:
            if f.dtype == "image":
                check_frame_size(f.shape[0], f.shape[1], f"{f.name} ({', '.join(f.sources)})")
    job = ExportJob(buffer, features, int(fps), task, robot_type, progress)

    partial = out.with_name(out.name + ".partial")
    if partial.exists():  # left by an export that was killed
        shutil.rmtree(partial)
    try:
        (partial / "meta").mkdir(parents=True)
        if format == "v3.0":
            info = write_v30(partial, job, videos)
        else:
            info = write_v21(partial, job)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise

    replace_directory(partial, out)
    chunks = info.get("total_chunks") or len({p.parent for p in (out / "data").glob("chunk-*/*.parquet")})
    return ExportSummary(out=out, episodes=info["total_episodes"], frames=info["total_frames"], chunks=chunks,
                         fps=job.fps, task=task, features=info["features"], format=format,
                         videos=len(list((out / "videos").rglob("*.mp4"))) if videos else 0,
                         privileged_left_out=has_privileged and not include_privileged)
