"""Read tacdex MCAP logs (docs/log_format.md) into aligned numpy arrays.

Reading uses the PyPI ``mcap`` library and ``json``; the hand's sensor order and sizes come
from its description through ``tacdex_core.Hand`` (the one parser of that format).

Alignment rule
--------------
The timeline is the ``/joint_states`` timestamps when the file has any, otherwise the
tactile *frames*: the log times of the first sensor (in the hand's sensor order) that has
messages. At each timeline instant every other stream contributes its **nearest sample in
time, if it lies within ``tolerance_ms``** (default: half the timeline's median period, at
least 1 ms); otherwise the value is missing: NaN for joints and actions, zero counts with
``force_valid[i, s] = False`` for forces, ``None`` for images and depth images. Nothing is
interpolated, so raw counts stay the integers that were logged.

Touch is the exception: each sensor contributes its **newest block stamped at or before
the instant's tactile read, if it is at most ``tolerance_ms`` old**, so that a step gets
the touch its policy had when it acted, never a block that arrived later (a rig's PaXini
pads send about three blocks a 10 Hz step, and the nearest one is often newer than the
read). The instant's tactile read is the log's ``/tactile_read`` message nearest to it
(within the tolerance; the rig's episode logs write one a step, `tacdex.rig.recording`),
else, on a tactile timeline or in a log without them, the instant itself. A log with one
block a step at the step's own stamp (the simulator's) reads the same by either rule.
"""
from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import InputError

WRIST_POSE_TOPIC = "/wrist_pose"  # tacdex.Action schema: measured wrist position + wxyz quaternion
PRIVILEGED_TOPIC = "/privileged"  # tacdex.Action schema: simulator state (sim demonstrations)
TACTILE_READ_TOPIC = "/tactile_read"  # tacdex.Action schema: a rig step's tactile read, at its time (rig logs)


@dataclass
class Episode:
    """Aligned arrays of one recording (N timeline instants)."""

    timestamps: np.ndarray            # (N,) int64, ns since the Unix epoch
    joint_names: list[str]            # driver order
    joints: np.ndarray                # (N, J) float64, NaN where missing
    sensor_names: list[str]           # hand description order
    forces: np.ndarray                # (N, T, 3) int16 raw counts, sensors' taxels in sensor_names order
    force_valid: np.ndarray           # (N, S) bool
    actions: np.ndarray               # (N, A) float64, NaN where missing
    images: dict[str, list]           # camera -> N encoded images (bytes) or None (RGB arrays in a live view's pieces)
    image_formats: dict[str, str] = field(default_factory=dict)
    arm_pose: Optional[np.ndarray] = None    # (N, 7) measured wrist pose (/wrist_pose), NaN where missing
    privileged: Optional[np.ndarray] = None  # (N, P) simulator state (/privileged), sim demonstrations only
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    timeline: str = ""
    tolerance_ns: int = 0
    sensor_taxels: list[int] = field(default_factory=list)  # taxels of each sensor: its block of `forces`
    depth: dict[str, list] = field(default_factory=dict)  # camera -> N 16-bit PNGs (/depth/<camera>) or None
    depth_scale: dict[str, float] = field(default_factory=dict)  # camera -> metres per depth unit

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def image(self, camera: str, i: int) -> Optional[np.ndarray]:
        """Decode image i of `camera` to uint8 (H, W, 3) (needs Pillow)."""
        data = self.images[camera][i]
        if data is None:
            return None
        import io as _io

        from PIL import Image

        return np.asarray(Image.open(_io.BytesIO(data)).convert("RGB"))

    def depth_m(self, camera: str, i: int) -> Optional[np.ndarray]:
        """Decode depth image i of `camera` to float32 (H, W) metres, 0 where the camera had
        no reading, as `CameraFrame.depth` (needs Pillow)."""
        data = self.depth[camera][i]
        if data is None:
            return None
        import io as _io

        from PIL import Image

        units = np.asarray(Image.open(_io.BytesIO(data)), dtype=np.uint16)
        return units.astype(np.float32) * np.float32(self.depth_scale[camera])


def __getattr__(name: str):
    # DEFAULT_SENSORS (the shipped hand's sensor order) is read from its description on use
    if name == "DEFAULT_SENSORS":
        from .tactile import as_hand

        return tuple(as_hand().sensor_names)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _sensor_layout(hand, blocks: dict[str, list], recording: dict[str, str], log: str) -> tuple[list[str], list[int]]:
    """(sensor names in force order, taxels of each). `hand` (a Hand, a shipped name or a
    description path) fixes both; a list of names fixes the order, and each sensor's size is
    that of its logged blocks; without either: the recording's sensors (`recording`: its
    tacdex.recording metadata), else the shipped hand's when the log's sensors are among
    them, else the logged sensors sorted."""
    import tacdex_core

    from .tactile import as_hand

    names = None
    if isinstance(hand, (tacdex_core.Hand, str, Path)):
        h = as_hand(hand)
        return list(h.sensor_names), [int(k) for k in h.taxels_per_sensor]
    if isinstance(hand, (list, tuple)):
        names = [str(n) for n in hand]
    elif hand is not None:
        raise ValueError("hand must be a tacdex_core.Hand, a hand name or description path, or a list of sensor names")
    elif recording.get("sensors"):
        names = [s for s in recording["sensors"].split(",") if s]
        if any(n not in blocks for n in names):
            # A recording of some of the hand's ports (`tacdex-log record` with one --port of
            # a 2-port hand) names every sensor but logs only its ports' pads.
            sizes = _described_sizes(names, recording.get("hand"), log)
            if sizes is not None:
                return names, sizes
    else:
        shipped = as_hand()
        if set(blocks) <= set(shipped.sensor_names):
            return list(shipped.sensor_names), [int(k) for k in shipped.taxels_per_sensor]
        names = sorted(blocks)
    unsized = [n for n in names if n not in blocks]
    if unsized:
        raise InputError(f"sensors {unsized} have no messages, so their taxel counts are unknown: pass hand= "
                         f"(a tacdex_core.Hand or its description) to read_episode")
    return names, [int(blocks[n][0][1].shape[0]) for n in names]


def _described_sizes(names: list[str], hand_name: Optional[str], log: str) -> Optional[list[int]]:
    """Taxels of each of `names` from a shipped description: the hand the recording names,
    else the default shipped hand (with a warning: the recording's own hand is not here);
    None when neither has all of them."""
    import warnings

    from .tactile import as_hand

    try:
        recorded = as_hand(hand_name) if hand_name else None
    except (ValueError, OSError):  # a lab's own description, not shipped
        recorded = None
    for h in (recorded, as_hand()):
        sizes = dict(zip(h.sensor_names, (int(k) for k in h.taxels_per_sensor))) if h is not None else {}
        if all(n in sizes for n in names):
            if h is not recorded:
                warnings.warn(f"{log}: recorded with hand {hand_name!r}, which is not shipped: the taxel counts of its "
                              f"sensors without messages are the shipped hand {h.name!r}'s; pass hand= to read_episode "
                              f"for the recording's own description", stacklevel=5)
            return [sizes[n] for n in names]
    return None


def _nearest(src_t: np.ndarray, t: np.ndarray, tol: int) -> np.ndarray:
    """Index into src_t of the nearest sample to each t within tol, or -1."""
    if src_t.size == 0:
        return np.full(t.shape, -1, dtype=np.int64)
    j = np.searchsorted(src_t, t)
    lo = np.clip(j - 1, 0, src_t.size - 1)
    hi = np.clip(j, 0, src_t.size - 1)
    dlo = np.abs(t - src_t[lo])
    dhi = np.abs(src_t[hi] - t)
    best = np.where(dhi < dlo, hi, lo)
    d = np.minimum(dlo, dhi)
    return np.where(d <= tol, best, -1)


def _at_or_before(src_t: np.ndarray, t: np.ndarray, tol: int) -> np.ndarray:
    """Index into src_t (sorted) of the newest sample at or before each t, at most tol older
    (the last of equal stamps: the newest to arrive), or -1."""
    if src_t.size == 0:
        return np.full(t.shape, -1, dtype=np.int64)
    j = np.searchsorted(src_t, t, side="right") - 1
    jj = np.maximum(j, 0)
    return np.where((j >= 0) & (t - src_t[jj] <= tol), jj, -1)


RECOVER_HINT = "`tacdex-log recover IN OUT` rebuilds a readable copy of a damaged log"


class DamagedLogError(InputError):
    """The log cannot be read as it is (see :data:`RECOVER_HINT`). An InputError, so that the
    `tacdex` commands end in its one line; still a ValueError, as it always was."""


class _ShortRead(DamagedLogError):
    """The summary's index led to fewer messages than its statistics count (a damaged index
    entry): the messages read are not the file's."""

    def __init__(self, path, read: int, counted: int):
        self.read, self.counted = read, counted
        super().__init__(f"{path}: its index led to {read} of the {counted} messages its statistics count; {RECOVER_HINT}")


def _summary(path):
    """The file's summary (its index and statistics), or None: the writer did not finish the
    file, or the summary is unreadable."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary()
    except Exception:
        return None


def _finished(path) -> bool:
    """True when the file ends in a readable summary and footer (the writer finished it)."""
    return _summary(path) is not None


def _counted(summary, topics) -> Optional[int]:
    """Messages the summary's statistics count (on `topics` only, when given); None without
    statistics."""
    stats = summary.statistics
    if stats is None:
        return None
    if topics is None:
        return stats.message_count
    on = {cid for cid, c in summary.channels.items() if c.topic in topics}
    return sum(n for cid, n in stats.channel_message_counts.items() if cid in on)


def _stream_records(path, finished: bool = False):
    """Records of an unfinished file (a killed recorder's, or one cut short), in file order,
    up to its last complete chunk; warns once if the file stops short of its end. Of a
    `finished` file (read linearly, past a damaged index): up to its DataEnd record, as the
    summary after it only repeats definitions and indexes them."""
    import warnings

    from mcap.exceptions import EndOfFile
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    size = Path(path).stat().st_size
    if size < 8:
        raise DamagedLogError(f"{path}: not an MCAP log ({size} bytes); {RECOVER_HINT}")
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Footer) or finished and isinstance(record, DataEnd):
                    return
                yield record
        except (EndOfFile, struct.error) as e:
            # Ran out of bytes: unfinished if the reader got to the end, else damaged.
            if f.tell() < size:
                raise DamagedLogError(f"{path}: damaged MCAP log ({type(e).__name__}: {e}); {RECOVER_HINT}") from e
        except Exception as e:
            raise DamagedLogError(f"{path}: damaged MCAP log ({type(e).__name__}: {e}); {RECOVER_HINT}") from e
    warnings.warn(
        f"{path}: the log is unfinished (its writer was killed, or the file was cut short): "
        f"read up to its last complete chunk; {RECOVER_HINT}",
        stacklevel=3,
    )


def _messages(path, topics=None, linear: bool = False):
    """(schema_name, topic, log_time, data) for every message (of `topics` only, when
    given), in file order: through the summary's index when the file has one, unless
    `linear`. An indexed read that ends with fewer messages than the statistics count raises
    `_ShortRead` (what it yielded cannot be taken back); a linear one warns, naming both."""
    import warnings

    from mcap.records import Channel, Message, Schema

    topics = None if topics is None else set(topics)
    summary = _summary(path)
    counted = None if summary is None else _counted(summary, topics)
    n = 0
    if summary is not None and not linear:
        from mcap.reader import make_reader

        try:
            with open(path, "rb") as f:
                reader = make_reader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
                    n += 1
                    yield (schema.name if schema else ""), channel.topic, message.log_time, message.data
        except Exception as e:
            raise DamagedLogError(f"{path}: damaged MCAP log ({type(e).__name__}: {e}); {RECOVER_HINT}") from e
        # A damaged chunk-index entry reads as an index to nothing: the reader skips its chunk.
        if counted is not None and n < counted:
            raise _ShortRead(path, n, counted)
        return
    schemas, channels = {}, {}
    for r in _stream_records(path, finished=summary is not None):
        if isinstance(r, Schema):
            schemas[r.id] = r.name
        elif isinstance(r, Channel):
            channels[r.id] = (schemas.get(r.schema_id, ""), r.topic)
        elif isinstance(r, Message) and r.channel_id in channels:
            if topics is None or channels[r.channel_id][1] in topics:
                n += 1
                yield (*channels[r.channel_id], r.log_time, r.data)
    if counted is not None and n < counted:
        warnings.warn(f"{path}: read {n} of the {counted} messages its statistics count, every chunk's CRC "
                      f"checking; {RECOVER_HINT}", stacklevel=3)


def read_messages(path, topics: Optional[Sequence[str]] = None):
    """Yield (topic, schema_name, log_time_ns, decoded_json) for every message, in file order;
    `topics`: only those topics' messages (the others are not decoded). An unfinished file is
    read up to its last complete chunk, with a warning; a finished file whose index leads to
    fewer messages than its statistics count raises DamagedLogError naming both counts, after
    the messages it found (read_episode reads such a file again, linearly)."""
    yield from _decoded(path, _messages(path, topics))


def _decoded(path, messages):
    """`messages` (as `_messages` yields them) with their JSON decoded, as `read_messages`."""
    for schema, topic, log_time, data in messages:
        try:
            decoded = json.loads(data)
        except ValueError as e:
            raise DamagedLogError(f"{path}: a {topic} message is not valid JSON ({e}); {RECOVER_HINT}") from e
        yield topic, schema, log_time, decoded


def _read_streams(path) -> "Streams":
    """Every message of the log, per stream: through the summary's index, or, where that
    leads to fewer messages than the statistics count (a damaged index entry, every chunk
    intact), again by a linear scan of the file's records, with a warning naming the counts."""
    import warnings

    def fill(linear: bool) -> Streams:
        streams = Streams(str(path))
        for topic, _schema, t, msg in _decoded(path, _messages(path, linear=linear)):
            streams.add(topic, t, msg)
        return streams

    try:
        return fill(linear=False)
    except _ShortRead as e:
        warnings.warn(f"{path}: its index led to {e.read} of the {e.counted} messages its statistics count: "
                      f"read by a linear scan of its records instead; {RECOVER_HINT}", stacklevel=3)
        return fill(linear=True)


def read_metadata(path) -> dict[str, dict[str, str]]:
    from mcap.records import Metadata

    out = {}
    if _finished(path):
        from mcap.reader import make_reader

        try:
            with open(path, "rb") as f:
                for m in make_reader(f).iter_metadata():
                    out[m.name] = dict(m.metadata)
        except Exception as e:
            raise DamagedLogError(f"{path}: damaged MCAP log ({type(e).__name__}: {e}); {RECOVER_HINT}") from e
        return out
    import warnings

    with warnings.catch_warnings():
        # read_messages warns about the same file once.
        warnings.simplefilter("ignore")
        for r in _stream_records(path):
            if isinstance(r, Metadata):
                out[r.name] = dict(r.metadata)
    return out


def read_episode(path, hand=None, timeline: Optional[str] = None, tolerance_ms: Optional[float] = None) -> Episode:
    """Read a tacdex MCAP file into an aligned :class:`Episode`.

    hand: a ``tacdex_core.Hand``, a shipped hand's name or a description TOML path (fixing
    the force order and each sensor's size), or a list of sensor names (sizes from the log);
    default: the recording's ``tacdex.recording`` sensors (a sensor without messages, e.g. of
    a port that was not recorded, sized by the hand the recording names: a shipped one, else
    the shipped default with a warning), else the shipped hand's order.
    timeline: "joints", "tactile", or a topic; default joints if present, else tactile.
    tolerance_ms: nearest-sample tolerance, and the oldest a tactile block may be (see the
    module docstring).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such log file: {path}")
    streams = _read_streams(path)
    if tolerance_ms is not None and not (tolerance_ms >= 0):
        raise ValueError(f"tolerance_ms must be >= 0, got {tolerance_ms}")
    tol = None if tolerance_ms is None else int(tolerance_ms * 1e6)
    return streams.align(read_metadata(path), hand, timeline, tol)


class Streams:
    """The decoded messages of a log, per stream, before alignment: `read_episode` fills one
    from a whole file; a live viewer (`tacdex.view.live`) fills one as a log grows, aligns
    what has arrived and drops what no later instant can use (`drop_before`)."""

    def __init__(self, name: str):
        self.name = name  # the log, for error messages
        self.tactile: dict[str, list] = {}
        self.joints_t: list = []
        self.joints_v: list = []
        self.joint_names: Optional[list[str]] = None
        self.act_t: list = []
        self.act_v: list = []
        self.tactile_read_t: list = []  # /tactile_read: each step's tactile read
        self.vectors: dict[str, tuple[list, list]] = {WRIST_POSE_TOPIC: ([], []), PRIVILEGED_TOPIC: ([], [])}
        self.imgs: dict[str, list] = {}
        self.fmts: dict[str, str] = {}
        self.depths: dict[str, list] = {}
        self.depth_scales: dict[str, float] = {}
        self.other: dict[str, list] = {}

    def add(self, topic: str, t: int, msg: dict) -> None:
        """One decoded message (as `read_messages` yields it)."""
        if topic.startswith("/tactile/"):
            c = np.asarray(msg["counts"], dtype=np.int16).reshape(-1, 3)
            self.tactile.setdefault(topic[len("/tactile/"):], []).append((t, c))
        elif topic == "/joint_states":
            names = list(msg["name"])
            if self.joint_names is None:
                self.joint_names = names
            if names != self.joint_names:
                pos = dict(zip(names, msg["position"]))
                missing = [n for n in self.joint_names if n not in pos]
                if missing:
                    raise InputError(f"{self.name}: /joint_states changed its joints (missing {missing})")
                self.joints_v.append([pos[n] for n in self.joint_names])
            else:
                self.joints_v.append(list(msg["position"]))
            self.joints_t.append(t)
        elif topic == "/action":
            self.act_t.append(t)
            self.act_v.append(list(msg["values"]))
        elif topic == TACTILE_READ_TOPIC:
            self.tactile_read_t.append(t)
        elif topic in self.vectors:
            self.vectors[topic][0].append(t)
            self.vectors[topic][1].append(list(msg["values"]))
        elif topic.startswith("/camera/"):
            cam = topic[len("/camera/"):]
            self.imgs.setdefault(cam, []).append((t, base64.b64decode(msg["data"])))
            self.fmts[cam] = msg.get("format", "")
        elif topic.startswith("/depth/"):
            cam = topic[len("/depth/"):]
            self.depths.setdefault(cam, []).append((t, base64.b64decode(msg["data"])))
            self.depth_scales.setdefault(cam, float(msg.get("scale_m", 0.001)))  # the format's default unit, 1 mm
        else:
            self.other.setdefault(topic, []).append(t)

    def drop_before(self, t_ns: int) -> None:
        """Forget every sample older than t_ns (a live reader: instants after t_ns + the
        tolerance cannot match them)."""
        for name, blocks in self.tactile.items():
            self.tactile[name] = [b for b in blocks if b[0] >= t_ns]
        for ts, vs in ((self.joints_t, self.joints_v), (self.act_t, self.act_v), *self.vectors.values()):
            keep = [i for i, t in enumerate(ts) if t >= t_ns]
            ts[:], vs[:] = [ts[i] for i in keep], [vs[i] for i in keep]
        for imgs in (self.imgs, self.depths):
            for cam, lst in imgs.items():
                imgs[cam] = [x for x in lst if x[0] >= t_ns]
        for topic, ts in self.other.items():
            self.other[topic] = [t for t in ts if t >= t_ns]
        self.tactile_read_t[:] = [t for t in self.tactile_read_t if t >= t_ns]

    def timeline_times(self, timeline: Optional[str], sensors: list[str]) -> tuple[str, np.ndarray]:
        """(timeline, its instants, sorted) by the module docstring's rule."""
        if timeline is None:
            timeline = "joints" if self.joints_t else "tactile"
        if timeline == "joints":
            if not self.joints_t:
                raise InputError(f"{self.name}: timeline='joints' but the file has no /joint_states")
            t_line = np.asarray(self.joints_t, dtype=np.int64)
        elif timeline == "tactile":
            first = next((s for s in sensors if s in self.tactile), None)
            if first is None:
                raise InputError(f"{self.name}: no tactile messages to build a timeline from")
            t_line = np.asarray([t for t, _ in self.tactile[first]], dtype=np.int64)
        else:
            src = {"/joint_states": self.joints_t, "/action": self.act_t}.get(timeline)
            if src is None and timeline.startswith("/tactile/"):
                src = [t for t, _ in self.tactile.get(timeline[len("/tactile/"):], [])]
            if src is None and timeline.startswith("/camera/"):
                src = [t for t, _ in self.imgs.get(timeline[len("/camera/"):], [])]
            if src is None:
                src = self.other.get(timeline)
            if not src:
                raise InputError(f"{self.name}: timeline topic {timeline!r} has no messages")
            t_line = np.asarray(src, dtype=np.int64)
        return timeline, np.sort(t_line, kind="stable")

    def tactile_read_times(self, timeline: str, t_line: np.ndarray, tol: int) -> np.ndarray:
        """Each instant's tactile read: the /tactile_read stamp nearest to it (within `tol`),
        else, and on a tactile timeline, the instant itself (the module docstring)."""
        if not self.tactile_read_t or timeline == "tactile" or timeline.startswith("/tactile/"):
            return t_line
        reads = np.sort(np.asarray(self.tactile_read_t, dtype=np.int64), kind="stable")
        j = _nearest(reads, t_line, tol)
        return np.where(j >= 0, reads[np.maximum(j, 0)], t_line)

    def align(self, meta: dict, hand=None, timeline: Optional[str] = None, tolerance_ns: Optional[int] = None,
              after_ns: Optional[int] = None, until_ns: Optional[int] = None) -> Episode:
        """The streams as an aligned :class:`Episode` (`read_episode`'s arguments; the
        tolerance in ns). `after_ns`, `until_ns`: only the timeline's instants in
        (after_ns, until_ns]."""
        path, tactile = self.name, self.tactile
        sensors, sizes = _sensor_layout(hand, tactile, meta.get("tacdex.recording", {}), path)
        unknown = sorted(set(tactile) - set(sensors))
        if unknown:
            raise InputError(f"{path}: tactile topics {unknown} are not among the hand's sensors {sensors}")
        for name, size in zip(sensors, sizes):
            wrong = next((c.shape[0] for _, c in tactile.get(name, []) if c.shape[0] != size), None)
            if wrong is not None:
                raise InputError(f"{path}: /tactile/{name} has a block of {wrong} taxels, expected {size}")
        for v in tactile.values():
            v.sort(key=lambda x: x[0])

        timeline, t_line = self.timeline_times(timeline, sensors)
        if tolerance_ns is None:
            period = int(np.median(np.diff(t_line))) if t_line.size > 1 else 0
            tol = max(period // 2, 1_000_000)
        else:
            tol = int(tolerance_ns)
        if after_ns is not None:
            t_line = t_line[t_line > after_ns]
        if until_ns is not None:
            t_line = t_line[t_line <= until_ns]
        n = t_line.size

        s_count = len(sensors)
        firsts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        forces = np.zeros((n, int(firsts[-1]), 3), dtype=np.int16)
        valid = np.zeros((n, s_count), dtype=bool)
        read_t = self.tactile_read_times(timeline, t_line, tol)
        later = []  # sensors whose only block within the tolerance is, at most instants, a later one
        for si, name in enumerate(sensors):
            blocks = tactile.get(name, [])
            if not blocks:
                continue
            bt = np.asarray([t for t, _ in blocks], dtype=np.int64)
            bc = np.stack([c for _, c in blocks])
            idx = _at_or_before(bt, read_t, tol)
            ok = idx >= 0
            forces[ok, firsts[si]:firsts[si + 1]] = bc[idx[ok]]
            valid[:, si] = ok
            if n > 1 and 2 * int(((~ok) & (_nearest(bt, read_t, tol) >= 0)).sum()) > n:
                later.append(name)
        if later:
            import warnings

            warnings.warn(f"{path}: tactile sensors {later}: at most instants the only block within the "
                          f"tolerance ({tol / 1e6:g} ms) is stamped after the instant's tactile read, so they read as "
                          f"missing (a step gets the newest block at or before its read: tacdex.io's alignment rule); "
                          f"a writer that stamps touch after the {timeline}? tolerance_ms= takes older blocks",
                          stacklevel=3)

        def aligned(ts, vals):
            width = max((len(v) for v in vals), default=0)
            out = np.full((n, width), np.nan)
            if not ts:
                return out
            arr = np.full((len(vals), width), np.nan)
            for i, v in enumerate(vals):
                arr[i, :len(v)] = v
            ts = np.asarray(ts, dtype=np.int64)
            o = np.argsort(ts, kind="stable")
            idx = _nearest(ts[o], t_line, tol)
            ok = idx >= 0
            out[ok] = arr[o][idx[ok]]
            return out

        joints = aligned(self.joints_t, self.joints_v)
        actions = aligned(self.act_t, self.act_v)
        arm_pose, privileged = (aligned(*self.vectors[k]) if self.vectors[k][0] else None
                                for k in (WRIST_POSE_TOPIC, PRIVILEGED_TOPIC))
        def frames(imgs):
            out = {}
            for cam, lst in imgs.items():
                lst.sort(key=lambda x: x[0])
                it = np.asarray([t for t, _ in lst], dtype=np.int64)
                idx = _nearest(it, t_line, tol)
                out[cam] = [lst[i][1] if i >= 0 else None for i in idx]
            return out

        images = frames(self.imgs)
        return Episode(
            timestamps=t_line, joint_names=list(self.joint_names or []), joints=joints,
            sensor_names=sensors, forces=forces, force_valid=valid, actions=actions,
            images=images, image_formats=dict(self.fmts), metadata=meta, timeline=timeline, tolerance_ns=tol,
            arm_pose=arm_pose, privileged=privileged, sensor_taxels=list(sizes),
            depth=frames(self.depths), depth_scale=dict(self.depth_scales),
        )
