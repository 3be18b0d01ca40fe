"""tacdex.sim: the simulated hand's taxels, kinematics and format (issue 4)."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

import tacdex
import tacdex_core
from tacdex.sim import HandSim, SimConfig, TaxelConfig, TaxelModel, load_layout
from tacdex.sim.model import pad_vertices, taxel_normals
from tacdex.sim.probe import press

NOISELESS = TaxelConfig(noise_counts=0.0)
STIFF = SimConfig(kp=30.0)  # stiff servos, which these tests were written with (the probe holds the pressed link itself)


@pytest.fixture(scope="module")
def layout():
    return load_layout()


@pytest.fixture(scope="module")
def sim():
    s = HandSim(taxel_config=NOISELESS)
    yield s
    s.close()


def test_taxel_model_axes_sign_and_saturation(layout):
    """Link +x is a press into the pad (outward normal -x): it reads positive normal (z)
    counts; link z is sensor x and link y is sensor y; 0.1 N per count; GEN2 saturation."""
    tm = TaxelModel(layout.taxels, layout.force_axes, layout.newtons_per_count, NOISELESS)
    s, t = 3, 7
    point = layout.taxels[s, t]
    for force, expect in [((2.0, 0, 0), (0, 0, 20)), ((1.0, 0, 0.5), (5, 0, 10)), ((1.0, -0.3, 0), (0, -3, 10))]:
        f = tm.spread([s], [point], [force])
        c = tm.counts(f).reshape(8, 15, 3)
        assert tuple(c[s].sum(axis=0)) == pytest.approx(expect, abs=2), (force, c[s].sum(axis=0))
        assert c[s, :, 2].argmax() == t
        assert np.abs(np.delete(c, s, axis=0)).sum() == 0
    sat = tm.counts(tm.spread([s], [point], [(500.0, 300.0, -300.0)])).reshape(8, 15, 3)[s]
    assert sat[:, 2].max() == 255 and sat[:, 1].max() == 127 and sat[:, 0].min() == -128
    pull = tm.counts(tm.spread([s], [point], [(-5.0, 0, 0)]))
    assert pull[:, 2].min() == 0 and pull.dtype == np.int16


def test_kernel_sums_to_contact_force(layout):
    """Before quantisation the taxel forces of a pad sum to its contact forces (normalised kernel)."""
    tm = TaxelModel(layout.taxels, layout.force_axes, layout.newtons_per_count, NOISELESS)
    rng = np.random.default_rng(1)
    sensors = rng.integers(0, 8, 20)
    points = layout.taxels[sensors, rng.integers(0, 15, 20)] + rng.normal(0, 0.004, (20, 3))
    forces = rng.normal(0, 2, (20, 3))
    per_sensor = tm.spread(sensors, points, forces).reshape(8, 15, 3).sum(axis=1)
    expect = np.zeros((8, 3))
    np.add.at(expect, sensors, forces)
    np.testing.assert_allclose(per_sensor, expect, atol=1e-12)


@pytest.mark.parametrize("sensor", ["index_pulp", "thumb_pulp"])
def test_known_press_gives_expected_counts(sensor):
    """A 3 N sphere press at taxel 7 (pad centre): ~30 normal counts in total, peaked at
    taxel 7, almost no shear, nothing on the other sensors. Tolerance: 15 taxels x 0.5
    count of rounding + 5 % for the pad's compliance while it settles."""
    force = 3.0
    r = press(sensor, force, taxel=7, config=STIFF, taxel_config=NOISELESS)
    c = r.counts.reshape(8, 15, 3)
    s = r.sensor
    assert abs(c[s, :, 2].sum() - force / 0.1) <= 7.5 + 0.05 * force / 0.1
    assert c[s, :, 2].argmax() == 7
    assert np.abs(c[s, :, :2].sum(axis=0)).max() <= 3
    assert np.abs(np.delete(c, s, axis=0)).sum() == 0
    # Taxel forces sum to MuJoCo's contact force on the pad (before quantisation), and
    # that force balances the applied press along the pad normal within 5 %.
    np.testing.assert_allclose(r.taxel_forces.reshape(8, 15, 3)[s].sum(axis=0), r.pad_forces[s], atol=1e-9)
    assert r.pad_forces[s][0] == pytest.approx(force, rel=0.05)
    r.sim.close()


def test_pad_surface_passes_through_every_taxel(layout):
    """Each taxel's tangent plane has the whole pad on its inner side, so the taxel is on the
    pad's surface (issue 16: the tips' distal taxels were up to 1.4 mm inside it)."""
    cfg = SimConfig()
    for t in sorted(set(layout.types)):
        taxels = layout.taxels[layout.types.index(t)]
        verts = pad_vertices(taxels, cfg.pad_margin_m, cfg.pad_depth_m)
        n = taxel_normals(taxels)
        assert np.einsum("vkc,kc->vk", verts[:, None, :] - taxels[None], n).max() <= 1e-9, t
        assert (n[:, 0] < -0.7).all() and np.allclose(np.linalg.norm(n, axis=1), 1.0)


@pytest.mark.parametrize("sensor", ["index_pulp", "middle_tip"])
def test_press_peaks_on_every_pressed_taxel(sensor):
    """Issue 16: at the default (compliant) servos a press landed 2-3 mm proximally of the
    aimed taxel and peaked on the one before it. Every taxel of a pulp and a tip, 3 N: the pressed
    taxel reads strictly the most, the normal counts sum to the press's component along the
    sensor's normal axis (same tolerance as test_known_press_gives_expected_counts), and the
    contact carries the press along its axis within 5 %."""
    force = 3.0
    for k in range(15):
        r = press(sensor, force, taxel=k, taxel_config=NOISELESS)
        s, sim = r.sensor, r.sim
        normal = r.counts.reshape(8, 15, 3)[s, :, 2]
        assert normal.argmax() == k and (np.delete(normal, k) < normal[k]).all(), (k, normal)
        rot = sim.data.xmat[sim.sensor_bodies[s]].reshape(3, 3)
        axis = rot.T @ -r.normal_world  # link axes; x is the normal count axis
        assert abs(normal.sum() - force * axis[0] / 0.1) <= 7.5 + 0.05 * force / 0.1, (k, normal.sum())
        assert r.pad_forces[s] @ axis == pytest.approx(force, rel=0.05), k
        sim.close()


@pytest.mark.parametrize("finger", ["index", "thumb"])
def test_tip_press_shows_on_tip_not_pulp(finger):
    r = press(f"{finger}_tip", 2.0, taxel=2, config=STIFF, taxel_config=NOISELESS)
    names = r.sim.sensor_names
    c = r.counts.reshape(8, 15, 3)
    assert c[names.index(f"{finger}_tip"), :, 2].sum() >= 10
    assert np.abs(c[names.index(f"{finger}_pulp")]).sum() == 0
    r.sim.close()


def test_kinematics_match_tacdex_core(sim, layout):
    """Taxel sites of the MuJoCo model vs tacdex_core FK of the same description (f64): 1e-6 m."""
    hand = tacdex.load_hand()
    robot = tacdex_core.Robot.from_urdf(str(layout.urdf))
    link_index = {n: i for i, n in enumerate(robot.link_names)}
    urdf_order = list(robot.joint_names)
    rng = np.random.default_rng(0)
    lo, hi = layout.joint_limits.T
    for _ in range(8):
        q = rng.uniform(lo, hi)  # driver order
        sim.set_joints(q)
        got = sim.taxel_positions()
        q_urdf = np.array([q[layout.joint_names.index(n)] for n in urdf_order])
        poses = np.asarray(robot.link_poses(q_urdf, base=hand.base_link))
        want = []
        for s, link in enumerate(layout.links):
            T = poses[link_index[link]]
            want.append((T[:3, :3] @ (layout.origins[s] + layout.taxels[s]).T).T + T[:3, 3])
        np.testing.assert_allclose(got, np.concatenate(want), atol=1e-6, rtol=0)
        feats = hand.featurize(q[None], np.zeros((1, 120, 3)), keys=["taxel_xyz"])
        np.testing.assert_allclose(feats["taxel_xyz"][0], got, atol=2e-6, rtol=0)  # f32 output


def test_output_goes_through_featurize():
    """The sim's (joints, counts) are featurize's input as is; its net force, scaled back by
    force_divisor x newtons_per_count, is the contact force on the pads in the palm frame."""
    r = press("middle_pulp", 4.0, taxel=6, config=STIFF, taxel_config=NOISELESS,
              joints=load_layout().joint_limits.mean(axis=1) * 0.3)
    sim = r.sim
    hand = tacdex.load_hand()
    joints, counts = sim.joints(), sim.tactile(noise=False)
    assert joints.shape == (16,) and counts.shape == (120, 3) and counts.dtype == np.int16
    f = hand.featurize(joints[None], counts[None])
    np.testing.assert_allclose(f["taxel_xyz"][0], sim.taxel_positions(), atol=2e-6)
    np.testing.assert_allclose(f["sensor_pose"][0], sim.sensor_poses(), atol=2e-6)
    palm_rot = sim.data.xmat[sim.palm_body].reshape(3, 3)
    want = np.zeros(3)
    for s, b in enumerate(sim.sensor_bodies):
        link_rot = sim.data.xmat[b].reshape(3, 3)
        want += palm_rot.T @ link_rot @ r.pad_forces[s]
    got = f["net_force"][0] * 50.0 * 0.1
    np.testing.assert_allclose(got, want, atol=0.1 * 15 * 0.5 / 3)  # rounding of the counts
    sim.close()


def test_render_default_camera(sim):
    img = sim.render()
    assert img.shape == (96, 96, 3) and img.dtype == np.uint8
    assert img.std() > 5  # a scene, not a blank frame
