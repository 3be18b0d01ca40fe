"""A second hand end to end (issue 14, item 1): tests/data/hands/tiny (2 fingers, 3 sensors
of 4, 6 and 9 taxels, 3 joints) goes through featurize, the Rust recorder and
tacdex.io.read_episode, force-based pretraining on those logs, and policy training and
acting, each on the real code path. Every size below is read from the hand, never the
shipped LEAP hand's 16 joints / 120 taxels / 8 sensors."""
from pathlib import Path

import numpy as np
import pytest
import torch

import tacdex
import tacdex_core
from tacdex import io, models
from tacdex.data.logs import open_data
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, method_config, train
from tacdex.pretrain import synthetic as play_synthetic
from tacdex.pretrain.config import PretrainConfig
from tacdex.pretrain.train import pretrain

from test_policy_train import TINY as _TINY

torch.set_num_threads(1)

TINY_HAND = Path(__file__).resolve().parent / "data" / "hands" / "tiny.toml"
TAXELS = [4, 6, 9]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
TINY = _TINY + ["train.batch_size=4", "train.lr_warmup_steps=1", "diffusion.num_inference_steps=2",
                "train.num_steps=2", "train.checkpoint_every=2", f"hand={TINY_HAND}"]


@pytest.fixture(scope="module")
def hand():
    return tacdex.load_hand(TINY_HAND)


def test_the_tiny_hand_is_not_the_shipped_one(hand):
    assert hand.name == "tiny"
    assert (hand.num_joints, hand.num_sensors, hand.num_taxels) == (3, 3, 19)
    assert list(hand.taxels_per_sensor) == TAXELS
    assert hand.sensor_taxels == [(0, 4), (4, 6), (10, 9)]


def test_featurize_follows_the_hands_sizes_and_layout(hand):
    n, T, S = 5, hand.num_taxels, hand.num_sensors
    joints, raw = play_synthetic.uniform_frames(hand, n)
    f = hand.featurize(joints, raw)
    layout = hand.feature_layout()
    assert f["canonical"].shape == (n, T, layout["canonical"]["force"].stop)
    assert f["raw9"].shape == (n, T, layout["raw9"]["force"].stop)
    assert f["taxel_xyz"].shape == (n, T, 3) and f["flat_force"].shape == (n, 3 * T)
    assert f["sensor_pose"].shape == (n, S, 4, 4) and f["sensor_net_force"].shape == (n, S, 3)
    assert f["net_force"].shape == (n, 3)
    # the force columns are each sensor's raw counts / its own divisor, in its own axes
    div = np.repeat(np.asarray(hand.force_divisor), TAXELS)[None, :, None]
    np.testing.assert_allclose(f["canonical"][..., layout["canonical"]["force"]], raw / div, rtol=1e-6)
    np.testing.assert_allclose(f["canonical"][..., layout["canonical"]["taxel"]],
                               np.broadcast_to(hand.canonical_taxels, (n, T, 3)), rtol=1e-6)
    # the graph: every edge inside one sensor, every taxel a node, batches offset by T
    ei = hand.edge_index(kind="four", self_loops=True)
    assert ei.dtype == np.int64 and ei.min() >= 0 and ei.max() < T
    sensor = np.repeat(np.arange(S), TAXELS)
    assert (sensor[ei[0]] == sensor[ei[1]]).all()
    assert set(ei[1].tolist()) == set(range(T))
    eib = hand.edge_index(kind="four", self_loops=True, batch=2)
    np.testing.assert_array_equal(eib[:, ei.shape[1]:], ei + T)


def record_episode(path, hand, joints, raw, per_sensor_from=None, demo=None):
    """An episode as the Rust recorder writes it for this hand: joints at 50 Hz, the
    hand's forces read 2 ms before them (from frame `per_sensor_from` on, one message per sensor);
    `demo` (a synthetic demonstration's arrays) adds its camera, wrist pose and actions."""
    with tacdex_core.Recorder(str(path), sensor_names=hand.sensor_names, sensor_taxels=hand.taxels_per_sensor,
                              metadata={"task": "tiny"}) as r:
        for i in range(len(joints)):
            t = T0 + i * 20 * MS
            r.write_joints(hand.joint_names, [float(v) for v in joints[i]], t_ns=t)
            counts = np.asarray(raw[i], dtype=np.int16)
            if per_sensor_from is not None and i >= per_sensor_from:
                for name, (first, k) in zip(hand.sensor_names, hand.sensor_taxels):
                    r.write_tactile(name, counts[first:first + k], t_ns=t - 2 * MS)
            else:
                r.write_tactile(None, counts, t_ns=t - 2 * MS)
            if demo is not None:
                r.write_image("wrist", demo["image"][i], t_ns=t)
                r.write_action([float(v) for v in demo["arm_pose"][i]], t_ns=t, topic=io.WRIST_POSE_TOPIC)
                r.write_action([float(v) for v in demo["action"][i]], t_ns=t)
    return path


@pytest.fixture(scope="module")
def logs(hand, tmp_path_factory):
    """Three recorded play episodes of the tiny hand (the pretraining data) and their arrays."""
    d = tmp_path_factory.mktemp("tiny_logs")
    eps = play_synthetic.synthetic_episodes(3, 40, seed=4, hand=hand)
    for e, ep in enumerate(eps):
        record_episode(d / f"ep{e}.mcap", hand, ep["joints"], ep["raw_force"], per_sensor_from=20 if e == 0 else None)
    return d, eps


def test_recorded_log_reads_back_in_the_hands_blocks(hand, logs):
    d, eps = logs
    ep = io.read_episode(d / "ep0.mcap", hand=TINY_HAND)
    assert len(ep) == 40 and ep.sensor_names == hand.sensor_names and ep.sensor_taxels == TAXELS
    assert ep.forces.shape == (40, 19, 3) and ep.forces.dtype == np.int16 and ep.force_valid.shape == (40, 3)
    assert ep.force_valid.all()
    # frames 0-19 were written whole-hand (the recorder split them), 20-39 one block per sensor
    np.testing.assert_array_equal(ep.forces, eps[0]["raw_force"].astype(np.int16))
    assert ep.joint_names == hand.joint_names
    np.testing.assert_allclose(ep.joints, eps[0]["joints"])
    # a loaded Hand gives the same; so do the sensor names alone, each block sized from the log
    np.testing.assert_array_equal(io.read_episode(d / "ep0.mcap", hand=hand).forces, ep.forces)
    by_name = io.read_episode(d / "ep0.mcap", hand=hand.sensor_names)
    assert by_name.sensor_taxels == TAXELS
    np.testing.assert_array_equal(by_name.forces, ep.forces)


@pytest.fixture(scope="module")
def pretrained(hand, logs, tmp_path_factory):
    """3 steps of lf+nf pretraining on the recorded logs (through open_play_data)."""
    d, _ = logs
    out = tmp_path_factory.mktemp("tiny_pre")
    cfg = PretrainConfig()
    cfg.override(["optim.batch_size=16", "optim.steps=3", "run.eval_every=3", "run.save_every=3", "run.log_every=1",
                  "run.progress=false", "objective.mask_rate=0.05", "data.val_fraction=0.34",
                  f"data.cache_dir={out / 'cache'}"])
    metrics = pretrain(cfg, d, out / "run", hand=TINY_HAND)
    return out / "run", metrics


def test_pretraining_on_the_tiny_hands_logs(hand, pretrained):
    run, metrics = pretrained
    assert metrics["step"] == 3 and metrics["data"]["episodes"] == 3 and metrics["data"]["frames"] == 120
    ev = metrics["last_eval"]
    assert np.isfinite(ev["lf_rmse_raw"]) and np.isfinite(ev["nf_rmse_raw"])
    ck = torch.load(run / "best.pt", map_location="cpu", weights_only=True)
    assert ck["edge_index"].max() < hand.num_taxels
    enc = models.build_tactile_encoder("ours", hand=hand)
    models.load_pretrained(enc, run / "best.pt")
    for k, v in ck["encoder"].items():
        assert torch.equal(enc.gat.state_dict()[k], v), k
    from_dir = models.load_pretrained(models.build_tactile_encoder("ours", hand=hand), run / "encoder")
    for k, v in ck["encoder"].items():
        assert torch.equal(from_dir.gat.state_dict()[k], v), k
    f = hand.featurize(np.zeros((2, hand.num_joints)), np.ones((2, hand.num_taxels, 3)))
    out = enc({"canonical": torch.from_numpy(f["canonical"])})
    assert out.shape == (2, enc.out_dim) and torch.isfinite(out).all()
    assert enc.node_embeddings({"canonical": torch.from_numpy(f["canonical"])}).shape[:2] == (2, 19)
    assert enc.proj.in_features == hand.num_taxels * enc.node_dim
    # the official layout of the same encoder loads too
    official = models.load_pretrained(models.build_tactile_encoder("ours", hand=hand), run / "best_encoder_official.pt")
    for k, v in ck["encoder"].items():
        assert torch.equal(official.gat.state_dict()[k], v), k


@pytest.fixture(scope="module")
def buffer(hand):
    return synthetic_buffer(2, 10, image_size=(32, 32), seed=6, hand=hand)


def observation(ep, i):
    return {k: ep[k][i] for k in ("image", "joints", "raw_force", "arm_pose")}


@pytest.fixture(scope="module")
def demo_logs(hand, buffer, tmp_path_factory):
    """The buffer's demonstrations recorded as MCAP logs of the tiny hand."""
    d = tmp_path_factory.mktemp("tiny_demos")
    for e in range(buffer.n_episodes):
        ep = buffer.get_episode(e)
        record_episode(d / f"demo{e}.mcap", hand, ep["joints"], ep["raw_force"], demo=ep)
    return d


def test_demonstration_logs_read_into_the_policys_buffer(buffer, demo_logs):
    rb = open_data(demo_logs, progress=False, hand=TINY_HAND)
    np.testing.assert_array_equal(rb.episode_ends, buffer.episode_ends)
    for key in ("image", "raw_force", "joints", "arm_pose", "action"):
        np.testing.assert_allclose(rb[key][:], buffer[key][:], rtol=1e-6, err_msg=key)


# hato trains from the recorded logs (train reads them in cfg.hand's layout) with the
# net-force input; ours from the buffer, with the encoder pretrained on the tiny hand above
@pytest.mark.parametrize("method", ["hato", "ours"])
def test_policy_trains_and_acts_for_the_tiny_hand(method, hand, buffer, demo_logs, pretrained, tmp_path):
    ep = buffer.get_episode(0)
    assert ep["joints"].shape == (10, 3) and ep["raw_force"].shape == (10, 19, 3)
    if method == "hato":
        cfg, data = method_config("hato", TINY + ["tactile.net_force_frames=2"]), demo_logs
    else:
        cfg, data = method_config("ours", TINY, pretrained=str(pretrained[0] / "best.pt")), buffer
    assert (cfg.proprio_dim, cfg.action_dim) == (10, 10)
    r = train(cfg, data, tmp_path, progress=False)
    assert r["step"] == 2 and all(np.isfinite(l) for _, l in r["history"])
    if method == "hato":  # its force statistics are the demonstrations' in the hand's sensor order
        flat = hand.featurize(buffer["joints"][:].astype(np.float64), buffer["raw_force"][:], keys=["flat_force"])
        np.testing.assert_allclose(r["model"].obs_encoder.tactile.mean.numpy(), flat["flat_force"].mean(0), rtol=1e-5)
    policy = Policy.load(tmp_path, seed=0)
    assert policy.cfg.hand == str(TINY_HAND)
    a = policy.act(observation(ep, 0))
    assert a.shape == (7 + hand.num_joints,) and np.isfinite(a).all()
    bad_joints = dict(observation(ep, 1), joints=np.zeros(16, np.float32))
    with pytest.raises(ValueError, match=r"'joints'.*\(3,\)"):
        policy.act(bad_joints)
    bad_force = dict(observation(ep, 1), raw_force=np.zeros((120, 3), np.float32))
    with pytest.raises(ValueError, match=r"'raw_force'.*\(19, 3\)"):
        policy.act(bad_force)
