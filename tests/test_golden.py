"""Features against the golden vectors computed with pinocchio and checked against the
official 3DTacDex code: once with the public reference URDF, once with our own."""
import numpy as np
import pytest

import tacdex

GOLDEN_KEYS = {
    "canonical": "feature12",
    "raw9": "feature9",
    "taxel_xyz": "taxel_xyz",
    "net_force": "net_force",
    "sensor_pose": "sensor_pose",
}


@pytest.fixture(scope="module")
def golden(reference_dir):
    return dict(np.load(reference_dir / "golden_leap_paxini.npz"))


@pytest.mark.parametrize("urdf", ["own", "reference"])
def test_every_key_matches_golden(golden, reference_dir, urdf):
    hand = tacdex.load_hand(urdf=None if urdf == "own" else reference_dir / "jaka_leap_paxini.urdf")
    out = hand.featurize(golden["hand_joints"], golden["raw_force"])
    for ours, theirs in GOLDEN_KEYS.items():
        err = np.abs(out[ours] - golden[theirs]).max()
        assert err < 1e-5, f"{ours} differs from golden {theirs} by {err:.2e} ({urdf} URDF)"


def test_derived_outputs_are_consistent(golden):
    hand = tacdex.load_hand()
    out = hand.featurize(golden["hand_joints"], golden["raw_force"])
    np.testing.assert_allclose(out["flat_force"], golden["raw_force"].reshape(64, -1) / 50.0, atol=1e-6)
    np.testing.assert_allclose(out["sensor_net_force"].sum(axis=1), out["net_force"], atol=1e-5)
    # Torque about the palm origin from the per-taxel forces, recomputed in numpy.
    rot = golden["sensor_pose"][:, :, :3, :3]
    swap = golden["raw_force"].reshape(64, 8, 15, 3)[..., ::-1] / 50.0
    f_base = np.einsum("nsij,nstj->nsti", rot, swap).reshape(64, 120, 3)
    torque = np.cross(golden["taxel_xyz"], f_base).sum(axis=1)
    np.testing.assert_allclose(out["net_torque"], torque, atol=1e-5)


def test_edge_index_is_the_published_graph(reference_dir):
    published = np.load(reference_dir / "official_encoder_golden.npz")["edge_index_frame0"]
    ours = tacdex.load_hand().edge_index()
    assert ours.dtype == np.int64
    np.testing.assert_array_equal(ours, published)
