"""The LeRobot codebase v3.0 layout (what lerobot 0.4 reads and writes), from a checked
`features.ExportJob`:

    meta/info.json                               version, fps, totals, path templates, features
    meta/stats.json                              dataset statistics per feature
    meta/tasks.parquet                           task text (the pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet     one row per episode: length, where its frames
                                                 and video lie, its statistics (stats/<f>/<stat>)
    data/chunk-000/file-000.parquet              the frames of many episodes, one after another
    videos/<key>/chunk-000/file-000.mp4          the camera frames of the same episodes

Episodes are grouped into files of at most `DATA_FILE_SIZE_MB` (LeRobot's default) of frame
data; a file's video holds the same episodes as its parquet file, so episode k of a file starts
in the video at (frames before it in the file) / fps. Files go 1000 to a chunk directory.
The layout and column types were checked against a dataset written by lerobot 0.4.4's own
`LeRobotDataset.create` / `save_episode`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ...runstate import atomic_write
from .features import (CHUNK_SIZE, ExportJob, Feature, episode_columns, feature_table, histogram_stats,
                      image_histogram, parquet_schema, vector_stats, write_info)

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
STATS_PATH = "meta/stats.json"
DATA_FILE_SIZE_MB = 100  # LeRobot's defaults, recorded in info.json
VIDEO_FILE_SIZE_MB = 200
IMAGE_NAMES = ["height", "width", "channels"]


@dataclass(frozen=True)
class FileGroup:
    """Episodes stored together: data/chunk-<chunk>/file-<file>.parquet and the same videos."""
    chunk: int
    file: int
    episodes: range

    def path(self, template: str, **kw) -> str:
        return template.format(chunk_index=self.chunk, file_index=self.file, **kw)


def group_episodes(lengths: list[int], bytes_per_frame: int, limit_mb: float) -> list[FileGroup]:
    """Consecutive episodes into files of at most `limit_mb` (an episode is never split; one
    larger than the limit gets a file of its own)."""
    groups, start, size = [], 0, 0
    limit = limit_mb * 2**20
    for ep, n in enumerate(lengths):
        if ep > start and size + n * bytes_per_frame > limit:
            groups.append(range(start, ep))
            start, size = ep, 0
        size += n * bytes_per_frame
    groups.append(range(start, len(lengths)))
    return [FileGroup(i // CHUNK_SIZE, i % CHUNK_SIZE, r) for i, r in enumerate(groups)]


def _frame_bytes(features: list[Feature]) -> int:
    # uncompressed size of one frame's parquet columns: an upper bound of what lands on disk
    return sum(int(np.prod(f.shape)) * (1 if f.dtype in ("image", "bool") else 8 if f.dtype == "int64" else 4)
               for f in features)


def _tasks_table(task: str) -> pa.Table:
    # lerobot reads this with pandas.read_parquet and looks tasks up by the frame's index, so
    # the task text is the pandas index: the "pandas" schema metadata says which column it is
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={"pandas": json.dumps(pandas_meta)})
    return pa.table({"task_index": [0], "__index_level_0__": [task]}, schema=schema)


def _write_data_file(path: Path, group: FileGroup, job: ExportJob, features: list[Feature], table_features: list[Feature],
                     schema: pa.Schema, per_episode: dict[int, dict], progress) -> None:
    """One data file; each episode's statistics (and the columns kept for the dataset's) land
    in `per_episode`."""
    def write(tmp: Path) -> None:
        with pq.ParquetWriter(tmp, schema, compression="snappy") as writer:
            for ep in group.episodes:
                cols = episode_columns(features, job.buffer, job.buffer.episode_slice(ep), ep, job.fps)
                writer.write_table(feature_table(table_features, cols, schema))
                per_episode[ep] = {
                    "cols": {f.name: cols[f.name] for f in features if f.dtype not in ("image", "video")},
                    "hists": {f.name: image_histogram(cols[f.name]) for f in features if f.dtype in ("image", "video")},
                }
                progress.update(1)

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, write)


def _episode_stats(entry: dict) -> dict[str, dict]:
    stats = {name: vector_stats(v, quantiles=True) for name, v in entry["cols"].items()}
    n = len(next(iter(entry["cols"].values())))
    stats.update({name: histogram_stats(h, n, quantiles=True) for name, h in entry["hists"].items()})
    return stats


def _dataset_stats(per_episode: dict[int, dict], features: list[Feature]) -> dict[str, dict]:
    # exact over all frames: the vectors' columns joined, the images' histograms summed
    eps = [per_episode[e] for e in sorted(per_episode)]
    frames = sum(len(e["cols"]["index"]) for e in eps)
    out = {}
    for f in features:
        if f.dtype in ("image", "video"):
            out[f.name] = histogram_stats(sum(e["hists"][f.name] for e in eps), frames, quantiles=True)
        else:
            out[f.name] = vector_stats(np.concatenate([e["cols"][f.name] for e in eps]), quantiles=True)
    return out


def write_v30(partial: Path, job: ExportJob, videos: bool) -> dict:
    """Write the dataset into `partial`; returns its info.json (written last)."""
    from tqdm.auto import tqdm

    from .video import video_info, video_settings, write_video

    buffer = job.buffer
    # lerobot 0.4 names an image's axes "channels" (v2.1 exports said "channel")
    features = [replace(f, dtype="video" if videos else "image", names=IMAGE_NAMES) if f.dtype == "image" else f
                for f in job.features]
    table_features = [f for f in features if f.dtype != "video"]  # a video is not a parquet column
    video_features = [f for f in features if f.dtype == "video"]
    schema = parquet_schema(table_features, "List")
    lengths = [int(n) for n in buffer.episode_lengths]
    groups = group_episodes(lengths, _frame_bytes(table_features), DATA_FILE_SIZE_MB)

    per_episode: dict[int, dict] = {}
    with tqdm(total=len(lengths), desc="episodes", disable=not job.progress) as bar:
        for g in groups:
            _write_data_file(partial / g.path(DATA_PATH), g, job, features, table_features, schema, per_episode, bar)

    starts = np.concatenate([[0], np.cumsum(lengths)]).astype(int).tolist()  # episode -> first global frame
    rows = []
    for g in groups:
        for ep in g.episodes:
            begin = starts[ep]
            first = begin - starts[g.episodes.start]  # frames of this file before the episode
            row = {"episode_index": ep, "tasks": [job.task], "length": lengths[ep],
                   "data/chunk_index": g.chunk, "data/file_index": g.file,
                   "dataset_from_index": begin, "dataset_to_index": begin + lengths[ep]}
            for f in video_features:
                row.update({f"videos/{f.name}/chunk_index": g.chunk, f"videos/{f.name}/file_index": g.file,
                            f"videos/{f.name}/from_timestamp": first / job.fps,
                            f"videos/{f.name}/to_timestamp": (first + lengths[ep]) / job.fps})
            for name, stats in _episode_stats(per_episode[ep]).items():
                row.update({f"stats/{name}/{k}": v for k, v in stats.items()})
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            rows.append(row)

    infos = {}
    for f in video_features:
        settings = video_settings(f.shape[0], f.shape[1], job.fps)
        for g in tqdm(groups, desc=f"video {f.name}", disable=not job.progress):
            path = partial / g.path(VIDEO_PATH, video_key=f.name)
            path.parent.mkdir(parents=True, exist_ok=True)
            # a second read of the frames (the first made the statistics): no episode's images
            # are held beyond the one being encoded
            write_video(path, (buffer[f.sources[0]][buffer.episode_slice(ep)] for ep in g.episodes), settings)
        infos[f.name] = video_info(partial / groups[0].path(VIDEO_PATH, video_key=f.name))

    episodes_path = partial / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(episodes_path, lambda tmp: pq.write_table(pa.Table.from_pylist(rows), tmp))
    atomic_write(partial / TASKS_PATH, lambda tmp: pq.write_table(_tasks_table(job.task), tmp))
    stats = _dataset_stats(per_episode, features)
    atomic_write(partial / STATS_PATH, lambda tmp: tmp.write_text(json.dumps(stats, indent=4) + "\n"))

    feature_info = {}
    for f in features:
        entry = f.info()
        if f.name in infos:
            entry["info"] = infos[f.name]
        feature_info[f.name] = entry
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": job.robot_type,
        "total_episodes": len(lengths),
        "total_frames": buffer.n_steps,
        "total_tasks": 1,
        "chunks_size": CHUNK_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": job.fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if video_features else None,
        "features": feature_info,
    }
    # info.json last: a directory with it is a finished export (what --overwrite checks)
    write_info(partial / "meta" / "info.json", info)
    return info
