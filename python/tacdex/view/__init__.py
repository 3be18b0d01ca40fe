"""`tacdex view`: a tacdex log in the rerun viewer, laid out by a blueprint: the hand in 3D
at its measured joints with every taxel coloured by normal force, shear and force arrows,
the camera, and joints / actions / forces (and a rollout's predicted action chunks) on the
timeline. `source` reads logs and `scene` turns them into arrays (numpy only); `recording`
logs them into rerun (imported on use, so `tacdex --help` stays light); `live` does the same
for a capture while it runs (`--view` on the capture commands). docs/view.md.
"""
from __future__ import annotations

from pathlib import Path

from .scene import HandFrames, ViewConfig, hand_frames
from .source import ACTION_CHUNK_TOPIC, ViewSource, load_source, resolve_log

__all__ = ["ACTION_CHUNK_TOPIC", "HandFrames", "ViewConfig", "ViewSource", "default_rrd", "hand_frames", "load_source", "resolve_log", "view_log"]


def default_rrd(log, file: Path) -> Path:
    """Where `tacdex view LOG` writes its .rrd without --save: the current directory, never
    beside the log (a data directory may be shared, read-only, or read whole by training).
    A log of a directory is named after both: play_episode_0003.rrd."""
    log = Path(log)
    return Path(f"{log.resolve().name}_{file.stem}.rrd" if log.is_dir() else f"{file.stem}.rrd")


def view_log(log, save=None, spawn: bool = False, hand=None, episode=None, cfg: ViewConfig | None = None,
             screenshot=None, frame: int | None = None) -> dict:
    """Read LOG (an MCAP file or a directory of them), write it as an .rrd with its layout
    (`save`, default: `default_rrd`), and open it in a viewer (`spawn`) and/or render it
    headless to a PNG (`screenshot`, at `frame`, default: the frame of the largest net
    force). `hand`: the hand that made the log (a Hand, a shipped name or a description
    path; default: the shipped hand): it sizes every sensor and draws the hand.
    Returns {"rrd", "frames", "viewer_pid", "screenshot", "frame"}."""
    import numpy as np

    from ..tactile import as_hand
    from . import recording

    h = as_hand(hand)
    src = load_source(log, hand=h, episode=episode)
    rrd = save if save is not None else default_rrd(log, src.path)
    drawn = recording.write_rrd(src, h, rrd, cfg)
    out = {"rrd": str(rrd), "frames": len(src.episode), "viewer_pid": None, "screenshot": None, "frame": None}
    if spawn:
        try:
            out["viewer_pid"] = recording.open_viewer(rrd)
        except OSError as e:
            raise OSError(f"{e}; the recording is in {rrd} (open it where there is a display: rerun {rrd})") from e
    if screenshot is not None:
        if frame is None:
            frame = int(np.argmax(np.linalg.norm(drawn.net_force, axis=1)))
        if not 0 <= frame < len(src.episode):
            raise ValueError(f"--frame {frame}: the log has frames 0..{len(src.episode) - 1}")
        out["screenshot"], out["frame"] = str(recording.screenshot(rrd, screenshot, frame)), frame
    return out
