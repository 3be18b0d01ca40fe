"""The MuJoCo scene: the project's LEAP + PaXini description compiled by MuJoCo, plus the
sim-only parts (floating wrist, servos, tactile pads, taxel sites, table, lights, camera).

Nothing here changes the kinematics: the URDF is loaded as is (joint origins, axes and
limits), and pads/sites are placed at the hand description's published sensor poses. All
sim-only choices live in `SimConfig` so they are named, saved with play data and
overridable.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

import tacdex

#: Prefix of the names the scene builder gives to the sim-only elements it adds.
PAD_PREFIX = "pad_"
TAXEL_PREFIX = "taxel_"
SENSOR_SITE_PREFIX = "sensor_"
WRIST_MOCAP = "wrist_target"
WRIST_WELD = "wrist_weld"
DEFAULT_CAMERA = "diagonal"


@dataclass
class SimConfig:
    """Physical and rendering settings of the simulated hand (SI units)."""

    hand: str = "leap_paxini"
    timestep: float = 0.002
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    multiccd: bool = True
    # Servos (Dynamixel XC330 in current-based position mode on the LEAP hand): a stiff
    # position loop, torque limited to the URDF effort limit.
    kp: float = 3.0  # N m / rad
    joint_damping: float = 0.1  # N m s / rad
    armature: float = 0.001  # kg m^2 (reflected rotor inertia)
    frictionloss: float = 0.005  # N m
    # Wrist: a mocap target welded to the palm (the arm's end-effector control).
    wrist_solref: tuple[float, float] = (0.01, 1.0)
    gravity_compensation: bool = True  # the arm and servos hold the hand's own weight
    # Pads: PaXini elastomer, modelled as a convex shell through the taxel table (every taxel
    # on its outer surface, see pad_vertices).
    pad_friction: float = 1.0
    pad_solref: tuple[float, float] = (0.008, 1.0)
    pad_solimp: tuple[float, float, float] = (0.9, 0.97, 0.002)
    pad_margin_m: float = 0.0022  # how far the pad reaches past its outermost taxels
    pad_depth_m: float = 0.006  # pad thickness behind the taxel surface (into the link)
    tip_box_trim_m: float = 0.005  # shorten fingertip collision boxes distally by this
    # A fingertip box that stands out of its pad is sunk this far under it: about as deep as
    # a 10 N press sinks into the pad (1.3 mm). The index, middle and ring boxes stood 0.7 mm
    # out by the distal row (taxels 4 and 14) and took over a third of a press there. (Trimming
    # them further distally instead costs the flip expert: 188/200 at 8 mm.)
    tip_box_clearance_m: float = 0.0013
    # Camera: the paper's diagonal view of the workspace.
    width: int = 96
    height: int = 96
    camera_pos: tuple[float, float, float] = (0.42, -0.38, 0.40)
    camera_lookat: tuple[float, float, float] = (0.0, 0.0, 0.05)
    camera_fovy: float = 45.0
    table_height: float = 0.0  # world z of the table top

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class SensorLayout:
    """The hand description's sensors in a form the simulator uses (all float64, metres)."""

    names: list[str]
    links: list[str]
    types: list[str]
    origins: np.ndarray  # (S,3) sensor origin in the link frame (the sensor frame has the link's orientation)
    taxels: np.ndarray  # (S,15,3) taxel positions in the sensor frame
    force_axes: np.ndarray  # (S,3,3) sensor axes -> link axes
    newtons_per_count: np.ndarray  # (S,)
    joint_names: list[str]  # URDF joint names in driver order
    joint_limits: np.ndarray  # (16,2) driver order
    urdf: Path
    base_link: str

    @property
    def num_taxels(self) -> int:
        return int(self.taxels.shape[0] * self.taxels.shape[1])


def load_layout(hand: str | Path = "leap_paxini") -> SensorLayout:
    """Sensors and joints from the hand description, through `tacdex_core` (the one parser:
    the same numbers featurize and the driver use)."""
    path = tacdex.hand_description_path(hand)
    h = tacdex.load_hand(path)
    offsets = np.asarray(h.sensor_offsets, dtype=np.float64)
    taxel_offsets = np.asarray(h.taxel_offsets, dtype=np.float64)
    counts = {c for _, c in h.sensor_taxels}
    if counts != {15}:
        raise ValueError(f"the simulator expects 15 taxels per sensor, {path} has {sorted(counts)}")
    taxels = np.stack([taxel_offsets[a : a + n] for a, n in h.sensor_taxels])
    if not np.allclose(offsets[:, :3, :3], np.eye(3)):
        raise ValueError("the simulator expects sensor frames with their link's orientation")
    axes = np.asarray(h.force_axes, dtype=np.float64)
    urdf = Path(h.urdf_path)
    return SensorLayout(
        names=list(h.sensor_names),
        links=list(h.sensor_links),
        types=list(h.sensor_types),
        origins=offsets[:, :3, 3].copy(),
        taxels=taxels,
        force_axes=axes,
        newtons_per_count=np.asarray(h.newtons_per_count, dtype=np.float64),
        joint_names=list(h.joint_names),
        joint_limits=np.asarray(h.joint_limits, dtype=np.float64),
        urdf=urdf,
        base_link=h.base_link,
    )


def taxel_normals(taxels: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Outward normals (N,3) of a pad's outer surface at its taxels (sensor frame, unit).

    The outer surface is the convex hull of the taxels seen from -x (the backing closes it
    towards +x). A taxel's normal is the mean of the distinct hull faces that pass through
    it: its plane has every taxel on its inner side, so a sphere pressed along it touches
    the taxel itself, also on the tips' curved distal end, where -x is not the normal."""
    t = np.asarray(taxels, dtype=np.float64)
    i, j, k = _triples(len(t))
    n = np.cross(t[j] - t[i], t[k] - t[i])
    n *= -np.sign(n[:, :1])  # outward is -x
    length = np.linalg.norm(n, axis=1)
    keep = (length > 0) & (-n[:, 0] > 1e-6 * length)  # not degenerate, not a side wall
    n = n[keep] / length[keep, None]
    d = np.einsum("fc,fc->f", n, t[i[keep]])
    faces = (t @ n.T - d <= tol).all(axis=0)  # every taxel on the inner side
    # coplanar taxels give the same face from several triples: count each plane once
    planes = np.unique(np.round(np.c_[n[faces], d[faces]], 9), axis=0)
    through = np.abs(t @ planes[:, :3].T - planes[:, 3]) <= tol  # (N, planes)
    if not through.any(axis=1).all():
        raise ValueError(f"taxels {np.flatnonzero(~through.any(axis=1)).tolist()} lie inside their pad's convex outer surface, so no pad can pass through them")
    m = through @ planes[:, :3]
    return m / np.linalg.norm(m, axis=1, keepdims=True)


@functools.lru_cache(maxsize=None)
def _triples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.array(list(itertools.combinations(range(n), 3))).T)


def box_proud_of_pad(center: np.ndarray, half: np.ndarray, taxels: np.ndarray) -> float:
    """How far (m) the -x face of a box (centre and half sizes in the sensor frame) stands out
    of the pad's outer surface, over the span of the taxels.

    The pad lies inside every taxel's tangent plane, so the planes bound its surface from
    outside: a positive value is a box that surely breaks through, a negative one a box at
    most that far under the surface (between and past the taxels the surface can lie deeper
    than the planes)."""
    t = np.asarray(taxels, dtype=np.float64)
    n = taxel_normals(t)
    lo, hi = center - half, center + half
    y0, y1 = max(lo[1], t[:, 1].min()), min(hi[1], t[:, 1].max())
    z = np.unique(t[:, 2])
    z = z[(z >= lo[2]) & (z <= hi[2])]
    if y0 > y1 or len(z) == 0:
        return -np.inf  # the box is not under the taxels
    y = np.linspace(y0, y1, 200)
    yz = np.stack(np.meshgrid(y, z), -1).reshape(-1, 2)
    # each tangent plane's x at (y, z): n . (p - t_k) = 0
    plane_x = t[None, :, 0] - np.einsum("pkc,kc->pk", yz[:, None, :] - t[None, :, 1:], n[:, 1:]) / n[None, :, 0]
    return float((plane_x.max(axis=1) - lo[0]).max())


def pad_vertices(taxels: np.ndarray, margin: float, depth: float) -> np.ndarray:
    """Vertices (sensor frame) of a convex pad whose outer (-x) surface passes through the
    taxels and reaches `margin` past the outermost ones; `depth` of backing towards +x.

    The sensor's outward normal is -x (taxels sit at x ~ -3 mm): the backing goes to +x,
    into the link. The margin points start `margin` away along sensor y and z and sink
    towards +x until they are under every taxel's tangent plane: on a curved pad (the tips'
    distal end) a point shifted along y alone stands proud of the surface, and the hull
    would bury the taxels next to it (up to 1.4 mm deep) and carry the contacts off them."""
    t = np.asarray(taxels, dtype=np.float64)
    normals = taxel_normals(t)
    steps = np.array([(0, margin, 0), (0, -margin, 0), (0, 0, margin), (0, 0, -margin)])
    rim = (t[:, None, :] + steps[None]).reshape(-1, 3)
    above = np.einsum("pkc,kc->pk", rim[:, None, :] - t[None], normals)  # > 0: outside taxel k's plane
    rim[:, 0] += np.maximum(above / -normals[:, 0], 0.0).max(axis=1)
    outer = np.concatenate([t, rim])
    back = outer.copy()
    back[:, 0] = t[:, 0].max() + depth
    return np.concatenate([outer, back])


def _look_at(pos, target) -> tuple[list[float], list[float]]:
    """Camera xyaxes looking from pos at target with world z up."""
    pos = np.asarray(pos, float)
    fwd = np.asarray(target, float) - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return right.tolist(), up.tolist()


SceneHook = Callable[[mujoco.MjSpec], None]


def build_spec(config: SimConfig | None = None, layout: SensorLayout | None = None, *, scene: SceneHook | None = None) -> mujoco.MjSpec:
    """The scene as an editable `mujoco.MjSpec`: hand, pads, taxel sites, wrist, servos,
    table, lights and camera. `scene(spec)` may add objects (tasks add theirs this way)
    before the caller compiles it."""
    cfg = config or SimConfig()
    lay = layout or load_layout(cfg.hand)
    spec = mujoco.MjSpec.from_file(str(lay.urdf))
    spec.modelname = "tacdex_" + Path(lay.urdf).stem
    spec.option.timestep = cfg.timestep
    spec.option.integrator = {
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    }[cfg.integrator]
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if cfg.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.impratio = cfg.impratio
    if cfg.multiccd:
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_MULTICCD)
    spec.visual.global_.offwidth = max(640, cfg.width)
    spec.visual.global_.offheight = max(480, cfg.height)
    spec.visual.quality.shadowsize = 1024

    hand_bodies = [b for b in spec.bodies if b.name != "world"]
    palm = spec.body(lay.base_link)
    palm.add_freejoint(name="wrist")
    for b in hand_bodies:
        if cfg.gravity_compensation:
            b.gravcomp = 1.0
    hand_rgba = [0.15, 0.15, 0.17, 1.0]
    for g in spec.geoms:
        g.rgba = hand_rgba
        g.friction = [0.6, 0.01, 0.0002]

    # Servos, in driver order (the actuator vector is the driver's joint vector).
    for j in spec.joints:
        if j.type == mujoco.mjtJoint.mjJNT_HINGE:
            j.damping = cfg.joint_damping
            j.armature = cfg.armature
            j.frictionloss = cfg.frictionloss
    for name, (lo, hi) in zip(lay.joint_names, lay.joint_limits):
        joint = spec.joint(name)
        effort = 0.95
        a = spec.add_actuator(name=f"servo_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=cfg.kp)
        a.ctrllimited = True
        a.ctrlrange = [lo, hi]
        a.forcelimited = True
        a.forcerange = [-effort, effort]
        assert joint is not None

    # The description's fingertip boxes reach past the tip pads' wrap-around end: shorten
    # them distally (-y in these links) so the pad is what touches first. Where a box still
    # stands out of a pad on it (by the distal row of the index, middle and ring tips), sink
    # its pad side (-x) under that pad.
    for link in {l for l, t in zip(lay.links, lay.types) if t.endswith("tip")}:
        pads = [s for s, l in enumerate(lay.links) if l == link]
        for g in spec.body(link).geoms:
            if g.type == mujoco.mjtGeom.mjGEOM_BOX:
                g.size = [g.size[0], g.size[1] - cfg.tip_box_trim_m / 2, g.size[2]]
                g.pos = [g.pos[0], g.pos[1] + cfg.tip_box_trim_m / 2, g.pos[2]]
                out = max(box_proud_of_pad(np.asarray(g.pos) - lay.origins[s], np.asarray(g.size), lay.taxels[s]) for s in pads)
                if out > 0:
                    sink = out + cfg.tip_box_clearance_m
                    g.size = [g.size[0] - sink / 2, g.size[1], g.size[2]]
                    g.pos = [g.pos[0] + sink / 2, g.pos[1], g.pos[2]]

    # Pads and taxel sites at the published sensor poses.
    meshes = {}
    for t in sorted(set(lay.types)):
        k = lay.types.index(t)
        verts = pad_vertices(lay.taxels[k], cfg.pad_margin_m, cfg.pad_depth_m)
        meshes[t] = spec.add_mesh(name=f"pad_mesh_{t}", uservert=verts.reshape(-1).tolist())
    pad_rgba = [0.85, 0.85, 0.8, 1.0]
    for s, (name, link, t) in enumerate(zip(lay.names, lay.links, lay.types)):
        body = spec.body(link)
        o = lay.origins[s]
        g = body.add_geom(
            name=PAD_PREFIX + name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"pad_mesh_{t}", pos=o.tolist(), rgba=pad_rgba
        )
        g.friction = [cfg.pad_friction, 0.005, 0.0001]
        g.solref = list(cfg.pad_solref)
        g.solimp = list(cfg.pad_solimp) + [0.5, 2.0]
        g.priority = 1  # the pad's friction and softness win against objects
        body.add_site(name=SENSOR_SITE_PREFIX + name, pos=o.tolist(), size=[0.001, 0, 0], group=4)
        for i, p in enumerate(lay.taxels[s]):
            body.add_site(name=f"{TAXEL_PREFIX}{name}_{i:02d}", pos=(o + p).tolist(), size=[0.0006, 0, 0], rgba=[0.9, 0.2, 0.1, 1], group=3)

    # Don't let a finger's base collide with the palm it is mounted on (as in most LEAP
    # models): the description's boxes are coarse and overlap there at rest.
    for child in ("mcp_joint", "mcp_joint_2", "mcp_joint_3", "pip", "pip_2", "pip_3", "pip_4", "thumb_pip", "thumb_dip"):
        if spec.body(child) is not None:
            spec.add_exclude(bodyname1=lay.base_link, bodyname2=child)

    # Wrist: a mocap target welded to the palm.
    world = spec.worldbody
    target = world.add_body(name=WRIST_MOCAP, mocap=True, pos=[0, 0, 0.2])
    eq = spec.add_equality(
        name=WRIST_WELD, type=mujoco.mjtEq.mjEQ_WELD, name1=WRIST_MOCAP, name2=lay.base_link, objtype=mujoco.mjtObj.mjOBJ_BODY
    )
    eq.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1] + [0] * (len(eq.data) - 11), dtype=float)
    eq.solref = list(cfg.wrist_solref)

    # Table, floor, lights, camera.
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.55, 0.45, 0.35], rgb2=[0.5, 0.4, 0.3], width=256, height=256)
    spec.add_material(name="table_mat", textures=["", "grid"], texrepeat=[6, 6])
    zt = cfg.table_height
    table = world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.35, 0.35, 0.02], pos=[0, 0, zt - 0.02], material="table_mat")
    table.friction = [0.8, 0.005, 0.0001]
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], pos=[0, 0, zt - 0.75], rgba=[0.3, 0.3, 0.32, 1])
    world.add_light(name="key", pos=[0.3, -0.3, 1.2], dir=[-0.25, 0.25, -1], diffuse=[0.7, 0.7, 0.7], castshadow=True)
    world.add_light(name="fill", pos=[-0.5, 0.5, 1.0], dir=[0.5, -0.5, -1], diffuse=[0.3, 0.3, 0.3], castshadow=False)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    cam_pos = np.asarray(cfg.camera_pos, float) + [0, 0, zt]
    right, up = _look_at(cam_pos, np.asarray(cfg.camera_lookat, float) + [0, 0, zt])
    cam = world.add_camera(name=DEFAULT_CAMERA, pos=cam_pos.tolist(), fovy=cfg.camera_fovy)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = right + up

    if scene is not None:
        scene(spec)
    return spec
