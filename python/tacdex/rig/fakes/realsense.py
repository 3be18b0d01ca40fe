"""A fake of the pyrealsense2 calls the camera adapter makes: pipeline / config /
enable_device / enable_stream / start / wait_for_frames / align / frames' get_data and
get_timestamp (ms), a depth sensor's scale and the colour stream's intrinsics. Frames are generated (a counter painted
into the image) so a test can tell them apart; `unplug()` makes wait_for_frames raise
RuntimeError after its timeout, as the SDK does."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np


class FakeRealSense:
    DEPTH_SCALE = 0.001  # m per Z16 unit, the D400 default

    def __init__(self, serials=("123456789",)):
        self.serials = list(serials)
        self.plugged = True
        self.frames_sent = 0
        self.calls: list[tuple] = []
        fake = self
        self.stream = SimpleNamespace(color="color", depth="depth")
        self.format = SimpleNamespace(rgb8="rgb8", z16="z16")

        class config:  # noqa: N801 (the SDK's lower-case class names)
            def __init__(self):
                self.device = None
                self.streams = {}

            def enable_device(self, serial):
                self.device = serial

            def enable_stream(self, stream, width, height, fmt, fps):
                self.streams[stream] = (width, height, fmt, fps)

        class pipeline:  # noqa: N801
            def __init__(self):
                self.cfg = None

            def start(self, cfg):
                fake.calls.append(("start", cfg.device, dict(cfg.streams)))
                if not fake.plugged or (cfg.device is not None and cfg.device not in fake.serials):
                    raise RuntimeError("No device connected")
                self.cfg = cfg
                depth_sensor = SimpleNamespace(get_depth_scale=lambda: fake.DEPTH_SCALE)
                device = SimpleNamespace(first_depth_sensor=lambda: depth_sensor)
                w, h = cfg.streams["color"][:2]
                intrinsics = SimpleNamespace(width=w, height=h, fx=0.95 * w, fy=0.95 * w, ppx=w / 2, ppy=h / 2,
                                             model="distortion.brown_conrady", coeffs=[0.0] * 5)
                video = SimpleNamespace(get_intrinsics=lambda: intrinsics)
                stream = SimpleNamespace(as_video_stream_profile=lambda: video)
                return SimpleNamespace(get_device=lambda: device, get_stream=lambda kind: stream)

            def wait_for_frames(self, timeout_ms=5000):
                if not fake.plugged:
                    raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
                fake.frames_sent += 1
                return fake._frameset(self.cfg, fake.frames_sent)

            def stop(self):
                fake.calls.append(("stop",))

        class align:  # noqa: N801
            def __init__(self, to):
                self.to = to

            def process(self, frames):
                fake.calls.append(("align", self.to))
                return frames

        self.config, self.pipeline, self.align = config, pipeline, align

    def unplug(self) -> None:
        self.plugged = False

    def _frameset(self, cfg, n: int):
        w, h, _, fps = cfg.streams["color"]
        color = np.zeros((h, w, 3), np.uint8)
        color[0, 0] = [n % 256, (n >> 8) % 256, 7]
        depth = np.full((h, w), 1000 + n, np.uint16) if "depth" in cfg.streams else None

        def frame(data):
            return SimpleNamespace(get_data=lambda: data, get_timestamp=lambda: 1000.0 * n / fps)

        return SimpleNamespace(get_color_frame=lambda: frame(color),
                               get_depth_frame=lambda: frame(depth) if depth is not None else None)
