"""What `tacdex view` shows, read from a log: the aligned episode (`tacdex.io.read_episode`),
the action names, and a policy rollout's predicted action chunks. Needs no rerun.

A LOG is one tacdex MCAP file (`tacdex-log record`, a sim play or demo episode, a bench
rollout trace) or a directory of them (`tacdex sim play --out DIR`: episode N of its
`episode_XXXX.mcap` files, in name order).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError, MissingInputError

#: A rollout's predicted action chunks: tacdex.Action messages whose `values` are the chunk
#: row-major (steps x action dim), named "<step>/<action name>".
ACTION_CHUNK_TOPIC = "/action_chunk"


@dataclass
class ViewSource:
    path: Path
    episode: "object"  # tacdex.io.Episode
    action_names: list[str] = field(default_factory=list)
    # (frame index, chunk (steps, action dim)) of every predicted chunk, in time order
    chunks: list[tuple[int, np.ndarray]] = field(default_factory=list)
    # A live stream comes in pieces (tacdex.view.live): the `frame` number of this piece's
    # first row and the number of its first chunk; `live` lets chunks reach past its end.
    first_frame: int = 0
    first_chunk: int = 0
    live: bool = False

    @property
    def kind(self) -> str:
        """Where the log came from, as its metadata says (the writer's `source`)."""
        meta = self.episode.metadata
        if "tacdex.recording" in meta:
            return "tacdex-log record"
        return meta.get("episode", {}).get("source", "log")


def resolve_log(path: str | Path, episode: Optional[int] = None) -> Path:
    """The MCAP file a LOG argument names (a file, or episode N of a directory of them)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise InputError(f"{path}: no .mcap logs in this directory (`tacdex sim play --out DIR` writes episode_XXXX.mcap)")
        i = 0 if episode is None else int(episode)
        if not 0 <= i < len(files):
            raise InputError(f"--episode {i}: {path} has {len(files)} logs (0..{len(files) - 1})")
        return files[i]
    if not path.exists():
        raise MissingInputError(f"no such log file: {path}")
    if episode not in (None, 0):
        raise InputError(f"--episode {episode}: {path} is one log; --episode picks a log of a directory")
    return path


def load_source(path: str | Path, hand=None, episode: Optional[int] = None) -> ViewSource:
    """Read a LOG for viewing. `hand`: as `read_episode`'s; the viewer passes the Hand it draws,
    so that every sensor of the hand has its block of `forces`, logged or not."""
    from ..io import read_episode, read_messages

    file = resolve_log(path, episode)
    ep = read_episode(file, hand=hand)
    names: list[str] = []
    chunks: list[tuple[int, np.ndarray]] = []
    for topic, _schema, t, msg in read_messages(file, topics=["/action", ACTION_CHUNK_TOPIC]):
        if topic == "/action":
            if not names:
                names = [str(n) for n in msg.get("names") or []]
            continue
        chunks.append((_frame_of(ep.timestamps, t), decode_chunk(msg, ep.actions.shape[1], file)))
    names = action_names(names, ep.actions.shape[1])
    chunks.sort(key=lambda c: c[0])
    return ViewSource(path=file, episode=ep, action_names=names, chunks=chunks)


class ChunkTap:
    """Takes the place of `policy.predict_chunk` (which a chunking policy's `act` calls when
    its queue runs out) and keeps the chunk each call returns, for a rollout's log; a policy
    without `predict_chunk` is left alone and never has a chunk."""

    def __init__(self, policy):
        self.predict = getattr(policy, "predict_chunk", None)
        self.chunk: Optional[np.ndarray] = None
        if self.predict is not None:
            policy.predict_chunk = self

    def __call__(self, *args, **kwargs):
        chunk = self.predict(*args, **kwargs)
        self.chunk = np.asarray(chunk, dtype=np.float64)
        return chunk

    def take(self) -> Optional[np.ndarray]:
        """The chunk sampled since the last take, if any."""
        chunk, self.chunk = self.chunk, None
        return chunk


def action_names(logged: list[str], width: int) -> list[str]:
    """The names the log gives its actions, or a0, a1, ... where they do not fit its width."""
    return list(logged) if len(logged) == width or not width else [f"a{i}" for i in range(width)]


def chunk_names(action_names: list[str], steps: int) -> list[str]:
    """The names of a chunk message's values: "<step>/<action name>", row-major."""
    return [f"{k}/{a}" for k in range(steps) for a in action_names]


def decode_chunk(msg: dict, action_width: int, log) -> np.ndarray:
    """An /action_chunk message as (steps, action dim); its width from its names (see
    `chunk_names`), else the log's action width."""
    values = np.asarray(msg["values"], dtype=np.float64)
    width = sum(str(n).startswith("0/") for n in msg.get("names") or []) or action_width
    if width == 0 or values.size % width:
        raise InputError(f"{log}: an {ACTION_CHUNK_TOPIC} message has {values.size} values, "
                         f"not a whole number of {width}-wide actions")
    return values.reshape(-1, width)


def _frame_of(timestamps: np.ndarray, t: int) -> int:
    """The timeline frame at or just before log time t (the first frame before the log's)."""
    return int(max(np.searchsorted(timestamps, t, side="right") - 1, 0))
