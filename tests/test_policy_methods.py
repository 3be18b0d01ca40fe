"""Every method configuration builds and trains; pretrained encoders are loaded and fine-tuned
at their own learning rate; the evaluation-time ablations act on the tactile features."""
import numpy as np
import pytest
import torch

import tacdex
from tacdex import models
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import METHODS, Policy, build_model, method_config, method_names, train
from tacdex.policy.obs_encoder import TactileFeaturizer
from tacdex.policy.train import param_groups

torch.set_num_threads(1)

from test_policy_train import TINY as _TINY  # noqa: E402

CPU = torch.device("cpu")
TINY = _TINY + ["train.batch_size=4", "train.lr_warmup_steps=1", "diffusion.num_inference_steps=2"]


@pytest.fixture(scope="module")
def buf():
    return synthetic_buffer(2, 10, image_size=(32, 32), seed=5)


@pytest.fixture(scope="module")
def gat_ckpt(tmp_path_factory):
    """A plain GATEncoder state dict (what load_pretrained accepts), random but fixed."""
    torch.manual_seed(7)
    enc = models.build_tactile_encoder("ours")
    p = tmp_path_factory.mktemp("pre") / "enc.pt"
    torch.save(enc.gat.state_dict(), p)
    return p, enc.gat.state_dict()


@pytest.mark.parametrize("method", method_names(trained=True))
def test_every_method_builds_and_trains(method, buf, gat_ckpt, tmp_path):
    needs = METHODS[method].require_pretrained
    cfg = method_config(method, TINY + ["train.num_steps=2"], pretrained=str(gat_ckpt[0]) if needs else None)
    r = train(cfg, buf, tmp_path, progress=False)
    assert r["step"] == 2 and all(np.isfinite(l) for _, l in r["history"])
    model = r["model"]
    enc = model.obs_encoder.tactile
    assert (enc is None) == (method in ("dp", "dp-proprio", "privileged", "proprio-sums", "proprio-load"))
    assert (model.obs_encoder.vision is None) == (method in ("dp-proprio", "privileged", "proprio-sums", "proprio-load"))
    # only the rows labelled for a hand-computed touch input read one
    assert (model.cfg.tactile.net_force_frames > 0) == (method in ("proprio-sums", "proprio-load", "ours-load"))
    assert model.cfg.privileged_dim == (3 if method == "privileged" else 0)  # resolved from the data
    p = Policy.load(tmp_path, seed=0)
    ep = buf.get_episode(0)
    a = p.act({k: ep[k][0] for k in ("image", "joints", "raw_force", "arm_pose", "privileged")})
    assert a.shape == (23,) and np.isfinite(a).all()
    if needs and cfg.tactile.freeze:  # a frozen encoder (Table III trained without one kind of touch) trains nothing of its own
        assert "tactile" not in {g["name"] for g in param_groups(build_model(cfg), cfg)}
    elif needs:
        fresh = build_model(cfg)
        groups = {g["name"]: g for g in param_groups(fresh, cfg)}
        assert groups["tactile"]["lr"] == 1e-5 and groups["policy"]["lr"] == cfg.train.lr
        slow = {id(q) for q in groups["tactile"]["params"]}
        enc = fresh.obs_encoder.tactile
        # what the checkpoint filled trains slowly; a GAT encoder's new projection at the policy's rate
        assert slow == {id(q) for q in enc.pretrained_part().parameters()}
        if hasattr(enc, "proj"):
            assert not slow & {id(q) for q in enc.proj.parameters()}


def test_pretrained_encoder_is_loaded(buf, gat_ckpt):
    from tacdex.policy import build_model

    cfg = method_config("ours", TINY, pretrained=str(gat_ckpt[0]))
    m = build_model(cfg)
    for k, v in gat_ckpt[1].items():
        assert torch.equal(m.obs_encoder.tactile.gat.state_dict()[k], v), k
    fresh = build_model(method_config("ours-no-pre", TINY))
    k0 = next(iter(gat_ckpt[1]))
    assert not torch.equal(fresh.obs_encoder.tactile.gat.state_dict()[k0], gat_ckpt[1][k0])
    with pytest.raises(ValueError, match="--pretrained"):
        build_model(method_config("ours", TINY))
    with pytest.raises(ValueError, match="without pretraining"):
        method_config("ours-no-pre", pretrained=str(gat_ckpt[0]))
    with pytest.raises(ValueError, match="no tactile encoder"):
        method_config("dp", pretrained=str(gat_ckpt[0]))


def test_frozen_encoder_trains_its_head_on_cached_features(buf, gat_ckpt, tmp_path):
    """tactile.freeze: the GAT keeps its pretrained weights, the projection trains, and the
    cached features give what the live encoder gives (float16 rounding only)."""
    from tacdex.policy import build_model
    from tacdex.policy.frozen_cache import frozen_tactile_features

    cfg = method_config("ours", TINY + ["train.num_steps=3", "tactile.freeze=true", "train.ema=false"], pretrained=str(gat_ckpt[0]))
    torch.manual_seed(cfg.train.seed)  # as train() does before it builds the model
    start = build_model(cfg).obs_encoder.tactile
    r = train(cfg, buf, tmp_path, progress=False)
    assert r["cached"] == ("tactile",)
    enc = r["model"].obs_encoder.tactile
    for k, v in gat_ckpt[1].items():
        assert torch.equal(enc.gat.state_dict()[k], v), k
    assert all(p.requires_grad for p in enc.proj.parameters())
    assert not torch.equal(enc.proj.weight, start.proj.weight)
    feat = TactileFeaturizer(enc.input_keys)
    arrays = {"joints": buf["joints"][:8], "raw_force": buf["raw_force"][:8]}
    cache = frozen_tactile_features(enc, feat, arrays, torch.device("cpu"), chunk=3)
    assert cache.dtype == np.float16 and cache.shape == (8, enc.proj.in_features)
    tac = {k: torch.from_numpy(v).float() for k, v in feat(arrays["joints"], arrays["raw_force"]).items() if k in enc.input_keys}
    with torch.no_grad():
        live = enc(tac)
        cached = enc.head(torch.from_numpy(cache).float())
    torch.testing.assert_close(cached, live, rtol=2e-2, atol=2e-3 * float(live.abs().max()))


def test_data_feature_norm_standardises_the_frozen_features_alike_in_training_and_rollouts(buf, gat_ckpt, tmp_path):
    """tactile.feature_norm=data: the frozen GAT's output is standardised by the training
    frames' statistics, stored in the weights, and a saved policy applies the same at act time."""
    from tacdex.policy import Policy
    from tacdex.policy.frozen_cache import column_mean_std, frozen_tactile_features

    cfg = method_config("ours", TINY + ["train.num_steps=2", "tactile.freeze=true", "train.ema=false",
                                        "tactile.feature_norm=data"], pretrained=str(gat_ckpt[0]))
    r = train(cfg, buf, tmp_path, progress=False)
    obs_enc = r["model"].obs_encoder
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    cache = frozen_tactile_features(obs_enc.tactile, TactileFeaturizer(obs_enc.tactile.input_keys), arrays, torch.device("cpu"),
                                    dtype=np.float32)  # as training fits its statistics
    mean, std = column_mean_std(cache)
    torch.testing.assert_close(obs_enc.frozen_mean, torch.from_numpy(mean), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(obs_enc.frozen_std, torch.from_numpy(std), rtol=1e-4, atol=1e-5)
    assert float(obs_enc.frozen_std.min()) > 0 and not torch.all(obs_enc.frozen_mean == 0)
    policy = Policy.load(tmp_path / "policy")
    torch.testing.assert_close(policy.model.obs_encoder.frozen_mean, obs_enc.frozen_mean)
    with pytest.raises(ValueError, match="needs tactile.freeze=true"):
        method_config("ours", TINY + ["tactile.feature_norm=data"])


def test_whiten_feature_norm_decorrelates_the_frozen_features_and_is_kept_in_the_weights(buf, gat_ckpt, tmp_path):
    """tactile.feature_norm=whiten: the standardised frozen features, times the stored basis,
    have unit variance and no correlation on the training frames, and a saved policy keeps it."""
    from tacdex.policy import Policy
    from tacdex.policy.frozen_cache import frozen_tactile_features

    k = 6
    cfg = method_config("ours", TINY + ["train.num_steps=2", "tactile.freeze=true", "train.ema=false",
                                        "tactile.feature_norm=whiten", f"tactile.whiten_dim={k}"], pretrained=str(gat_ckpt[0]))
    r = train(cfg, buf, tmp_path, progress=False)
    obs_enc = r["model"].obs_encoder
    assert obs_enc.whiten_basis.shape == (obs_enc.tactile.frozen_dim, k) and obs_enc.whiten_head.in_features == k
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    cache = torch.from_numpy(frozen_tactile_features(obs_enc.tactile, TactileFeaturizer(obs_enc.tactile.input_keys), arrays,
                                                     torch.device("cpu"))).float()
    w = ((cache - obs_enc.frozen_mean) / obs_enc.frozen_std) @ obs_enc.whiten_basis
    cov = torch.cov(w.T)
    torch.testing.assert_close(cov, torch.eye(k), atol=0.05, rtol=0.0)
    torch.testing.assert_close(obs_enc.frozen_input(cache), w)
    assert obs_enc.head_input_dim == k and obs_enc.tactile_block(w).shape == (len(cache), obs_enc.tactile.out_dim)
    tac = {key: torch.from_numpy(v).float() for key, v in TactileFeaturizer(obs_enc.tactile.input_keys)(
        arrays["joints"], arrays["raw_force"]).items() if key in obs_enc.tactile_keys}
    with torch.no_grad():  # one frame's arrays give what the cached rows give
        torch.testing.assert_close(obs_enc.tactile_block(tac), obs_enc.tactile_block(w), rtol=2e-2, atol=2e-2)
    policy = Policy.load(tmp_path / "policy")
    torch.testing.assert_close(policy.model.obs_encoder.whiten_basis, obs_enc.whiten_basis)
    with pytest.raises(ValueError, match="needs tactile.freeze=true"):
        method_config("ours", TINY + ["tactile.feature_norm=whiten"])


@pytest.mark.parametrize("window_input", ["mean", "frame+mean"])
def test_tactile_window_averages_the_frozen_features_alike_in_training_and_rollouts(window_input, buf, gat_ckpt, tmp_path):
    """tactile.window=K: training standardises the frozen features averaged over each frame and
    the K - 1 before it in its episode (beside the frame's own with 'frame+mean'), and a policy
    acting frame by frame computes the same."""
    from tacdex.policy import Policy
    from tacdex.policy.net_force_input import episode_windowed_mean
    from tacdex.policy.frozen_cache import column_mean_std, frozen_tactile_features

    K = 3
    norm = "data" if window_input == "mean" else "whiten"
    cfg = method_config("ours", TINY + ["train.num_steps=2", "tactile.freeze=true", "train.ema=false", f"tactile.feature_norm={norm}",
                                        "tactile.whiten_dim=6",
                                        f"tactile.window={K}", f"tactile.window_input={window_input}"], pretrained=str(gat_ckpt[0]))
    r = train(cfg, buf, tmp_path, progress=False)
    obs_enc = r["model"].obs_encoder
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    frames = frozen_tactile_features(obs_enc.tactile, TactileFeaturizer(obs_enc.tactile.input_keys), arrays, torch.device("cpu"))
    windowed = episode_windowed_mean(frames, buf.episode_ends, K)
    if window_input == "frame+mean":
        windowed = np.concatenate([frames.astype(np.float32), windowed], axis=1)
        frames = np.concatenate([frames, frames], axis=1)  # what a policy reads at an episode's first frame
    mean, std = column_mean_std(windowed.astype(np.float16))
    torch.testing.assert_close(obs_enc.frozen_mean, torch.from_numpy(mean), rtol=1e-3, atol=1e-3)
    assert not np.allclose(column_mean_std(frames)[1], std)  # the window changed what was standardised
    head_input = lambda x: obs_enc.frozen_input(torch.from_numpy(np.asarray(x, dtype=np.float32))[None])[0].detach().numpy()
    assert np.abs(head_input(windowed[K])).max() < 50  # standardised: no raw feature scale left
    policy = Policy.load(tmp_path / "policy", jit=False)
    ep = buf.get_episode(0)
    for t in range(K + 2):
        policy.act({k: ep[k][t] for k in policy.observation_keys})
        live = policy.history[-1]["tactile"].numpy()
        np.testing.assert_allclose(live, head_input(windowed[t]), rtol=2e-2, atol=2e-2)
    policy.reset()  # a new episode starts its window again
    policy.act({k: ep[k][4] for k in policy.observation_keys})
    np.testing.assert_allclose(policy.history[-1]["tactile"].numpy(), head_input(frames[4]), rtol=2e-2, atol=2e-2)
    obs = {k: ep[k][0] for k in policy.observation_keys}
    policy.reset(seed=3)
    compiled = Policy.load(tmp_path / "policy", seed=3)  # the frame encoder as a graph, fed the averaged features
    np.testing.assert_allclose(compiled.act(obs), policy.act(obs), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="needs tactile.freeze=true"):
        method_config("ours", TINY + ["tactile.window=4"])
    with pytest.raises(ValueError, match="tactile.window must be >= 1"):
        method_config("ours", TINY + ["tactile.window=0", "tactile.freeze=true"])
    with pytest.raises(ValueError, match="needs tactile.window >= 2 and tactile.feature_norm=whiten"):
        method_config("ours", TINY + ["tactile.window=4", "tactile.freeze=true", "tactile.window_input=frame+mean"])
    with pytest.raises(ValueError, match="pass them as a tensor"):
        obs_enc.tactile_block({k: torch.zeros(1) for k in obs_enc.tactile_keys})


@pytest.mark.parametrize("ablation", ["force", "spatial"])
def test_a_trained_ablation_removes_the_same_information_in_training_and_rollouts(ablation, buf, gat_ckpt, tmp_path):
    """tactile.ablation (Table III trained without forces, or without the sensors' motion):
    the training cache is the frozen encoder's output on the ablated frames (forces zeroed; the
    pose-dependent features at the episode's first joints), and a policy acting frame by frame
    computes the same rows, not those of the frames as they were."""
    from tacdex.policy.frozen_cache import column_mean_std, frozen_tactile_features
    from tacdex.policy.obs_encoder import ablated_arrays

    cfg = method_config("ours", TINY + ["train.num_steps=2", "tactile.freeze=true", "train.ema=false",
                                        "tactile.feature_norm=data", f"tactile.ablation={ablation}"], pretrained=str(gat_ckpt[0]))
    r = train(cfg, buf, tmp_path, progress=False)
    obs_enc = r["model"].obs_encoder
    assert obs_enc.ablation == ablation
    fz = TactileFeaturizer(obs_enc.tactile.input_keys)
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    ablated = frozen_tactile_features(obs_enc.tactile, fz, ablated_arrays(arrays, buf.episode_ends, ablation), CPU, dtype=np.float32)
    intact = frozen_tactile_features(obs_enc.tactile, fz, arrays, CPU, dtype=np.float32)
    mean, _ = column_mean_std(ablated)
    torch.testing.assert_close(obs_enc.frozen_mean, torch.from_numpy(mean), rtol=1e-3, atol=1e-3)
    policy = Policy.load(tmp_path / "policy", jit=False)
    first = int(buf.episode_ends[0])  # episode 1, read from its start
    ep = buf.get_episode(1)
    moved = 0
    for t in range(len(ep["joints"])):
        policy.act({k: ep[k][t] for k in policy.observation_keys})
        with torch.no_grad():  # the frame's tactile arrays as the policy read them, through the frozen part
            live = obs_enc.tactile.frozen_features({k: v[None] for k, v in policy.history[-1]["tactile"].items()})[0].numpy()
        np.testing.assert_allclose(live, ablated[first + t], rtol=1e-3, atol=1e-3)
        moved += not np.allclose(live, intact[first + t], rtol=1e-3, atol=1e-3)
    assert moved >= len(ep["joints"]) // 2  # the ablation changed what was read
    with pytest.raises(ValueError, match="needs a tactile encoder and tactile.freeze=true"):
        method_config("ours", TINY + [f"tactile.ablation={ablation}"])
    with pytest.raises(ValueError, match="tactile.ablation must be one of force, spatial"):
        method_config("ours", TINY + ["tactile.freeze=true", "tactile.ablation=poses"])
    with pytest.raises(ValueError, match="set tactile.net_force_frames=0"):
        method_config("ours", TINY + ["tactile.freeze=true", f"tactile.ablation={ablation}", "tactile.net_force_frames=2"])


def test_hato_normaliser_fitted_on_training_forces(buf, tmp_path):
    r = train(method_config("hato", TINY + ["train.num_steps=1"]), buf, tmp_path, progress=False)
    enc = r["model"].obs_encoder.tactile
    f = TactileFeaturizer(("flat_force",))(buf["joints"][:], buf["raw_force"][:])["flat_force"]
    np.testing.assert_allclose(enc.mean.numpy(), f.mean(0), rtol=1e-4, atol=1e-5)


def test_frozen_hato_caches_its_normalised_forces_and_trains_its_whole_mlp(buf, tmp_path):
    """HATO has no pretrained part: under tactile.freeze its cache is the normalised flat forces
    and every MLP weight still trains."""
    cfg = method_config("hato", TINY + ["train.num_steps=2", "tactile.freeze=true", "train.ema=false"])
    torch.manual_seed(cfg.train.seed)
    from tacdex.policy import build_model

    start = build_model(cfg).obs_encoder.tactile
    r = train(cfg, buf, tmp_path, progress=False)
    enc = r["model"].obs_encoder.tactile
    assert r["cached"] == ("tactile",) and enc.frozen_dim == enc.mean.numel()
    assert all(p.requires_grad for p in enc.parameters())
    assert not torch.equal(enc.mlp[0].weight, start.mlp[0].weight)
    f = TactileFeaturizer(("flat_force",))(buf["joints"][:3], buf["raw_force"][:3])
    tac = {"flat_force": torch.from_numpy(f["flat_force"]).float()}
    torch.testing.assert_close(enc.frozen_features(tac), (tac["flat_force"].flatten(1) - enc.mean) / enc.std)


class _Recorder(torch.nn.Module):
    """A tactile encoder that records what it is fed."""

    def __init__(self, keys):
        super().__init__()
        self.input_keys, self.out_dim, self.seen = tuple(keys), 4, []
        self.lin = torch.nn.Linear(1, 4)

    def forward(self, tac):
        self.seen.append({k: v.clone() for k, v in tac.items()})
        B = next(iter(tac.values())).shape[0]
        return self.lin(torch.ones(B, 1))


@pytest.mark.parametrize("ablation", [None, "spatial", "force"])
def test_eval_ablations_change_the_tactile_input(ablation, buf):
    from tacdex.policy.model import DiffusionPolicyModel

    cfg = method_config("ours", TINY + ["tactile.require_pretrained=false", "diffusion.n_action_steps=1",
                                        "diffusion.n_obs_steps=1"])
    rec = _Recorder(("canonical", "raw9"))
    model = DiffusionPolicyModel(cfg, rec)
    model.normalizer.fit({"action": buf["action"][:], "proprio": np.concatenate([buf["arm_pose"][:], buf["joints"][:]], -1)})
    # (eager: the recorder must run at every act, and a compiled frame encoder traces it once)
    from tacdex.bench.ablations import AblatedPolicy

    policy = Policy(model, jit=False)
    p = policy if ablation is None else AblatedPolicy(policy, ablation)  # as the bench's evaluation runs it
    p.reset()
    rec = policy.model.obs_encoder.tactile  # the policy's own copy of the model is the one fed
    ep = buf.get_episode(0)
    steps = [0, 5, 9]
    for i in steps:
        p.act({k: ep[k][i] for k in ("image", "joints", "raw_force", "arm_pose")})
    hand = tacdex.load_hand()
    for n, i in enumerate(steps):
        got = {k: v[0, 0].numpy() for k, v in rec.seen[n].items()} if rec.seen[n]["canonical"].ndim == 4 else \
              {k: v[0].numpy() for k, v in rec.seen[n].items()}
        raw = ep["raw_force"][i:i + 1] * (0.0 if ablation == "force" else 1.0)
        joints = ep["joints"][:1] if ablation == "spatial" else ep["joints"][i:i + 1]
        # spatial == features with the sensor poses (joints) of step 0 and the forces of step i
        want = hand.featurize(joints.astype(np.float64), raw.astype(np.float64))
        np.testing.assert_allclose(got["canonical"], want["canonical"][0], atol=1e-6)
        np.testing.assert_allclose(got["raw9"], want["raw9"][0], atol=1e-6)
    if ablation == "force":
        assert np.all(got["canonical"][:, 9:] == 0)
    if ablation is None:  # the un-ablated input really changes between steps 0 and 9
        assert not np.allclose(rec.seen[0]["canonical"].numpy()[..., :6], rec.seen[2]["canonical"].numpy()[..., :6])
    with pytest.raises(ValueError, match="ablation"):
        AblatedPolicy(policy, "nope")


def test_every_evaluation_row_has_its_observation_transform():
    from tacdex.bench.ablations import TRANSFORMS
    from tacdex.policy import EVAL_ABLATIONS

    assert sorted(TRANSFORMS) == sorted(EVAL_ABLATIONS)


def test_policy_reports_observations_outside_the_training_range(buf, tmp_path):
    """The range monitor in closed loop: in-range observations stay quiet, a joint far from
    anything in the demonstrations is counted, named and warned about."""
    import warnings

    cfg = method_config("dp-proprio", TINY + ["train.num_steps=1"])
    train(cfg, buf, tmp_path, progress=False)
    p = Policy.load(tmp_path, seed=0)
    ep = buf.get_episode(0)
    obs = {k: ep[k][0] for k in ("joints", "arm_pose")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p.act(obs)
    assert p.range_report()["frames_out"] == 0
    far = dict(obs, joints=obs["joints"] + np.eye(16)[3] * 5.0)  # joint 3 five radians off
    with pytest.warns(RuntimeWarning, match=r"proprio\.joint\[3\]"):
        p.act(far)
    r = p.range_report()
    assert r["frames"] == 2 and r["frames_out"] == 1 and r["worst"][0]["dim"] == "proprio.joint[3]"
    p.reset()
    assert p.range_report()["frames"] == 0
