"""The Python API of tacdex_core.Hand / Robot: shapes, dtypes, zero-copy outputs and
errors that name the problem."""
import numpy as np
import pytest
import torch

import tacdex
import tacdex_core
from tacdex import tactile
from tacdex.pretrain.synthetic import uniform_frames


@pytest.fixture(scope="module")
def hand():
    return tacdex.load_hand()


def test_description_facts(hand):
    assert hand.num_taxels == 120 and hand.num_sensors == 8 and hand.num_joints == 16
    assert hand.sensor_names[:2] == ["thumb_tip", "thumb_pulp"]
    assert hand.joint_names[:3] == ["1", "0", "2"]
    canon = hand.canonical_taxels
    for first, count in hand.sensor_taxels:
        block = canon[first : first + count]
        assert np.all(np.abs(block) <= 1 + 1e-6)
        assert abs(np.linalg.norm(block.max(0) - block.min(0)) - 2.0) < 1e-5


def test_single_frame_equals_batch_row(hand):
    joints, forces = uniform_frames(hand, 4)
    batch = hand.featurize(joints, forces)
    single = hand.featurize(joints[2], forces[2])
    for key, value in single.items():
        assert value.shape == batch[key].shape[1:], key
        np.testing.assert_array_equal(value, batch[key][2])


def test_dtypes_give_identical_features(hand):
    joints, forces = uniform_frames(hand, 3)
    reference = hand.featurize(joints, forces.astype(np.float64))
    for variant in [forces, forces.astype(np.float32), forces.astype(np.int64), forces.tolist()]:
        out = hand.featurize(joints, variant)
        np.testing.assert_array_equal(out["canonical"], reference["canonical"])
    joints32 = joints.astype(np.float32)
    np.testing.assert_array_equal(
        hand.featurize(joints32, forces)["canonical"], hand.featurize(joints32.astype(np.float64), forces)["canonical"]
    )
    strided = np.asfortranarray(forces.astype(np.float64))
    np.testing.assert_array_equal(hand.featurize(joints, strided)["raw9"], reference["raw9"])


@pytest.mark.parametrize("frames", [2, 200])
def test_outputs_are_zero_copy_into_torch(hand, frames):
    # Small outputs are numpy's own arrays, written in place; large ones views on the
    # Rust-owned buffer. Neither is copied on the way out.
    joints, forces = uniform_frames(hand, frames)
    out = hand.featurize(joints, forces)
    canonical = out["canonical"]
    assert canonical.dtype == np.float32 and canonical.flags["C_CONTIGUOUS"] and canonical.flags["WRITEABLE"]
    assert (canonical.base is None) == (frames == 2), canonical.base
    tensor = torch.from_numpy(canonical)
    tensor[0, 0, 0] = 123.0
    assert canonical[0, 0, 0] == 123.0


@pytest.mark.parametrize("options", [{}, {"rotation": "rot6d", "pose": "taxel"}, {"keys": ["raw9", "net_torque"]}])
def test_small_and_large_outputs_agree(hand, options):
    # Up to 256 KiB of outputs (about 75 frames) featurize writes numpy arrays in place,
    # beyond that it hands Rust buffers over: the same features either way.
    joints, forces = uniform_frames(hand, 300, counts=(-60, 200))
    large = hand.featurize(joints, forces, **options)
    assert large["net_force" if "keys" not in options else "raw9"].base is not None  # the Rust path
    for k in [0, 7, 299]:
        single = hand.featurize(joints[k], forces[k], **options)
        assert single.keys() == large.keys()
        for key, value in single.items():
            assert value.base is None, key  # the numpy path
            np.testing.assert_array_equal(value, large[key][k], err_msg=key)
    few = hand.featurize(joints[10:14], forces[10:14], **options)
    for key, value in few.items():
        np.testing.assert_array_equal(value, large[key][10:14], err_msg=key)


def test_keys_subset_and_options(hand):
    joints, forces = uniform_frames(hand, 2)
    out = hand.featurize(joints, forces, keys=["canonical", "net_force"])
    assert sorted(out) == ["canonical", "net_force"]
    quat = hand.featurize(joints, forces, rotation="quat")["canonical"]
    rot6d = hand.featurize(joints, forces, rotation="rot6d", keys=["canonical"])["canonical"]
    assert quat.shape[-1] == 13 and rot6d.shape[-1] == 15
    assert np.allclose(np.linalg.norm(quat[..., 3:7], axis=-1), 1.0, atol=1e-5)
    per_taxel = hand.featurize(joints, forces, pose="taxel")
    np.testing.assert_allclose(per_taxel["canonical"][..., :3], per_taxel["taxel_xyz"], atol=1e-7)


def test_base_rotation_rotates_positions_and_forces(hand):
    joints, forces = uniform_frames(hand, 5)
    angle = 0.7
    rz = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    plain = hand.featurize(joints, forces)
    turned = hand.featurize(joints, forces, base_rotation=np.broadcast_to(rz, (5, 3, 3)))
    np.testing.assert_allclose(turned["taxel_xyz"], plain["taxel_xyz"] @ rz.T, atol=1e-6)
    np.testing.assert_allclose(turned["net_force"], plain["net_force"] @ rz.T, atol=1e-4)
    np.testing.assert_allclose(turned["net_torque"], plain["net_torque"] @ rz.T, atol=1e-4)


def test_tactile_image(hand):
    joints, forces = uniform_frames(hand, 2)
    image = hand.tactile_image(forces)
    h, w = hand.image_shape
    assert image.shape == (2, 3, h, w) and image.dtype == np.float32
    # Every taxel's force lands on exactly one pixel, so the image sums to the forces.
    np.testing.assert_allclose(image.sum(axis=(2, 3)), forces.sum(axis=1) / 50.0, rtol=1e-5)


def test_graph_variants(hand):
    four = hand.edge_index()
    assert four.shape == (2, 448)
    no_loops = hand.edge_index(self_loops=False)
    assert no_loops.shape == (2, 328) and not np.any(no_loops[0] == no_loops[1])
    eight = hand.edge_index(kind="eight", self_loops=False)
    assert eight.shape[1] > no_loops.shape[1]
    batched = hand.edge_index(batch=3)
    assert batched.shape == (2, 3 * 448)
    np.testing.assert_array_equal(batched[:, 448:896], four + 120)
    extra = hand.edge_index(tip_pulp=True, thumb_fingers=True, self_loops=False)
    pairs = set(map(tuple, extra.T))
    assert all((b, a) in pairs for a, b in pairs)  # undirected
    assert extra.shape[1] == 328 + 2 * (4 * 3 + 3)


def test_pyg_batch(hand):
    joints, forces = uniform_frames(hand, 3)
    out = hand.featurize(joints, forces)
    batch = tactile.to_pyg_batch(hand, out["canonical"], out["net_force"])
    assert batch.num_graphs == 3 and batch.x.shape == (360, 12) and batch.edge_index.shape == (2, 3 * 448)
    assert torch.equal(batch.edge_index, torch.from_numpy(hand.edge_index(batch=3)))


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda h: h.featurize(np.zeros((2, 15)), np.zeros((2, 120, 3))), "joints must have shape"),
        (lambda h: h.featurize(np.zeros((2, 16)), np.zeros((2, 119, 3))), "raw_force must have shape"),
        (lambda h: h.featurize(np.zeros(16), np.zeros((2, 120, 3))), "joints must have shape"),
        (lambda h: h.featurize(np.full((1, 16), np.nan), np.zeros((1, 120, 3))), "joints contains a non-finite"),
        (lambda h: h.featurize(np.zeros((1, 16)), np.full((1, 120, 3), np.inf)), "raw_force contains a non-finite"),
        (lambda h: h.featurize(np.zeros((1, 16)), np.zeros((1, 120, 3)), keys=["nope"]), "unknown feature key 'nope'"),
        (lambda h: h.featurize(np.zeros((1, 16)), np.zeros((1, 120, 3)), rotation="axis"), "unknown rotation"),
        (lambda h: h.featurize(np.zeros((1, 16)), np.zeros((1, 120, 3)), base_rotation=np.ones((1, 3, 3))), "not a rotation"),
        (lambda h: h.featurize("joints", np.zeros((1, 120, 3))), "joints must be a numeric array"),
        (lambda h: h.edge_index(kind="nine"), "unknown graph kind"),
        (lambda h: h.edge_index(batch=0), "batch must be at least 1"),
    ],
)
def test_bad_input_raises_value_error(hand, call, message):
    with pytest.raises(ValueError, match=message):
        call(hand)


def test_unknown_hand_and_missing_files(tmp_path):
    with pytest.raises(ValueError, match="unknown hand 'nope'"):
        tacdex.load_hand("nope")
    with pytest.raises(OSError, match="does not exist"):
        tacdex.load_hand(tmp_path / "missing.toml")
    with pytest.raises(OSError, match="missing.urdf"):
        tacdex.load_hand(urdf=tmp_path / "missing.urdf")
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        tacdex_core.Robot.from_urdf(str(tmp_path / "missing.urdf"))
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        tacdex_core.Hand.from_description(str(tmp_path / "missing.toml"))
    with pytest.raises(IsADirectoryError):
        tacdex_core.Robot.from_urdf(str(tmp_path))


URDF_ERRORS = [
    ('<robot name="r"><link name="a"/><joint name="j" type="fixed"><parent link="a"/><child link="zz"/></joint></robot>',
     "joint 'j' names child link 'zz'"),
    ('<robot name="r"><link name="a"/><joint name="j" type="fixed"><parent link="qq"/><child link="a"/></joint></robot>',
     "joint 'j' names parent link 'qq'"),
    ('<robot name="r"><link name="a"/><link name="b"/></robot>', "2 root links"),
    ('<robot name="r"><link name="a"/><link name="b"/><link name="c"/>'
     '<joint name="j1" type="fixed"><parent link="b"/><child link="c"/></joint>'
     '<joint name="j2" type="fixed"><parent link="c"/><child link="b"/></joint></robot>', "cycle"),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="fixed"><origin xyz="0 NaN 0"/>'
     '<parent link="a"/><child link="b"/></joint></robot>', "non-finite number in joint 'j'"),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="hinge" type="twisty">'
     '<parent link="a"/><child link="b"/></joint></robot>', "joint 'hinge' has type 'twisty'"),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="free" type="floating">'
     '<parent link="a"/><child link="b"/></joint></robot>', "joint 'free' has type 'floating'"),
    ('<robot name="r"><link name="a"/', "malformed URDF"),
]


@pytest.mark.parametrize("text, message", URDF_ERRORS)
def test_malformed_urdf_names_the_element(text, message):
    with pytest.raises(ValueError, match=message):
        tacdex_core.Robot.from_urdf_string(text)


def test_description_errors_name_the_problem(tmp_path):
    source = (tacdex.ASSETS / "hands" / "leap_paxini.toml").read_text()
    urdf = tacdex.ASSETS / "hands" / "leap_paxini.urdf"

    def load(text):
        path = tmp_path / "hand.toml"
        path.write_text(text.replace('urdf = "leap_paxini.urdf"', f'urdf = "{urdf}"'))
        return tacdex.load_hand(path)

    assert load(source).num_taxels == 120
    with pytest.raises(ValueError, match="has type 'gen9'"):
        load(source.replace('type = "gen2_tip"', 'type = "gen9"', 1))
    with pytest.raises(ValueError, match="unknown link 'fingertipp'"):
        load(source.replace('link = "fingertip"', 'link = "fingertipp"', 1))
    with pytest.raises(ValueError, match="joint '0' moves a sensor link"):
        load(source.replace('"1", "0", "2"', '"1", "2"'))
    with pytest.raises(ValueError, match="unknown joint '99'"):
        load(source.replace('"1", "0", "2"', '"1", "99", "2"'))
    with pytest.raises(ValueError, match="grid has 14 cells"):
        load(source.replace("grid = [[0, 0], ", "grid = [", 1))
    with pytest.raises(ValueError, match="unknown field `colour`"):
        load(source.replace("[[sensors]]\n", "[[sensors]]\ncolour = 1\n", 1))


def test_featurize_into_preallocated_and_memmap(hand, tmp_path):
    joints, forces = uniform_frames(hand, 200)
    expected = hand.featurize(joints, forces)
    out = {"canonical": np.empty((200, 120, 12), np.float32), "net_force": np.zeros((200, 3), np.float32)}
    returned = hand.featurize(joints, forces, out=out)
    assert returned is out
    np.testing.assert_array_equal(out["canonical"], expected["canonical"])
    np.testing.assert_array_equal(out["net_force"], expected["net_force"])
    cache = np.lib.format.open_memmap(tmp_path / "raw9.npy", mode="w+", dtype=np.float32, shape=(200, 120, 9))
    hand.featurize(joints, forces, out={"raw9": cache})
    cache.flush()
    np.testing.assert_array_equal(np.load(tmp_path / "raw9.npy"), expected["raw9"])


@pytest.mark.parametrize(
    "out, message",
    [
        ({"canonical": np.empty((2, 120, 12), np.float64)}, "must be a float32 numpy array"),
        ({"canonical": np.empty((3, 120, 12), np.float32)}, "must be C-contiguous with shape"),
        ({"canonical": np.empty((2, 12, 120), np.float32).transpose(0, 2, 1)}, "must be C-contiguous"),
        ({"bogus": np.empty((2, 3), np.float32)}, "unknown feature key 'bogus'"),
    ],
)
def test_featurize_into_rejects_bad_buffers(hand, out, message):
    joints, forces = uniform_frames(hand, 2)
    with pytest.raises(ValueError, match=message):
        hand.featurize(joints, forces, out=out)
