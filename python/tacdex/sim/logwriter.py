"""Writing simulated streams as tacdex MCAP logs (docs/log_format.md).

`open_writer` uses the driver's `tacdex_core.Recorder` when the extension provides it, so
simulated logs come from the very same writer as real ones. Until it exists, a writer on
the PyPI `mcap` package produces the documented format: same topics, schemas, channel
metadata, JSON fields (in the Recorder's field order, compact separators), timestamps and
zstd chunks. The only intended difference is the MCAP header's library string.
"""
from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np

_STAMP = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMAS = {
    "tacdex.TactileBlock": {
        "$schema": _DRAFT, "title": "tacdex.TactileBlock",
        "description": "One tactile sensor block: raw counts, 15 taxels x (x,y,z) in layout order", "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}},
            "sensor": {"type": "string"}, "port": {"type": "integer"}, "seq": {"type": "integer"},
            "part": {"type": "string", "enum": ["tip", "pulp"]}, "group": {"type": "integer"}, "status": {"type": "integer"},
            "mono_ns": {"type": "integer"}, "wall_ns": {"type": "integer"},
            "counts": {"type": "array", "items": {"type": "integer"}, "description": "taxel-major x0,y0,z0,x1,... raw counts"},
            "trailer": {"type": "array", "items": {"type": "integer"}},
        },
        "required": ["timestamp", "sensor", "counts"],
    },
    "tacdex.JointState": {
        "$schema": _DRAFT, "title": "tacdex.JointState", "type": "object",
        "properties": {"timestamp": _STAMP, "name": {"type": "array", "items": {"type": "string"}},
                       "position": {"type": "array", "items": {"type": "number"}}, "velocity": {"type": "array", "items": {"type": "number"}},
                       "effort": {"type": "array", "items": {"type": "number"}}},
        "required": ["timestamp", "name", "position"],
    },
    "tacdex.Action": {
        "$schema": _DRAFT, "title": "tacdex.Action", "type": "object",
        "properties": {"timestamp": _STAMP, "values": {"type": "array", "items": {"type": "number"}}, "names": {"type": "array", "items": {"type": "string"}}},
        "required": ["timestamp", "values"],
    },
    "foxglove.CompressedImage": {
        "$schema": _DRAFT, "title": "foxglove.CompressedImage", "type": "object",
        "properties": {"timestamp": _STAMP, "frame_id": {"type": "string"}, "data": {"type": "string", "contentEncoding": "base64"},
                       "format": {"type": "string"}},
        "required": ["timestamp", "data", "format"],
    },
}


def _stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def _dumps(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _sensor_wire(name: str) -> tuple[str, int]:
    """(part, group) of a sensor on the protocol notes' default wiring: port 0 = thumb
    (0xEE, group 0) + index (0xFF, group 1), port 1 = middle (0) + ring (1)."""
    finger, _, part = name.rpartition("_")
    return part, {"thumb": 0, "index": 1, "middle": 0, "ring": 1}.get(finger, 0)


def encode_png(rgb: np.ndarray) -> bytes:
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.ascontiguousarray(rgb, dtype=np.uint8), format="png")
    return buf.getvalue()


class McapWriter:
    """The documented format on the PyPI `mcap` writer (used when tacdex_core has no Recorder)."""

    backend = "mcap-python"

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, chunk_size: int = 1 << 20):
        from mcap.writer import CompressionType, Writer

        self._f = open(path, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="tacdex sim (mcap-python writer)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._sensor_seq: dict[str, int] = {}
        if metadata:
            self._w.add_metadata("episode", {str(k): str(v) for k, v in metadata.items()})

    def _channel(self, topic: str, schema: str, meta: dict[str, str] | None = None) -> int:
        c = self._channels.get(topic)
        if c is None:
            s = self._schemas.get(schema)
            if s is None:
                s = self._w.register_schema(name=schema, encoding="jsonschema", data=_dumps(SCHEMAS[schema]))
                self._schemas[schema] = s
            c = self._w.register_channel(topic=topic, message_encoding="json", schema_id=s, metadata=meta or {})
            self._channels[topic] = c
        return c

    def _put(self, c: int, t_ns: int, obj) -> None:
        seq = self._seq.get(c, 0)
        self._w.add_message(channel_id=c, log_time=int(t_ns), publish_time=int(t_ns), data=_dumps(obj), sequence=seq)
        self._seq[c] = seq + 1

    def tactile(self, t_ns: int, sensor: str, counts: np.ndarray) -> None:
        counts = np.asarray(counts).reshape(-1, 3)
        c = self._channel(f"/tactile/{sensor}", "tacdex.TactileBlock", {"sensor": sensor, "taxels": str(len(counts)), "units": "raw counts"})
        part, group = _sensor_wire(sensor)
        seq = self._sensor_seq.get(sensor, 0)
        self._sensor_seq[sensor] = seq + 1
        self._put(c, t_ns, {
            "timestamp": _stamp(t_ns), "sensor": sensor, "port": -1, "seq": seq, "part": part, "group": group, "status": 1,
            "mono_ns": 0, "wall_ns": int(t_ns), "counts": [int(v) for v in counts.reshape(-1)], "trailer": [],
        })

    def joints(self, t_ns: int, names: list[str], position, velocity=(), effort=()) -> None:
        c = self._channel("/joint_states", "tacdex.JointState")
        self._put(c, t_ns, {"timestamp": _stamp(t_ns), "name": list(names), "position": [float(v) for v in position],
                            "velocity": [float(v) for v in velocity], "effort": [float(v) for v in effort]})

    def action(self, t_ns: int, values, names=(), topic: str = "/action") -> None:
        c = self._channel(topic, "tacdex.Action")
        self._put(c, t_ns, {"timestamp": _stamp(t_ns), "values": [float(v) for v in values], "names": list(names)})

    def image(self, t_ns: int, camera: str, rgb: np.ndarray) -> None:
        c = self._channel(f"/camera/{camera}", "foxglove.CompressedImage")
        self._put(c, t_ns, {"timestamp": _stamp(t_ns), "frame_id": camera, "data": base64.b64encode(encode_png(rgb)).decode(), "format": "png"})

    def close(self) -> None:
        if self._w is not None:
            self._w.finish()
            self._f.close()
            self._w = None


class RecorderWriter:
    """The driver's `tacdex_core.Recorder` behind the same methods as `McapWriter`."""

    backend = "tacdex_core.Recorder"

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None):
        import tacdex_core

        meta = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._rec = tacdex_core.Recorder(str(path), metadata=meta or None)

    def tactile(self, t_ns: int, sensor: str, counts: np.ndarray) -> None:
        self._rec.write_tactile(sensor, np.asarray(counts, dtype=np.int16).reshape(-1, 3), t_ns=int(t_ns))

    def joints(self, t_ns: int, names: list[str], position, velocity=(), effort=()) -> None:
        self._rec.write_joints(
            list(names), [float(v) for v in position], t_ns=int(t_ns),
            velocity=[float(v) for v in velocity] or None, effort=[float(v) for v in effort] or None,
        )

    def action(self, t_ns: int, values, names=(), topic: str = "/action") -> None:
        self._rec.write_action([float(v) for v in values], t_ns=int(t_ns), names=list(names) or None, topic=topic)

    def image(self, t_ns: int, camera: str, rgb: np.ndarray) -> None:
        self._rec.write_image(camera, encode_png(rgb), t_ns=int(t_ns))

    def close(self) -> None:
        if self._rec is not None:
            self._rec.close()
            self._rec = None


def open_writer(path: str | Path, metadata: dict[str, str] | None = None):
    """A writer for one log file: the driver's Recorder when the extension has it (so
    simulated logs come from the same writer as real ones), else McapWriter."""
    import tacdex_core

    if hasattr(tacdex_core, "Recorder"):
        return RecorderWriter(path, metadata)
    return McapWriter(path, metadata)
