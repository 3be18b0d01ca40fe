"""MP4 video for LeRobot datasets (codebase v3.0), through PyAV: the camera frames of many
episodes one after another in one file, and the frames read back.

LeRobot's own writer (`lerobot.datasets.video_utils.encode_video_frames`, lerobot 0.4.4) encodes
AV1 with SVT-AV1, pixel format yuv420p, a keyframe every 2 frames (`g=2`, so that a random frame
decodes fast) and CRF 30; this module uses the same settings. SVT-AV1 crashes the process
(SIGFPE, not an exception) on frames under 32 pixels a side (seen with av 15.1.0 at 16x16), so
smaller frames are encoded as H.264, which every LeRobot decoder reads as well.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ...runstate import atomic_write

LEROBOT_CODEC = "libsvtav1"
SMALL_FRAME_CODEC = "libx264"
MIN_AV1_SIDE = 64  # below this, H.264: SVT-AV1 crashed at 16 px and passed at 32 px; a margin kept
PIX_FMT = "yuv420p"
KEYFRAME_INTERVAL = 2
CRF = 30


@dataclass(frozen=True)
class VideoSettings:
    codec: str
    fps: int
    height: int
    width: int

    def options(self) -> dict[str, str]:
        opts = {"g": str(KEYFRAME_INTERVAL), "crf": str(CRF)}
        if self.codec == LEROBOT_CODEC:
            opts["preset"] = "12"  # LeRobot's default: the fastest
        return opts


def check_frame_size(height: int, width: int, what: str) -> None:
    # yuv420p stores colour at half resolution in both directions; the encoders refuse odd sizes
    if height % 2 or width % 2:
        raise ValueError(f"{what} is {height}x{width}: video needs an even height and width; "
                         "export without videos (videos=False, --no-videos) to store the frames as PNG")


def video_settings(height: int, width: int, fps: int) -> VideoSettings:
    codec = LEROBOT_CODEC if min(height, width) >= MIN_AV1_SIDE else SMALL_FRAME_CODEC
    return VideoSettings(codec, int(fps), int(height), int(width))


def write_video(path: str | os.PathLike, episodes: Iterable[np.ndarray], settings: VideoSettings) -> int:
    """Encode the (n, H, W, 3) uint8 frames of each episode in turn into one MP4 at `path`,
    frame k at time k / fps. Returns the number of frames written."""
    import av

    # SVT-AV1 prints a banner of 20 lines per file to stderr at its default level; 1 = errors only
    # (read when the encoder starts; a level the user set is kept)
    os.environ.setdefault("SVT_LOG", "1")
    count = 0

    def encode(tmp: Path) -> None:
        nonlocal count
        with av.open(str(tmp), "w", format="mp4") as out:
            stream = out.add_stream(settings.codec, rate=settings.fps, options=settings.options())
            stream.width, stream.height, stream.pix_fmt = settings.width, settings.height, PIX_FMT
            for frames in episodes:
                for frame in frames:
                    vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame, dtype=np.uint8), format="rgb24")
                    vf.pts, vf.time_base = count, Fraction(1, settings.fps)
                    out.mux(stream.encode(vf))
                    count += 1
            out.mux(stream.encode())  # flush the frames the encoder still holds

    atomic_write(path, encode, keep_suffix=True)
    return count


def video_info(path: str | os.PathLike) -> dict:
    """The `info` entry LeRobot records for a video feature (`get_video_info`'s keys)."""
    import av

    with av.open(str(path)) as f:
        s = f.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
            "has_audio": len(f.streams.audio) > 0,
        }


def read_frames(path: str | os.PathLike) -> Iterator[tuple[float, np.ndarray]]:
    """(time in seconds, (H, W, 3) uint8 frame) of every frame of the video, in order."""
    import av

    with av.open(str(path)) as f:
        for frame in f.decode(video=0):
            yield float(frame.time), frame.to_ndarray(format="rgb24")
