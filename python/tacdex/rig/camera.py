"""Cameras: an Intel RealSense (pyrealsense2), a webcam (OpenCV), and a replay of a tacdex
log's images. Each stamps a frame on the rig's clock when it reaches the host; a camera
that stops delivering frames (unplugged) raises `DeviceUnavailable` naming it."""
from __future__ import annotations

from types import ModuleType
from typing import Optional

import numpy as np

from .clock import MONOTONIC, Clock
from .configs import OpenCVCameraConfig, RealSenseCameraConfig, ReplayCameraConfig
from .devices import CameraDevice
from .errors import DeviceUnavailable, RigConfigError
from .sdk import import_sdk
from .states import CameraFrame, CameraIntrinsics


class RealSenseCamera(CameraDevice):
    """Colour (RGB8), and depth (Z16, aligned to colour, in metres) when `config.depth`."""

    def __init__(self, config: RealSenseCameraConfig, clock: Clock = MONOTONIC, sdk: Optional[ModuleType] = None):
        super().__init__(clock)
        rs = sdk or import_sdk("camera", "pyrealsense2", "pip install pyrealsense2")
        self.config = config
        self.name = f"RealSense {config.port or '(first found)'}"
        self._rs = rs
        self._pipeline = rs.pipeline()
        cfg = rs.config()
        if config.port:
            cfg.enable_device(config.port)
        cfg.enable_stream(rs.stream.color, config.width, config.height, rs.format.rgb8, config.fps)
        if config.depth:
            cfg.enable_stream(rs.stream.depth, config.width, config.height, rs.format.z16, config.fps)
        try:
            profile = self._pipeline.start(cfg)
        except RuntimeError as e:  # pyrealsense2 reports a missing device or an unsupported mode so
            raise DeviceUnavailable("camera", f"cannot start {self.name} at {config.width}x{config.height} "
                                              f"{config.fps} fps: {e}") from e
        self._align = rs.align(rs.stream.color) if config.depth else None
        # m per Z16 unit (the episode log keeps depth in it); 0 without depth
        self.depth_scale = profile.get_device().first_depth_sensor().get_depth_scale() if config.depth else 0.0
        i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = CameraIntrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx),
                                           float(i.ppy), str(i.model), tuple(float(c) for c in i.coeffs))

    def read(self) -> CameraFrame:
        try:
            frames = self._pipeline.wait_for_frames(self.config.timeout_ms)
        except RuntimeError as e:
            raise DeviceUnavailable("camera", f"{self.name} delivered no frame within {self.config.timeout_ms} ms "
                                              f"({e}): is it unplugged?") from e
        t_ns = self.clock.now_ns()
        if self._align is not None:
            frames = self._align.process(frames)
        color = frames.get_color_frame()
        if not color:
            raise DeviceUnavailable("camera", f"{self.name} sent a frame set without colour")
        depth = None
        if self._align is not None:
            d = frames.get_depth_frame()
            depth = np.asanyarray(d.get_data()).astype(np.float32) * self.depth_scale
        image = np.array(np.asanyarray(color.get_data()), dtype=np.uint8)
        return CameraFrame(t_ns, image, depth, int(color.get_timestamp() * 1e6))

    def _close(self) -> None:
        self._pipeline.stop()


class OpenCVCamera(CameraDevice):
    def __init__(self, config: OpenCVCameraConfig, clock: Clock = MONOTONIC, sdk: Optional[ModuleType] = None):
        super().__init__(clock)
        cv2 = sdk or import_sdk("camera", "cv2", "pip install opencv-python-headless")
        self.config = config
        self._cv2 = cv2
        source = int(config.port) if config.port.isdigit() else config.port
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise DeviceUnavailable("camera", f"OpenCV cannot open camera {config.port!r}: is it plugged in?")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height)

    def read(self) -> CameraFrame:
        for _ in range(max(1, self.config.failures)):
            ok, bgr = self._cap.read()
            if ok and bgr is not None:
                t_ns = self.clock.now_ns()
                return CameraFrame(t_ns, np.ascontiguousarray(bgr[:, :, ::-1]))  # OpenCV is BGR
        raise DeviceUnavailable("camera", f"OpenCV camera {self.config.port!r} failed {self.config.failures} grabs "
                                          "in a row: is it unplugged?")

    def _close(self) -> None:
        self._cap.release()


class ReplayCamera(CameraDevice):
    """The images of one camera of a tacdex log, as a live camera on the rig's clock: `read()`
    returns the newest frame whose time since the log's first frame has passed on the clock
    since the first read, with its depth where the log has /depth/<camera>. At the end of
    the log: start over (`loop`) or report the camera gone."""

    def __init__(self, config: ReplayCameraConfig, clock: Clock = MONOTONIC, hand=None):
        super().__init__(clock)
        from tacdex.io import read_episode

        ep = read_episode(config.port, hand=hand)
        cameras = sorted(ep.images)
        if not cameras:
            raise RigConfigError(f"[camera] port: log {config.port} has no camera images")
        name = config.camera or (cameras[0] if len(cameras) == 1 else "")
        if name not in ep.images:
            raise RigConfigError(f"[camera] camera: log {config.port} has cameras {cameras}; "
                                 f"name one (got {config.camera!r})")
        keep = [i for i, data in enumerate(ep.images[name]) if data is not None]
        if not keep:
            raise RigConfigError(f"[camera] camera: log {config.port} camera {name!r} has no images on its timeline")
        self.config = config
        self.camera = name
        self._episode = ep
        self._frames = keep
        self._offsets = np.array([ep.timestamps[i] - ep.timestamps[keep[0]] for i in keep], dtype=np.int64)
        self._start_ns: int | None = None

    def __len__(self) -> int:
        return len(self._frames)

    def read(self) -> CameraFrame:
        now = self.clock.now_ns()
        if self._start_ns is None:
            self._start_ns = now
        elapsed = now - self._start_ns
        span = int(self._offsets[-1])
        if elapsed > span:
            if not self.config.loop:
                raise DeviceUnavailable("camera", f"replay of {self.config.port} ({self.camera}) ended after "
                                                  f"{len(self._frames)} frames ({span / 1e9:.2f} s)")
            elapsed %= max(span, 1)
        k = int(np.searchsorted(self._offsets, elapsed, side="right")) - 1
        i = self._frames[k]
        depth = self._episode.depth_m(self.camera, i) if self._episode.depth.get(self.camera) else None
        return CameraFrame(now, self._episode.image(self.camera, i), depth, device_t_ns=int(self._episode.timestamps[i]))
