"""Policy building blocks: U-Net, normaliser, replay buffer and sampling, config, vision."""
import re

import numpy as np
import pytest
import torch

from tacdex.data.replay_buffer import PolicyDataset, ReplayBuffer, sequence_indices, window_index
from tacdex.data.synthetic import synthetic_episodes
from tacdex.policy.config import PolicyConfig, apply_overrides
from tacdex.policy.normalizer import Normalizer, RangeNormalizer
from tacdex.policy.obs_encoder import freeze_pose
from tacdex.policy.unet import ConditionalUnet1D
from tacdex.policy.vision import Crop, build_vision

torch.set_num_threads(2)


@pytest.mark.parametrize("down_dims,horizon", [((32, 64), 16), ((32, 64, 128), 16), ((16, 32, 64, 128), 8)])
def test_unet_shapes_and_conditioning(down_dims, horizon):
    torch.manual_seed(0)
    net = ConditionalUnet1D(23, global_cond_dim=40, down_dims=down_dims, n_groups=8, diffusion_step_embed_dim=32)
    x = torch.randn(3, horizon, 23)
    c = torch.randn(3, 40)
    y = net(x, torch.tensor([0, 5, 99]), c)
    assert y.shape == x.shape
    # the condition and the step both change the output (FiLM is wired in)
    assert not torch.allclose(y, net(x, torch.tensor([0, 5, 99]), c + 1.0), atol=1e-4)
    assert not torch.allclose(y, net(x, torch.tensor([50, 50, 50]), c), atol=1e-4)
    # scalar timestep broadcasts
    assert net(x, 7, c).shape == x.shape
    # samples in a batch are independent (GroupNorm, no batch statistics)
    y0 = net(x[:1], torch.tensor([0]), c[:1])
    assert torch.allclose(y0, y[:1], atol=1e-5)


def test_unet_gradients_reach_every_parameter():
    net = ConditionalUnet1D(23, 10, down_dims=(16, 32, 64), n_groups=8, diffusion_step_embed_dim=16)
    net(torch.randn(2, 16, 23), torch.tensor([1, 2]), torch.randn(2, 10)).square().mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing


def test_normalizer_round_trip_and_range():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 5.0, (500, 23)).astype(np.float32)
    x[:, 4] = 0.7  # a constant dimension
    n = RangeNormalizer(23).fit(x)
    t = torch.from_numpy(x)
    y = n.normalize(t)
    assert y.min() >= -1 - 1e-5 and y.max() <= 1 + 1e-5
    cols = [i for i in range(23) if i != 4]
    assert torch.allclose(y[:, cols].min(0).values, torch.full((22,), -1.0), atol=1e-5)
    assert torch.allclose(y[:, cols].max(0).values, torch.full((22,), 1.0), atol=1e-5)
    assert torch.allclose(y[:, 4], torch.zeros(500))
    assert torch.allclose(n.unnormalize(y), t, atol=1e-4)
    # saved with the checkpoint: state dict round trip
    m = Normalizer({"action": 23, "proprio": 23})
    m.fit({"action": x, "proprio": x * 2})
    m2 = Normalizer({"action": 23, "proprio": 23})
    m2.load_state_dict(m.state_dict())
    assert torch.equal(m2.normalize("proprio", t), m.normalize("proprio", t))


def test_normalizer_errors():
    n = RangeNormalizer(3)
    with pytest.raises(RuntimeError, match="before fit"):
        n.normalize(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="NaN"):
        n.fit(np.array([[0.0, np.nan, 1.0]]))
    n.fit(np.eye(3))
    with pytest.raises(ValueError, match="last dimension 3"):
        n.normalize(torch.zeros(2, 4))


def test_normalizer_holds_constant_actions_and_floors_near_constant_dims():
    from tacdex.policy.arm_hand import arm_hand_layout
    from tacdex.policy.normalizer import RANGE_FLOOR

    rng = np.random.default_rng(0)
    names, kinds = arm_hand_layout(23)
    x = rng.uniform(-0.5, 0.5, (400, 23))
    x[:, 2] = 0.25  # wrist z never changes
    x[:, 10] = 0.3 + rng.uniform(0, 0.002, 400)  # a joint that barely moves (2 mrad)
    act = RangeNormalizer(23, kinds, hold_constant=True, names=names).fit(x)
    obs = RangeNormalizer(23, kinds, names=names).fit(x)
    # held: whatever the network says, the constant comes back
    y = torch.randn(5, 23) * 3
    assert torch.allclose(act.unnormalize(y)[:, 2], torch.full((5,), 0.25))
    assert act.report() == {"held": ["wrist_z"], "floored": ["joint[3]"]}
    # floored and centred: a 2 mrad joint does not get a scale of 1000
    assert float(obs.scale[10]) == pytest.approx(2 / RANGE_FLOOR["rad"])
    yo = obs.normalize(torch.from_numpy(x).float())
    assert yo.abs().max() <= 1 + 1e-5
    assert abs(float(yo[:, 10].mean())) < 0.05  # centred on the data
    # in closed loop the joint drifts by 0.05 rad: bounded, where min-max gave ~50
    drift = torch.from_numpy(x[:1]).float().clone()
    drift[0, 10] += 0.05
    assert float(obs.normalize(drift)[0, 10].abs()) < 3.0
    assert obs.report()["held"] == [] and "wrist_z" in obs.report()["floored"]
    # the other dims still map their data range onto [-1, 1]
    cols = [i for i in range(23) if i not in (2, 10)]
    assert torch.allclose(yo[:, cols].min(0).values, torch.full((21,), -1.0), atol=1e-4)
    assert torch.allclose(act.unnormalize(act.normalize(torch.from_numpy(x).float())), torch.from_numpy(x).float(), atol=1e-5)


def test_range_monitor_counts_frames_outside_the_training_range():
    from tacdex.policy.normalizer import RangeMonitor

    mon = RangeMonitor(["a", "b", "c"])
    mon.update(np.array([0.2, -0.9, 1.05]))  # inside (tolerance 0.1)
    mon.update(np.array([0.0, 1.5, 0.0]))
    with pytest.warns(RuntimeWarning, match=r"c \(7\.0\)"):
        mon.update(np.array([0.0, 0.0, -7.0]))
    s = mon.summary()
    assert s["frames"] == 3 and s["frames_out"] == 2 and s["max_abs"] == 7.0
    assert [w["dim"] for w in s["worst"]] == ["c", "b"]
    mon.reset()
    assert mon.summary()["frames"] == 0
    with pytest.raises(ValueError, match="3 dims"):
        mon.update(np.zeros(4))


def test_replay_buffer_layout_and_disk_round_trip(tmp_path):
    eps = synthetic_episodes(3, length=10, image_size=(32, 32), seed=1)
    eps[1] = {k: v[:7] for k, v in eps[1].items()}
    rb = ReplayBuffer.create(tmp_path / "demo.zarr")
    for ep in eps:
        rb.add_episode(ep)
    assert rb.n_episodes == 3 and rb.n_steps == 27
    np.testing.assert_array_equal(rb.episode_ends, [10, 17, 27])
    assert rb.meta["episode_ends"].dtype == np.int64
    rb2 = ReplayBuffer.open(tmp_path / "demo.zarr")
    for i, ep in enumerate(eps):
        got = rb2.get_episode(i)
        for k in ep:
            np.testing.assert_array_equal(got[k], ep[k])
    with pytest.raises(FileExistsError):
        ReplayBuffer.create(tmp_path / "demo.zarr")


def test_replay_buffer_rejects_bad_episodes():
    rb = ReplayBuffer.create()
    ep = synthetic_episodes(1, length=5, image_size=(16, 16))[0]
    rb.add_episode(ep)
    with pytest.raises(ValueError, match="keys"):
        rb.add_episode({k: v for k, v in ep.items() if k != "image"})
    bad = dict(ep, action=ep["action"][:4])
    with pytest.raises(ValueError, match="first"):
        rb.add_episode(bad)
    nan = dict(ep, joints=np.full_like(ep["joints"], np.nan))
    with pytest.raises(ValueError, match="NaN"):
        rb.add_episode(nan)
    with pytest.raises(ValueError, match="step shape"):
        rb.add_episode(dict(ep, image=np.zeros((5, 8, 8, 3), np.uint8)))
    assert rb.n_episodes == 1


def test_sequence_indices_padding():
    # two episodes of 5 and 3 steps; horizon 4, pad 1 before (To=2), 2 after (Ta=3)
    rows = sequence_indices(np.array([5, 8]), horizon=4, pad_before=1, pad_after=2)
    # windows start at -1 .. L-4+2  -> ep0: -1..3 (5 windows), ep1: -1..1 (3 windows)
    assert len(rows) == 8
    idx = [window_index(r, 4).tolist() for r in rows]
    assert idx[0] == [0, 0, 1, 2]  # first observation repeated
    assert idx[4] == [3, 4, 4, 4]  # last action repeated
    assert idx[5] == [5, 5, 6, 7]
    assert idx[7] == [6, 7, 7, 7]
    # windows never cross an episode boundary
    for r, ix in zip(rows, idx):
        assert (min(ix) >= 5) == (r[0] >= 5) and (max(ix) < 5) == (r[0] < 5)
    masked = sequence_indices(np.array([5, 8]), 4, 1, 2, episode_mask=np.array([False, True]))
    assert len(masked) == 3 and masked[:, 0].min() >= 5


def test_dataset_items():
    from tacdex.policy.methods import method_config
    from tacdex.policy.train import policy_dataset

    eps = synthetic_episodes(2, length=12, image_size=(32, 32))
    rb = ReplayBuffer.from_episodes(eps)
    cfg = method_config("ours-no-pre", ["diffusion.horizon=8", "diffusion.n_action_steps=4"])
    ds = policy_dataset(cfg, rb)  # the windows of its inputs: the camera, the tactile encoder's, proprioception
    assert len(ds) == 2 * (12 - 8 + 3 + 1 + 1)
    it = ds[0]
    assert set(it) == {"action", "image", "joints", "raw_force", "arm_pose", "proprio"}
    assert it["image"].shape == (2, 3, 32, 32) and it["image"].dtype == torch.uint8
    assert it["proprio"].shape == (2, 23) and it["action"].shape == (8, 23)
    assert it["raw_force"].shape == (2, 120, 3) and it["joints"].shape == (2, 16)
    # window 0 is padded: both observations are step 0; actions start at step 0
    np.testing.assert_array_equal(it["joints"][0], eps[0]["joints"][0])
    np.testing.assert_array_equal(it["joints"][1], eps[0]["joints"][0])
    np.testing.assert_array_equal(it["action"][1], eps[0]["action"][0])
    np.testing.assert_array_equal(it["proprio"][0, :7], eps[0]["arm_pose"][0])
    it = ds[3]  # window starting at step 2: obs 2, 3; actions 2..9
    np.testing.assert_array_equal(it["joints"][1], eps[0]["joints"][3])
    np.testing.assert_array_equal(it["action"], eps[0]["action"][2:10])
    # the windows carry what they are asked for, and a frame cache as it is
    plain = PolicyDataset(rb, 8, 2, 4, keys=("joints",))
    plain.attach_frame_cache("cache", np.zeros((24, 3), np.float16))
    assert set(plain[0]) == {"action", "joints", "cache"} and plain[0]["cache"].dtype == torch.float16
    with pytest.raises(KeyError, match=r"replay buffer lacks \['privileged_state'\]"):
        PolicyDataset(rb, 8, 2, 4, keys=("privileged_state",))


def test_config_overrides_and_validation(tmp_path):
    cfg = apply_overrides(PolicyConfig(), ["unet.down_dims=[256,512,1024]", "train.batch_size=8", "tactile.encoder=None",
                                           "vision.crop_size=(80,80)", "tactile.encoder_cfg.proj_dim=128"])
    assert cfg.unet.down_dims == (256, 512, 1024) and cfg.train.batch_size == 8 and cfg.tactile.encoder is None
    assert cfg.vision.crop_size == (80, 80) and cfg.tactile.encoder_cfg == {"proj_dim": 128}
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown config key 'train.batchsize'; valid keys in train: train.batch_size, "):
        apply_overrides(cfg, ["train.batchsize=8"])
    with pytest.raises(ValueError, match="not of the form KEY=VALUE"):
        apply_overrides(cfg, ["train.batch_size"])
    with pytest.raises(ValueError, match="horizon"):
        apply_overrides(cfg, ["diffusion.n_action_steps=20"])
    with pytest.raises(ValueError, match="divisible"):
        apply_overrides(cfg, ["diffusion.horizon=10", "diffusion.n_action_steps=4"])


def test_crop_random_in_training_centre_in_eval():
    img = torch.arange(2 * 3 * 10 * 12, dtype=torch.float32).reshape(2, 3, 10, 12)
    crop = Crop((6, 8))
    crop.eval()
    torch.testing.assert_close(crop(img), img[..., 2:8, 2:10])
    crop.train()
    torch.manual_seed(0)
    seen = set()
    for _ in range(20):
        out = crop(img)
        assert out.shape == (2, 3, 6, 8)
        y0, x0 = divmod(int(out[0, 0, 0, 0].item()), 12)
        torch.testing.assert_close(out[0], img[0, :, y0 : y0 + 6, x0 : x0 + 8])
        seen.add((y0, x0))
    assert len(seen) > 3


def test_vision_backbones():
    cfg = PolicyConfig().vision
    net = build_vision(cfg)
    x = torch.randint(0, 255, (2, 3, 96, 96), dtype=torch.uint8)
    assert net(x).shape == (2, cfg.feature_dim)
    with pytest.raises(ValueError, match="dinov2_path"):
        build_vision(apply_overrides(PolicyConfig(), ["vision.backbone='dinov2'"]).vision)
    with pytest.raises(FileNotFoundError, match="not a directory"):
        build_vision(apply_overrides(PolicyConfig(), ["vision.backbone='dinov2'", "vision.dinov2_path='/nonexistent/dinov2'"]).vision)


def test_freeze_pose_keeps_forces_and_freezes_poses():
    rng = np.random.default_rng(0)
    feats = {"canonical": rng.normal(size=(4, 120, 12)).astype(np.float32),
             "raw9": rng.normal(size=(4, 120, 9)).astype(np.float32),
             "flat_force": rng.normal(size=(4, 360)).astype(np.float32)}
    ref = {k: v[:1] for k, v in feats.items()}
    out = freeze_pose(feats, ref)
    for t in range(4):
        np.testing.assert_array_equal(out["canonical"][t, :, :6], feats["canonical"][0, :, :6])
        np.testing.assert_array_equal(out["canonical"][t, :, 6:], feats["canonical"][t, :, 6:])
        np.testing.assert_array_equal(out["raw9"][t, :, :6], feats["raw9"][0, :, :6])
        np.testing.assert_array_equal(out["raw9"][t, :, 6:], feats["raw9"][t, :, 6:])
    np.testing.assert_array_equal(out["flat_force"], feats["flat_force"])
    assert not np.array_equal(feats["canonical"][1, :, :6], feats["canonical"][0, :, :6])  # input untouched


def test_unet_cond_cache_matches_full_conditioning():
    torch.manual_seed(1)
    net = ConditionalUnet1D(23, 30, down_dims=(16, 32, 64), n_groups=8, diffusion_step_embed_dim=16).eval()
    x, c = torch.randn(2, 16, 23), torch.randn(2, 30)
    cache = net.prepare_cond(c)
    for t in (0, 17, 99):
        torch.testing.assert_close(net(x, t, cond_cache=cache), net(x, t, c), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("down_dims,horizon,scale,B", [((16, 32, 64), 16, True, 2), ((16, 32, 64), 16, False, 1),
                                                      ((16, 32, 64, 128), 16, True, 1), ((32, 64), 8, True, 3)])
def test_unet_forward_steps_matches_forward(down_dims, horizon, scale, B):
    """The inference path (FiLM terms of all steps batched up front, short sequences as
    time-major im2col products) is the same function as the plain forward."""
    torch.manual_seed(2)
    net = ConditionalUnet1D(23, 30, down_dims=down_dims, n_groups=8, diffusion_step_embed_dim=16,
                            cond_predict_scale=scale).eval()
    x, c = torch.randn(B, horizon, 23), torch.randn(B, 30)
    ts = torch.tensor([99, 50, 17, 0])
    with torch.no_grad():
        steps = net.prepare_steps(c, ts, B)
        for t, films in zip(ts, steps):
            torch.testing.assert_close(net.forward_steps(x, films), net(x, t, c), atol=1e-5, rtol=1e-5)
        with torch.inference_mode():
            torch.testing.assert_close(net.forward_steps(x, steps[1]), net(x, ts[1], c), atol=1e-5, rtol=1e-5)


def test_unet_time_major_weight_cache_follows_weight_updates():
    net = ConditionalUnet1D(23, 10, down_dims=(16, 32, 64), n_groups=8, diffusion_step_embed_dim=16).eval()
    x, c = torch.randn(1, 16, 23), torch.randn(1, 10)
    with torch.no_grad():
        net.forward_steps(x, net.prepare_steps(c, torch.tensor([5]), 1)[0])  # fills the caches
        for p in net.parameters():
            p.mul_(1.5)  # in place (an EMA update, load_state_dict)
        net.mid[0].conv1[0].weight = torch.nn.Parameter(torch.randn_like(net.mid[0].conv1[0].weight))  # replaced
        torch.testing.assert_close(net.forward_steps(x, net.prepare_steps(c, torch.tensor([5]), 1)[0]), net(x, 5, c),
                                   atol=1e-5, rtol=1e-5)


def _tiny_model(extra=()):
    from tacdex.policy import build_model, method_config

    cfg = method_config("dp", ["unet.down_dims=(16,32,64)", "unet.diffusion_step_embed_dim=16", "vision.widths=(8,16)",
                               "vision.feature_dim=16", "vision.image_size=(32,32)", "vision.crop_size=(28,28)", *extra])
    torch.manual_seed(0)  # the fast/reference agreement is float32 rounding: keep the weights fixed
    model = build_model(cfg).eval()
    rng = np.random.default_rng(0)
    model.normalizer.fit({"action": rng.normal(0, 2, (50, 23)).astype(np.float32),
                          "proprio": rng.normal(0, 2, (50, 23)).astype(np.float32)})
    return model


@pytest.mark.parametrize("extra", [(), ("diffusion.prediction_type=sample",), ("diffusion.clip_sample=false",),
                                   ("diffusion.num_inference_steps=7",)])
def test_fast_ddim_sampling_matches_diffusers(extra):
    model = _tiny_model(extra)
    cond = torch.randn(2, model.unet.down[0][0].film[1].in_features - 16)
    fast = model.sample(cond, torch.Generator().manual_seed(3))
    ref = model.sample_reference(cond, torch.Generator().manual_seed(3))
    n = lambda a: model.normalizer.normalize("action", a)  # noqa: E731  (compare in the sampler's units)
    torch.testing.assert_close(n(fast), n(ref), atol=1e-5, rtol=1e-5)


def test_ddim_coefficients_match_diffusers_step():
    from tacdex.policy.model import ddim_coefficients

    sched = _tiny_model().inference_scheduler
    sched.set_timesteps(16)
    torch.manual_seed(0)
    for (sa, sb, sa_prev, sb_prev), t in zip(ddim_coefficients(sched), sched.timesteps):
        x, eps = torch.randn(3, 16, 23), torch.randn(3, 16, 23)
        x0 = ((x - sb * eps) / sa).clamp(-1, 1)
        torch.testing.assert_close(sa_prev * x0 + sb_prev * eps, sched.step(eps, t, x).prev_sample, atol=1e-6, rtol=1e-6)


def test_policy_act_matches_predict_action():
    """Policy.act (frame features kept with the frames, the pre-sampling call encoding its
    frame, one thread) gives model.predict_action's actions for the same history and seed."""
    from tacdex.policy import Policy

    model = _tiny_model()
    pol = Policy(model, seed=4)
    rng = np.random.default_rng(1)
    obs = [{"image": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8), "joints": rng.normal(size=16),
            "arm_pose": rng.normal(size=7), "raw_force": np.zeros((120, 3))} for _ in range(17)]
    gen = torch.Generator().manual_seed(4)
    threads = torch.get_num_threads()
    for i, o in enumerate(obs):
        a = pol.act(o)
        assert torch.get_num_threads() == threads
        if i % 8 == 0:  # a sampling call
            hist = list(pol.history)
            batch = {"proprio": torch.stack([f["proprio"] for f in hist])[None],
                     "image": torch.stack([f["image"] for f in hist])[None]}
            ref = model.predict_action(batch, generator=gen)["action"][0].numpy().astype(np.float64)
            q = ref[:, 3:7]
            ref[:, 3:7] = q / np.linalg.norm(q, axis=1, keepdims=True)
            chunk = np.concatenate([a[None], np.array(pol.actions)])
            np.testing.assert_allclose(chunk, ref, atol=1e-4, rtol=1e-4)
    assert pol.n_inferences == 3


@pytest.mark.parametrize("L", [1, 4, 7, 16])
def test_time_major_convolutions_match_torch(L):
    """The inference im2col forms equal F.conv1d (stride 1 and 2, k 1/3/5) and the 2x
    transposed convolution (k 4, stride 2, padding 1)."""
    from tacdex.policy.unet import conv1d_tm, conv_transpose1d_tm

    torch.manual_seed(L)
    x = torch.randn(2, 12, L)
    convs = [torch.nn.Conv1d(12, 8, 5, padding=2), torch.nn.Conv1d(12, 8, 1), torch.nn.Conv1d(12, 12, 3, stride=2, padding=1)]
    up = torch.nn.ConvTranspose1d(12, 6, 4, stride=2, padding=1)
    with torch.no_grad():
        for conv in convs:
            torch.testing.assert_close(conv1d_tm(x, conv), conv(x), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(conv_transpose1d_tm(x, up), up(x), atol=1e-5, rtol=1e-5)
        up.weight.mul_(2.0)  # the cached matrix follows an in-place update
        torch.testing.assert_close(conv_transpose1d_tm(x, up), up(x), atol=1e-5, rtol=1e-5)


def test_spatial_softmax_returns_where_the_feature_is():
    from tacdex.policy.vision import SpatialSoftmax

    ss = SpatialSoftmax(1, 1)
    with torch.no_grad():
        ss.conv.weight.fill_(60.0)
        ss.conv.bias.zero_()
    x = torch.zeros(2, 1, 8, 10)
    x[0, 0, 2, 5] = 1.0  # row 2, column 5
    x[1, 0, 7, 0] = 1.0
    out = ss(x)
    grid_x, grid_y = torch.linspace(-1, 1, 10), torch.linspace(-1, 1, 8)
    torch.testing.assert_close(out[0], torch.stack([grid_x[5], grid_y[2]]), atol=1e-3, rtol=0)
    torch.testing.assert_close(out[1], torch.stack([grid_x[0], grid_y[7]]), atol=1e-3, rtol=0)


def test_vision_options_build_and_keep_shapes():
    from tacdex.policy.config import VisionConfig
    from tacdex.policy.vision import build_vision

    img = torch.randint(0, 255, (3, 3, 96, 96), dtype=torch.uint8)
    for kw in ({}, {"pool": "spatial_softmax", "widths": (8, 16)}, {"pool": "spatial_softmax", "widths": (8, 16), "resize": (48, 48)}):
        net = build_vision(VisionConfig(feature_dim=24, **kw)).eval()
        assert net(img).shape == (3, 24)
    from tacdex.policy import method_config

    with pytest.raises(ValueError, match="vision.pool"):
        method_config("dp", ["vision.pool=max"])


def test_resnet_weights_start_the_policys_camera_encoder_and_a_misfit_is_named(tmp_path):
    from tacdex.policy.config import VisionConfig
    from tacdex.policy.methods import build_model
    from tacdex.policy.vision import SmallResNet

    torch.manual_seed(0)
    saved = SmallResNet((8, 16), feature_dim=128, pool="spatial_softmax", keypoints=8)
    path = tmp_path / "resnet.pt"
    torch.save(saved.state_dict(), path)
    keys = ["vision.widths=(8,16)", "vision.pool=spatial_softmax", "vision.keypoints=8"]
    cfg = apply_overrides(PolicyConfig(), keys + [f"vision.resnet_weights='{path}'"])
    net = build_model(cfg).obs_encoder.vision[-1]
    for name, value in saved.state_dict().items():
        assert torch.equal(net.state_dict()[name], value), name
    # a checkpoint being restored keeps its own weights: the file is not read again
    assert not torch.equal(build_model(apply_overrides(PolicyConfig(), keys)).obs_encoder.vision[-1].pool.conv.weight,
                           saved.pool.conv.weight)
    cfg_restore = apply_overrides(PolicyConfig(), keys + ["vision.resnet_weights='/nonexistent.pt'"])
    build_model(cfg_restore, load_pretrained=False)
    with pytest.raises(FileNotFoundError, match="vision.resnet_weights"):
        build_model(cfg_restore)
    with pytest.raises(ValueError, match="does not fit"):
        build_model(apply_overrides(PolicyConfig(), ["vision.widths=(8,32)", "vision.pool=spatial_softmax",
                                                     "vision.keypoints=8", f"vision.resnet_weights='{path}'"]))
    assert VisionConfig().resnet_weights is None and not VisionConfig().freeze
    frozen = build_model(apply_overrides(PolicyConfig(), keys + [f"vision.resnet_weights='{path}'", "vision.freeze=true"]))
    assert not any(p.requires_grad for p in frozen.obs_encoder.vision.parameters())
    assert any(p.requires_grad for p in frozen.parameters())

# (option, a value it was run with, the results/ folder that says what it gave)
RETIRED_POLICY = [("train.keyframe_boost", 2.0, "sort-budget"), ("train.proprio_noise", 0.1, "sort-clock"),
                  ("train.feature_dropout", 0.3, "sort-decision"), ("tactile.frame", "world", "sort-frame")]


def _saved_before_session_20(**values) -> dict:
    """A PolicyConfig as a config.json of an earlier version holds it: the retired options at
    their defaults unless `values` (key with '__' for '.') sets one."""
    d = PolicyConfig().to_dict()
    d["train"].update(keyframe_boost=0.0, proprio_noise=0.0, feature_dropout=0.0)
    d["tactile"]["frame"] = "hand"
    for key, value in values.items():
        section, name = key.split("__")
        d[section][name] = value
    return d


def test_retired_options_at_their_defaults_are_dropped():
    assert PolicyConfig.from_dict(_saved_before_session_20()) == PolicyConfig()
    assert apply_overrides(PolicyConfig(), ["train.feature_dropout=0", "tactile.frame=hand"]) == PolicyConfig()
    assert not {"keyframe_boost", "proprio_noise", "feature_dropout"} & set(PolicyConfig().to_dict()["train"])
    assert "frame" not in PolicyConfig().to_dict()["tactile"]


@pytest.mark.parametrize("key, value, record", RETIRED_POLICY)
def test_retired_options_set_otherwise_are_refused_in_one_line(key, value, record):
    from tacdex.config_overrides import RetiredOptionError

    message = (rf"^{re.escape(key)}={re.escape(repr(value))}: this option was retired in session 20 "
               rf"\(see results/{record}/README.md\); a config may hold it only at its default, ")
    with pytest.raises(RetiredOptionError, match=message) as err:
        PolicyConfig.from_dict(_saved_before_session_20(**{key.replace(".", "__"): value}))
    assert "\n" not in str(err.value)
    with pytest.raises(RetiredOptionError, match=message):
        apply_overrides(PolicyConfig(), [f"{key}={value}"])


def test_policy_names_the_observation_keys_it_reads():
    # what Policy.act needs is a property a caller can ask for, and a missing key is named
    from tacdex.policy import Policy, method_config
    from tacdex.policy.methods import build_model

    cfg = method_config("dp-proprio", ["unet.down_dims=(8,16)", "diffusion.horizon=8", "diffusion.n_action_steps=4"])
    policy = Policy(build_model(cfg), jit=False)
    assert policy.observation_keys == ("joints", "arm_pose")
    with pytest.raises(KeyError, match="observation lacks 'arm_pose'"):
        policy.act({"joints": np.zeros(16)})


def test_tactile_feature_norm_puts_the_encoders_block_at_unit_scale():
    from tacdex.policy import method_config
    from tacdex.policy.methods import build_model

    small = ["unet.down_dims=(8,16)", "diffusion.horizon=8", "diffusion.n_action_steps=4", "vision.backbone=none"]
    enc = build_model(method_config("hato", small + ["tactile.feature_norm=layer"])).obs_encoder
    plain = build_model(method_config("hato", small)).obs_encoder
    tac = {k: torch.randn(5, *shape) * 0.01 for k, shape in [("flat_force", (360,))] if k in enc.tactile_keys}
    assert tac, enc.tactile_keys
    block = dict(enc.feature_blocks())["tactile encoder"]
    z = enc({"tactile": tac, "proprio": torch.zeros(5, enc.widths["proprio"])})[:, block]
    torch.testing.assert_close(z.mean(1), torch.zeros(5), atol=1e-4, rtol=0)
    torch.testing.assert_close(z.std(1, unbiased=False), torch.ones(5), atol=1e-2, rtol=0)
    assert isinstance(plain.tactile_norm, torch.nn.Identity)
    with pytest.raises(ValueError, match="tactile.feature_norm must be one of none, layer"):
        method_config("hato", small + ["tactile.feature_norm=batch"])


def test_action_regression_adds_a_head_trained_on_the_chunk_and_only_when_asked():
    from tacdex.policy import method_config
    from tacdex.policy.methods import build_model

    small = ["unet.down_dims=(8,16)", "diffusion.horizon=8", "diffusion.n_action_steps=4", "vision.backbone=none",
             "proprio_dim=23", "action_dim=23"]
    plain = build_model(method_config("dp-proprio", small))
    model = build_model(method_config("dp-proprio", small + ["train.action_regression=1.0"]))
    assert plain.action_head is None and not any(k.startswith("action_head") for k in plain.state_dict())
    model.normalizer.fit({k: np.random.default_rng(0).normal(size=(50, 23)) for k in model.normalizer.norms})
    batch = {"obs": {"proprio": torch.randn(4, 2, 23)}, "action": torch.randn(4, 8, 23)}
    torch.manual_seed(0)
    with_head = model.compute_loss(batch)
    with_head.backward()
    assert model.action_head[0].weight.grad is not None and model.action_head[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="train.action_regression must be >= 0"):
        method_config("dp-proprio", small + ["train.action_regression=-1"])
