"""A tacdex log as a rerun recording, with a blueprint so the viewer opens laid out.

Entities (timelines `frame`: the episode's frame index, `time`: its log time):

- `world/hand`: the hand's base link in the world (the measured wrist pose where the log
  has one, else the origin); under it, in the base frame:
  `links/<link>` (a transform per frame, from the URDF's FK at the measured joints) with
  `visual_<k>` its URDF `<visual>` boxes / cylinders / capsules / spheres; `skeleton` (the
  tree's segments to links drawn by no primitive shape, e.g. mesh-only URDFs); `taxels`
  (a point per taxel coloured by normal force), `shear` (a shear arrow per taxel),
  `sensor_force` (each sensor's net force at its origin), `net_force` (at the centre of
  pressure).
- `world/action_chunk`: a rollout's predicted wrist path, from each predicted chunk on.
- `camera/<name>`: the camera images.
- `plots/joints`, `plots/actions`, `plots/net_force`, `plots/sensor_force`, and
  `plots/action_chunk/<k>`: chunk k's predicted actions on the frames they were meant for.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..runstate import atomic_write
from .scene import HandFrames, ViewConfig, colours, hand_frames, link_shapes, skeleton_links
from .source import ViewSource

APP_ID = "tacdex"
#: The action columns of the wrist position in an action vector (`tacdex.sim` names).
WRIST_XYZ = ("wrist_x", "wrist_y", "wrist_z")


def _indexes(src: ViewSource, frames: np.ndarray | None = None) -> list:
    """The timelines of rows `frames` of `src.episode` (`frame` counts on from
    `src.first_frame`); rows past the episode's end (a live chunk's future) get no `time`."""
    ep = src.episode
    frames = np.arange(len(ep)) if frames is None else np.asarray(frames)
    idx = [rr.TimeColumn("frame", sequence=frames + src.first_frame)]
    if not frames.size or frames.max() < len(ep):
        idx.append(rr.TimeColumn("time", timestamp=ep.timestamps[frames].astype("datetime64[ns]")))
    return idx


def _log_hand_geometry(rec: rr.RecordingStream, hand, frames: HandFrames, src: ViewSource, statics: bool) -> None:
    idx = _indexes(src)
    n = len(src.episode)
    for link, poses in zip(frames.link_names, np.swapaxes(frames.link_poses, 0, 1)):
        rec.send_columns(f"world/hand/links/{link}", indexes=idx,
                         columns=rr.Transform3D.columns(translation=poses[:, :3, 3], mat3x3=poses[:, :3, :3]))
    segments = skeleton_links(hand)
    if segments:
        p = frames.link_poses[:, :, :3, 3]
        strips = np.stack([p[:, [a for a, _ in segments]], p[:, [b for _, b in segments]]], axis=2)  # (N, E, 2, 3)
        rec.send_columns("world/hand/skeleton", indexes=idx,
                         columns=rr.LineStrips3D.columns(strips=strips.reshape(n * len(segments), 2, 3)).partition([len(segments)] * n))
    if statics:
        _log_hand_shapes(rec, hand, bool(segments))


def _log_hand_shapes(rec: rr.RecordingStream, hand, skeleton: bool) -> None:
    """What does not move in a link's frame: the URDF's shapes, the skeleton's style."""
    if skeleton:
        rec.log("world/hand/skeleton", rr.LineStrips3D.from_fields(radii=[0.002], colors=[[150, 150, 160]]), static=True)
    count: dict[str, int] = {}
    for v in link_shapes(hand):
        k = count.get(v["link"], 0)
        count[v["link"]] = k + 1
        path = f"world/hand/links/{v['link']}/visual_{k}"
        o = np.asarray(v["origin"])
        rec.log(path, rr.Transform3D(translation=o[:3, 3], mat3x3=o[:3, :3]), static=True)
        size, grey = v["size"], [170, 170, 180, 110]  # translucent: the taxels on the pads show through
        if v["shape"] == "box":
            shape = rr.Boxes3D(half_sizes=[[s / 2 for s in size]], colors=[grey], fill_mode="solid")
        elif v["shape"] == "cylinder":
            shape = rr.Cylinders3D(radii=[size[0]], lengths=[size[1]], colors=[grey], fill_mode="solid")
        elif v["shape"] == "capsule":  # rerun's capsule starts at the origin; the URDF's is centred
            shape = rr.Capsules3D(radii=[size[0]], lengths=[size[1]], translations=[[0, 0, -size[1] / 2]], colors=[grey])
        else:
            shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[grey], fill_mode="solid")
        rec.log(path, shape, static=True)


def _log_forces(rec: rr.RecordingStream, hand, frames: HandFrames, src: ViewSource, cfg: ViewConfig, vmax: float,
                statics: bool) -> None:
    idx = _indexes(src)
    n, t = frames.normal.shape
    rec.send_columns("world/hand/taxels", indexes=idx, columns=rr.Points3D.columns(
        positions=frames.taxel_xyz.reshape(-1, 3), colors=colours(frames.normal, vmax).reshape(-1, 3)).partition([t] * n))
    rec.send_columns("world/hand/shear", indexes=idx, columns=rr.Arrows3D.columns(
        origins=frames.taxel_xyz.reshape(-1, 3), vectors=(frames.shear * cfg.shear_m_per_unit).reshape(-1, 3)).partition([t] * n))
    s = hand.num_sensors
    rec.send_columns("world/hand/sensor_force", indexes=idx, columns=rr.Arrows3D.columns(
        origins=frames.sensor_origin.reshape(-1, 3), vectors=(frames.sensor_force * cfg.sensor_m_per_unit).reshape(-1, 3)).partition([s] * n))
    rec.send_columns("world/hand/net_force", indexes=idx, columns=rr.Arrows3D.columns(
        origins=frames.centre, vectors=frames.net_force * cfg.net_m_per_unit))
    if statics:
        rec.log("world/hand/taxels", rr.Points3D.from_fields(radii=[cfg.taxel_radius_m]), static=True)
        rec.log("world/hand/shear", rr.Arrows3D.from_fields(colors=[[255, 140, 0]], radii=[0.0004]), static=True)
        rec.log("world/hand/sensor_force", rr.Arrows3D.from_fields(colors=[[220, 40, 60]], radii=[0.0012],
                                                                   labels=list(hand.sensor_names), show_labels=False), static=True)
        rec.log("world/hand/net_force", rr.Arrows3D.from_fields(colors=[[30, 120, 255]], radii=[0.002],
                                                                labels=[f"net force ({frames.units})"]), static=True)


def _series(rec: rr.RecordingStream, path: str, values: np.ndarray, names: list[str], idx, statics: bool = True) -> None:
    if statics:
        rec.log(path, rr.SeriesLines(names=names), static=True)
    rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def _log_series(rec: rr.RecordingStream, hand, frames: HandFrames, src: ViewSource, statics: bool) -> None:
    ep, idx = src.episode, _indexes(src)
    if ep.joints.shape[1]:
        _series(rec, "plots/joints", ep.joints, list(ep.joint_names), idx, statics)
    if ep.actions.shape[1]:
        _series(rec, "plots/actions", ep.actions, src.action_names, idx, statics)
    net = np.concatenate([frames.net_force, np.linalg.norm(frames.net_force, axis=1, keepdims=True)], axis=1)
    _series(rec, "plots/net_force", net, [f"{a} ({frames.units})" for a in ("x", "y", "z", "|f|")], idx, statics)
    _series(rec, "plots/sensor_force", np.linalg.norm(frames.sensor_force, axis=2), list(hand.sensor_names), idx, statics)


def _log_chunks(rec: rr.RecordingStream, src: ViewSource) -> None:
    """Chunk k (numbered from `src.first_chunk`) on the frames it was sampled for: cut at the
    episode's end, except in a live stream, where those frames are still to come."""
    ep = src.episode
    n = len(ep)
    wrist = [src.action_names.index(c) for c in WRIST_XYZ] if set(WRIST_XYZ) <= set(src.action_names) else None
    for k, (frame, chunk) in enumerate(src.chunks, start=src.first_chunk):
        frames = np.arange(frame, frame + len(chunk) if src.live else min(frame + len(chunk), n))
        if frames.size:
            _series(rec, f"plots/action_chunk/{k}", chunk[: frames.size], [f"{a} (predicted)" for a in src.action_names],
                    _indexes(src, frames))
    if wrist is not None and src.chunks:
        at = np.asarray([f for f, _ in src.chunks])
        rec.send_columns("world/action_chunk", indexes=_indexes(src, at),
                         columns=rr.LineStrips3D.columns(strips=[c[:, wrist] for _, c in src.chunks]))
        rec.log("world/action_chunk", rr.LineStrips3D.from_fields(colors=[[0, 200, 120]], radii=[0.0015]), static=True)


def _log_wrist(rec: rr.RecordingStream, src: ViewSource) -> None:
    pose = src.episode.arm_pose
    if pose is None:
        return
    ok = np.isfinite(pose).all(axis=1)
    if not ok.any():
        return
    frames = np.flatnonzero(ok)
    wxyz = pose[ok, 3:7] / np.linalg.norm(pose[ok, 3:7], axis=1, keepdims=True)
    rec.send_columns("world/hand", indexes=_indexes(src, frames), columns=rr.Transform3D.columns(
        translation=pose[ok, :3], quaternion=wxyz[:, [1, 2, 3, 0]]))


def _log_images(rec: rr.RecordingStream, src: ViewSource) -> None:
    ep = src.episode
    for cam, images in ep.images.items():
        frames = np.asarray([i for i, im in enumerate(images) if im is not None], dtype=np.int64)
        if not frames.size:
            continue
        media = {"png": "image/png", "jpeg": "image/jpeg", "jpg": "image/jpeg"}.get(ep.image_formats.get(cam, ""))
        for i in frames:  # one row each: encoded images differ in size
            if isinstance(images[i], np.ndarray):  # a live frame, RGB as the camera gave it: no encoding on the loop
                rec.set_time("frame", sequence=int(i) + src.first_frame)
                rec.set_time("time", timestamp=np.datetime64(int(ep.timestamps[i]), "ns"))
                rec.log(f"camera/{cam}", rr.Image(images[i]))
                rec.reset_time()
                continue
            rec.send_columns(f"camera/{cam}", indexes=_indexes(src, np.asarray([i])),
                             columns=rr.EncodedImage.columns(blob=[images[i]], media_type=[media] if media else None))


def cameras(src: ViewSource) -> list[str]:
    return [cam for cam, images in src.episode.images.items() if any(im is not None for im in images)]


def _eye(src: ViewSource, frames: HandFrames) -> rrb.EyeControls3D:
    """Looking at the hand's taxels (their mean over the episode) from the side they face
    (from the links' mean origin towards them), 32 cm away, in the world frame."""
    target = frames.taxel_xyz.reshape(-1, 3).mean(axis=0)
    facing = target - frames.link_poses[:, :, :3, 3].reshape(-1, 3).mean(axis=0)
    facing = facing / max(np.linalg.norm(facing), 1e-9)
    pose = src.episode.arm_pose
    if pose is not None and np.isfinite(pose).all(axis=1).any():
        p = pose[np.isfinite(pose).all(axis=1)][0]
        w, u = p[3] / np.linalg.norm(p[3:7]), p[4:7] / np.linalg.norm(p[3:7])

        def rotate(v):  # q v q^-1
            return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))

        target, facing = rotate(target) + p[:3], rotate(facing)
    return rrb.EyeControls3D(position=target + 0.32 * facing, look_target=target, eye_up=[0, 0, 1])


def _fps(src: ViewSource) -> float | None:
    """Playback rate of the `frame` timeline: the log's own frame rate."""
    t = src.episode.timestamps
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return 1e9 / period if period > 0 else None


def blueprint(src: ViewSource, frames: HandFrames) -> rrb.Blueprint:
    """The layout: the hand in 3D beside the camera and the time series."""
    ep = src.episode
    right = [rrb.Spatial2DView(name=cam, origin=f"camera/{cam}") for cam in cameras(src)]
    if ep.joints.shape[1]:
        right.append(rrb.TimeSeriesView(name="joints (rad)", origin="plots/joints"))
    if ep.actions.shape[1]:
        contents = ["plots/actions/**"] + (["plots/action_chunk/**"] if src.chunks else [])
        right.append(rrb.TimeSeriesView(name="actions" + (" + predicted chunks" if src.chunks else ""),
                                        origin="plots", contents=contents))
    right.append(rrb.TimeSeriesView(name="net force", origin="plots/net_force"))
    right.append(rrb.TimeSeriesView(name="force per sensor", origin="plots/sensor_force"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(name=f"hand ({src.kind})", origin="world", eye_controls=_eye(src, frames)),
                       rrb.Vertical(*right), column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline="frame", fps=_fps(src)),
    )


def log_source(rec: rr.RecordingStream, src: ViewSource, hand, cfg: Optional[ViewConfig] = None,
               frames: Optional[HandFrames] = None) -> HandFrames:
    """Log everything of `src` into `rec`; returns the hand frames drawn."""
    cfg = cfg or ViewConfig()
    ep = src.episode
    if frames is None:
        frames = hand_frames(hand, ep.joint_names, ep.joints, ep.forces)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("info", rr.TextDocument(
        f"{src.path.name}: {len(ep)} frames ({src.kind}), hand {hand.name}, forces in {frames.units}"
        + (f"; {int(frames.joints_missing.sum())} frames without joints, drawn at 0" if frames.joints_missing.any() else "")),
        static=True)
    vmax = cfg.normal_max or max(float(np.nanmax(frames.normal, initial=0.0)), 1e-6)
    log_frames(rec, src, hand, cfg, frames, vmax, statics=True)
    return frames


def log_frames(rec: rr.RecordingStream, src: ViewSource, hand, cfg: ViewConfig, frames: HandFrames, vmax: float,
               statics: bool) -> None:
    """The frames of `src` (drawn as `frames`, normal force `vmax` at the top of the colour
    map); `statics`: also what does not change per frame (shapes, styles, series names),
    which a live stream logs with its first frames only."""
    _log_wrist(rec, src)
    _log_hand_geometry(rec, hand, frames, src, statics)
    _log_forces(rec, hand, frames, src, cfg, vmax, statics)
    _log_series(rec, hand, frames, src, statics)
    _log_chunks(rec, src)
    _log_images(rec, src)


def has_display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_executable() -> str:
    """The rerun viewer binary that rerun-sdk's wheel ships (RERUN_CLI_PATH overrides it)."""
    import os
    import shutil
    import sys

    import rerun_cli

    exe = os.environ.get("RERUN_CLI_PATH") or str(Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun"))
    if Path(exe).is_file():
        return exe
    found = shutil.which("rerun")
    if found is None:
        raise OSError(f"no rerun viewer binary at {exe} or on PATH: install rerun-sdk (pip install 'tacdex[view]')")
    return found


def write_rrd(src: ViewSource, hand, path: str | Path, cfg: Optional[ViewConfig] = None) -> HandFrames:
    """`src` as an .rrd file with its blueprint; returns the hand frames drawn."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ep = src.episode
    frames = hand_frames(hand, ep.joint_names, ep.joints, ep.forces)
    rec = rr.RecordingStream(APP_ID, recording_id=src.path.stem)

    def write(tmp: Path) -> None:  # a kill leaves no half-written .rrd under the name asked for
        rec.save(str(tmp), default_blueprint=blueprint(src, frames))
        log_source(rec, src, hand, cfg, frames)
        rec.flush()
        rec.disconnect()

    atomic_write(path, write, keep_suffix=True)
    return frames


#: The port of rerun's viewer: a live stream goes to the viewer already open there, if any
#: (as rerun's own `spawn` does), else to one started on it.
VIEWER_PORT = 9876


def start_viewer(args: list[str], wait_s: float = 2.0) -> int:
    """Start a rerun viewer window (a detached process) with `args` and give it `wait_s` to
    fail, as it does at once where it cannot open the display; its pid. OSError naming the
    cause (the viewer's own last error line) when it exits in that time."""
    import re
    import subprocess
    import tempfile

    # A file, not a pipe: a viewer that lives on must never block on a full pipe.
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen([viewer_executable(), *args], start_new_session=True, stdout=subprocess.DEVNULL, stderr=err)
    try:
        status = proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        return proc.pid
    err.seek(0)
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", line).strip() for line in err.read().decode(errors="replace").splitlines()]
    lines = [line for line in lines if line]
    cause = next((line for line in reversed(lines) if line.startswith("Error")), lines[-1] if lines else "no message")
    raise OSError(f"the rerun viewer exited as it started (status {status}; a display it cannot open?): {cause}")


def open_viewer(rrd: str | Path) -> int:
    """Open `rrd` in a rerun viewer window (a detached process); its pid."""
    return start_viewer([str(rrd)])


def live_viewer_url() -> str:
    """The gRPC address of a viewer window for a live stream: the one open on VIEWER_PORT,
    else a new one started there (OSError when it cannot start)."""
    import socket

    with socket.socket() as s:
        listening = s.connect_ex(("127.0.0.1", VIEWER_PORT)) == 0
    if not listening:
        start_viewer(["--port", str(VIEWER_PORT), "--expect-data-soon"])
    return f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def vulkan_missing() -> bool:
    """True where the Vulkan loader would find no driver manifest (ICD file): none that
    VK_DRIVER_FILES (or the older VK_ICD_FILENAMES) names, else none in the folders it
    searches. rerun's headless viewer then fails with a bare "transport error". Linux only:
    elsewhere (macOS, Windows) drivers are not files to look for."""
    import glob
    import os
    import sys

    if not sys.platform.startswith("linux"):
        return False
    named = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
    if named:
        return not any(Path(f).exists() for f in named.split(os.pathsep))
    data = os.environ.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share"
    folders = ["/etc/xdg", "/etc", os.path.expanduser("~/.local/share"), *data.split(os.pathsep)]
    return not any(glob.glob(os.path.join(d, "vulkan", "icd.d", "*.json")) for d in folders if d)


def screenshot(rrd: str | Path, png: str | Path, frame: int, size: tuple[int, int] = (1600, 900),
               settle_s: float = 10.0) -> Path:
    """Render `rrd` at `frame` in a headless viewer (no window, no display; it needs a Vulkan
    adapter: a GPU, or Mesa's lavapipe on a CPU) and save the window as `png`. `settle_s`:
    how long the viewer gets to load and draw before the picture is taken."""
    import time

    if vulkan_missing():
        raise OSError("--screenshot: no Vulkan driver (no ICD manifest in /etc/vulkan/icd.d, /usr/share/vulkan/icd.d, "
                      "... or VK_DRIVER_FILES), which rerun's headless viewer needs: a GPU's, or Mesa's lavapipe on a "
                      "CPU (apt-get install mesa-vulkan-drivers)")
    viewer = rr.Viewer.spawn(headless=True, port=_free_port(), hide_welcome_screen=True,
                             executable_path=viewer_executable(), extra_args=["--window-size", f"{size[0]}x{size[1]}"])
    try:
        viewer.open(str(rrd))
        viewer.set_time("frame", sequence=int(frame), play_state="paused")
        time.sleep(settle_s)
        png = Path(png)
        png.parent.mkdir(parents=True, exist_ok=True)
        viewer.save_screenshot(str(png.resolve()))
    finally:
        viewer.quit()
    return png
