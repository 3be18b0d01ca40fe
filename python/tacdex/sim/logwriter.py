"""Writing simulated streams as tacdex MCAP logs (docs/log_format.md).

There is one MCAP writer, the driver's `tacdex_core.Recorder`: simulated logs come from
the very code that records the real hand, so topics, schemas and channel metadata cannot
drift apart.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np


def encode_png(rgb: np.ndarray) -> bytes:
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.ascontiguousarray(rgb, dtype=np.uint8), format="png")
    return buf.getvalue()


class RecorderWriter:
    """The driver's `tacdex_core.Recorder` behind per-stream methods that take the sim's
    arrays (numpy counts, RGB frames) and convert them to what the Recorder accepts."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, foxglove_scene=None):
        import tacdex_core

        meta = {str(k): str(v) for k, v in (metadata or {}).items()}
        # foxglove_scene (a tacdex_core.Hand): the Recorder also draws the taxels for Foxglove
        # (/foxglove/taxels, /foxglove/net_force; docs/foxglove.md), as `tacdex-log record` does
        self._rec = tacdex_core.Recorder(str(path), metadata=meta or None, foxglove_scene=foxglove_scene)

    def tactile(self, t_ns: int, sensor: str, counts: np.ndarray) -> None:
        self._rec.write_tactile(sensor, np.asarray(counts, dtype=np.int16).reshape(-1, 3), t_ns=int(t_ns))

    def tactile_frame(self, t_ns: int, sensor_names: list[str], counts: np.ndarray) -> None:
        """One frame of the whole hand's counts (T, 3), one message per sensor in description
        order. The simulator's sensors are all the same size (sim.model refuses others), so the
        hand's counts split into equal blocks."""
        for sensor, block in zip(sensor_names, np.split(np.asarray(counts), len(sensor_names))):
            self.tactile(t_ns, sensor, block)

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


def open_writer(path: str | Path, metadata: dict[str, str] | None = None, foxglove_scene=None) -> RecorderWriter:
    """A writer for one log file (`foxglove_scene`: a Hand whose taxels it also draws)."""
    return RecorderWriter(path, metadata, foxglove_scene)
