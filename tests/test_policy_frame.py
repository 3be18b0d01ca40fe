"""World-frame tactile features (`tactile.frame='world'`): the core's features turned by the
measured wrist orientation, the same in training and in `Policy.act`, and refused by name
where the wrist pose is missing or the frame unknown."""
import numpy as np
import pytest
import torch

import tacdex
from tacdex.policy import Policy, method_config, train
from tacdex.policy.net_force_input import quat_matrices
from tacdex.policy.obs_encoder import TactileFeaturizer
from tacdex.policy.synthetic import synthetic_buffer

torch.set_num_threads(1)

TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1", "train.num_steps=2",
        "train.checkpoint_every=2", "vision.backbone=none", "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16",
        "diffusion.num_inference_steps=2", "tactile.encoder_cfg={'proj_dim': 16}"]


def _frames(n=6, seed=4):
    buf = synthetic_buffer(1, n, image_size=(16, 16), seed=seed)
    return buf, buf["joints"][:n], buf["raw_force"][:n], buf["arm_pose"][:n]


def test_world_frame_turns_the_features_by_the_wrist():
    hand = tacdex.load_hand()
    _, joints, raw, arm = _frames()
    assert not np.allclose(arm[:, 3:7], [1, 0, 0, 0])  # the synthetic wrist yaws
    world = TactileFeaturizer(("canonical", "raw9"), hand, "world")(joints, raw, arm)
    turned = hand.featurize(joints.astype(np.float64), raw.astype(np.float64), base_rotation=quat_matrices(arm[:, 3:7]))
    for k in ("canonical", "raw9", "taxel_xyz"):
        np.testing.assert_array_equal(world[k], turned[k])
    # positions turn with the wrist; the sensor-frame forces do not
    plain = TactileFeaturizer(("canonical",), hand)(joints, raw, arm)  # the hand frame ignores arm_pose
    np.testing.assert_array_equal(plain["canonical"], hand.featurize(joints.astype(np.float64), raw.astype(np.float64))["canonical"])
    np.testing.assert_allclose(world["taxel_xyz"], np.einsum("nij,ntj->nti", quat_matrices(arm[:, 3:7]), plain["taxel_xyz"]), atol=1e-5)
    np.testing.assert_array_equal(world["canonical"][..., -3:], plain["canonical"][..., -3:])
    level = arm.copy()
    level[:, 3:7] = [1, 0, 0, 0]
    np.testing.assert_allclose(TactileFeaturizer(("canonical",), hand, "world")(joints, raw, level)["canonical"],
                               plain["canonical"], atol=1e-6)


def test_world_frame_needs_the_wrist_pose():
    _, joints, raw, arm = _frames(2)
    fz = TactileFeaturizer(("canonical",), None, "world")
    with pytest.raises(ValueError, match="need the measured wrist pose, arm_pose"):
        fz(joints, raw)
    bad = arm.copy()
    bad[0, 4] = np.nan
    with pytest.raises(ValueError, match="arm_pose must be"):
        fz(joints, raw, bad)
    with pytest.raises(ValueError, match="tactile frame must be 'hand' or 'world'"):
        TactileFeaturizer(("canonical",), None, "moon")
    with pytest.raises(ValueError, match="tactile.frame must be one of hand, world, got 'moon'"):
        method_config("gnn", ["tactile.frame=moon"])


def test_a_world_frame_policy_acts_on_the_features_it_was_trained_on(tmp_path):
    buf = synthetic_buffer(2, 12, image_size=(16, 16), seed=3)
    train(method_config("gnn", TINY + ["tactile.frame=world"]), buf, tmp_path, progress=False)
    pol = Policy.load(tmp_path, jit=False)
    assert pol.featurizer.frame == "world"
    hand = tacdex.load_hand()
    pol.reset(seed=0)
    last = 11  # where the synthetic wrist has yawed furthest
    for i in range(last + 1):
        pol.act({k: buf[k][i] for k in ("joints", "arm_pose", "raw_force")})
    seen = pol.history[-1]["tactile"]["raw9"].numpy()
    at = slice(last, last + 1)
    expected = TactileFeaturizer(("raw9",), hand, "world")(buf["joints"][at], buf["raw_force"][at], buf["arm_pose"][at])["raw9"][0]
    np.testing.assert_allclose(seen, expected, atol=1e-6)
    hand_frame = TactileFeaturizer(("raw9",), hand)(buf["joints"][at], buf["raw_force"][at])["raw9"][0]
    assert np.abs(seen - hand_frame).max() > 1e-3
