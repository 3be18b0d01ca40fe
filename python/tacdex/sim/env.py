"""`HandSim`: the simulated LEAP + PaXini hand, stepping, sensing and rendering.

Everything it reports is in the real system's format: joints (16,) in the driver's order,
raw tactile counts (120,3) int16 in sensor axes and description order, RGB images
(H,W,3) uint8 from the diagonal camera. Joint targets are given in the driver order too.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from .model import (
    DEFAULT_CAMERA,
    PAD_PREFIX,
    SENSOR_SITE_PREFIX,
    TAXEL_PREFIX,
    WRIST_MOCAP,
    SceneHook,
    SensorLayout,
    SimConfig,
    build_spec,
    load_layout,
)
from .taxels import TaxelConfig, TaxelModel

#: A wrist orientation with the palm facing down (palm_lower -z is the palm side) and the
#: fingers pointing along world +x: the palm_lower frame's identity.
PALM_DOWN = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass
class PadContact:
    """One contact on a pad: sensor index, point in the sensor frame (m), force the other
    body exerts on the pad in link axes (N), and the other geom's id."""

    sensor: int
    point: np.ndarray
    force: np.ndarray
    other_geom: int


def ensure_gl_backend() -> str:
    """Pick an offscreen GL backend before mujoco creates a context (EGL, else OSMesa)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa" if os.environ["MUJOCO_GL"] == "osmesa" else os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]


class HandSim:
    """The hand in its scene. `scene(spec)` adds objects before compiling (see
    `tacdex.sim.objects`); `taxels=False` skips the tactile model (for speed)."""

    def __init__(
        self,
        config: SimConfig | None = None,
        taxel_config: TaxelConfig | None = None,
        *,
        scene: SceneHook | None = None,
        seed: int | None = 0,
        layout: SensorLayout | None = None,
        taxels: bool = True,
    ):
        self.config = config or SimConfig()
        self.layout = layout or load_layout(self.config.hand)
        self.spec = build_spec(self.config, self.layout, scene=scene)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.taxels_enabled = taxels
        self.taxel_model = TaxelModel(self.layout.taxels, self.layout.force_axes, self.layout.newtons_per_count, taxel_config)
        self.rng = np.random.default_rng(seed)
        m = self.model
        lay = self.layout
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in lay.joint_names]
        if min(jids) < 0:
            raise ValueError(f"joints {lay.joint_names} not all in the compiled model")
        self.joint_qpos = np.array([m.jnt_qposadr[j] for j in jids])
        self.joint_qvel = np.array([m.jnt_dofadr[j] for j in jids])
        self.actuators = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_{n}") for n in lay.joint_names])
        self.ctrl_range = m.actuator_ctrlrange[self.actuators].copy()
        self.pad_geoms = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, PAD_PREFIX + n) for n in lay.names])
        self.geom_sensor = np.full(m.ngeom, -1, dtype=np.int64)
        self.geom_sensor[self.pad_geoms] = np.arange(len(self.pad_geoms))
        self.sensor_bodies = m.geom_bodyid[self.pad_geoms].copy()
        self.taxel_sites = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{TAXEL_PREFIX}{n}_{i:02d}") for n in lay.names for i in range(lay.taxels.shape[1])]
        )
        self.sensor_sites = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, SENSOR_SITE_PREFIX + n) for n in lay.names])
        self.palm_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, lay.base_link)
        self.mocap = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, WRIST_MOCAP)]
        wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wrist")
        self.wrist_qpos = m.jnt_qposadr[wrist]
        self.wrist_qvel = m.jnt_dofadr[wrist]
        self.hand_bodies = set(range(self.palm_body, self.palm_body + 1))
        for b in range(m.nbody):
            root = b
            while root != 0 and root != self.palm_body:
                root = m.body_parentid[root]
            if root == self.palm_body:
                self.hand_bodies.add(b)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._f6 = np.zeros(6)
        self._scratch: mujoco.MjData | None = None  # fk's kinematics copy, made on first use
        self.reset()

    # ---- state -----------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        return self.layout.joint_names

    @property
    def sensor_names(self) -> list[str]:
        return self.layout.names

    @property
    def control_dt(self) -> float:
        return self.model.opt.timestep

    def reset(self, wrist_pos=(0.0, 0.0, 0.2), wrist_quat=PALM_DOWN, joints=None, seed: int | None = None) -> None:
        """Rest state: the wrist (and its mocap target) at the pose, joints at `joints`
        (driver order; default zeros clipped to the limits) with matching servo targets."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q = np.zeros(len(self.joint_qpos)) if joints is None else np.asarray(joints, float)
        q = np.clip(q, self.ctrl_range[:, 0], self.ctrl_range[:, 1])
        d.qpos[self.joint_qpos] = q
        d.ctrl[self.actuators] = q
        self.set_wrist(wrist_pos, wrist_quat)
        d.qpos[self.wrist_qpos : self.wrist_qpos + 3] = wrist_pos
        d.qpos[self.wrist_qpos + 3 : self.wrist_qpos + 7] = np.asarray(wrist_quat, float) / np.linalg.norm(wrist_quat)
        mujoco.mj_forward(m, d)

    def set_wrist(self, pos, quat=PALM_DOWN) -> None:
        """Target pose of the palm_lower frame in the world (the arm's end-effector command)."""
        self.data.mocap_pos[self.mocap] = pos
        q = np.asarray(quat, float)
        self.data.mocap_quat[self.mocap] = q / np.linalg.norm(q)

    def wrist_target(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.mocap_pos[self.mocap].copy(), self.data.mocap_quat[self.mocap].copy()

    def wrist_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual palm_lower pose (position, wxyz quaternion) in the world."""
        return self.data.xpos[self.palm_body].copy(), self.data.xquat[self.palm_body].copy()

    def set_joint_targets(self, q) -> None:
        """Servo targets (16,), driver order, clipped to the joint limits."""
        q = np.asarray(q, float)
        self.data.ctrl[self.actuators] = np.clip(q, self.ctrl_range[:, 0], self.ctrl_range[:, 1])

    def joint_targets(self) -> np.ndarray:
        return self.data.ctrl[self.actuators].copy()

    def joints(self) -> np.ndarray:
        """Joint positions (16,) rad in driver order, as the driver reports them."""
        return self.data.qpos[self.joint_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self.joint_qvel].copy()

    def set_joints(self, q) -> None:
        """Teleport the joints (driver order) and recompute kinematics (no dynamics)."""
        self.data.qpos[self.joint_qpos] = q
        self.data.qvel[self.joint_qvel] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        """Advance `n` physics steps."""
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    # ---- touch -----------------------------------------------------------------------
    def pad_contacts(self) -> list[PadContact]:
        """The current contacts on the pads (a pad-pad contact gives one for each pad)."""
        m, d = self.model, self.data
        out: list[PadContact] = []
        n = d.ncon
        if n == 0:
            return out
        geoms = d.contact.geom[:n]
        hits = np.nonzero((self.geom_sensor[geoms] >= 0).any(axis=1) & (d.contact.efc_address[:n] >= 0))[0]
        origins = self.layout.origins
        for i in hits:
            mujoco.mj_contactForce(m, d, int(i), self._f6)
            frame = d.contact.frame[i].reshape(3, 3)
            f_on_g2 = frame.T @ self._f6[:3]  # contact normal points from geom1 to geom2
            pos = d.contact.pos[i]
            for side, sign in ((0, -1.0), (1, 1.0)):
                s = self.geom_sensor[geoms[i, side]]
                if s < 0:
                    continue
                b = self.sensor_bodies[s]
                rot = d.xmat[b].reshape(3, 3)
                point = rot.T @ (pos - d.xpos[b]) - origins[s]
                out.append(PadContact(int(s), point, rot.T @ (sign * f_on_g2), int(geoms[i, 1 - side])))
        return out

    def pad_forces(self) -> np.ndarray:
        """Total contact force on each pad (S,3), link axes, N (straight from the contacts)."""
        out = np.zeros((len(self.layout.names), 3))
        for c in self.pad_contacts():
            out[c.sensor] += c.force
        return out

    def taxel_forces(self) -> np.ndarray:
        """Taxel forces (120,3) in link axes, N, before quantisation."""
        cs = self.pad_contacts()
        if not cs:
            return np.zeros((self.taxel_model.num_taxels, 3))
        return self.taxel_model.spread(
            np.array([c.sensor for c in cs]), np.array([c.point for c in cs]), np.array([c.force for c in cs])
        )

    def tactile(self, noise: bool = True) -> np.ndarray:
        """Raw counts (120,3) int16, sensor axes, description order: what the driver logs."""
        if not self.taxels_enabled:
            return np.zeros((self.taxel_model.num_taxels, 3), dtype=np.int16)
        return self.taxel_model.counts(self.taxel_forces(), self.rng if noise else None)

    # ---- geometry --------------------------------------------------------------------
    def _to_base(self, xyz: np.ndarray) -> np.ndarray:
        rot = self.data.xmat[self.palm_body].reshape(3, 3)
        return (xyz - self.data.xpos[self.palm_body]) @ rot

    def taxel_positions(self, frame: str = "base") -> np.ndarray:
        """Taxel positions (120,3) from the model's sites, in the hand's base frame
        (palm_lower; as featurize's taxel_xyz) or the world."""
        xyz = self.data.site_xpos[self.taxel_sites]
        return xyz.copy() if frame == "world" else self._to_base(xyz)

    def sensor_poses(self, frame: str = "base") -> np.ndarray:
        """Sensor origin poses (S,4,4) in the base frame or the world."""
        d = self.data
        out = np.tile(np.eye(4), (len(self.sensor_sites), 1, 1))
        out[:, :3, :3] = d.site_xmat[self.sensor_sites].reshape(-1, 3, 3)
        out[:, :3, 3] = d.site_xpos[self.sensor_sites]
        if frame != "world":
            rot = d.xmat[self.palm_body].reshape(3, 3)
            out[:, :3, :3] = rot.T @ out[:, :3, :3]
            out[:, :3, 3] = self._to_base(out[:, :3, 3])
        return out

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.model.body(name).id
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    def fk(self, wrist_pos, wrist_quat, joints) -> mujoco.MjData:
        """Kinematics for a wrist pose and joints (driver order) on a scratch copy, which the
        next call overwrites (the simulation state is untouched). After a step, `data`'s own
        poses are those of the step's start, a step behind the joints the driver reports."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.model)
        d = self._scratch
        d.qpos[:] = self.data.qpos
        d.qpos[self.wrist_qpos : self.wrist_qpos + 3] = wrist_pos
        d.qpos[self.wrist_qpos + 3 : self.wrist_qpos + 7] = np.asarray(wrist_quat, float) / np.linalg.norm(wrist_quat)
        d.qpos[self.joint_qpos] = joints
        mujoco.mj_kinematics(self.model, d)
        return d

    def fk_taxels(self, wrist_pos, wrist_quat, joints) -> np.ndarray:
        """World taxel positions (120,3) for a wrist pose and joints (driver order)."""
        return self.fk(wrist_pos, wrist_quat, joints).site_xpos[self.taxel_sites].copy()

    def driver_vector(self, urdf_values: dict[str, float], default: float = 0.0) -> np.ndarray:
        """A (16,) driver-order vector from {URDF joint name: value}."""
        unknown = set(urdf_values) - set(self.joint_names)
        if unknown:
            raise ValueError(f"unknown joints {sorted(unknown)}: the hand's joints are {self.joint_names}")
        return np.array([urdf_values.get(n, default) for n in self.joint_names], dtype=np.float64)

    # ---- images ----------------------------------------------------------------------
    def render(self, camera: str = DEFAULT_CAMERA, width: int | None = None, height: int | None = None) -> np.ndarray:
        """RGB (H,W,3) uint8 from a camera, offscreen."""
        w = width or self.config.width
        h = height or self.config.height
        key = (w, h)
        r = self._renderers.get(key)
        if r is None:
            ensure_gl_backend()
            r = mujoco.Renderer(self.model, height=h, width=w)
            self._renderers[key] = r
        r.update_scene(self.data, camera=camera)
        return r.render().copy()

    def observation(self, image: bool = True, noise: bool = True) -> dict:
        """The real system's observations: joints, tactile counts, and a camera image."""
        obs = {"joints": self.joints(), "tactile": self.tactile(noise=noise), "time": float(self.data.time)}
        if image:
            obs["image"] = self.render()
        return obs

    def close(self) -> None:
        for r in self._renderers.values():
            try:
                r.close()
            except Exception:  # a GL context that is already gone at interpreter exit
                pass
        self._renderers.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
