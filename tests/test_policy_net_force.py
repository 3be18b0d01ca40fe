"""The net-force input (`tactile.net_force_frames`): the windowed mean in training equals the
rollout's, it is the core's net force, a policy trained with it reads it, and bad settings
are refused by name."""
import json
import warnings

import numpy as np
import pytest
import torch

import tacdex
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, method_config, train
from tacdex.policy import net_force_input

torch.set_num_threads(1)

TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1",
        "vision.image_size=(32,32)", "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16",
        "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4",
        "tactile.encoder=hato", "tactile.net_force_frames=3"]


def test_windowed_mean_is_causal_per_episode_and_matches_the_rollout_history():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(11, net_force_input.DIM))
    ends = [4, 11]
    m = net_force_input.episode_windowed_mean(x, ends, 3)
    np.testing.assert_allclose(m[0], x[0], rtol=1e-6)
    np.testing.assert_allclose(m[3], x[1:4].mean(0), rtol=1e-6)
    np.testing.assert_allclose(m[4], x[4], rtol=1e-6)  # a new episode does not see the last one
    np.testing.assert_allclose(m[5], x[4:6].mean(0), rtol=1e-6)
    hist = net_force_input.NetForceHistory(3)
    for start, end in ((0, 4), (4, 11)):
        hist.reset()
        online = np.stack([hist.push(v) for v in x[start:end]])
        np.testing.assert_allclose(online, net_force_input.compress(m[start:end]), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="end at 11 but there are 12"):
        net_force_input.episode_windowed_mean(np.zeros((12, 6)), ends, 2)
    with pytest.raises(ValueError, match=">= 1 frame"):
        net_force_input.NetForceHistory(0)


def test_compression_is_odd_monotone_and_widens_small_forces():
    x = np.array([[-15.0, -0.28, -0.05, 0.0, 0.05, 15.0]]).T * np.ones((1, net_force_input.DIM))
    y = net_force_input.compress(x)
    np.testing.assert_allclose(net_force_input.compress(-x), -y, rtol=1e-6)
    assert np.all(np.diff(y[:, 2]) > 0)
    # the two masses' loads (0.05, 0.28 units) differ by a tenth of the range to 15 units, not 2 %
    assert (y[2, 2] - y[1, 2]) / (y[5, 2] - y[0, 2]) > 0.09


def test_frame_values_are_the_core_net_force_and_torque():
    hand = tacdex.load_hand()
    rng = np.random.default_rng(1)
    joints = rng.uniform(-0.2, 0.8, (5, hand.num_joints))
    raw = rng.integers(0, 300, (5, hand.num_taxels, 3)).astype(np.float64)
    arm = np.tile([0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0], (5, 1))
    v = net_force_input.frame_values(hand, joints, raw, arm)
    f = hand.featurize(joints, raw)
    np.testing.assert_allclose(v[:, :3], f["net_force"], rtol=1e-6)
    np.testing.assert_allclose(v[:, 3:6], f["net_torque"], rtol=1e-6)
    assert abs(v[:, :3]).max() > 0.1  # not a trivially zero input
    # with the wrist level the vertical load is minus the summed palm-frame z of the pads in contact
    normal = np.stack([raw[:, s:s + n, 2].sum(1) for s, n in hand.sensor_taxels], 1)
    pad_z = f["sensor_net_force"][..., 2]
    np.testing.assert_allclose(v[:, 6], -np.where(normal >= net_force_input.CONTACT_COUNTS, pad_z, 0).sum(1), rtol=1e-5)
    # turned upside down about x, the same forces give the opposite vertical load
    flipped = net_force_input.frame_values(hand, joints, raw, np.tile([0, 0, 0.3, 0.0, 1.0, 0, 0], (5, 1)))
    np.testing.assert_allclose(flipped[:, 6], -v[:, 6], rtol=1e-5)
    np.testing.assert_allclose(flipped[:, :6], v[:, :6], rtol=1e-6)


def test_load_is_what_the_sort_expert_weighs_by():
    """On a sort episode (MuJoCo, started here), the world-frame load from the policy's own
    inputs (joints, raw counts, measured wrist pose) is the expert's vertical load
    (sim.tasks.sort.vertical_load, newtons) over NEWTONS_PER_UNIT, at every step, and it
    tells the heavy block from the light one at the weighing."""
    pytest.importorskip("mujoco")
    from tacdex.sim.tasks import make_task
    from tacdex.sim.tasks.base import TaskEnv
    from tacdex.sim.tasks.sort import vertical_load

    hand = tacdex.load_hand()
    weighed = {}
    for seed in (0, 1):  # seed 0's block is heavy, seed 1's light
        task = make_task("sort")
        env = TaskEnv(task, image=False)
        env.reset(seed)
        mine, expert = [], []
        for action in task.expert(env):
            obs, done = env.step(action)
            mine.append(net_force_input.frame_values(hand, obs["joints"][None], obs["tactile"][None],
                                                     obs["proprio"][None, :7])[0, 6])
            expert.append(vertical_load(env.sim, obs["tactile"]))
            if done:
                break
        np.testing.assert_allclose(np.array(mine) * net_force_input.NEWTONS_PER_UNIT, expert, rtol=2e-3, atol=1e-4)
        assert max(expert) > 0.3  # the block was lifted and weighed
        weighed[task.decision["heavy"]] = task.decision["load_n"]
    assert set(weighed) == {True, False} and weighed[True] > weighed[False] + 0.3


def test_policy_trained_with_the_input_reads_it(tmp_path):
    buf = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    cfg = method_config("hato", TINY + ["train.num_steps=2", "train.checkpoint_every=2"])
    train(cfg, buf, tmp_path, progress=False)
    norm = json.loads((tmp_path / "normalizer.json").read_text())
    assert "net_force" in norm
    pol = Policy.load(tmp_path, jit=False)
    assert pol.model.obs_encoder.widths["net_force"] == 6  # the six palm-frame components by default

    def run(scale):
        pol.reset(seed=0)
        out = []
        for i in range(9):
            obs = {k: buf[k][i] for k in ("image", "joints", "arm_pose")}
            obs["raw_force"] = buf["raw_force"][i] * scale
            out.append(pol.act(obs))
        return np.array(out)

    a = run(1.0)
    with warnings.catch_warnings():  # four times the forces may leave the training range
        warnings.simplefilter("ignore", RuntimeWarning)
        b = run(4.0)
    assert not np.allclose(a, b)  # the forces reach the actions
    # the window holds the last 3 frames: the input a rollout sees is the training one
    pol.reset(seed=0)
    for i in range(5):
        pol.act({k: buf[k][i] for k in ("image", "joints", "arm_pose", "raw_force")})
    expected = net_force_input.buffer_input(buf, 3)[4]
    np.testing.assert_allclose(pol.history[-1]["net_force"].numpy(), expected, rtol=1e-4, atol=1e-5)


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="net_force_frames must be >= 0"):
        method_config("hato", ["tactile.net_force_frames=-1"])


def test_a_policy_without_a_tactile_encoder_can_read_the_net_force(tmp_path):
    """proprio + net force only: the baseline row that shows what six numbers of touch give."""
    buf = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    extra = [o for o in TINY if not o.startswith("tactile.encoder")]
    cfg = method_config("dp-proprio", extra + ["train.num_steps=2", "train.checkpoint_every=2"])
    train(cfg, buf, tmp_path, progress=False)
    pol = Policy.load(tmp_path, jit=False)
    assert pol.model.obs_encoder.tactile is None and pol.model.obs_encoder.widths["net_force"] == 6
    with pytest.raises(KeyError, match="raw_force"):
        pol.act({k: buf[k][0] for k in ("joints", "arm_pose")})
    pol.reset()
    assert np.isfinite(pol.act({k: buf[k][0] for k in ("joints", "arm_pose", "raw_force")})).all()


def test_the_bench_reads_the_load_only_in_rows_labelled_for_it():
    """Table I as published: the small scale gives no tactile method a hand-computed input;
    `ours-load` and `proprio-load` are the rows that read `load.z`, and say so."""
    from tacdex.bench.config import make_config
    from tacdex.policy import METHODS, method_config

    assert not any("net_force" in key for key, _ in make_config("small").tactile_overrides)  # Table I's recipe reads no sum
    assert make_config("tiny").tactile_overrides == (("tactile.net_force_frames", 2),)  # the tiny bench runs the path
    assert make_config("demo").tactile_overrides == ()
    for m in ("ours", "tdex", "hato", "gnn"):
        assert method_config(m, ["tactile.require_pretrained=false"]).tactile.net_force_frames == 0
    for m in ("ours-load", "proprio-load"):
        t = method_config(m, ["tactile.require_pretrained=false"]).tactile
        assert t.net_force_frames == 8 and t.net_force_components == ("load.z",)
        assert "load.z" in METHODS[m].label


def _fitted_proprio_model(*overrides):
    """A small proprio + net-force model with its normaliser fitted on random data."""
    from tacdex.policy import build_model

    cfg = method_config("dp-proprio", ["tactile.net_force_frames=2", "unet.down_dims=(16,32)",
                                       "unet.diffusion_step_embed_dim=16", *overrides])
    model = build_model(cfg).eval()
    rng = np.random.default_rng(0)
    model.normalizer.fit({"action": rng.normal(size=(20, 23)).astype(np.float32),
                          "proprio": rng.normal(size=(20, 23)).astype(np.float32),
                          "net_force": rng.normal(size=(20, net_force_input.DIM)).astype(np.float32)})
    return model


def test_the_gain_scales_the_normalised_input_only():
    feats = {}
    for gain in (1.0, 3.0):
        model = _fitted_proprio_model(f"tactile.net_force_gain={gain}")
        with torch.no_grad():
            feats[gain] = model.frame_features(proprio=torch.ones(2, 23), net_force=torch.full((2, net_force_input.DIM), 0.7))
    torch.testing.assert_close(feats[3.0][:, :23], feats[1.0][:, :23])
    torch.testing.assert_close(feats[3.0][:, 23:], 3.0 * feats[1.0][:, 23:])


def test_the_policy_reads_only_the_chosen_components():
    model = _fitted_proprio_model("tactile.net_force_components=('force.z','torque.x')")
    nf = torch.tensor(np.linspace(-0.5, 0.5, net_force_input.DIM, dtype=np.float32)).repeat(2, 1)
    with torch.no_grad():
        feats = model.frame_features(proprio=torch.ones(2, 23), net_force=nf)
        full = model.normalizer.normalize("net_force", nf)
    assert feats.shape == (2, 25)
    torch.testing.assert_close(feats[:, 23:], full[:, [2, 3]])
    with pytest.raises(ValueError, match="net_force_components must be distinct names"):
        method_config("dp-proprio", ["tactile.net_force_components=('force.z','force.z')"])


def test_feature_blocks_name_where_each_input_lies():
    model = _fitted_proprio_model("tactile.net_force_components=('force.z','torque.x')")
    blocks = dict(model.obs_encoder.feature_blocks())
    assert list(blocks) == ["proprio", "net force"]
    nf = torch.tensor(np.linspace(-0.5, 0.5, net_force_input.DIM, dtype=np.float32)).repeat(2, 1)
    with torch.no_grad():
        feats = model.frame_features(proprio=torch.ones(2, 23), net_force=nf)
        full = model.normalizer.normalize("net_force", nf)
    assert blocks["net force"].stop == feats.shape[1] == model.obs_encoder.feature_dim
    torch.testing.assert_close(feats[:, blocks["net force"]], full[:, [2, 3]])
    torch.testing.assert_close(feats[:, blocks["proprio"]], model.normalizer.normalize("proprio", torch.ones(2, 23)))
