"""A rendered human hand with known keypoints: a video a hand tracker can be checked on
offline (`tacdex track --render`).

A right hand made of MuJoCo primitives (an ellipsoid palm with metacarpal ridges and a
thenar pad, capsule phalanges of an adult's proportions, wrist crease to middle fingertip
0.189 m, skin-coloured), posed by 16 hinge joints and rendered offscreen from a camera below
and beside the palm. Each frame's ground truth is the 21 keypoints in MediaPipe's order
(wrist crease, then each digit's base-to-tip joints and its tip), in metres in the world
frame. MediaPipe Hands 0.10.21 finds this hand (its palm detector and landmark model, both
trained on photographs): on the default video it tracks every frame."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# finger: its base (x, y) on the palm; phalanx lengths; radii. Right hand, palm +z, fingers +y.
FINGERS = {
    "index": ((0.033, 0.088), (0.042, 0.025, 0.020), (0.0095, 0.0085, 0.0078)),
    "middle": ((0.011, 0.092), (0.047, 0.029, 0.021), (0.0098, 0.0088, 0.0080)),
    "ring": ((-0.011, 0.088), (0.043, 0.027, 0.021), (0.0092, 0.0083, 0.0076)),
    "pinky": ((-0.032, 0.078), (0.034, 0.020, 0.018), (0.0082, 0.0074, 0.0068)),
}
SPREAD = {"index": -0.06, "middle": 0.0, "ring": 0.06, "pinky": 0.12}  # rad about the palm normal
THUMB_JOINTS = ("thumb_cmc_a", "thumb_cmc_f", "thumb_mcp", "thumb_ip")
#: MediaPipe's 21 keypoints, as this model's sites ("wrist", "*_tip") and bodies.
KEYPOINT_PARTS = ("wrist", "thumb0", "thumb1", "thumb2", "thumb_tip") + tuple(
    part for f in FINGERS for part in (f + "0", f + "1", f + "2", f + "_tip"))


def _digit(name: str, pos: str, euler: str, joints: tuple[str, ...], lengths, radii) -> str:
    """A digit: three capsule phalanges along +y, flexing about x (the first joint line
    may add another joint: the thumb's CMC), its tip a site at the last one's end."""
    xml, close = "", ""
    for k, (joint, length, radius) in enumerate(zip(joints, lengths, radii)):
        at = f'pos="{pos}" euler="{euler}"' if k == 0 else f'pos="0 {lengths[k - 1]} 0"'
        xml += f'<body name="{name}{k}" {at}>{joint}'
        xml += f'<geom type="capsule" fromto="0 0 0 0 {length - (radius if k == 2 else 0)} 0" size="{radius}" material="skin"/>'
        close += "</body>"
    return xml + f'<site name="{name}_tip" pos="0 {lengths[2]} 0" rgba="0 0 0 0"/>' + close


def _hinge(name: str, low: float, high: float, axis: str = "1 0 0") -> str:
    return f'<joint name="{name}" axis="{axis}" range="{low} {high}"/>'


def _finger(name: str) -> str:
    (x, y), lengths, radii = FINGERS[name]
    joints = (_hinge(f"{name}_mcp", -0.3, 1.7), _hinge(f"{name}_pip", 0, 1.9), _hinge(f"{name}_dip", 0, 1.5))
    return _digit(name, f"{x} {y} 0", f"0 0 {SPREAD[name]}", joints, lengths, radii)


def _look_at(pos: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> tuple[str, str]:
    back = (pos - target) / np.linalg.norm(pos - target)
    x = np.cross(up, back)
    x /= np.linalg.norm(x)
    return " ".join(f"{v:.5f}" for v in pos), " ".join(f"{v:.5f}" for v in (*x, *np.cross(back, x)))


def model_xml(azimuth: float = -0.35, elevation: float = -0.45, distance: float = 0.32, size: int = 256) -> str:
    """The hand's MJCF, with camera "view" `distance` m from the palm's centre, turned
    `azimuth` rad about the fingers' direction and `elevation` rad towards them."""
    target = np.array([0.0, 0.07, 0.0])
    pos, xyaxes = _look_at(target + distance * np.array(
        [np.sin(azimuth) * np.cos(elevation), np.sin(elevation), np.cos(azimuth) * np.cos(elevation)]), target)
    palm = '<geom type="ellipsoid" pos="0 0.048 0" size="0.041 0.047 0.0145" material="skin"/>' + "".join(
        f'<geom type="capsule" fromto="{0.35 * x} 0.012 0 {x} {y - 0.004} 0" size="0.0125" material="skin"/>'
        for (x, y), _, _ in FINGERS.values()) + \
        '<geom type="ellipsoid" pos="0.022 0.028 0.006" euler="0 0 -0.5" size="0.017 0.026 0.012" material="skin"/>'
    thumb = _digit("thumb", "0.030 0.016 0.006", "0.3 0 -0.75",
                   (_hinge("thumb_cmc_a", -0.5, 1.2, "0 0 1") + _hinge("thumb_cmc_f", -0.5, 1.2),
                    _hinge("thumb_mcp", -0.2, 1.2), _hinge("thumb_ip", -0.2, 1.4)),
                   (0.045, 0.032, 0.0265), (0.0125, 0.0100, 0.0090))
    return f"""<mujoco model="rendered_hand">
  <compiler angle="radian"/>
  <visual><headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <global offwidth="{size}" offheight="{size}"/></visual>
  <asset><material name="skin" rgba="0.88 0.70 0.58 1" specular="0.1" shininess="0.1"/>
    <texture type="skybox" builtin="flat" rgb1="0.35 0.38 0.42" rgb2="0.35 0.38 0.42" width="16" height="16"/></asset>
  <worldbody>
    <light pos="0.1 0.2 0.6" dir="-0.1 -0.2 -1" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <camera name="view" pos="{pos}" xyaxes="{xyaxes}" fovy="45"/>
    <body name="hand">
      <site name="wrist" pos="0 0 0" rgba="0 0 0 0"/>
      <geom type="capsule" fromto="0 -0.06 0 0 -0.005 0" size="0.022" material="skin"/>
      {palm}{"".join(_finger(f) for f in FINGERS)}{thumb}
    </body>
  </worldbody>
</mujoco>"""


#: Key poses of the default video: each finger's curl (0 open .. 1 curled; its MCP, PIP and
#: DIP at 1.0, 1.1 and 0.8 times it, rad) and the thumb's four joints (rad).
KEY_POSES = (
    ({"index": 0.0, "middle": 0.0, "ring": 0.0, "pinky": 0.0}, (0.0, 0.0, 0.0, 0.0)),
    ({"index": 0.5, "middle": 0.6, "ring": 0.7, "pinky": 0.8}, (0.3, 0.3, 0.3, 0.4)),
    ({"index": 0.2, "middle": 0.9, "ring": 0.9, "pinky": 0.9}, (0.5, 0.4, 0.4, 0.5)),
    ({"index": 0.9, "middle": 0.3, "ring": 0.1, "pinky": 0.0}, (0.2, 0.5, 0.3, 0.6)),
)


def pose_qpos(curls: dict[str, float], thumb: tuple[float, ...]) -> dict[str, float]:
    q = {f"{f}_{j}": c * g for f, c in curls.items() for j, g in zip(("mcp", "pip", "dip"), (1.0, 1.1, 0.8))}
    return q | dict(zip(THUMB_JOINTS, thumb))


@dataclass(frozen=True)
class HandVideo:
    frames: np.ndarray  # (N, H, W, 3) uint8 RGB
    t_ns: np.ndarray  # (N,) int64
    truth: np.ndarray  # (N, 21, 3) the keypoints, MediaPipe's order, world frame, m

    def save(self, path: str | os.PathLike) -> Path:
        """An .npz the tracker reads (`frames`, `t_ns`) with the ground truth (`truth`)."""
        path = Path(path)
        np.savez_compressed(path, frames=self.frames, t_ns=self.t_ns, truth=self.truth)
        return path


def render_hand_video(frames_between: int = 3, fps: float = 30.0, size: int = 256, **camera) -> HandVideo:
    """The default video: the key poses in turn, `frames_between` frames from each to the
    next (interpolated joint by joint), rendered at `size` x `size`."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(model_xml(size=size, **camera))
    data = mujoco.MjData(model)
    keys = [pose_qpos(*k) for k in KEY_POSES]
    poses = [{j: (1 - s) * a[j] + s * b[j] for j in a} for a, b in zip(keys, keys[1:])
             for s in np.arange(frames_between) / frames_between] + [keys[-1]]
    images, truth = [], []
    with mujoco.Renderer(model, size, size) as renderer:
        for q in poses:
            data.qpos[:] = 0
            for joint, v in q.items():
                data.qpos[model.joint(joint).qposadr[0]] = v
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, "view")
            images.append(renderer.render().copy())
            truth.append(np.array([data.site(p).xpos if p == "wrist" or p.endswith("_tip") else data.body(p).xpos
                                   for p in KEYPOINT_PARTS]))  # copies: xpos are views into data
    t_ns = (np.arange(len(images)) * 1e9 / fps).astype(np.int64)
    return HandVideo(np.stack(images), t_ns, np.asarray(truth, dtype=np.float64))
