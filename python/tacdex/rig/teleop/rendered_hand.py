"""A rendered human hand with known keypoints: a video a hand tracker can be checked on
offline (`tacdex track --render`).

A right hand made of MuJoCo primitives (an ellipsoid palm with metacarpal ridges and a
thenar pad, capsule phalanges of an adult's proportions, wrist crease to middle fingertip
0.189 m, a forearm), posed by 16 hinge joints and rendered offscreen, its palm to a camera
0.45 m away, level with the palm and to the little finger's side. What a photograph shows
and a tracker trained on photographs reads (`STYLE`): skin-coloured, the palm side lighter
and pinker than the back (the palm's face, the hypothenar pad, each phalanx's pad), the
palm's three creases and one at each finger joint, knuckles, nails on the back, the web at
the fingers' bases; shaded by a key light against a dark gradient. Without those cues (the
hand of earlier versions) MediaPipe cannot tell the palm from the back of a left hand: it
labels the hand either way from frame to frame and sees the curled fingers bent the other
way. Each frame's ground truth is the 21 keypoints in MediaPipe's order (wrist crease, then
each digit's base-to-tip joints and its tip), in metres in the world frame. MediaPipe Hands
0.10.21 finds this hand (its palm detector and landmark model, both trained on
photographs) in every frame of the default video (docs/rig.md has the figures)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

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


#: What the render looks like (`model_xml`): colours (RGB, 0..1), the lights and the
#: background; and which of the cues a photograph has are drawn.
STYLE = {
    "skin": (0.86, 0.66, 0.54),  # the back and sides of the hand
    "palm": (0.93, 0.73, 0.64),  # the palm side: lighter and pinker, as on most hands
    "crease": (0.62, 0.40, 0.33),
    "nail": (0.93, 0.78, 0.74),
    "background": ((0.16, 0.19, 0.24), (0.30, 0.33, 0.38)),  # the skybox's two colours
    "ambient": 0.28, "headlight": 0.35, "key": 0.55,
    "pads": True, "creases": True, "nails": True, "knuckles": True, "web": True,
}


def _rgba(name: str, style: dict) -> str:
    return " ".join(f"{v:.3f}" for v in style[name]) + " 1"


def _phalanx(k: int, length: float, radius: float, last: bool, style: dict) -> str:
    """One phalanx along +y, flexing towards +z (the palm side): a skin capsule, and the cues
    a photograph shows: the lighter palm-side pad, the crease at its base, a knuckle, a nail."""
    end = length - (radius if last else 0)
    xml = f'<geom type="capsule" fromto="0 0 0 0 {end:.4f} 0" size="{radius}" material="skin"/>'
    if style["pads"]:
        xml += (f'<geom type="capsule" fromto="0 {0.35 * radius:.4f} {0.35 * radius:.4f} 0 {end - 0.2 * radius:.4f} '
                f'{0.35 * radius:.4f}" size="{0.7 * radius:.4f}" material="palm"/>')
    if style["creases"]:
        xml += (f'<geom type="capsule" fromto="{-0.75 * radius:.4f} {0.1 * radius:.4f} {0.98 * radius:.4f} '
                f'{0.75 * radius:.4f} {0.1 * radius:.4f} {0.98 * radius:.4f}" size="0.0007" material="crease"/>')
    if style["knuckles"] and k > 0:
        xml += f'<geom type="sphere" pos="0 0 {-0.08 * radius:.4f}" size="{1.07 * radius:.4f}" material="skin"/>'
    if style["nails"] and last:
        xml += (f'<geom type="ellipsoid" pos="0 {0.55 * length:.4f} {-0.72 * radius:.4f}" '
                f'size="{0.62 * radius:.4f} {0.36 * length:.4f} {0.32 * radius:.4f}" material="nail"/>')
    return xml


def _digit(name: str, pos: str, orient: str, joints: tuple[str, ...], lengths, radii, style: dict) -> str:
    """A digit: three phalanges along +y, flexing about x (the first joint line may add
    another joint: the thumb's CMC), its tip a site at the last one's end."""
    xml, close = "", ""
    for k, (joint, length, radius) in enumerate(zip(joints, lengths, radii)):
        at = f'pos="{pos}" {orient}' if k == 0 else f'pos="0 {lengths[k - 1]} 0"'
        xml += f'<body name="{name}{k}" {at}>{joint}' + _phalanx(k, length, radius, k == 2, style)
        close += "</body>"
    return xml + f'<site name="{name}_tip" pos="0 {lengths[2]} 0" rgba="0 0 0 0"/>' + close


def _hinge(name: str, low: float, high: float, axis: str = "1 0 0") -> str:
    return f'<joint name="{name}" axis="{axis}" range="{low} {high}"/>'


def _finger(name: str, style: dict) -> str:
    (x, y), lengths, radii = FINGERS[name]
    joints = (_hinge(f"{name}_mcp", -0.3, 1.7), _hinge(f"{name}_pip", 0, 1.9), _hinge(f"{name}_dip", 0, 1.5))
    return _digit(name, f"{x} {y} 0", f'euler="0 0 {SPREAD[name]}"', joints, lengths, radii, style)


def _look_at(pos: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> tuple[str, str]:
    back = (pos - target) / np.linalg.norm(pos - target)
    x = np.cross(up, back)
    x /= np.linalg.norm(x)
    return " ".join(f"{v:.5f}" for v in pos), " ".join(f"{v:.5f}" for v in (*x, *np.cross(back, x)))


#: The default camera (`model_xml`'s arguments).
CAMERA = {"azimuth": -0.35, "elevation": 0.05, "distance": 0.45}

# the palm's surface (the palm-side ellipsoid): centre and half-axes, m
_PALM_FACE = ((0.0, 0.050, 0.005), (0.039, 0.044, 0.0105))


def _on_palm(x: float, y: float) -> float:
    """The height (z) of the palm's surface above (x, y), m."""
    (cx, cy, cz), (ax, ay, az) = _PALM_FACE
    return cz + az * float(np.sqrt(max(1.0 - ((x - cx) / ax) ** 2 - ((y - cy) / ay) ** 2, 0.0)))


def _crease(points) -> str:
    """A palm crease through `points` (x, y), a thin dark line on the palm's surface."""
    p = [(x, y, _on_palm(x, y) + 0.0002) for x, y in points]
    return "".join(f'<geom type="capsule" fromto="{" ".join(f"{v:.4f}" for v in (*a, *b))}" size="0.0008" '
                   'material="crease"/>' for a, b in zip(p, p[1:]))


def _palm(style: dict) -> str:
    """The palm: the metacarpals' ellipsoid and ridges, the thenar pad; the palm-side face,
    the hypothenar pad, the web at the fingers' bases and the three main creases."""
    xml = '<geom type="ellipsoid" pos="0 0.048 0" size="0.041 0.047 0.0145" material="skin"/>' + "".join(
        f'<geom type="capsule" fromto="{0.35 * x} 0.012 0 {x} {y - 0.004} 0" size="0.0125" material="skin"/>'
        for (x, y), _, _ in FINGERS.values())
    pad = "palm" if style["pads"] else "skin"
    xml += f'<geom type="ellipsoid" pos="0.022 0.028 0.006" euler="0 0 -0.5" size="0.017 0.026 0.012" material="{pad}"/>'
    if style["pads"]:
        (cx, cy, cz), (ax, ay, az) = _PALM_FACE
        xml += (f'<geom type="ellipsoid" pos="{cx} {cy} {cz}" size="{ax} {ay} {az}" material="palm"/>'
                '<geom type="ellipsoid" pos="-0.026 0.036 0.005" euler="0 0 0.1" size="0.014 0.030 0.0105" '
                'material="palm"/>')
    if style["web"]:
        xml += '<geom type="capsule" fromto="0.030 0.088 0.003 -0.030 0.079 0.003" size="0.0085" material="palm"/>'
    if style["creases"]:
        xml += _crease([(-0.037, 0.070), (-0.015, 0.076), (0.008, 0.080), (0.022, 0.084)])  # distal (heart line)
        xml += _crease([(0.033, 0.066), (0.012, 0.060), (-0.010, 0.053), (-0.030, 0.046)])  # proximal (head line)
        xml += _crease([(0.030, 0.064), (0.014, 0.048), (0.008, 0.030), (0.008, 0.012)])  # thenar (life line)
    return xml


def model_xml(azimuth: float = CAMERA["azimuth"], elevation: float = CAMERA["elevation"],
              distance: float = CAMERA["distance"], size: int = 256, style: Optional[dict] = None) -> str:
    """The hand's MJCF, with camera "view" `distance` m from the palm's centre, turned
    `azimuth` rad about the fingers' direction and `elevation` rad towards them; `style`:
    `STYLE`'s entries to change."""
    style = STYLE | (style or {})
    target = np.array([0.0, 0.07, 0.0])
    pos, xyaxes = _look_at(target + distance * np.array(
        [np.sin(azimuth) * np.cos(elevation), np.sin(elevation), np.cos(azimuth) * np.cos(elevation)]), target)
    thumb = _digit("thumb", "0.030 0.016 0.006", 'euler="0.3 0 -0.75"',
                   (_hinge("thumb_cmc_a", -0.5, 1.2, "0 0 1") + _hinge("thumb_cmc_f", -0.5, 1.2),
                    _hinge("thumb_mcp", -0.2, 1.2), _hinge("thumb_ip", -0.2, 1.4)),
                   (0.045, 0.032, 0.0265), (0.0125, 0.0100, 0.0090), style)
    # the forearm, out of the frame: a photograph's hand has one (the palm detector finds the
    # hand more often with it than with a stub of a wrist)
    forearm = '<geom type="capsule" fromto="0 -0.25 -0.001 0 -0.012 -0.001" size="0.026" material="skin"/>'
    a, h, k = style["ambient"], style["headlight"], style["key"]
    bg = [" ".join(f"{v:.3f}" for v in c) for c in style["background"]]
    return f"""<mujoco model="rendered_hand">
  <compiler angle="radian"/>
  <visual><headlight ambient="{a} {a} {a}" diffuse="{h} {h} {h}" specular="0.03 0.03 0.03"/>
    <global offwidth="{size}" offheight="{size}"/><quality offsamples="8"/></visual>
  <asset>
    <material name="skin" rgba="{_rgba('skin', style)}" specular="0.15" shininess="0.15"/>
    <material name="palm" rgba="{_rgba('palm', style)}" specular="0.1" shininess="0.1"/>
    <material name="crease" rgba="{_rgba('crease', style)}" specular="0" shininess="0"/>
    <material name="nail" rgba="{_rgba('nail', style)}" specular="0.5" shininess="0.6"/>
    <texture type="skybox" builtin="gradient" rgb1="{bg[0]}" rgb2="{bg[1]}" width="64" height="64"/></asset>
  <worldbody>
    <light pos="0.25 0.35 0.5" dir="-0.25 -0.35 -0.5" directional="true" diffuse="{k} {k} {k}" specular="0.1 0.1 0.1"/>
    <camera name="view" pos="{pos}" xyaxes="{xyaxes}" fovy="45"/>
    <body name="hand">
      <site name="wrist" pos="0 0 0" rgba="0 0 0 0"/>
      {forearm}{_palm(style)}{"".join(_finger(f, style) for f in FINGERS)}{thumb}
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


def random_key_poses(rng: np.random.Generator, n: int = 3) -> tuple:
    """The open hand, then `n` poses drawn from `rng`: each finger curled 0 to 0.9, the
    thumb's joints within the default video's range."""
    thumb_high = (0.5, 0.5, 0.4, 0.6)
    return KEY_POSES[:1] + tuple(({f: float(rng.uniform(0.0, 0.9)) for f in FINGERS},
                                  tuple(float(rng.uniform(0.0, h)) for h in thumb_high)) for _ in range(n))


def seeded_camera(rng: np.random.Generator) -> dict[str, float]:
    """The default camera moved a little: azimuth and elevation by up to 0.15 and 0.1 rad,
    the distance by up to 10 %."""
    return {"azimuth": CAMERA["azimuth"] + float(rng.uniform(-0.15, 0.15)),
            "elevation": CAMERA["elevation"] + float(rng.uniform(-0.1, 0.1)),
            "distance": CAMERA["distance"] * float(rng.uniform(0.9, 1.1))}


def render_hand_video(frames_between: int = 3, fps: float = 30.0, size: int = 256, seed: Optional[int] = None,
                      style: Optional[dict] = None, **camera) -> HandVideo:
    """The default video: the key poses in turn, `frames_between` frames from each to the
    next (interpolated joint by joint), rendered at `size` x `size`. `seed`: random key
    poses after the open hand, and the camera moved a little (`random_key_poses`,
    `seeded_camera`), for a measure over more than one video; `camera` overrides it."""
    import mujoco

    key_poses = KEY_POSES
    if seed is not None:
        rng = np.random.default_rng(seed)
        key_poses = random_key_poses(rng)
        camera = seeded_camera(rng) | camera
    model = mujoco.MjModel.from_xml_string(model_xml(size=size, style=style, **camera))
    data = mujoco.MjData(model)
    keys = [pose_qpos(*k) for k in key_poses]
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
