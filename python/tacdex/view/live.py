"""Live viewing: a capture in the rerun viewer while it runs (`--view` on `tacdex-log record`,
`tacdex deploy`, `tacdex teleop`, `tacdex sim play` / `sim demos`), with the entities and
layout of `tacdex view` (the same `recording.log_frames`, fed a few frames at a time).

Two ways in:

- `LiveView.add(piece)`: a piece of a stream (a `ViewSource` of a few aligned frames). The
  `frame` timeline counts on across pieces (and across the files of one command).
- `follow_log(...)` / `LogFollower`: read the MCAP log(s) a command is writing as they grow,
  align what has arrived (`tacdex.io.Streams`, `read_episode`'s rule) and add it. It runs in a
  child process (`follow_in_background`), niced, so the writer's threads keep their timing
  and nothing the writer acknowledged is touched: it only reads the file. The view lags the
  writer by its chunk period (`--chunk-ms`, 500 ms by default: a chunk is read once closed).

One grammar for every command: `--view` opens a viewer (it needs a display; without one the
stream is written beside the command's log as LOG.rrd, and a note says so), `--view OUT.rrd`
writes the stream to OUT.rrd (read while it grows, or `rerun OUT.rrd` afterwards). A viewer
that cannot start (no viewer binary, a display it cannot open) is a one-line error: the
stream goes to LOG.rrd instead, and the command exits non-zero once its capture is done.

The normal-force colour map tops out at the largest force seen so far (or
`ViewConfig.normal_max`), so early frames keep the colours they were drawn with.
"""
from __future__ import annotations

import argparse
import io as _io
import json
import os
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from .source import ACTION_CHUNK_TOPIC, ViewSource, action_names, decode_chunk

VIEW_HELP = ("show the stream live in the rerun viewer as `tacdex view` lays it out; --view OUT.rrd writes it to "
             "OUT.rrd instead (where there is no display; bare --view then writes LOG.rrd beside the log)")


def add_view_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--view", nargs="?", const="", default=None, metavar="OUT.rrd", help=VIEW_HELP)


def beside_rrd(beside: Optional[Path]) -> Optional[Path]:
    """LOG.rrd beside the command's log (None: the command writes no log): where a bare
    `--view` writes the stream when no viewer can show it."""
    return None if beside is None else Path(beside).with_suffix(".rrd")


def view_target(view: str, beside: Optional[Path]) -> Optional[Path]:
    """Where a `--view [OUT.rrd]` goes: an .rrd path, or None for a viewer window."""
    from .recording import has_display

    if view:
        if Path(view).suffix != ".rrd":
            raise InputError(f"--view {view}: give an .rrd file to write (or bare --view for a viewer window)")
        return Path(view)
    if has_display():
        return None
    out = beside_rrd(beside)
    if out is None:
        raise InputError("--view: no display (DISPLAY / WAYLAND_DISPLAY unset): give --view OUT.rrd to write the stream")
    print(f"--view: no display (DISPLAY / WAYLAND_DISPLAY unset): writing the live stream to {out} "
          f"(open it with: rerun {out})", file=sys.stderr)
    return out


class LiveView:
    """A live rerun recording of one command's stream, to a viewer (`target` None) or an
    .rrd file (written as it comes, like the log it shows: a kill leaves what had arrived).
    `fallback`: the .rrd to write instead when the viewer cannot start (None: an OSError);
    `failed` then says so."""

    def __init__(self, hand, target: Optional[Path], name: str, cfg=None, fallback: Optional[Path] = None):
        import rerun as rr

        from ..tactile import as_hand
        from .recording import APP_ID
        from .scene import ViewConfig

        self.hand = as_hand(hand)
        self.target, self.name, self.fallback = target, name, fallback
        self.failed = False
        self.cfg = cfg or ViewConfig()
        self.rec = rr.RecordingStream(APP_ID, recording_id=f"{name}-live-{time.time_ns()}")
        self.frames = 0  # frames logged so far: the next piece's first `frame`
        self.chunks = 0
        self.vmax = self.cfg.normal_max or 1e-6

    def add(self, piece: ViewSource) -> None:
        from .recording import log_frames
        from .scene import hand_frames

        ep = piece.episode
        if not len(ep):
            return
        drawn = hand_frames(self.hand, ep.joint_names, ep.joints, ep.forces)
        if not self.cfg.normal_max:
            self.vmax = max(self.vmax, float(np.nanmax(drawn.normal, initial=0.0)))
        piece.first_frame, piece.first_chunk, piece.live = self.frames, self.chunks, True
        first = self.frames == 0
        if first:
            self._open(piece, drawn)
        log_frames(self.rec, piece, self.hand, self.cfg, drawn, self.vmax, statics=first)
        self.frames += len(ep)
        self.chunks += len(piece.chunks)

    def _open(self, piece: ViewSource, drawn) -> None:
        """The sink and the layout, from the first piece (its cameras, plots, where to look)."""
        import rerun as rr

        from .recording import blueprint, live_viewer_url

        layout = blueprint(piece, drawn)
        if self.target is None:
            try:
                self.rec.connect_grpc(live_viewer_url(), default_blueprint=layout)
            except OSError as e:
                if self.fallback is None:
                    raise
                print(f"--view: error: {e}; writing the live stream to {self.fallback} instead "
                      f"(open it with: rerun {self.fallback})", file=sys.stderr)
                self.target, self.failed = self.fallback, True
        if self.target is not None:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.target), default_blueprint=layout)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("info", rr.TextDocument(f"{self.name}: live ({piece.kind}), hand {self.hand.name}, forces in "
                                             f"{drawn.units}"), static=True)

    def close(self) -> None:
        if self.frames:  # a stream that never got a frame has no sink to flush (and waits on none)
            try:
                self.rec.flush()
            except RuntimeError as e:  # rerun's gRPC sink: e.g. a viewer that went away, the stream undelivered
                print(f"--view: error: {e}", file=sys.stderr)
                self.failed = True
            self.rec.disconnect()


# -- following a log as it is written -------------------------------------------------------

class McapTail:
    """The records of an MCAP file that is still being written, as they become complete
    (a record is taken once all its bytes are in the file; chunks are decompressed)."""

    # the record length the mcap writer puts in an open chunk's header, and writes over (in
    # place) when the chunk closes
    OPEN_CHUNK_LENGTH = 2**64 - 1

    def __init__(self, path: Path):
        self.path = path
        self.file = open(path, "rb")
        self.buf = b""
        self.offset = 0  # where self.buf starts in the file
        self.started = False
        self.finished = False  # the footer has been read: the writer closed the file

    def records(self) -> list:
        from mcap.exceptions import EndOfFile
        from mcap.records import Footer
        from mcap.stream_reader import StreamReader

        self.buf += self.file.read()
        if not self.started:
            if len(self.buf) < 8:
                return []
            self.buf, self.started, self.offset = self.buf[8:], True, 8  # the leading magic
        out, pos = [], 0
        while not self.finished and len(self.buf) - pos >= 9:
            length = struct.unpack_from("<Q", self.buf, pos + 1)[0]
            if length == self.OPEN_CHUNK_LENGTH:
                # its header is rewritten when the chunk closes: read those bytes again then
                # (kept, the placeholder would stall the tail for good: a live test showed
                # 144 of 150 frames, the last chunk never read)
                self.offset += pos
                self.file.seek(self.offset)
                self.buf = b""
                return out
            if len(self.buf) - pos < 9 + length:
                break  # the rest of this record is not written yet
            reader = StreamReader(_io.BytesIO(self.buf[pos:pos + 9 + length]), skip_magic=True)
            try:
                for r in reader.records:
                    self.finished = self.finished or isinstance(r, Footer)
                    out.append(r)
            except EndOfFile:
                pass
            pos += 9 + length
        self.buf = self.buf[pos:]
        self.offset += pos
        return out

    def close(self) -> None:
        self.file.close()


class PieceMaker:
    """The decoded messages of one log, aligned into pieces as they arrive: each piece holds
    the timeline's instants that no later message can change (older than the newest message
    by more than the alignment tolerance), the whole rest at the end."""

    def __init__(self, name: str, hand, kind: str):
        from ..io import Streams

        self.hand, self.kind = hand, kind
        self.streams = Streams(name)
        self.meta: dict = {}
        self.channels: dict[int, str] = {}  # MCAP channel id -> topic
        self.names: list[str] = []
        self.chunks: list[tuple[int, dict]] = []
        self.newest = 0
        self.timeline: Optional[str] = None
        self.tol: Optional[int] = None
        self.done_until: Optional[int] = None  # the last instant already in a piece

    def add(self, topic: str, t: int, msg: dict) -> None:
        self.newest = max(self.newest, t)
        if topic == ACTION_CHUNK_TOPIC:
            self.chunks.append((t, msg))
            return
        if topic == "/action" and not self.names:
            self.names = [str(n) for n in msg.get("names") or []]
        self.streams.add(topic, t, msg)

    def piece(self, final: bool) -> Optional[ViewSource]:
        if not self.streams.joints_t and not self.streams.tactile:
            return None  # nothing to align on yet (no joint state, no tactile block)
        meta = {**self.meta, "episode": {"source": self.kind, **self.meta.get("episode", {})}}
        if self.tol is None:  # timeline and tolerance once, from the first instants
            ep = self.streams.align(meta, self.hand)
            if len(ep) < 2 and not final:
                return None
            self.timeline, self.tol = ep.timeline, ep.tolerance_ns
        until = None if final else self.newest - self.tol
        ep = self.streams.align(meta, self.hand, self.timeline, self.tol, after_ns=self.done_until, until_ns=until)
        if not len(ep):
            return None
        self.done_until = int(ep.timestamps[-1])
        ready = [(t, m) for t, m in self.chunks if final or t <= self.done_until]
        self.chunks = [(t, m) for t, m in self.chunks if not (final or t <= self.done_until)]
        chunks = [(_frame_at(ep.timestamps, t), decode_chunk(m, ep.actions.shape[1], self.streams.name)) for t, m in ready]
        self.streams.drop_before(self.done_until - self.tol)
        return ViewSource(path=Path(self.streams.name), episode=ep, action_names=action_names(self.names, ep.actions.shape[1]),
                          chunks=chunks)


def _frame_at(timestamps: np.ndarray, t: int) -> int:
    return int(max(np.searchsorted(timestamps, t, side="right") - 1, 0))


def feed(tail: McapTail, maker: PieceMaker) -> int:
    """Move the tail's new records into the maker; returns how many there were."""
    from mcap.records import Channel, Message, Metadata, Schema

    records = tail.records()
    for r in records:
        if isinstance(r, Schema):
            continue
        if isinstance(r, Channel):
            maker.channels[r.id] = r.topic
        elif isinstance(r, Message) and r.channel_id in maker.channels:
            maker.add(maker.channels[r.channel_id], r.log_time, json.loads(r.data))
        elif isinstance(r, Metadata):
            maker.meta[r.name] = dict(r.metadata)
    return len(records)


@dataclass
class FollowSpec:
    """Which log files a command writes, in order.

    kind "file": `path`, or its temporary name while process `writer_pid` writes it
    (`tacdex.runstate.temp_path`); "split": `tacdex-log record --split-*`'s PATH_000.mcap,
    PATH_001.mcap, ...; "dir": every *.mcap that appears in the directory `path` (published
    whole, as sim play and demos write them), in name order. Only files written from
    `since_ns` on count: a log left by an earlier run under the same name is not shown."""

    kind: str
    path: str
    writer_pid: int = 0
    since_ns: int = 0

    def file(self, i: int) -> Optional[Path]:
        from ..runstate import temp_path

        p = Path(self.path)
        if self.kind == "file":
            candidates = [temp_path(p, pid=self.writer_pid), p] if i == 0 else []
        elif self.kind == "split":
            candidates = [p.with_name(f"{p.stem}_{i:03d}{p.suffix or '.mcap'}")]
        else:
            candidates = sorted(f for f in p.glob("*.mcap") if self._new(f))[i:i + 1] if p.is_dir() else []
        return next((c for c in candidates if self._new(c)), None)

    def _new(self, f: Path) -> bool:
        try:
            return f.stat().st_mtime_ns >= self.since_ns
        except FileNotFoundError:  # renamed or removed since it was listed
            return False


def follow_log(spec: FollowSpec, view: LiveView, done: threading.Event, kind: str, poll_s: float = 0.1) -> int:
    """Read the files of `spec` into `view` as they are written, until `done` is set (the
    writer has ended) and all that was written has been read. Returns the files read."""
    i = 0
    while True:
        path = spec.file(i)
        if path is None:
            if done.is_set() and spec.file(i) is None:
                return i
            time.sleep(poll_s)
            continue
        tail, maker = McapTail(path), PieceMaker(path.name, view.hand, kind)
        try:
            while True:
                ended = done.is_set()  # read before the file: what was written until then is all
                got = feed(tail, maker)
                final = tail.finished or (ended and not got)
                piece = maker.piece(final)
                if piece is not None:
                    view.add(piece)
                if final:
                    break
                if not got:
                    time.sleep(poll_s)
        finally:
            tail.close()
        i += 1
        if spec.kind == "file":
            return i


# -- the follower as a child process of the writing command -----------------------------------

class BackgroundFollower:
    """`python -m tacdex.view.live` following `spec` beside the command writing it; `finish()`
    when the writer is done (closing its stdin tells it so) waits for it to read the rest,
    and returns its exit status (non-zero: the view failed, and the child said why)."""

    def __init__(self, spec: FollowSpec, target: Optional[Path], hand, kind: str, fallback: Optional[Path] = None):
        # the child loads the hand again, from its description (a Hand object is made of Rust state)
        hand_arg = hand if isinstance(hand, (str, Path)) else hand.description_path
        cmd = [sys.executable, "-m", "tacdex.view.live", "--spec", json.dumps(spec.__dict__), "--hand", str(hand_arg),
               "--kind", kind] + (["--save", str(target)] if target is not None else [])
        cmd += ["--fallback", str(fallback)] if fallback is not None else []
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, start_new_session=True)

    def finish(self, timeout_s: float = 120.0) -> int:
        self.proc.stdin.close()
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise OSError(f"the live viewer's follower did not finish reading the log within {timeout_s:.0f} s")


class follow_in_background:
    """`with follow_in_background(view_arg, spec, beside, hand, kind) as view: run the writer`
    (a no-op where `view_arg` is None: no --view given); after it, `view.status` is the
    follower's exit status, for the command's own: a view that failed (its one-line error
    printed by the follower) is a non-zero exit even when the capture itself went well."""

    def __init__(self, view_arg: Optional[str], spec: FollowSpec, beside: Optional[Path], hand, kind: str):
        self.follower = None
        self.status = 0
        if view_arg is not None:
            spec.since_ns = spec.since_ns or time.time_ns()
            target = view_target(view_arg, beside)
            fallback = beside_rrd(beside) if target is None else None
            self.follower = BackgroundFollower(spec, target, hand, kind, fallback)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.follower is not None:
            self.status = self.follower.finish()


def _stdin_closed(done: threading.Event) -> None:
    try:
        while sys.stdin.buffer.read(4096):
            pass
    finally:
        done.set()


def main(argv: Optional[list[str]] = None) -> int:
    import signal

    p = argparse.ArgumentParser(prog="python -m tacdex.view.live", description="follow a log being written, live in rerun")
    p.add_argument("--spec", required=True, help="FollowSpec as JSON")
    p.add_argument("--hand", default="leap_paxini")
    p.add_argument("--kind", default="log")
    p.add_argument("--save", help="an .rrd to write (default: a viewer window)")
    p.add_argument("--fallback", help="the .rrd to write instead when the viewer window cannot start")
    args = p.parse_args(argv)
    # The writer's Ctrl-C reaches this process group too: the follower keeps reading until the
    # writer has closed its files (its stdin closes), so the view ends where the log ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(10)
    spec = FollowSpec(**json.loads(args.spec))
    done = threading.Event()
    threading.Thread(target=_stdin_closed, args=(done,), daemon=True).start()
    view = None
    try:
        view = LiveView(args.hand, Path(args.save) if args.save else None, Path(spec.path).stem,
                        fallback=Path(args.fallback) if args.fallback else None)
        files = follow_log(spec, view, done, args.kind)
    except (ValueError, OSError) as e:  # e.g. a --hand it cannot load, a log of another hand: the capture goes on, unviewed
        print(f"--view: error: {e}", file=sys.stderr)
        return 1
    finally:
        if view is not None:
            view.close()
    print(f"--view: {view.frames} frames of {files} log(s) shown live"
          + (f", in {view.target}" if view.target else ""), file=sys.stderr)
    return 1 if view.failed else 0


if __name__ == "__main__":
    sys.exit(main())
